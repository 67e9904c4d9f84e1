"""Studies: train several configs ("arms") over the same seeds and compare them, the one
runner every study here uses (`mjx-pursuit study`, `mjx_pursuit/studies/`).

Each arm trains its seeds together in one compiled program (`train` with `seeds`) into
OUT/<arm>/, a run directory like any other. Arms are compared on held-out evaluation
episodes by the total env steps each seed takes to first reach a success threshold (the
demonstrations' steps included, `records.steps_to`) and by its success at the budget (the
final evaluation), as the interquartile mean over seeds with a 95 % stratified-bootstrap
interval from `rliable`. A seed that never reaches a threshold counts at the arm's budget
and the table says how many did (">=" marks an interval that holds such seeds).

    run_study({"scratch": cfg_a, "bctd": cfg_b}, "outputs/study", seeds=5)

writes OUT/study.json, OUT/study.md and OUT/curves.png (each arm's IQM success against
total env steps, with its interval as a band). An arm whose directory already holds a
summary.json is read instead of trained, so a stopped study goes on where it stopped.
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from mjx_pursuit.runs.config import TrainConfig
from mjx_pursuit.runs.loop import seed_dirs, train
from mjx_pursuit.runs.records import THRESHOLDS, read_jsonl, steps_to, to_json
from mjx_pursuit.runs.resources import ResourceError
from mjx_pursuit.runs.rundir import check_writable
from mjx_pursuit.runs.trainer import get_trainer

BOOTSTRAP_REPS = 2000
"""Bootstrap resamples per interval."""


def iqm_interval(values: np.ndarray, reps: int = BOOTSTRAP_REPS, seed: int = 0) -> tuple[float, float, float]:
    """(IQM, low, high) of one arm's per-seed values [S] (rliable: the interquartile mean
    with its 95 % stratified-bootstrap interval, one task)."""
    from rliable import library as rly
    from rliable import metrics

    values = np.asarray(values, np.float64)
    if np.all(values == values[0]):  # one seed, or seeds that agree: nothing to resample
        return float(values[0]), float(values[0]), float(values[0])
    scores = {"arm": values.reshape(-1, 1)}
    with warnings.catch_warnings():  # rliable hands arch a RandomState, which arch deprecates
        warnings.simplefilter("ignore", FutureWarning)
        point, interval = rly.get_interval_estimates(scores, lambda x: np.array([metrics.aggregate_iqm(x)]),
                                                     reps=reps, random_state=np.random.RandomState(seed))
    return float(point["arm"][0]), float(interval["arm"][0, 0]), float(interval["arm"][1, 0])


def seed_rows(cfg: TrainConfig, out: Path) -> list[list[dict]]:
    """Each seed's metrics rows of the run in `out`."""
    return [read_jsonl(d / "metrics.jsonl") for d in seed_dirs(cfg, out)]


def arm_result(cfg: TrainConfig, out: Path, summary: dict) -> dict:
    """One arm's per-seed numbers and their IQMs with intervals."""
    per_seed = [summary] if cfg.seeds == 1 else summary["per_seed"]
    rows = seed_rows(cfg, out)
    budget = max(s["total_env_steps"] for s in per_seed)
    res = {"seeds": [s["seed"] for s in per_seed], "method": cfg.method, "budget_env_steps": budget,
           "final_success": [s["final_eval"]["success_rate"]["mean"] for s in per_seed],
           "demo_env_steps": [s["demo_env_steps"] for s in per_seed]}
    res["final_success_iqm"] = iqm_interval(np.array(res["final_success"]))
    for t in THRESHOLDS:
        got = [steps_to(r, t) for r in rows]
        res[f"steps_to_{t}"] = got
        res[f"reached_{t}"] = sum(g is not None for g in got)
        res[f"steps_to_{t}_iqm"] = iqm_interval(np.array([budget if g is None else g for g in got]))
    return res


def run_study(arms: Mapping[str, TrainConfig], out: str | Path, *, seeds: int = 5, seed: int = 0,
              progress: bool = True, title: str = "", compare: bool = True) -> dict | None:
    """Train each arm's `seeds` seeds (from `seed`) into OUT/<arm>/ unless done already,
    then write and return the comparison (module docstring). compare=False trains only
    and returns None: the comparison (which needs the `study` extra) can be made later, on
    another machine, by the same call on the run directories."""
    import json

    out = Path(out)
    for name in arms:
        if not name or name.startswith(".") or not all(c.isalnum() or c in "_-." for c in name):
            raise ValueError(f"arm name {name!r}: use letters, digits and _-. (it names a folder)")
    check_writable(out)
    for name, cfg in arms.items():  # each arm to train fits this machine's memory, before anything is written
        if not (out / name / "summary.json").exists():
            try:
                get_trainer(cfg.replace(seed=seed, seeds=seeds))  # kept for its run; refuses one that cannot fit
            except ResourceError as e:
                raise ResourceError(f"arm {name}: {e}") from None
    out.mkdir(parents=True, exist_ok=True)
    doc = {"title": title, "seeds": list(range(seed, seed + seeds)), "thresholds": list(THRESHOLDS), "arms": {}}
    for name, cfg in arms.items():
        cfg = cfg.replace(seed=seed, seeds=seeds)
        run = out / name
        if (run / "summary.json").exists():
            summary = json.loads((run / "summary.json").read_text())
        else:
            summary = train(cfg, run, resume=(run / "config.json").exists(), progress=progress)
        if not compare:
            continue
        doc["arms"][name] = arm_result(cfg, run, summary) | {"config": _differences(arms, name)}
        (out / "study.json").write_text(to_json(doc, indent=2))
        (out / "study.md").write_text(to_markdown(doc) + "\n")
    if not compare:
        return None
    plot_study(out, {name: cfg.replace(seed=seed, seeds=seeds) for name, cfg in arms.items()})
    return doc


