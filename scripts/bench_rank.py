"""The contact budget's nearest contacts ranked pairwise against `jax.lax.top_k`, by the
number of candidate pairs: where `Physics.rank_max` should sit.

For each N, the swarm scene of `bench_swarm.py` (N pursuers, N / 4 evaders, N obstacles,
two contacts kept per body) is stepped under random actions twice, once with every
candidate ranked pairwise (`top_k_by_rank`, compares growing as the square of the
candidates) and once by `lax.top_k`, both compiled first and then timed in rounds
(`benchlib.time_envs_interleaved`: on a machine whose speed drifts the per-round ratio
holds). Both pick the same contacts in the same order.

    python scripts/bench_rank.py [--pursuers 4,5,6,7,8] [--batch 256] [--steps 20]
                                 [--rounds 7] [--out outputs/bench_rank.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
for path in (ROOT, ROOT / "scripts"):
    if str(path) not in sys.path:
        sys.path.insert(0, str(path))

import benchlib  # noqa: E402
import jax  # noqa: E402
from bench_swarm import candidate_pairs, swarm_env  # noqa: E402

from mjx_pursuit.env.physics import Physics  # noqa: E402

HOWS = {"pairwise": 10**9, "top_k": 0}  # Physics.rank_max for each


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--pursuers", default="4,5,6,7,8")
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--steps", type=int, default=20, help="env steps per timed call")
    p.add_argument("--rounds", type=int, default=7, help="timed calls of each, one per round")
    p.add_argument("--out", default="outputs/bench_rank.json")
    args = p.parse_args(argv)
    try:
        ns = [int(v) for v in args.pursuers.split(",")]
    except ValueError:
        p.error(f"--pursuers takes numbers separated by commas, not {args.pursuers!r}")
    if min(ns) < 1 or args.batch < 1 or args.steps < 1 or args.rounds < 1:
        p.error("--pursuers, --batch, --steps and --rounds must be positive")
    report = {"device": str(jax.devices()[0]), "batch": args.batch, "steps": args.steps, "rounds": args.rounds,
              "default_rank_max": Physics.rank_max, "rows": []}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    print(f"{'N':>4} {'pairs':>6} {'kept':>5} {'pairwise':>10} {'top_k':>10} {'pairwise/top_k per round':>25}")
    for n in ns:
        envs = {}
        for how, most in HOWS.items():
            envs[how] = env = swarm_env(n, Path(tempfile.mkdtemp(prefix="rank_")), 8)
            env.physics.rank_max = most
        got = benchlib.time_envs_interleaved(envs, args.batch, args.steps, args.rounds, policy="random")
        row = {"pursuers": n, "candidate_pairs": candidate_pairs(envs["top_k"]),
               "contacts": envs["top_k"].physics.contact_pairs,
               **{how: {k: rec.get(k) for k in ("status", "compile_s", "env_steps_per_s_best", "ratio_per_round")}
                  for how, rec in got.items()}}
        report["rows"].append(row)
        out.write_text(json.dumps(report, indent=2))
        ratio = (row["pairwise"].get("ratio_per_round") or {}).get("top_k", float("nan"))
        best = [row[how]["env_steps_per_s_best"] or 0 for how in HOWS]
        print(f"{n:>4} {row['candidate_pairs']:>6} {row['contacts']:>5} {best[0]:>10,.0f} {best[1]:>10,.0f} "
              f"{ratio:>25.3f}", flush=True)
    return report


if __name__ == "__main__":
    main()
