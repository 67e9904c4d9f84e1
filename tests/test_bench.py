"""The profiling helpers the benchmark scripts share: the trace summary, the variant
grammar of `bench_train.py --parts` / `profile_train.py`, and the env of a --physics name."""

import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
import bench_train  # noqa: E402
import benchlib as bench  # noqa: E402


def test_trace_summary_sums_the_traced_ops(tmp_path):
    f = jax.jit(lambda x: jnp.tanh(x @ x).sum())
    x = jnp.ones((256, 256))
    f(x).block_until_ready()
    with jax.profiler.trace(str(tmp_path)):
        f(x).block_until_ready()
    s = bench.trace_summary(str(tmp_path), top=5)
    assert s["total_ms"] > 0 and 0 < len(s["top"]) <= 5
    assert abs(sum(s["by_kind_ms"].values()) - s["total_ms"]) < 1e-6 * max(1.0, s["total_ms"])
    assert all(0 <= r["share"] <= 1 for r in s["top"])


def test_trace_summary_names_a_missing_trace(tmp_path):
    with pytest.raises(FileNotFoundError, match="xplane"):
        bench.trace_summary(str(tmp_path))


def test_kernel_kinds():
    assert bench.kernel_kind("sm90_xmma_gemm_f32f32_tf32f32") == "matmul"
    assert bench.kernel_kind("nvjet_tst_128x64_64x6_1x2_h_bz_coopA_NTT") == "matmul"
    assert bench.kernel_kind("loop_add_fusion_3") == "fusion"
    assert bench.kernel_kind("cub::DeviceRadixSortOnesweepKernel") == "sort"


def test_part_variants_parse_and_refuse_unknown_tokens():
    assert bench_train.parse_part_variant("default") == {}
    assert bench_train.parse_part_variant("bf16act+epochs2+raw") == {
        "compute_dtype": "bfloat16", "epochs": 2, "obs_features": False}
    assert bench_train.parse_part_variant("tensorfloat32") == {"precision": "tensorfloat32"}
    with pytest.raises(ValueError, match="fp8"):
        bench_train.parse_part_variant("default+fp8")
    with pytest.raises(ValueError, match="two matmul precisions"):
        bench_train.parse_part_variant("bfloat16+float32")


def test_interleaved_timing_calls_each_env_once_a_round_and_gives_reciprocal_ratios(tmp_path):
    from mjx_pursuit.env.config import EnvConfig
    from mjx_pursuit.env.pursuit import PursuitEnv
    from mjx_pursuit.scene.builder import write_scene

    scene = str(write_scene(tmp_path / "tiny.xml", 2, 0))
    env = PursuitEnv(EnvConfig(scene=scene, physics="pass_through", max_steps=5))
    got = bench.time_envs_interleaved({"a": env, "b": env}, batch=4, steps=3, repeats=3, warmup=0)  # one program
    assert list(got) == ["a", "b"]
    for name, other in (("a", "b"), ("b", "a")):
        rec = got[name]
        assert rec["status"] == "ok" and rec["interleaved"] and rec["repeats"] == 3 and len(rec["call_s"]) == 3
        assert rec["env_steps_per_s_best"] == 4 * 3 / min(rec["call_s"]) and rec["state_finite"]
        assert list(rec["ratio_per_round"]) == [other]
    assert got["a"]["ratio_per_round"]["b"] * got["b"]["ratio_per_round"]["a"] == pytest.approx(1.0)


@pytest.mark.slow
def test_profile_contacts_times_every_piece_and_variant(tmp_path):
    """`profile_contacts.py` runs through, friction and contact budgets included (whose
    data have other shapes than the scene's), and reports every variant it names."""
    import json

    import profile_contacts

    out = tmp_path / "profile.json"
    profile_contacts.main(["--batch", "8", "--steps", "1", "--out", str(out)])
    report = json.loads(out.read_text())
    assert "condim 3 (friction)" in report["variants"] and "contacts12" in report["physics_variants"]
    assert all(r["per_substep_s"] > 0 for part in ("pieces", "variants", "physics_variants")
               for r in report[part].values())


def test_a_physics_name_builds_its_env_with_its_switches():
    """`bench_env.named_env`, which the env, training, calibration and penetration scripts
    share: a --physics name's EnvConfig fields, the caller's over them, and its Physics
    switches; an unknown name is refused by name."""
    import bench_env

    env = bench_env.named_env("mjx_fused_ls_out_all_rows")
    assert env.config.mjx_substep == "fused"
    assert env.physics.written_out_line_search and env.physics.acting_rows_kept is None
    assert not bench_env.named_env("mjx").physics.written_out_line_search  # a switch stays on its env
    assert bench_env.named_env("mjx_fused", mjx_substep="rounds").config.mjx_substep == "rounds"
    with pytest.raises(ValueError, match="mjx_bogus"):
        bench_env.named_env("mjx_bogus")


def test_the_loops_a_gpu_checks_on_the_host_are_the_acting_parts_and_newton_s(monkeypatch):
    """`env_loops.py`'s tree of the control step under a GPU's choices at 65,536 envs: five
    substeps in a fixed scan; in each, the acting envs' parts in a loop the data sizes, and,
    in MJX's own loop (`_own_loop`), in each part MJX's Newton loop, its line search a fixed
    scan; with the solve fused and its line search written out, as the default runs off the
    CPU, only the parts' loop is left; pass-through has no loop."""
    import env_loops

    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    shape = lambda loops: [(loop["kind"], loop.get("length"), shape(loop["inner"])) for loop in loops]
    assert shape(env_loops.step_loops("mjx_own_loop", 65536)) == [
        ("scan", 5, [("while", None, [("while", None, [("scan", 3, [])])])])]
    assert shape(env_loops.step_loops("mjx", 65536)) == [("scan", 5, [("while", None, [])])]
    assert env_loops.step_loops("pass_through", 65536) == []