def _differences(arms: Mapping[str, TrainConfig], name: str) -> dict:
    """The fields where arm `name`'s config differs from the first arm's (all for the first)."""
    from mjx_pursuit.runs.loop import config_differences

    first = next(iter(arms.values()))
    if arms[name] is first:
        return {"method": first.method}
    diff = config_differences(dataclasses.asdict(first), dataclasses.asdict(arms[name]))
    return {k: b for k, _, b in diff if k not in ("seed", "seeds")}


def _fmt_steps(iqm, reached: int, seeds: int) -> str:
    mark = "≥ " if reached < seeds else ""
    return f"{mark}{iqm[0] / 1e3:,.0f}k [{iqm[1] / 1e3:,.0f}k, {iqm[2] / 1e3:,.0f}k] ({reached}/{seeds})"


def to_markdown(doc: dict) -> str:
    """The study's table: per arm, success at the budget and total env steps to each
    threshold, IQM [95 % interval] over seeds (seeds that reached it / seeds)."""
    seeds = len(doc["seeds"])
    lines = [f"{doc['title'] + ': ' if doc['title'] else ''}IQM [95 % stratified-bootstrap interval] over seeds "
             f"{doc['seeds']}; env steps include the demonstrations'.", "",
             "| arm | method | success at budget | " + " | ".join(f"env steps to {t}" for t in doc["thresholds"])
             + " | budget |",
             "|---|---|---|" + "---|" * len(doc["thresholds"]) + "---|"]
    for name, a in doc["arms"].items():
        s = a["final_success_iqm"]
        steps = [_fmt_steps(a[f"steps_to_{t}_iqm"], a[f"reached_{t}"], seeds) for t in doc["thresholds"]]
        lines.append(f"| {name} | {a['method']} | {s[0]:.3f} [{s[1]:.3f}, {s[2]:.3f}] | " + " | ".join(steps)
                     + f" | {a['budget_env_steps'] / 1e3:,.0f}k |")
    return "\n".join(lines)


def curve(rows: list[list[dict]], grid: np.ndarray) -> np.ndarray:
    """Each seed's evaluation success on `grid` (total env steps, the demonstrations'
    included), held from each evaluation to the next: [S, len(grid)], NaN past a seed's end."""
    out = np.full((len(rows), len(grid)), np.nan)
    for i, r in enumerate(rows):
        demo = r[0].get("demo_env_steps", 0.0)
        x = np.array([row["env_steps"] + demo for row in r])
        y = np.array([row["success_rate"] for row in r])
        idx = np.searchsorted(x, grid, side="right") - 1
        ok = (idx >= 0) & (grid <= x[-1])
        out[i, ok] = y[idx[ok]]
    return out


def plot_study(out: Path, arms: Mapping[str, TrainConfig], points: int = 40) -> Path:
    """OUT/curves.png: per arm, the IQM over seeds of evaluation success against total env
    steps, with its 95 % interval as a band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curves = {name: seed_rows(cfg, out / name) for name, cfg in arms.items()}
    end = max(r[-1]["env_steps"] + r[0].get("demo_env_steps", 0.0) for rows in curves.values() for r in rows if r)
    grid = np.linspace(0, end, points)
    fig, ax = plt.subplots(figsize=(8, 5))
    for name, rows in curves.items():
        ys = curve([r for r in rows if r], grid)
        keep = ~np.isnan(ys).any(0)
        est = np.array([iqm_interval(ys[:, j], reps=500) for j in np.flatnonzero(keep)])
        line, = ax.plot(grid[keep], est[:, 0], label=name)
        ax.fill_between(grid[keep], est[:, 1], est[:, 2], color=line.get_color(), alpha=0.2)
    ax.set(xlabel="env steps (demonstrations included)", ylabel="evaluation success (IQM over seeds)",
           ylim=(-0.02, 1.02))
    ax.legend(fontsize=8)
    fig.tight_layout()
    path = out / "curves.png"
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
