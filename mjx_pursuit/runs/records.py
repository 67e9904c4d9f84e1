"""A run's records: strict JSON and JSONL, the metrics rows, the summary, and episodes
to converge (docs/task.md: the first evaluation after which success stays >= 0.95).
"""

from __future__ import annotations

import json
import math
import numbers
from pathlib import Path

import jax
import numpy as np

CONVERGED = 0.95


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


def pretrain_expert_episodes(first_row: dict, bctd_num_envs: int, rollout_steps: int, max_steps: int) -> int:
    """The expert's finished episodes as the run's first metrics row counts them; for runs
    written before they were counted, the estimate those runs used (every expert episode
    run to T_max)."""
    counted = first_row.get("pretrain_expert_episodes")
    return int(counted) if counted is not None else int(bctd_num_envs * rollout_steps / max_steps)


def summary(cfg, seed: int, rows: list[dict], final: dict, wall: float, compile_s: float) -> dict:
    """One seed's summary.json: the final evaluation, episodes to converge (pretraining's
    expert episodes included), time to 0.95 / 0.99 and throughput."""
    pretrain_episodes = 0
    if cfg.pretrain != "none":
        pretrain_episodes = pretrain_expert_episodes(rows[0], cfg.bctd.num_envs, cfg.bctd.rollout_steps,
                                                     cfg.env.max_steps)
    conv = episodes_to_converge(rows)
    return {
        "method": cfg.method,
        "seed": seed,
        "final_eval": final,
        "rl_episodes_to_converge": conv,
        "pretrain_expert_episodes": pretrain_episodes,
        "episodes_to_converge": None if conv is None else conv + pretrain_episodes,
        "env_steps": rows[-1]["env_steps"],
        "wall_s": wall,
        "compile_s": compile_s,
        "wall_s_to_0.95": first_wall(rows, 0.95),
        "wall_s_to_0.99": first_wall(rows, 0.99),
        "wall_s_to_0.95_excl_compile": first_wall(rows, 0.95, exclude_compile=True),
        "wall_s_to_0.99_excl_compile": first_wall(rows, 0.99, exclude_compile=True),
        "train_env_steps_per_s": throughput(rows),
        "device": str(jax.devices()[0].device_kind),
        "seeds_trained_together": cfg.seeds,
    }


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
    # Skip the first epoch, which includes compilation.
    steps = rows[-1]["env_steps"] - rows[1]["env_steps"]
    wall = rows[-1]["wall_s"] - rows[1]["wall_s"]
    return steps / wall if wall > 0 else None


def metrics_row(epoch, counters, res, m, wall, compile_s, pre_rows) -> dict:
    """One metrics.jsonl line: the TrainState's counters (env_steps, episodes), the
    evaluation `res`, the epoch's training metrics `m` and, on the first line, the end of
    pretraining."""
    env_steps, episodes = counters
    row = {
        "epoch": epoch,
        "env_steps": float(env_steps),
        "episodes": float(episodes),
        "wall_s": wall,
        "compile_s": compile_s,
        "success_rate": res["success_rate"]["mean"],
        "episode_length": res["episode_length"]["mean"],
        "reward": res["reward"]["mean"],
        "collisions_per_episode": res["collisions_per_episode"]["mean"],
    }
    # The epoch's own episode count is "epoch_episodes"; "episodes" stays the running total.
    row.update({("epoch_episodes" if k == "episodes" else k): float(v) for k, v in m.items()})
    if pre_rows:
        row["pretrain_expert_episodes"] = pre_rows[-1]["expert_episodes"]
        row["pretrain_bc_loss"] = pre_rows[-1]["bc_loss"]
        row["pretrain_heldout_accuracy"] = pre_rows[-1]["heldout_accuracy"]
    return row
