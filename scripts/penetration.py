"""How deep bodies go into what blocks them, through the env's MJX physics
(`mjx_pursuit.studies.penetration`).

Pursuer 0 drives at full acceleration (already at full speed) straight into obstacle0 from
64 starting distances spread over one substep of travel, so every phase of the contact's
first substep is met; pursuers 1 and 2 drive head on into each other at full speed (closing
at twice the max speed); pursuer 0 of a second batch drives into the east wall. Reports the
deepest penetration over 20 control steps and the gap they come to rest at, for the
default scene and for that scene with obstacle0 a box.

    python scripts/penetration.py [--physics mjx] [--out outputs/penetration.json]

writes that JSON and prints it.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
for path in (ROOT, ROOT / "scripts"):
    if str(path) not in sys.path:
        sys.path.insert(0, str(path))


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--physics", default="mjx",
                   help="a bench_env.py --physics name of MJX (default mjx, the env's physics; e.g. mjx_fused_ls_out)")
    p.add_argument("--out", default="outputs/penetration.json")
    args = p.parse_args(argv)
    import bench_env

    from mjx_pursuit.studies.penetration import run_penetration

    if not bench_env.steps_the_task(args.physics):
        p.error(f"--physics: {args.physics!r} is not a bench_env.py --physics name of MJX")
    report = {"physics": args.physics,
              **run_penetration(None, lambda **fields: bench_env.named_env(args.physics, **fields))}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(report, indent=2))
    print(json.dumps(report, indent=2))
    return report


if __name__ == "__main__":
    main()
