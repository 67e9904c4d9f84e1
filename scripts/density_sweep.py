"""Where does pretraining from APF help? MAPPO against BCTD + MAPPO as obstacles get denser.

For each obstacle count (default: half the default scene's, the default, and double), a
builder scene with that many obstacles and otherwise the frozen task; on it MAPPO and
BCTD + MAPPO train --seeds seeds each as arms of one study (`mjx_pursuit.studies.density`,
through `mjx_pursuit.runs.study.run_study`). Reports env steps to success (IQM over
seeds), final success and BCTD's speed-up, and plots the speed-up against density.

    python scripts/density_sweep.py --preset paper --seeds 3 --out outputs/density \\
        [--obstacles 2,4,8] [--total-env-steps N]

writes OUT/density.json, OUT/density.png, the study's OUT/study.json, OUT/study.md and
OUT/curves.png, and a run directory per (count, method), OUT/m<count>_<method>/.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from mjx_pursuit.catalog import NETWORKS, PRESETS  # noqa: E402  (imports nothing)


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--preset", default="paper", choices=PRESETS)
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--obstacles", default=None, help="comma-separated counts (default: half, default, double)")
    p.add_argument("--total-env-steps", type=float, default=None)
    p.add_argument("--network", choices=NETWORKS, default="mlp", help="MAPPO's networks (the paper's MLP)")
    p.add_argument("--compile-cache", metavar="DIR", default=None, help="persistent XLA cache")
    p.add_argument("--no-progress", action="store_true", help="no phase lines or progress bar on stderr")
    p.add_argument("--out", default="outputs/density")
    args = p.parse_args(argv)
    from mjx_pursuit.runs.compile_cache import enable_compile_cache
    from mjx_pursuit.runs.config import PRESETS as CONFIGS
    from mjx_pursuit.studies.density import default_counts, run_density

    if args.compile_cache:
        enable_compile_cache(args.compile_cache)
    base = CONFIGS[args.preset]
    if args.total_env_steps:
        base = base.replace(total_env_steps=int(args.total_env_steps))
    counts = default_counts() if args.obstacles is None else [int(c) for c in args.obstacles.split(",")]
    return run_density(base, counts, args.out, seeds=args.seeds, network=args.network,
                       progress=not args.no_progress)


if __name__ == "__main__":
    main()
