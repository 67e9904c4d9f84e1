"""Behaviour cloning of the APF expert with and without the inverse-distance features.

For each input (the paper's raw observation; raw plus `learning/features.py`) it runs the
BC half of BCTD on the same expert data, from the same initial weights, and prints the
held-out accuracy against APF (`mjx_pursuit.studies.bc_ablation`). Writes JSON: per input,
held-out and train accuracy and BC loss after every sweep.

    python scripts/bc_ablation.py [--envs 2048] [--sweeps 25] [--minibatches 200]
                                  [--out outputs/bc_ablation.json]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--envs", type=int, default=2048, help="envs of expert data (100 steps each)")
    p.add_argument("--sweeps", type=int, default=25)
    p.add_argument("--minibatches", type=int, default=200)
    p.add_argument("--physics", default="mjx", choices=["mjx", "pass_through"],
                   help="env physics for the expert data (same kinematics; jax compiles faster)")
    p.add_argument("--out", default="outputs/bc_ablation.json")
    args = p.parse_args(argv)
    from mjx_pursuit.studies.bc_ablation import run_bc_ablation

    report = run_bc_ablation(args.out, envs=args.envs, sweeps=args.sweeps, minibatches=args.minibatches,
                             physics=args.physics)
    print(f"wrote {args.out}")
    return report


if __name__ == "__main__":
    main()
