"""Train one method under several config variants and compare what they reach.

Each variant is a name and a list of overrides of the preset's TrainConfig, written as
dotted field paths (`bctd.label_smoothing=0.5`, `ppo.ent_coef=0.02`, `total_env_steps=3e6`;
`mjx_pursuit/runs/overrides.py`). The task itself (the `env.` fields) cannot be
overridden: it is frozen (docs/task.md), and a sweep exists to compare ways of learning it.
Variants run one after another in this process, each into OUT/NAME; a table and
OUT/sweep.json report, per variant, the episodes to converge (docs/task.md), the wall-clock
to 0.95 and 0.99 success and the final success rate.

    python scripts/sweep.py --method bctd_mappo --preset paper --total-env-steps 3500000 \\
        --variant base: --variant smooth05:bctd.label_smoothing=0.5 \\
        --variant short:bctd.sweeps=10,ppo.ent_coef=0.02 --out outputs/sweep
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

FIELDS = ("episodes_to_converge", "rl_episodes_to_converge", "pretrain_expert_episodes",
          "wall_s_to_0.95", "wall_s_to_0.99", "wall_s_to_0.95_excl_compile", "wall_s_to_0.99_excl_compile",
          "compile_s", "wall_s", "env_steps", "train_env_steps_per_s")


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--method", default="bctd_mappo")
    p.add_argument("--preset", default="paper", choices=["smoke", "default", "paper"])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--seeds", type=int, default=1, help="seeds trained together per variant")
    p.add_argument("--total-env-steps", type=float, default=None)
    p.add_argument("--variant", action="append", required=True, metavar="NAME:FIELD=VALUE,...")
    p.add_argument("--compile-cache", metavar="DIR", default=None, help="persistent XLA cache (GPU runs)")
    p.add_argument("--out", default="outputs/sweep")
    args = p.parse_args(argv)

    from mjx_pursuit.runs.compile_cache import enable_compile_cache
    from mjx_pursuit.runs.config import PRESETS
    from mjx_pursuit.runs.loop import train
    from mjx_pursuit.runs.overrides import apply_overrides, parse_variant

    if args.compile_cache:
        enable_compile_cache(args.compile_cache)
    base = PRESETS[args.preset].with_method(args.method).replace(seed=args.seed, seeds=args.seeds)
    if args.total_env_steps:
        base = dataclasses.replace(base, total_env_steps=int(args.total_env_steps))
    try:  # every error before any run
        variants = [parse_variant(v) for v in args.variant]
        names = [name for name, _ in variants]
        if len(set(names)) < len(names):
            raise ValueError(f"variant names must differ, got {names}")
        configs = {name: apply_overrides(base, ov) for name, ov in variants}
    except ValueError as err:
        p.error(str(err))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    report = {"method": args.method, "preset": args.preset, "variants": []}
    for (name, overrides), cfg in zip(variants, configs.values(), strict=True):
        print(f"== {name}: {', '.join(overrides) or 'preset as is'}", flush=True)
        summary = train(cfg, out / name, progress=False)
        per_seed = summary.get("per_seed", [summary])
        row = {"name": name, "overrides": overrides,
               "final_success_rate": [s["final_eval"]["success_rate"]["mean"] for s in per_seed],
               **{k: [s.get(k) for s in per_seed] for k in FIELDS}}
        report["variants"].append(row)
        (out / "sweep.json").write_text(json.dumps(report, indent=2))
        print(json.dumps(row), flush=True)
    print(f"\n{'variant':>14} {'episodes to converge':>24} {'to 0.95 s':>18} {'to 0.99 s':>18} {'final (min)':>11}")
    for r in report["variants"]:
        print(f"{r['name']:>14} {per_seed_text(r['episodes_to_converge'], '{:.0f}'):>24} "
              f"{per_seed_text(r['wall_s_to_0.95'], '{:.1f}'):>18} {per_seed_text(r['wall_s_to_0.99'], '{:.1f}'):>18} "
              f"{min(r['final_success_rate']):>11.3f}")
    print(f"wrote {out / 'sweep.json'}")
    return report


def per_seed_text(values: list, fmt: str) -> str:
    """One figure per seed, '/'-joined; '-' for a seed that never got there."""
    return "/".join("-" if v is None else fmt.format(v) for v in values)


if __name__ == "__main__":
    main()
