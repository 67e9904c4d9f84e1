"""Whether two run directories hold the same results: every summary, metrics and
pretraining file compared field by field, leaving out what differs between two runs of the
same config by nature (wall-clock and compile times, throughput, paths;
`mjx_pursuit.studies.compare`).

    python scripts/compare_runs.py RUN_A RUN_B

RUN_A and RUN_B are `train --out` or `table2 --out` directories (or folders of them).
Exits 0 when every file of RUN_A has its twin in RUN_B with equal values, 1 otherwise,
naming each difference (2 when RUN_A holds no run records).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run_a", type=Path)
    p.add_argument("run_b", type=Path)
    args = p.parse_args(argv)
    from mjx_pursuit.studies.compare import compare_runs

    return compare_runs(args.run_a, args.run_b)


if __name__ == "__main__":
    sys.exit(main())
