"""The four speed figures of the README's "Speed" section, in one run and one JSON:

  1. env throughput against batch size, the MJX env and its plain-JAX reference side by
     side (`scripts/bench_env.py`: the full step with the pooled auto-reset training uses);
  2. MAPPO training throughput, rollout and PPO update together (`scripts/bench_train.py`);
  3. wall-clock to 0.95 and to 0.99 evaluation success for BCTD+MAPPO and for MAPPO
     (`mjx-pursuit train --preset P`), with and without compile time, and the training
     episodes to converge;
  4. compile time of each of the above.

    python scripts/bench.py [--preset paper] [--env-batches 1024,...] [--train-batches ...]
                            [--methods bctd_mappo,mappo] [--total-env-steps N]
                            [--skip env,train,runs] [--out outputs/bench]

Defaults follow the device: on a GPU, env batches 1024 to 262144, training batches 16384
and 65536, preset "paper"; on the CPU, 256 to 4096, 256 and 512, preset "default". Writes
OUT/bench.json (and each part's own JSON, and the training runs, under OUT). Training runs
use JAX's persistent compilation cache in OUT/xla_cache on a GPU unless --no-compile-cache.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
for path in (ROOT, ROOT / "scripts"):
    if str(path) not in sys.path:
        sys.path.insert(0, str(path))

import bench_env  # noqa: E402
import bench_train  # noqa: E402
import benchlib as bench  # noqa: E402
import jax  # noqa: E402

from mjx_pursuit.env.config import EnvConfig  # noqa: E402
from mjx_pursuit.env.pursuit import PursuitEnv  # noqa: E402
from mjx_pursuit.runs.compile_cache import enable_compile_cache  # noqa: E402
from mjx_pursuit.runs.config import PRESETS  # noqa: E402
from mjx_pursuit.runs.loop import train  # noqa: E402

RUN_FIELDS = ("wall_s", "compile_s", "wall_s_to_0.95", "wall_s_to_0.99", "wall_s_to_0.95_excl_compile",
              "wall_s_to_0.99_excl_compile", "episodes_to_converge", "rl_episodes_to_converge",
              "train_env_steps_per_s", "env_steps")


def parse_args(argv=None):
    gpu = jax.default_backend() != "cpu"
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--preset", default="paper" if gpu else "default", choices=["smoke", "default", "paper"])
    p.add_argument("--env-batches", default="1024,4096,16384,65536,262144" if gpu else "256,1024,4096")
    p.add_argument("--env-steps", type=int, default=50, help="steps per timed env call")
    p.add_argument("--train-batches", default="16384,65536" if gpu else "256,512")
    p.add_argument("--methods", default="bctd_mappo,mappo")
    p.add_argument("--total-env-steps", type=int, default=None, help="override the preset's budget")
    p.add_argument("--skip", default="", help="comma-separated parts to skip: env, train, runs")
    p.add_argument("--no-compile-cache", action="store_true")
    p.add_argument("--out", default="outputs/bench")
    return p.parse_args(argv)


def train_runs(args, out: Path) -> list[dict]:
    if not args.no_compile_cache and jax.default_backend() != "cpu":
        enable_compile_cache(out / "xla_cache")
    rows = []
    for method in args.methods.split(","):
        cfg = PRESETS[args.preset].with_method(method)
        if args.total_env_steps:
            cfg = dataclasses.replace(cfg, total_env_steps=args.total_env_steps)
        run_dir = out / f"run_{method}"
        if run_dir.exists():  # a bench run's own output, re-measured afresh
            shutil.rmtree(run_dir)
        print(f"== training {method}, preset {args.preset}, {cfg.total_env_steps:,} env steps", flush=True)
        summary = train(cfg, run_dir, progress=False)
        row = {"method": method, "preset": args.preset,
               "final_success_rate": summary["final_eval"]["success_rate"]["mean"],
               **{k: summary.get(k) for k in RUN_FIELDS}}
        rows.append(row)
        print(json.dumps(row), flush=True)
    return rows


def main(argv=None) -> dict:
    args = parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    skip = set(filter(None, args.skip.split(",")))
    report = {**bench.environment_info(), "preset": args.preset}
    t0 = time.perf_counter()

    def save():
        report["total_wall_s"] = time.perf_counter() - t0
        (out / "bench.json").write_text(json.dumps(report, indent=2))

    if "env" not in skip:
        env_report = bench_env.main(["--batches", args.env_batches, "--steps", str(args.env_steps),
                                     "--repeats", "2", "--physics", "mjx,mjx_forward,mjx_rk4,jax", "--policy", "random",
                                     "--out", str(out / "bench_env.json")])
        report["env"] = {"table": env_report["table"], "table_forward": env_report.get("table_forward", []),
                         "table_rk4": env_report.get("table_rk4", []),
                         "compile_s": {f"{r['physics']}@{r['batch']}": r.get("compile_s")
                                       for r in env_report["results"]}}
        save()
    if "train" not in skip:
        env = PursuitEnv(EnvConfig(), check_placement=False)
        rows = []
        for b in [int(x) for x in args.train_batches.split(",")]:
            try:
                rows.append(bench_train.measure(env, b, epochs=2, updates=5, minibatches=4,
                                                compute_dtype=PRESETS[args.preset].ppo.compute_dtype))
            except jax.errors.JaxRuntimeError as err:
                rows.append({"batch": b, "error": str(err)[:300]})
            print(json.dumps(rows[-1]), flush=True)
        report["train"] = rows
        save()
    if "runs" not in skip:
        report["runs"] = train_runs(args, out)
        save()

    print(f"\n== {report['device_kind']}: summary", flush=True)
    rk4 = {r["batch"]: r.get("mjx_rk4_env_steps_per_s_best") for r in report.get("env", {}).get("table_rk4", [])}
    fwd = {r["batch"]: r.get("mjx_forward_env_steps_per_s_best")
           for r in report.get("env", {}).get("table_forward", [])}
    for row in report.get("env", {}).get("table", []):
        mjx_, jax_ = row.get("mjx_env_steps_per_s_best"), row.get("jax_env_steps_per_s_best")
        print(f"env   B={row['batch']:>7}: mjx {mjx_ or 0:>14,.0f}  (mjx_forward {fwd.get(row['batch']) or 0:>13,.0f}, "
              f"mjx_rk4 {rk4.get(row['batch']) or 0:>13,.0f})  "
              f"jax {jax_ or 0:>14,.0f}  ratio {row.get('ratio_mjx_over_jax') or 0:.3f} env-steps/s", flush=True)
    for row in report.get("train", []):
        if "error" not in row:
            print(f"train B={row['batch']:>7}: {row['env_steps_per_s_best']:>14,.0f} env-steps/s "
                  f"(compile {row['compile_s']:.1f}s)", flush=True)
    for row in report.get("runs", []):
        print(f"run {row['method']:>10}: 0.95 at {row['wall_s_to_0.95']}s, 0.99 at {row['wall_s_to_0.99']}s "
              f"(excl. compile {row['wall_s_to_0.95_excl_compile']}s / {row['wall_s_to_0.99_excl_compile']}s), "
              f"compile {row['compile_s']:.1f}s, episodes to converge {row['episodes_to_converge']}, "
              f"final {row['final_success_rate']:.3f}", flush=True)
    save()
    print(f"wrote {out / 'bench.json'}", flush=True)
    return report


if __name__ == "__main__":
    main()
