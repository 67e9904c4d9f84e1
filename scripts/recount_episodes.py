"""Episodes to converge, recounted for runs written before the "episodes" fix.

In runs written before the fix, each metrics.jsonl row's "episodes" was overwritten by the
number of episodes finished in that epoch, so "episodes to converge" in those runs'
summaries was one epoch's count, not the running total docs/task.md means. The per-epoch
counts are exact, so the running total is their sum. This prints, per run directory (one holding
metrics.jsonl, or a table2 directory of method/seed_* runs), the corrected figure; it
reads only and changes no file. Runs written after the fix (their rows carry
"epoch_episodes") are counted as they are.

    python scripts/recount_episodes.py DIR [DIR ...] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from mjx_pursuit.runs.train import episodes_to_converge, pretrain_expert_episodes  # noqa: E402


def running_rows(path: Path) -> list[dict]:
    rows = [json.loads(x) for x in path.read_text().splitlines() if x.strip()]
    if any("epoch_episodes" in r for r in rows):
        return rows
    total = 0.0
    for r in rows:
        total += r["episodes"] if r["epoch"] > 0 else 0.0
        r["episodes"] = total
    return rows


def recount(run: Path) -> dict:
    cfg = json.loads((run / "config.json").read_text()) if (run / "config.json").exists() else \
        json.loads((run.parent / "config.json").read_text())
    rows = running_rows(run / "metrics.jsonl")
    pretrain = 0
    if cfg["method"] in ("apf_mappo", "bctd_mappo"):
        b = cfg["bctd"]
        pretrain = pretrain_expert_episodes(rows[0], b["num_envs"], b["rollout_steps"], cfg["env"]["max_steps"])
    rl = episodes_to_converge(rows)
    return {"run": str(run), "method": cfg["method"], "rl_episodes_to_converge": rl,
            "pretrain_expert_episodes": pretrain,
            "episodes_to_converge": None if rl is None else rl + pretrain}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("dirs", nargs="+")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    out = []
    for d in map(Path, args.dirs):
        runs = [d] if (d / "metrics.jsonl").exists() else sorted(d.glob("*/metrics.jsonl")) + sorted(
            d.glob("*/seed_*/metrics.jsonl"))
        for run in [r if r.is_dir() else r.parent for r in runs]:
            out.append(recount(run))
            print(json.dumps(out[-1]), flush=True)
    by_method: dict[str, list] = {}
    for r in out:
        by_method.setdefault(r["method"], []).append(r["episodes_to_converge"])
    for m, v in by_method.items():
        if all(x is not None for x in v):
            print(f"{m:>12}: episodes to converge {np.mean(v):,.0f} ± {np.std(v):,.0f} over {len(v)} run(s)")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main()
