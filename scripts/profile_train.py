"""Where the time of a MAPPO iteration goes, kernel by kernel: a `jax.profiler` trace of
the rollout (`collect`) and of the PPO update (`learn`), each summed by kernel.

    python scripts/profile_train.py [--batch 65536] [--variants default,bf16act]
                                    [--out outputs/profile_train.json] [--trace-dir DIR]

For each variant (the '+'-joined tokens of `scripts/bench_train.py --parts`: default,
bf16act, epochsN, raw, a matmul precision) it compiles both halves, times them (best of
--repeats), prints XLA's cost analysis per env step (flops, bytes accessed) and the
device kernels that took the most time in one traced call of each, with the time per
kind of kernel (matmul, fusion, sort, copy, ...). Everything goes to --out as JSON; the
raw traces stay under --trace-dir (viewable in TensorBoard / XProf).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
for path in (ROOT, ROOT / "scripts"):
    if str(path) not in sys.path:
        sys.path.insert(0, str(path))

import bench_train  # noqa: E402
import benchlib as bench  # noqa: E402
import jax  # noqa: E402

from mjx_pursuit.env.config import EnvConfig  # noqa: E402
from mjx_pursuit.env.pursuit import PursuitEnv  # noqa: E402


def _traced(fn, args, trace_dir: Path, top: int) -> dict:
    shutil.rmtree(trace_dir, ignore_errors=True)
    with jax.profiler.trace(str(trace_dir)):
        jax.block_until_ready(fn(*args))
    return bench.trace_summary(str(trace_dir), top=top)


def profile_variant(env: PursuitEnv, batch: int, minibatches: int, variant: str, repeats: int,
                    trace_dir: Path, top: int) -> dict:
    kw = bench_train.parse_part_variant(variant)
    precision = kw.pop("precision", None)
    parts = bench_train.compile_parts(env, batch, minibatches, precision, **kw)
    cfg, work = parts.cfg, parts.cfg.env_steps_per_update
    out = {"variant": variant, "batch": batch, "minibatches": minibatches, "epochs": cfg.epochs,
           "compute_dtype": cfg.compute_dtype, "precision": precision or "default", "env_steps": work}
    for name, compiled, fn, args in (("collect", parts.collect, lambda t: parts.collect(t)[1].reward, (parts.ts,)),
                                     ("learn", parts.learn, parts.learn, parts.learn_args)):
        best = bench_train._best_s(fn, args, repeats)
        out[name] = {"best_s": best, "env_steps_per_s": work / best, "ns_per_env_step": best / work * 1e9,
                     **bench.cost_per_env_step(compiled, work),
                     "trace": _traced(fn, args, trace_dir / f"{variant}_{name}", top)}
    return out


def print_variant(r: dict, top: int) -> None:
    print(f"\n== {r['variant']} (batch {r['batch']}, {r['epochs']} epochs x {r['minibatches']} minibatches, "
          f"{r['compute_dtype']})", flush=True)
    for name in ("collect", "learn"):
        p = r[name]
        tr = p["trace"]
        kinds = ", ".join(f"{k} {v:.1f}" for k, v in tr["by_kind_ms"].items())
        print(f"{name:>8}: {p['ns_per_env_step']:7.2f} ns/env-step ({p['env_steps_per_s']:,.0f}/s); XLA cost "
              f"{p['flops_per_env_step']:,.0f} flop, {p['bytes_per_env_step']:,.0f} B per env step; "
              f"traced kernels {tr['total_ms']:.1f} ms: {kinds}", flush=True)
        for row in tr["top"][:top]:
            print(f"          {row['ms']:8.2f} ms {row['share']:6.1%} x{row['count']:<5d} {row['kind']:>6}  "
                  f"{row['name'][:90]}", flush=True)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    gpu = jax.devices()[0].platform != "cpu"
    p.add_argument("--batch", type=int, default=65536 if gpu else 256)
    p.add_argument("--minibatches", type=int, default=4)
    p.add_argument("--variants", default="default,bf16act")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--top", type=int, default=12, help="kernels printed per program")
    p.add_argument("--physics", default="mjx", choices=["mjx", "jax"])
    p.add_argument("--out", default="outputs/profile_train.json")
    p.add_argument("--trace-dir", default="outputs/profile_train_traces")
    args = p.parse_args(argv)
    variants = args.variants.split(",")
    for v in variants:
        try:
            kw = bench_train.parse_part_variant(v)
            kw.pop("precision", None)
            bench_train.part_config(args.batch, args.minibatches, **kw)
        except ValueError as e:
            p.error(f"variant {v!r}: {e}")
    info = bench.environment_info()
    env = PursuitEnv(EnvConfig(physics=args.physics), check_placement=False)
    print(f"device: {info['device_kind']}; batch {args.batch}, physics {args.physics}", flush=True)
    report = {**info, "batch": args.batch, "physics": args.physics, "variants": []}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    for v in variants:
        try:
            r = profile_variant(env, args.batch, args.minibatches, v, args.repeats, Path(args.trace_dir), 40)
        except jax.errors.JaxRuntimeError as err:  # out of memory at a large batch
            r = {"variant": v, "error": str(err)[:500]}
            print(f"== {v}: ERROR {r['error'][:200]}", flush=True)
        else:
            print_variant(r, args.top)
        report["variants"].append(r)
        report["wall_s"] = time.perf_counter() - t0
        out.write_text(json.dumps(report, indent=2))
    print(f"wrote {out}", flush=True)
    return report


if __name__ == "__main__":
    main()
