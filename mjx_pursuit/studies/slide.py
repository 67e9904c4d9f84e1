"""What blocking obstacles do: pursuers driven at full acceleration to the right, at
several offsets from an obstacle's centre line, through the env's MJX physics. Head on a
pursuer stops at the surface; off centre it slides round the obstacle and goes on."""

from __future__ import annotations

from pathlib import Path

import numpy as np

OFFSETS = (0.0, 0.02, 0.06, 0.1, 0.14)
"""Starting offsets from the obstacle's centre line, metres."""
CENTRE = (0.2, 0.0)
"""Where the obstacle stands."""


def slide_trajectories(env, offsets=OFFSETS, steps: int = 14) -> np.ndarray:
    """Pursuer 0's positions [len(offsets), steps + 1, 2] driven at full acceleration along
    +x from (-0.5, offset), obstacle0 at CENTRE and the other bodies parked in corners."""
    import jax
    import jax.numpy as jnp

    r_obst = float(env.layout.obstacle_radius[0])
    obst = jnp.asarray([[*CENTRE, r_obst]] + [[-0.8 + 0.5 * k, 0.9, r_obst] for k in range(env.n_obstacles - 1)],
                       jnp.float32)
    parked = [[-0.85, -0.85], [0.85, -0.85], [0.85, 0.85]]
    start = jnp.asarray([[[-0.5, y], *parked] for y in offsets], jnp.float32)
    accel = jnp.zeros((env.n_agents + 1, 2)).at[0, 0].set(env.config.pursuer_max_accel)
    move = jax.jit(jax.vmap(lambda pos, vel: env.physics.move(pos, vel, accel, obst)))
    pos, vel, traj = start, jnp.zeros_like(start), [np.asarray(start[:, 0])]
    for _ in range(steps):
        pos, vel = move(pos, vel)
        traj.append(np.asarray(pos[:, 0]))
    return np.stack(traj, axis=1)


def slide_figure(out: str | Path = "docs/contact_slide.png", steps: int = 14) -> Path:
    """Plot `slide_trajectories` on the default scene's physics over `steps` control steps
    and save the figure to `out`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mjx_pursuit.env.pursuit import PursuitEnv

    env = PursuitEnv(check_placement=False)
    traj = slide_trajectories(env, OFFSETS, steps)
    r, r_obst = float(env.radius[0]), float(env.layout.obstacle_radius[0])
    fig, ax = plt.subplots(figsize=(7, 3.9))
    ax.add_patch(plt.Circle(CENTRE, r_obst, color="0.25"))
    ax.add_patch(plt.Circle(CENTRE, r_obst + r, fill=False, ls=":", color="0.5"))
    for k, y in enumerate(OFFSETS):
        line, = ax.plot(traj[k, :, 0], traj[k, :, 1], ".-", ms=4, label=f"start {y:+.2f} off centre")
        ax.add_patch(plt.Circle(traj[k, -1], r, fill=False, color=line.get_color()))
    ax.set(xlim=(-0.55, 0.85), ylim=(-0.2, 0.55), aspect="equal",
           title=f"pursuers at full acceleration, {steps} steps of {env.dt:g} s, MJX contacts")
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
