"""Whether two run directories hold the same results: every summary, metrics and
pretraining file compared field by field, leaving out what differs between two runs of the
same config by nature (wall-clock and compile times, throughput, paths)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

VOLATILE = ("wall", "compile", "per_s", "checkpoint", "scene")
"""Substrings of the field names left out: they differ between two runs of one config."""
FILES = ("summary.json", "metrics.jsonl", "pretrain.jsonl", "member.json")
"""The run records compared, wherever they lie under a run directory."""


def comparable(x):
    """`x` without the fields that differ between two runs of one config."""
    if isinstance(x, dict):
        return {k: comparable(v) for k, v in x.items() if not any(s in k for s in VOLATILE)}
    if isinstance(x, list):
        return [comparable(v) for v in x]
    return x


def load(path: Path):
    """One record file (JSON, or JSON lines as a list), its volatile fields left out."""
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


def compare_runs(run_a: str | Path, run_b: str | Path, file=sys.stdout) -> int:
    """Compare every record file under `run_a` with its twin under `run_b` (a `train --out`
    or `table2 --out` directory, or a folder of them), printing to `file` each file's
    verdict and its first differences. Returns 0 when all are equal, 1 when any differs or
    lacks a twin, 2 when `run_a` holds no run records."""
    run_a, run_b = Path(run_a), Path(run_b)
    files = sorted(f for name in FILES for f in run_a.rglob(name))
    if not files:
        print(f"compare_runs: {run_a} holds no run records ({', '.join(FILES)})", file=sys.stderr)
        return 2
    same = True
    for f in files:
        rel = f.relative_to(run_a)
        twin = run_b / rel
        if not twin.exists():
            print(f"missing in {run_b}: {rel}", file=file)
            same = False
            continue
        diffs = differences(load(f), load(twin))
        print(f"{'same' if not diffs else 'DIFFERENT'}  {rel}", file=file)
        for d in diffs[:10]:
            print(f"    {d}", file=file)
        same &= not diffs
    print("the runs hold the same results" if same else "the runs differ", file=file)
    return 0 if same else 1
