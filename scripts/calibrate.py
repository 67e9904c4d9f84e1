"""Calibrate the scene's open numbers (SPEC §1a) and print the table of what was tried.

For each candidate setting it evaluates the APF expert and random pursuers on 1000
episodes (the same code as `mjx-pursuit eval`), and the APF's successful episode
lengths, as evidence that a capture within about 20 steps is possible. Targets: random
<= 5% success, APF between 20% and 80%.

    python scripts/calibrate.py --out outputs/calibration [--episodes 1000]

writes calibration.json and calibration.md (the README's table) under --out.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from mjx_pursuit.env.config import EnvConfig
from mjx_pursuit.env.pursuit import PursuitEnv
from mjx_pursuit.runs.evaluate import EVAL_SEED_OFFSET, apf_policy, episode_stats, random_policy
from mjx_pursuit.scene.builder import write_scene

# What is searched (SPEC §1a): the evader's acceleration, flee range and gain, the
# obstacle count and largest radius, the capture radius and the expert's damping; beside
# them two design choices of the expert that measurements forced (walls repel it like
# obstacles, and pursuers repel each other only within 0.15, just past the collision
# distance 2 d_s = 0.12). Stage 1 varies one number at a time from the first guess;
# stage 2 combines the moves that raised APF success. The row marked CHOSEN became
# EnvConfig's defaults and models/pursuit.xml (M = 4, radius up to 0.08).
FIRST_GUESS = dict(evader_max_accel=1.2, flee_range=0.6, flee_gain=1.5, capture_radius=0.25, k_damp=1.0,
                   n_obstacles=6, obstacle_radius=0.12, apf_walls=False, agent_repulsion_range=0.25)
STAGE1 = {
    "apf_walls": [True],
    "agent_repulsion_range": [0.15],
    "evader_max_accel": [0.6],
    "flee_range": [0.3],
    "flee_gain": [0.5],
    "capture_radius": [0.3, 0.35],
    "k_damp": [0.0, 0.3, 2.0],
    "n_obstacles": [4],
    "obstacle_radius": [0.08],
}
EXPERT = dict(apf_walls=True, agent_repulsion_range=0.15)
SPARSE = dict(EXPERT, n_obstacles=4, obstacle_radius=0.08)
CHOSEN = dict(SPARSE, capture_radius=0.35, evader_max_accel=1.2, flee_range=0.3)
STAGE2 = [
    EXPERT,
    SPARSE,
    dict(SPARSE, capture_radius=0.3),
    dict(SPARSE, capture_radius=0.35),
    dict(SPARSE, capture_radius=0.35, evader_max_accel=0.6, flee_range=0.3),
    dict(SPARSE, capture_radius=0.35, evader_max_accel=0.6),
    dict(SPARSE, capture_radius=0.35, flee_range=0.3, flee_gain=0.5),
    dict(CHOSEN, k_damp=0.3),
    dict(CHOSEN, k_damp=2.0),
    dict(CHOSEN, n_obstacles=5),
    CHOSEN,
]


def candidates() -> list[dict]:
    rows = [dict(FIRST_GUESS)]
    for name, values in STAGE1.items():
        rows += [dict(FIRST_GUESS, **{name: v}) for v in values]
    rows += [dict(FIRST_GUESS, **c) for c in STAGE2]
    return rows


def measure(setting: dict, episodes: int, scene_dir: Path) -> dict:
    import jax
    import jax.numpy as jnp

    scene = scene_dir / f"pursuit_m{setting['n_obstacles']}_r{setting['obstacle_radius']}.xml"
    if not scene.exists():
        write_scene(scene, 3, setting["n_obstacles"], obstacle_radius=setting["obstacle_radius"])
    fields = {k: v for k, v in setting.items() if k not in ("n_obstacles", "obstacle_radius")}
    env = PursuitEnv(EnvConfig(scene=str(scene), **fields))
    keys = jax.random.split(jax.random.PRNGKey(EVAL_SEED_OFFSET), episodes)
    apf, rnd = apf_policy(env), random_policy(env)

    def both(states, key):  # first half APF, second half random: one compile
        half = states.t.shape[0] // 2
        a = apf(states, key)
        r = rnd(states, key)
        return jnp.where((jnp.arange(states.t.shape[0]) < half)[:, None], a, r)

    t0 = time.perf_counter()
    stats = jax.device_get(jax.jit(lambda k: episode_stats(env, both, k))(jnp.concatenate([keys, keys])))
    success, length = np.asarray(stats["success"]), np.asarray(stats["length"])
    apf_ok = length[:episodes][success[:episodes]]
    return dict(
        setting,
        apf_success=float(success[:episodes].mean()),
        random_success=float(success[episodes:].mean()),
        apf_collisions=float(np.asarray(stats["collisions"])[:episodes].mean()),
        apf_success_len_median=float(np.median(apf_ok)) if apf_ok.size else None,
        apf_success_within_20=float((apf_ok <= 20).sum() / episodes),
        apf_fastest=int(apf_ok.min()) if apf_ok.size else None,
        wall_s=time.perf_counter() - t0,
    )


def meets(row: dict) -> bool:
    return row["random_success"] <= 0.05 and 0.2 <= row["apf_success"] <= 0.8 and row["apf_success_within_20"] > 0


def to_markdown(rows: list[dict]) -> str:
    cols = ["apf_walls", "agent_repulsion_range", "evader_max_accel", "flee_range", "flee_gain", "capture_radius",
            "k_damp", "n_obstacles", "obstacle_radius", "random_success", "apf_success", "apf_success_len_median",
            "apf_success_within_20", "apf_collisions", "meets"]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        vals = [r.get(c) if c != "meets" else ("yes" if meets(r) else "") for c in cols]
        lines.append("| " + " | ".join("" if v is None else f"{v:.3g}" if isinstance(v, float) else str(v)
                                       for v in vals) + " |")
    return "\n".join(lines)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="outputs/calibration")
    parser.add_argument("--episodes", type=int, default=1000)
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for setting in candidates():
        row = measure(setting, args.episodes, out)
        rows.append(row)
        print(json.dumps(row), flush=True)
    (out / "calibration.json").write_text(json.dumps(rows, indent=2))
    (out / "calibration.md").write_text(to_markdown(rows) + "\n")
    print(to_markdown(rows))
    defaults = EnvConfig()
    chosen = dict(FIRST_GUESS, **CHOSEN)
    differ = {k: (v, getattr(defaults, k)) for k, v in chosen.items()
              if hasattr(defaults, k) and getattr(defaults, k) != v}
    verdict = f"| differs from EnvConfig defaults: {differ}" if differ else "| matches EnvConfig defaults"
    print("CHOSEN:", json.dumps(chosen), verdict)


if __name__ == "__main__":
    main()
