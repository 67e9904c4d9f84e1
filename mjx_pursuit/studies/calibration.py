"""Calibrating the task's open numbers (docs/task.md): for each candidate, random
pursuers, chase (straight at the evader) and the APF expert evaluated on the same episodes
(the code of `mjx-pursuit eval`), with the looser "all within d_c" rate beside the surround
success, and the APF's successful episode lengths as evidence that a capture within about
20 steps is possible. Targets on the default scene: random <= 2 %, chase <= 50 %, APF
between 15 % and 60 %.

Only these are varied: the obstacle count and radii, the capture radius, the evader's
acceleration, flee range and flee gain, the expert's velocity damping (and, fixed before
this table by `tests/test_env.py`'s penetration bound, the contact parameters and physics
timestep in `scene/builder.py`).
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterable
from pathlib import Path

import numpy as np

SCENE_KEYS = ("n_obstacles", "obstacle_radius")
"""Candidate keys that make the scene (the builder's arguments); the rest are EnvConfig fields."""
# Stage 1 varies one or two numbers from the previous defaults (4 obstacles of radius 0.08,
# d_c 0.35, evader acceleration 1.2, flee range 0.3, gain 1.5, damping 1.0); stages 2-4
# combine the moves that brought chase down while keeping APF within its band. CHOSEN
# became EnvConfig's defaults and models/pursuit.xml (3 obstacles of radius 0.1).
BASE = dict(n_obstacles=4, obstacle_radius=0.08, capture_radius=0.35, evader_max_accel=1.2, flee_range=0.3,
            flee_gain=1.5, k_damp=1.0)
CANDIDATES = [
    BASE,
    dict(BASE, evader_max_accel=4.0),
    dict(BASE, evader_max_accel=6.0),
    dict(BASE, evader_max_accel=4.0, capture_radius=0.3),
    dict(BASE, evader_max_accel=6.0, capture_radius=0.3),
    dict(BASE, evader_max_accel=4.0, n_obstacles=6, obstacle_radius=0.1),
    dict(BASE, evader_max_accel=6.0, flee_range=0.5),
    dict(BASE, evader_max_accel=6.0, n_obstacles=6),
    dict(BASE, evader_max_accel=4.0, k_damp=2.0),
    dict(BASE, evader_max_accel=6.0, flee_gain=3.0),
    # Stage 2: around candidate 4 (d_c 0.3, evader acceleration 6), the first to meet every target.
    dict(BASE, capture_radius=0.3, evader_max_accel=6.0, k_damp=2.0),
    dict(BASE, capture_radius=0.3, evader_max_accel=6.0, k_damp=0.5),
    dict(BASE, capture_radius=0.32, evader_max_accel=6.0),
    dict(BASE, capture_radius=0.3, evader_max_accel=8.0),
    dict(BASE, capture_radius=0.3, evader_max_accel=6.0, n_obstacles=6),
    dict(BASE, capture_radius=0.32, evader_max_accel=6.0, n_obstacles=6, k_damp=2.0),
    # Stage 3: between d_c 0.3 (APF at the band's floor) and 0.32 (chase just above 50 %).
    dict(BASE, capture_radius=0.31, evader_max_accel=6.0),
    dict(BASE, capture_radius=0.31, evader_max_accel=8.0),
    dict(BASE, capture_radius=0.32, evader_max_accel=8.0),
    dict(BASE, capture_radius=0.32, evader_max_accel=10.0),
    # Stage 4, at 1000 episodes: candidates 4 and 16 put chase at 0.52 and 0.54, so fewer
    # obstacles (which close gaps for blind chase) and less expert damping.
    dict(BASE, capture_radius=0.31, evader_max_accel=6.0, n_obstacles=3),
    dict(BASE, capture_radius=0.31, evader_max_accel=6.0, n_obstacles=2),
    dict(BASE, capture_radius=0.3, evader_max_accel=6.0, k_damp=0.25),
    dict(BASE, capture_radius=0.3, evader_max_accel=6.0, n_obstacles=3, obstacle_radius=0.1),
]
CHOSEN = CANDIDATES[23]


def measure(setting: dict, episodes: int, scene_dir: Path) -> dict:
    """One candidate's row: random, chase and APF evaluated on the same `episodes`
    episodes (surround success and the looser "all within d_c" rate), the APF's
    collisions and successful episode lengths, the obstacles' share of the arena and the
    wall seconds. Its builder scene is written into `scene_dir` once."""
    import jax
    import jax.numpy as jnp

    from mjx_pursuit.env.config import EnvConfig
    from mjx_pursuit.env.pursuit import PursuitEnv
    from mjx_pursuit.runs.evaluate import EVAL_SEED_OFFSET, apf_policy, chase_policy, episode_stats, random_policy
    from mjx_pursuit.scene.builder import write_scene

    scene = scene_dir / f"pursuit_m{setting['n_obstacles']}_r{setting['obstacle_radius']}.xml"
    if not scene.exists():
        write_scene(scene, 3, setting["n_obstacles"], obstacle_radius=setting["obstacle_radius"])
    fields = {k: v for k, v in setting.items() if k not in SCENE_KEYS}
    env = PursuitEnv(EnvConfig(scene=str(scene), **fields))
    keys = jax.random.split(jax.random.PRNGKey(EVAL_SEED_OFFSET), episodes)
    policies = [random_policy(env), chase_policy(env), apf_policy(env)]

    def three(states, key):  # thirds of the batch: random, chase, APF; one compile
        third = states.t.shape[0] // 3
        which = jnp.arange(states.t.shape[0]) // third
        acts = [p(states, key) for p in policies]
        return jnp.where((which == 0)[:, None], acts[0], jnp.where((which == 1)[:, None], acts[1], acts[2]))

    t0 = time.perf_counter()
    stats = jax.device_get(jax.jit(lambda k: episode_stats(env, three, k))(jnp.concatenate([keys] * 3)))
    row = dict(setting)
    for i, name in enumerate(("random", "chase", "apf")):
        part = slice(i * episodes, (i + 1) * episodes)
        row[f"{name}_success"] = float(np.asarray(stats["success"])[part].mean())
        row[f"{name}_near"] = float(np.asarray(stats["near"])[part].mean())
    success, length = np.asarray(stats["success"])[2 * episodes:], np.asarray(stats["length"])[2 * episodes:]
    ok = length[success]
    row["apf_collisions"] = float(np.asarray(stats["collisions"])[2 * episodes:].mean())
    row["apf_success_len_median"] = float(np.median(ok)) if ok.size else None
    row["apf_success_within_20"] = float((ok <= 20).sum() / episodes)
    r = np.broadcast_to(np.asarray(env.layout.obstacle_radius), (env.n_obstacles,))
    row["obstacle_cover"] = float(np.pi * (r**2).sum() / (2 * env.half) ** 2)
    row["wall_s"] = time.perf_counter() - t0
    return row


def meets(row: dict) -> bool:
    """Whether a row meets every target (module docstring)."""
    return (row["random_success"] <= 0.02 and row["chase_success"] <= 0.5 and 0.15 <= row["apf_success"] <= 0.6
            and row["apf_success_within_20"] > 0)


COLUMNS = ["n_obstacles", "obstacle_radius", "obstacle_cover", "capture_radius", "evader_max_accel", "flee_range",
           "flee_gain", "k_damp", "random_success", "chase_success", "chase_near", "apf_success", "apf_near",
           "apf_success_len_median", "apf_success_within_20", "meets"]


def to_markdown(rows: list[dict]) -> str:
    """The table of measured rows, `COLUMNS` wide."""
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    for r in rows:
        vals = [r.get(c) if c != "meets" else ("yes" if meets(r) else "") for c in COLUMNS]
        lines.append("| " + " | ".join("" if v is None else f"{v:.3g}" if isinstance(v, float) else str(v)
                                       for v in vals) + " |")
    return "\n".join(lines)


def run_calibration(out: str | Path, episodes: int = 1000, only: Iterable[int] | None = None) -> list[dict]:
    """Measure the candidates `only` (indices into CANDIDATES; all by default) on
    `episodes` episodes each, writing OUT/calibration.json and OUT/calibration.md after
    every row (an interrupted run keeps what it measured) and the scenes into OUT."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for i in range(len(CANDIDATES)) if only is None else only:
        row = dict(candidate=i, **measure(CANDIDATES[i], episodes, out))
        rows.append(row)
        print(json.dumps(row), flush=True)
        (out / "calibration.json").write_text(json.dumps(rows, indent=2))
        (out / "calibration.md").write_text(to_markdown(rows) + "\n")
    return rows


CHECKED_POLICIES = ("random", "chase", "apf")
CHECKED_FIGURES = ("success_rate", "collisions_per_episode", "episode_length")
"""What a physics change must leave inside the calibration's intervals (SPEC §1a)."""


def figures(env, episodes: int = 1000, seed: int = 11) -> dict:
    """The calibration figures of `env` (random, chase, APF on the held-out episodes of
    the calibration seed): {policy: {figure: {mean, low, high}}}, each with its 95 %
    normal-approximation interval."""
    from mjx_pursuit.runs.evaluate import RULES, evaluate

    out = {}
    for policy in CHECKED_POLICIES:
        summary = evaluate(env, RULES[policy](env), episodes=episodes, seed=seed)
        out[policy] = {}
        for name in CHECKED_FIGURES:
            mean, std = summary[name]["mean"], summary[name]["std"]
            half = 1.96 * std / np.sqrt(summary["episodes"])
            out[policy][name] = {"mean": mean, "low": mean - half, "high": mean + half}
    return out


def outside(reference: dict, other: dict) -> list[str]:
    """The figures of `other` whose means lie outside `reference`'s intervals, as
    'policy figure' strings (empty: the calibration has not moved)."""
    return [f"{policy} {name}" for policy, rows in other.items() for name, row in rows.items()
            if not reference[policy][name]["low"] <= row["mean"] <= reference[policy][name]["high"]]
