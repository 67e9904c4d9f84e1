"""Compile the env step and the MAPPO iteration for a GPU, on a machine without one.

XLA's GPU compiler runs here with a description of the card in place of a device (JAX's
ahead-of-time compilation to a topology, `jax.experimental.topologies`), so what a program's
compile costs on a GPU, and which of its kernels costs it, can be measured where no GPU is.
For each program it reports the seconds of tracing and lowering (`lower_s`) and of the
compile (`compile_s`), the compile's phases as XLA logs them (HLO passes, IR emission, LLVM
to PTX, ptxas to a cubin), each kernel ptxas spilled registers in, and the kernels the
program launches, loop by loop (`kernel_tree` in the JSON; printed with --kernels): a loop
of known trip count runs on the GPU alone, one the data decides reads its condition back to
the host every turn. The env is traced with a GPU's choices (`jax.default_backend()` reads
"gpu", as in `env_loops.py`).

The times are this host's, without autotuning (which needs a device): set programs and
ways of writing them against each other here, not against a GPU machine's compile times. A
program XLA cannot compile without a device is recorded with XLA's error (a Triton GEMM
finds no tile sizes untuned at large batches; XLA_FLAGS=--xla_gpu_enable_triton_gemm=false
leaves GEMMs to cuBLAS). Needs the CUDA build of the pinned JAX (`pip install
".[cuda12]"`); nothing runs.

    python scripts/gpu_compile.py [--pursuers 0,32] [--batch B] [--programs env,iteration]
                                  [--physics mjx] [--combiner pool] [--rank-limit R] [--kernels]
                                  [--target scripts/gpu_targets/h100.txtpb] [--out PATH]

--pursuers 0 is the default scene (65,536 envs unless --batch), N > 0 `bench_swarm.py`'s
swarm scene of N pursuers (8,192 envs unless --batch), sensing 8 pursuers, 8 obstacles
and 2 evaders; `env` is `bench_env.py`'s timed call (5 steps of random actions), `iteration`
the MAPPO iteration of `bench_swarm.py` (2 updates, 4 epochs of 4 minibatches).
`--rank-limit R` ranks what is sensed nearest pairwise up to R candidates, as
`bench_swarm.py`'s (32: the CPU's limit).
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import importlib.util
import json
import os
import re
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
for path in (ROOT, ROOT / "scripts"):
    if str(path) not in sys.path:
        sys.path.insert(0, str(path))

from mjx_pursuit import catalog  # noqa: E402  (imports nothing heavy: JAX loads later, in main)

TARGET = ROOT / "scripts" / "gpu_targets" / "h100.txtpb"
PROGRAMS = ("env", "iteration")
PHASES = {"hlo_passes_s": r"RunHloPasses for \S+ time: ([\d.]+) (m?s)",
          "ir_emission_s": r"IR emission for \S+ time: ([\d.]+) (m?s)",
          "llvm_to_ptx_s": r"CompileToPtx for \S+ time: ([\d.]+) (m?s)",
          "ptxas_s": r"PtxToCubin for \S+ time: ([\d.]+) (m?s)"}
SPILL = r"spilled to local memory in function '([^']+)', (\d+) bytes spill stores, (\d+) bytes spill loads"


def read_compile_log(text: str) -> dict:
    """XLA's log of one compile -> {phase: seconds (summed over its lines)} and the kernels
    ptxas spilled registers in, [{kernel, store_bytes, load_bytes}], most stored first."""
    phases = {}
    for name, pattern in PHASES.items():
        found = [float(v) / (1000.0 if unit == "ms" else 1.0) for v, unit in re.findall(pattern, text)]
        if found:
            phases[name] = round(sum(found), 3)
    spills = [{"kernel": k, "store_bytes": int(s), "load_bytes": int(ld)} for k, s, ld in re.findall(SPILL, text)]
    return {"phases": phases, "spills": sorted(spills, key=lambda r: -r["store_bytes"])}


NO_KERNEL = {"parameter", "constant", "get-tuple-element", "tuple", "bitcast", "after-all", "opt-barrier",
             "add-dependency", "partition-id", "replica-id"}


def kernel_kind(op: str, instruction: str) -> str:
    """What kind of kernel an instruction of optimised GPU HLO launches: a fusion by its
    kind and, for XLA's own emitters and Triton, the emitter (`fusion:kInput` is a
    reduction, `fusion:kLoop` elementwise work), a library call by its target, else the op."""
    if op == "fusion":
        kind = re.search(r"kind=(\w+)", instruction)
        emitter = re.search(r'"kind":"(__\w+)"', instruction)
        return "fusion:" + (emitter.group(1) if emitter else kind.group(1) if kind else "?")
    if op == "custom-call":
        target = re.search(r'custom_call_target="([^"]+)"', instruction)
        return "custom-call:" + (target.group(1) if target else "?")
    return op


def kernel_tree(hlo: str) -> dict:
    """An optimised GPU HLO module's text -> its entry computation as {"kernels": the
    instructions it launches (fusions, copies, library calls, ...), "kinds": those
    kernels by `kernel_kind`, "loops": [{"trip": a
    known trip count or None where the data decides it, "condition": kernels of the
    condition, "body": the same tree}], "branches": [trees of each conditional's branches]}."""
    bodies, entry, current = {}, None, None
    for line in hlo.splitlines():
        head = re.match(r"(ENTRY )?%?([\w.\-]+) .*\{$", line)
        if head and not line.startswith(" "):
            current = bodies.setdefault(head.group(2), [])
            entry = head.group(2) if head.group(1) else entry
        elif line.startswith("}"):
            current = None
        elif current is not None and " = " in line:
            current.append(line.strip())

    def tree(name: str) -> dict:
        node, kinds = {"loops": [], "branches": []}, collections.Counter()
        for ins in bodies.get(name, []):
            op = re.search(r" ([a-z][\w\-]*)\(", ins.split(" = ", 1)[1])
            op = op.group(1) if op else None
            if op == "while":
                trip = re.search(r'"known_trip_count":\{"n":"(\d+)"', ins)
                node["loops"].append({"trip": int(trip.group(1)) if trip else None,
                                      "condition": tree(re.search(r"condition=%?([\w.\-]+)", ins).group(1))["kernels"],
                                      "body": tree(re.search(r"body=%?([\w.\-]+)", ins).group(1))})
            elif op == "conditional":
                names = re.search(r"branch_computations=\{([^}]*)\}", ins)
                names = [b.strip().lstrip("%") for b in names.group(1).split(",")] if names else \
                    re.findall(r"(?:true|false)_computation=%?([\w.\-]+)", ins)
                node["branches"].append([tree(b) for b in names])
            elif op == "call":
                inner = tree(re.search(r"to_apply=%?([\w.\-]+)", ins).group(1))
                kinds.update(inner["kinds"])
                node["loops"] += inner["loops"]
                node["branches"] += inner["branches"]
            elif op and op not in NO_KERNEL:
                kinds[kernel_kind(op, ins)] += 1
        return {"kernels": sum(kinds.values()), "kinds": dict(kinds), **node}

    return tree(entry)


def render_kernels(node: dict, indent: str = "") -> list[str]:
    """`kernel_tree`'s tree as lines: each body's kernels, each loop's trip count ("data"
    where the data decides it, a GPU then reading the condition back every turn)."""
    kinds = sorted(node.get("kinds", {}).items(), key=lambda kv: -kv[1])
    lines = [f"{indent}{node['kernels']} kernels" + (": " + ", ".join(f"{k} {n}" for k, n in kinds) if kinds else "")]
    for loop in node["loops"]:
        trip = loop["trip"] if loop["trip"] is not None else "data"
        lines.append(f"{indent}  while x{trip} (condition {loop['condition']} kernels):")
        lines += render_kernels(loop["body"], indent + "    ")
    for branches in node["branches"]:
        lines.append(f"{indent}  conditional of {len(branches)} branches:")
        for branch in branches:
            lines += render_kernels(branch, indent + "    ")
    return lines


@contextlib.contextmanager
def stderr_to(path: Path):
    """Send this process's file descriptor 2 (where XLA's C++ logs go) to `path` meanwhile."""
    sys.stderr.flush()
    saved = os.dup(2)
    with open(path, "wb") as f:
        os.dup2(f.fileno(), 2)
    try:
        yield
    finally:
        sys.stderr.flush()
        os.dup2(saved, 2)
        os.close(saved)


def lower(env, program: str, batch: int, network: str, combiner: str, on_card):
    """`program` of `env` on `batch` envs, lowered for the card (`on_card`: shapes -> the
    card's shapes): `bench_env.py`'s call of 5 steps, or `bench_swarm.py`'s MAPPO iteration."""
    import benchlib
    import jax
    import jax.numpy as jnp
    from bench_train import part_config

    from mjx_pursuit.algorithms import mappo

    key = jax.ShapeDtypeStruct((2,), jnp.uint32)
    if program == "env":
        states = jax.eval_shape(lambda k: jax.vmap(env.reset)(jax.random.split(k, batch)), key)
        return jax.jit(benchlib.make_rollout(env, batch, 5), donate_argnums=0).lower(on_card(states), on_card(key))
    cfg = part_config(batch, 4, epochs=4, updates_per_iteration=2, network=network, combiner=combiner)
    ts = jax.eval_shape(lambda k: mappo.init_train_state(env, cfg, k), key)
    return mappo.make_train_iteration(env, cfg).lower(on_card(ts))


def cuda_plugin() -> bool:
    """Whether JAX's CUDA plugin (the CUDA build of JAX) is installed."""
    return importlib.util.find_spec("jax_plugins") is not None and \
        importlib.util.find_spec("jax_plugins.xla_cuda12") is not None


def fail(message: str) -> None:
    print(f"gpu_compile.py: {message}", file=sys.stderr)
    raise SystemExit(2)


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--pursuers", default="0,32", help="0: the default scene; N > 0: the swarm of N pursuers")
    p.add_argument("--batch", type=int, default=None, help="envs (default 65,536 for the scene, 8,192 for a swarm)")
    p.add_argument("--programs", default="env,iteration", help=f"comma-separated: {', '.join(PROGRAMS)}")
    p.add_argument("--physics", default="mjx", help="bench_env.py's physics name of the env")
    p.add_argument("--network", default="entity", choices=catalog.NETWORKS, help="MAPPO's networks in the iteration")
    p.add_argument("--combiner", default="pool", choices=catalog.COMBINERS,
                   help="how the entity networks combine each kind's rows (the swarm runs of gpu_check.sh: attention)")
    p.add_argument("--rank-limit", type=int, default=None,
                   help="rank what is sensed nearest pairwise up to R candidates, top_k above (default: "
                        "observation.ACCELERATOR_RANK_LIMIT; 0: always top_k)")
    p.add_argument("--kernels", action="store_true", help="also print each program's kernels per loop body")
    p.add_argument("--target", default=str(TARGET), help="the card, as XLA's GpuTargetConfigProto in text form")
    p.add_argument("--out", default="outputs/gpu_compile.json")
    args = p.parse_args(argv)
    programs = [x for x in args.programs.split(",") if x]
    if unknown := sorted(set(programs) - set(PROGRAMS)):
        p.error(f"--programs: unknown {unknown}; choose from {', '.join(PROGRAMS)}")
    counts = [int(n) for n in args.pursuers.split(",") if n]
    if any(n < 0 for n in counts) or (args.batch is not None and args.batch < 1) or (args.rank_limit or 0) < 0:
        p.error("--pursuers and --rank-limit must be >= 0, --batch >= 1")
    if not cuda_plugin():
        fail("needs the CUDA build of JAX to compile for a GPU (no jax_plugins.xla_cuda12): "
             "pip install '.[cuda12]'")
    target = Path(args.target)
    if not target.is_file():
        fail(f"--target {target}: no such file (a GpuTargetConfigProto in text form, e.g. {TARGET.name})")

    # Before JAX loads XLA: the default backend stays the CPU (no device is looked for), and
    # XLA logs its compile's phases, at INFO.
    os.environ.update(JAX_PLATFORMS="cpu", TF_CPP_MIN_LOG_LEVEL="0")
    os.environ.setdefault("TF_CPP_VMODULE", "gpu_compiler=1,nvptx_compiler=1,compile_module_to_llvm_ir=1")
    import bench_env
    import benchlib
    import jax
    from bench_swarm import swarm_fields
    from jax.experimental import topologies
    from jax.sharding import NamedSharding, PartitionSpec

    from mjx_pursuit.env import observation

    if args.rank_limit is not None:
        observation.rank_limit = lambda: args.rank_limit  # read when the observation is traced
    if bench_env.physics_name(args.physics) is None:
        p.error(f"--physics: unknown {args.physics!r} (bench_env.py's names)")
    try:
        topology = topologies.get_topology_desc(platform="cuda", target_config=target.read_text(), topology="1x1x1")
    except Exception as err:  # a malformed proto, or a plugin that cannot make the topology
        fail(f"--target {target}: XLA made no GPU topology of it ({str(err).splitlines()[0][:200]})")
    card = NamedSharding(topologies.make_mesh(topology, (1,), ("card",)), PartitionSpec())
    on_card = lambda tree: jax.tree.map(lambda a: jax.ShapeDtypeStruct(a.shape, a.dtype, sharding=card), tree)
    rows, folder = [], Path(tempfile.mkdtemp(prefix="gpu_compile_"))
    with benchlib.traced_for("gpu"):  # the env makes a GPU's choices
        for n in counts:
            batch = args.batch or (8192 if n else 65536)
            env = bench_env.named_env(args.physics, **(swarm_fields(n, folder, 8) if n else {}))
            for program in programs:
                t0 = time.perf_counter()
                lowered = lower(env, program, batch, args.network, args.combiner, on_card)
                t1 = time.perf_counter()
                log = folder / f"{program}_{n}.log"
                row = {"pursuers": n, "program": program, "batch": batch, "physics": args.physics,
                       "network": args.network, "combiner": args.combiner,
                       "lower_s": round(t1 - t0, 2), "status": "ok"}
                try:
                    with stderr_to(log):
                        compiled = lowered.compile()
                    row["kernel_tree"] = kernel_tree(compiled.as_text())
                except jax.errors.JaxRuntimeError as err:  # what XLA cannot compile without a device
                    row.update(status="error", error=str(err).splitlines()[0][:300])
                row.update(compile_s=round(time.perf_counter() - t1, 2),
                           **read_compile_log(log.read_text(errors="replace")))
                rows.append(row)
                spilled = ", ".join(f"{s['kernel']} {s['store_bytes']} B" for s in row["spills"][:4]) or "none"
                print(f"N={n:<3} {program:<10} {batch:>7} envs  lower {row['lower_s']:6.1f} s  compile "
                      f"{row['compile_s']:6.1f} s  {row.get('error') or row['phases']}  spills: {spilled}", flush=True)
                if args.kernels and "kernel_tree" in row:
                    print("\n".join("  " + line for line in render_kernels(row["kernel_tree"])), flush=True)
    report = {"target": target.name, "rank_limit": args.rank_limit, "rows": rows, **benchlib.environment_info()}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(report, indent=2))
    return report


if __name__ == "__main__":
    main()