def test_a_wheel_split_for_carrying_joins_back_and_each_carry_holds_one_part(tmp_path):
    """`split_wheel.py`: the parts join to the manifest's tarball (its sha256), without the
    dropped paths; with --beside, one folder per part holding those wheels, the manifest and
    that part alone; a --beside wheel that is not there is refused, exit code 2."""
    import hashlib
    import random
    import subprocess
    import zipfile

    import split_wheel

    wheel = tmp_path / "pkg-1.0-py3-none-any.whl"
    noise = random.Random(0).randbytes(300_000)  # does not compress: several parts
    with zipfile.ZipFile(wheel, "w") as z:
        z.writestr("pkg/lib.so", noise)
        z.writestr("pkg/tests/big.bin", noise)
    other = tmp_path / "other-1.0-py3-none-any.whl"
    other.write_bytes(b"wheel")
    out = tmp_path / "parts"
    assert split_wheel.main([str(wheel), "--drop", "pkg/tests/*", "--part-mb", "0.1", "--out", str(out),
                             "--beside", str(other)]) == 0
    count, digest = (out / "pkg.manifest").read_text().split()
    parts = [out / f"pkg.tar.xz.part{k}" for k in range(1, int(count) + 1)]
    assert int(count) >= 3
    blob = b"".join(p.read_bytes() for p in parts)
    assert hashlib.sha256(blob).hexdigest() == digest
    listing = subprocess.run(["tar", "-tJ"], input=blob, capture_output=True, check=True).stdout.decode()
    assert "pkg/lib.so" in listing and "tests" not in listing
    for k, part in enumerate(parts, 1):
        carry = out / f"carry{k}"
        assert sorted(p.name for p in carry.iterdir()) == [other.name, "parts"]
        assert sorted(p.name for p in (carry / "parts").iterdir()) == ["pkg.manifest", part.name]
    assert split_wheel.main([str(wheel), "--out", str(out), "--beside", str(tmp_path / "missing.whl")]) == 2


def test_gpu_compile_reads_phases_spills_and_kernels_per_loop_and_refuses_without_cuda(capsys):
    """`gpu_compile.py` reads XLA's compile log into seconds per phase and the kernels that
    spilled registers, most first, and an optimised module into the kernels of each loop
    body; without JAX's CUDA plugin it refuses, exit code 2."""
    import gpu_compile

    log = ("I1224 gpu_compiler.cc:2069] GpuCompiler::RunHloPasses for jit_rollout time: 4.44 s (4440664 us)\n"
           "I1224 nvptx_compiler.cc:516] NVPTXCompiler::CompileTargetBinary - CompileToPtx for jit_rollout "
           "time: 850 ms (850000 us)\n"
           "ptxas warning : Registers are spilled to local memory in function 'loop_reduce_fusion_2', "
           "26108 bytes spill stores, 26284 bytes spill loads\n"
           "ptxas warning : Registers are spilled to local memory in function 'input_reduce_fusion_19', "
           "29200 bytes spill stores, 29360 bytes spill loads\n")
    read = gpu_compile.read_compile_log(log)
    assert read["phases"] == {"hlo_passes_s": 4.44, "llvm_to_ptx_s": 0.85}
    assert [s["kernel"] for s in read["spills"]] == ["input_reduce_fusion_19", "loop_reduce_fusion_2"]
    assert read["spills"][1] == {"kernel": "loop_reduce_fusion_2", "store_bytes": 26108, "load_bytes": 26284}
    hlo = """HloModule m

%body (p: (s32[], f32[4])) -> (s32[], f32[4]) {
  %p = (s32[], f32[4]) parameter(0)
  %x = f32[4] get-tuple-element(%p), index=1
  %f = f32[4] fusion(%x), kind=kLoop, calls=%fused
  %c = f32[4] copy(%f)
  ROOT %t = (s32[], f32[4]) tuple(%p, %c)
}

%cond (p: (s32[], f32[4])) -> pred[] {
  %p = (s32[], f32[4]) parameter(0)
  ROOT %lt = pred[] fusion(%p), kind=kLoop, calls=%fused_cond
}

ENTRY %main (a: f32[4]) -> f32[4] {
  %a = f32[4] parameter(0)
  %t = (s32[], f32[4]) tuple(%a, %a)
  %w = (s32[], f32[4]) while(%t), condition=%cond, body=%body, backend_config={"known_trip_count":{"n":"3"}}
  %v = (s32[], f32[4]) while(%w), condition=%cond, body=%body
  ROOT %r = f32[4] fusion(%v), kind=kLoop, calls=%fused
}
"""
    body = {"kernels": 2, "kinds": {"fusion:kLoop": 1, "copy": 1}, "loops": [], "branches": []}
    assert gpu_compile.kernel_tree(hlo) == {"kernels": 1, "kinds": {"fusion:kLoop": 1}, "branches": [], "loops": [
        {"trip": 3, "condition": 1, "body": body}, {"trip": None, "condition": 1, "body": body}]}
    assert gpu_compile.render_kernels(gpu_compile.kernel_tree(hlo))[3] == "  while xdata (condition 1 kernels):"
    if not gpu_compile.cuda_plugin():
        with pytest.raises(SystemExit) as stop:
            gpu_compile.main(["--programs", "env"])
        assert stop.value.code == 2 and "pip install '.[cuda12]'" in capsys.readouterr().err
