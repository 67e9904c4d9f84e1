"""Zero-shot generalisation: one entity policy trained on a scene family, evaluated without
retraining on held-out scenes, against APF and a specialist trained on each scene alone
(`mjx_pursuit.studies.zero_shot`; the policies train through `runs.study.run_study`).

The family plays lo-hi pursuers, obstacles and evaders per episode (--family, default
2-5,0-6,1-2) on a builder scene of the largest counts. The held-out scenes: the packaged
default scene; a builder scene of counts inside the family's range that it never trained
on as a scene (--inside, default 4,5,2: pursuers, obstacles, evaders); one outside it
(--outside, default 8,10,3); and the default scene with its obstacles edited into boxes by
hand. Every policy is MAPPO with entity networks on the `default` preset, with the same
--total-env-steps and --combiner; each is evaluated on --episodes episodes from seeds no
run trained on.

    python scripts/zero_shot.py --out outputs/zero_shot [--total-env-steps 640000]

writes OUT/zero_shot.json and OUT/zero_shot.md, the training study's OUT/study.json,
OUT/study.md and OUT/curves.png, and a run directory per policy; a run directory that
already holds a summary.json is reused, so a stopped sweep goes on.
--no-specialists trains the family policy alone and compares it with APF only.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from mjx_pursuit.catalog import COMBINERS  # noqa: E402  (imports nothing)
from mjx_pursuit.checks import parse_count_ranges  # noqa: E402  (imports no JAX)


def counts(text: str) -> tuple[int, int, int]:
    """'4,5,2' -> (4, 5, 2): pursuers, obstacles, evaders."""
    n, m, k = (int(v) for v in text.split(","))
    return n, m, k


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--family", default="2-5,0-6,1-2", help="pursuers, obstacles, evaders: lo-hi each")
    p.add_argument("--inside", type=counts, default=(4, 5, 2), help="held-out N,M,K inside the range")
    p.add_argument("--outside", type=counts, default=(8, 10, 3), help="held-out N,M,K outside the range")
    p.add_argument("--total-env-steps", type=float, default=640_000)
    p.add_argument("--episodes", type=int, default=1000)
    p.add_argument("--combiner", choices=COMBINERS, default="pool",
                   help="how every policy's entity networks combine each kind's rows (ppo.combiner)")
    p.add_argument("--no-specialists", action="store_true",
                   help="evaluate the family policy and APF only, training no specialist")
    p.add_argument("--compile-cache", metavar="DIR", default=None, help="persistent XLA cache")
    p.add_argument("--out", default="outputs/zero_shot")
    args = p.parse_args(argv)
    try:
        family = parse_count_ranges(args.family)
    except ValueError as err:
        p.error(f"--family: {err}")
    from mjx_pursuit.runs.compile_cache import enable_compile_cache
    from mjx_pursuit.studies.zero_shot import run_zero_shot, to_markdown

    if args.compile_cache:
        enable_compile_cache(args.compile_cache)
    report = run_zero_shot(args.out, family, args.inside, args.outside, total_env_steps=int(args.total_env_steps),
                           episodes=args.episodes, combiner=args.combiner, specialists=not args.no_specialists)
    print(to_markdown(report))
    return report


if __name__ == "__main__":
    main()
