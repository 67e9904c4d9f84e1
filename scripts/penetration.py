"""How deep bodies go into what blocks them, through the env's MJX physics
(`mjx_pursuit.studies.penetration`).

Pursuer 0 drives at full acceleration (already at full speed) straight into obstacle0 from
64 starting distances spread over one substep of travel, so every phase of the contact's
first substep is met; pursuers 1 and 2 drive head on into each other at full speed (closing
at twice the max speed); pursuer 0 of a second batch drives into the east wall. Reports the
deepest penetration over 20 control steps and the gap they come to rest at, for the
default scene and for that scene with obstacle0 a box.

    python scripts/penetration.py [--out outputs/penetration.json]

writes that JSON and prints it.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="outputs/penetration.json")
    args = p.parse_args(argv)
    from mjx_pursuit.studies.penetration import run_penetration

    report = run_penetration(args.out)
    print(json.dumps(report, indent=2))
    return report


if __name__ == "__main__":
    main()
