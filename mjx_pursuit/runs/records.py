"""A run's records: strict JSON and JSONL, the metrics rows, the summary, episodes to
converge (docs/task.md: the first evaluation after which success stays >= 0.95) and env
steps to a success threshold, the demonstrations' steps included.
"""

from __future__ import annotations

import json
import math
import numbers
from pathlib import Path

import jax
import numpy as np

CONVERGED = 0.95
THRESHOLDS = (0.5, 0.8, 0.9)
"""Success rates whose first reach a summary records in total env steps."""


def json_safe(obj):
    """`obj` with every non-finite float (NaN, +-inf) as None and paths as strings, so it
    is valid JSON."""
    if isinstance(obj, numbers.Real) and not isinstance(obj, numbers.Integral):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_safe(v) for v in obj]
    return obj


def to_json(obj, indent: int | None = None) -> str:
    """Strict JSON of `obj`: non-finite floats become null, never NaN or Infinity."""
    return json.dumps(json_safe(obj), indent=indent, allow_nan=False)


def read_jsonl(path: Path) -> list[dict]:
    """The rows of a JSONL file, [] when it does not exist."""
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def write_jsonl(path: Path, rows: list[dict]) -> None:
    """Replace `path` with `rows`, through a temporary file so a kill leaves either."""
    tmp = path.with_suffix(".tmp")
    tmp.write_text("".join(to_json(r) + "\n" for r in rows))
    tmp.replace(path)


def episodes_to_converge(rows: list[dict], threshold: float = CONVERGED) -> float | None:
    """Training episodes at the first evaluation after which success stays >= threshold."""
    found = None
    for row in rows:
        if row["success_rate"] >= threshold:
            found = row["episodes"] if found is None else found
        else:
            found = None
    return found


def mean_std(values) -> list[float] | None:
    """[mean, std] over seeds, or None when there are none or one is None (never converged)."""
    if not values or any(v is None for v in values):
        return None
    return [float(np.mean(values)), float(np.std(values))]


def steps_to(rows: list[dict], threshold: float) -> float | None:
    """Total env steps (the demonstrations' included) at the first evaluation whose
    success reaches `threshold`, or None."""
    demo = rows[0].get("demo_env_steps", 0.0) if rows else 0.0
    return next((r["env_steps"] + demo for r in rows if r["success_rate"] >= threshold), None)


def summary(method: str, seed: int, rows: list[dict], final: dict, wall: float, compile_s: float,
            seeds_together: int) -> dict:
    """One seed's summary.json: the final evaluation, episodes to converge and env steps
    to success thresholds (the demonstrations' included), time to 0.95 / 0.99 and
    throughput. `rows` are the seed's metrics rows, the first holding what the
    demonstrations cost."""
    demo_episodes, demo_steps = rows[0].get("demo_episodes", 0.0), rows[0].get("demo_env_steps", 0.0)
    conv = episodes_to_converge(rows)
    return {
        "method": method,
        "seed": seed,
        "final_eval": final,
        "rl_episodes_to_converge": conv,
        "demo_episodes": demo_episodes,
        "demo_env_steps": demo_steps,
        "episodes_to_converge": None if conv is None else conv + demo_episodes,
        "env_steps": rows[-1]["env_steps"],
        "total_env_steps": rows[-1]["env_steps"] + demo_steps,
        **{f"total_env_steps_to_{t}": steps_to(rows, t) for t in THRESHOLDS},
        "wall_s": wall,
        "compile_s": compile_s,
        "wall_s_to_0.95": first_wall(rows, 0.95),
        "wall_s_to_0.99": first_wall(rows, 0.99),
        "wall_s_to_0.95_excl_compile": first_wall(rows, 0.95, exclude_compile=True),
        "wall_s_to_0.99_excl_compile": first_wall(rows, 0.99, exclude_compile=True),
        "train_env_steps_per_s": throughput(rows),
        "device": str(jax.devices()[0].device_kind),
        "seeds_trained_together": seeds_together,
    }


def group_summary(method: str, seeds: list[int], summaries: list[dict], wall: float) -> dict:
    """summary.json of several seeds trained together: each seed's and mean ± std."""
    return {"method": method, "seeds": seeds, "per_seed": summaries, "wall_s": wall,
            **{f"{name}_mean_std": mean_std([s["final_eval"][name]["mean"] for s in summaries])
               for name in ("success_rate", "episode_length", "reward", "collisions_per_episode")},
            "episodes_to_converge_mean_std": mean_std([s["episodes_to_converge"] for s in summaries])}


def first_wall(rows, threshold, exclude_compile=False):
    """Wall seconds at the first evaluation reaching `threshold` (less the compile time
    spent by then when exclude_compile)."""
    for r in rows:
        if r["success_rate"] >= threshold:
            return r["wall_s"] - (r.get("compile_s", 0.0) if exclude_compile else 0.0)
    return None


def throughput(rows):
    if len(rows) < 3:
        return None
    # Skip the first iteration, which includes compilation.
    steps = rows[-1]["env_steps"] - rows[1]["env_steps"]
    wall = rows[-1]["wall_s"] - rows[1]["wall_s"]
    return steps / wall if wall > 0 else None


def metrics_row(iteration, counters, res, m, wall, compile_s, pre_rows=None, demo=None) -> dict:
    """One metrics.jsonl line: the TrainState's counters (env_steps, episodes), the
    evaluation `res`, the iteration's training metrics `m` and, on the first line, the
    end of pretraining and what the demonstrations cost (`demo`)."""
    env_steps, episodes = counters
    row = {
        "iteration": iteration,
        "env_steps": float(env_steps),
        "episodes": float(episodes),
        "wall_s": wall,
        "compile_s": compile_s,
        "success_rate": res["success_rate"]["mean"],
        "episode_length": res["episode_length"]["mean"],
        "reward": res["reward"]["mean"],
        "collisions_per_episode": res["collisions_per_episode"]["mean"],
    }
    # The iteration's own episode count is "iteration_episodes"; "episodes" stays the running total.
    row.update({("iteration_episodes" if k == "episodes" else k): float(v) for k, v in m.items()})
    if demo is not None:
        row.update(demo)
    if pre_rows:
        row["pretrain_bc_loss"] = pre_rows[-1]["bc_loss"]
        row["pretrain_heldout_accuracy"] = pre_rows[-1]["heldout_accuracy"]
    return row
