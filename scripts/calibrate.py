"""Calibrate the task's open numbers once (docs/task.md) and print the table of what was tried.

Each candidate (`CANDIDATES`) is evaluated with random pursuers, chase and the APF expert
on the same episodes; `mjx_pursuit/studies/calibration.py` says what is varied and the
targets it must meet.

    python scripts/calibrate.py --out outputs/calibration [--episodes 1000] [--only K,...]

writes calibration.json and calibration.md under --out, one row per candidate, flushed
after each, so an interrupted run keeps what it measured.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def main(argv=None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="outputs/calibration", help="directory for the table and scenes")
    parser.add_argument("--episodes", type=int, default=1000, help="episodes per policy and candidate")
    parser.add_argument("--only", default=None, help="comma-separated candidate indices (default: all)")
    args = parser.parse_args(argv)
    from mjx_pursuit.studies.calibration import run_calibration, to_markdown

    only = None if args.only is None else [int(i) for i in args.only.split(",")]
    rows = run_calibration(args.out, args.episodes, only)
    print(to_markdown(rows))
    return rows


if __name__ == "__main__":
    main()
