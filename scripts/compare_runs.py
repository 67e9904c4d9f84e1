"""Whether two run directories hold the same results: every summary, metrics and
pretraining file compared field by field, leaving out what differs between two runs of the
same config by nature (wall-clock and compile times, throughput, paths).

    python scripts/compare_runs.py RUN_A RUN_B

RUN_A and RUN_B are `train --out` or `table2 --out` directories (or folders of them).
Exits 0 when every file of RUN_A has its twin in RUN_B with equal values, 1 otherwise,
naming each difference.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

VOLATILE = ("wall", "compile", "per_s", "checkpoint", "scene")
FILES = ("summary.json", "metrics.jsonl", "pretrain.jsonl", "member.json")


def comparable(x):
    """`x` without the fields that differ between two runs of one config."""
    if isinstance(x, dict):
        return {k: comparable(v) for k, v in x.items() if not any(s in k for s in VOLATILE)}
    if isinstance(x, list):
        return [comparable(v) for v in x]
    return x


def load(path: Path):
    if path.suffix == ".jsonl":
        return [comparable(json.loads(line)) for line in path.read_text().splitlines() if line.strip()]
    return comparable(json.loads(path.read_text()))


def differences(a, b, where: str = "") -> list[str]:
    """Dotted paths where two loaded records differ, with both values."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            out += differences(a.get(k), b.get(k), f"{where}.{k}" if where else str(k))
        return out
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        return [d for i, (x, y) in enumerate(zip(a, b, strict=True)) for d in differences(x, y, f"{where}[{i}]")]
    return [] if a == b else [f"{where}: {a!r} != {b!r}"]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run_a", type=Path)
    p.add_argument("run_b", type=Path)
    args = p.parse_args(argv)
    files = sorted(f for name in FILES for f in args.run_a.rglob(name))
    if not files:
        print(f"compare_runs: {args.run_a} holds no run records ({', '.join(FILES)})", file=sys.stderr)
        return 2
    same = True
    for f in files:
        rel = f.relative_to(args.run_a)
        twin = args.run_b / rel
        if not twin.exists():
            print(f"missing in {args.run_b}: {rel}")
            same = False
            continue
        diffs = differences(load(f), load(twin))
        print(f"{'same' if not diffs else 'DIFFERENT'}  {rel}")
        for d in diffs[:10]:
            print(f"    {d}")
        same &= not diffs
    print("the runs hold the same results" if same else "the runs differ")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
