"""How deep bodies go into what blocks them, through the env's MJX physics.

Pursuer 0 drives at full acceleration (already at full speed) straight into obstacle0 from
64 starting distances spread over one substep of travel, so every phase of the contact's
first substep is met; pursuers 1 and 2 drive head on into each other at full speed (closing
at twice the max speed); pursuer 0 of a second batch drives into the east wall. Measured
over 20 control steps for the default scene and for that scene with obstacle0 a box.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path


def measure(env, box: bool, batch: int = 64, steps: int = 20) -> dict:
    """For each contact ('obstacle', 'pursuer pair', 'wall'; the obstacle alone when
    `box`) the deepest penetration over `steps` control steps from `batch` starting
    distances and the mean gap they come to rest at, in metres."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    r = float(env.radius[0])
    face = 0.1  # the default obstacle's radius, and the box's half side along x
    obst = jnp.asarray([[0.5, 0.0, face], [-0.8, 0.8, face], [0.8, 0.8, face]][:env.n_obstacles], jnp.float32)
    travel = float(env.max_speed[0]) * env.physics.physics_dt
    x0 = jnp.linspace(0.0, travel, batch, endpoint=False)
    pos = jnp.zeros((batch, 4, 2)).at[:, 0, 0].set(x0 - 0.1)
    pos = pos.at[:, 1].set(jnp.asarray([-0.6, -0.6])).at[:, 2].set(jnp.asarray([0.6, -0.6]))
    pos = pos.at[:, 2, 0].add(-x0).at[:, 3].set(jnp.asarray([0.0, 0.85]))
    vel = jnp.zeros_like(pos).at[:, 0, 0].set(1.0).at[:, 1, 0].set(1.0).at[:, 2, 0].set(-1.0)
    acc = jnp.zeros_like(pos).at[:, 0, 0].set(2.0).at[:, 1, 0].set(2.0).at[:, 2, 0].set(-2.0)
    wall_pos = pos.at[:, 0].set(jnp.stack([0.7 + x0, jnp.full(batch, 0.3)], axis=1))
    move = jax.jit(jax.vmap(lambda p, v, a: env.physics.move(p, v, a, obst)))
    out = {}
    for name, p in (("obstacle and pursuers", pos), ("wall", wall_pos)):
        v, deepest = vel, {"obstacle": 0.0, "pursuer pair": 0.0, "wall": 0.0}
        for _ in range(steps):
            p, v = move(p, v, acc)
            q = np.asarray(p)
            gap = {"obstacle": (0.5 - face) - (q[:, 0, 0] + r), "pursuer pair": q[:, 2, 0] - q[:, 1, 0] - 2 * r,
                   "wall": env.half - q[:, 0, 0] - r}
            keys = ("wall",) if name == "wall" else ("obstacle", "pursuer pair")
            for k in keys:
                deepest[k] = max(deepest[k], float(-gap[k].min()))
        for k in keys:
            out[k] = {"max_penetration": deepest[k], "rest_gap_mean": float(gap[k].mean())}
    if box:
        out.pop("pursuer pair"), out.pop("wall")
    return out


def run_penetration(out: str | Path | None = None, make_env=None) -> dict:
    """The deepest penetration and rest gap of each contact (`measure`) in the default
    scene and with obstacle0 a box (`scenes.box_scene`), with the physics timestep, the
    substeps and the pursuer radius; written as JSON to `out` when given. `make_env(**fields)`
    builds the env of those EnvConfig fields (here none, or the box scene); by default with
    the default physics."""
    from mjx_pursuit.env.config import EnvConfig
    from mjx_pursuit.env.pursuit import PursuitEnv
    from mjx_pursuit.studies.scenes import box_scene

    if make_env is None:
        def make_env(**fields):
            return PursuitEnv(EnvConfig(**fields), check_placement=False)
    env = make_env()
    with tempfile.TemporaryDirectory() as tmp:
        box_env = make_env(scene=str(box_scene(Path(tmp) / "box.xml", obstacles=(0,))))
        report = {"physics_dt": env.physics.physics_dt, "substeps": env.physics.n_substeps,
                  "pursuer_radius": float(env.radius[0]), "cylinder scene": measure(env, False),
                  "box obstacle": measure(box_env, True)}
    if out is not None:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(json.dumps(report, indent=2))
    return report
