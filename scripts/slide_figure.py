"""A figure of what blocking obstacles do: pursuers driven at full acceleration to the right,
at several offsets from an obstacle's centre line, through the env's MJX physics. Head on
a pursuer stops at the surface; off centre it slides round the obstacle and goes on.

    python scripts/slide_figure.py [--out docs/contact_slide.png]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="docs/contact_slide.png")
    p.add_argument("--steps", type=int, default=14, help="control steps (0.1 s each)")
    args = p.parse_args()
    import jax
    import jax.numpy as jnp
    import matplotlib
    import numpy as np

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mjx_pursuit.env.pursuit import PursuitEnv

    env = PursuitEnv(check_placement=False)
    r_obst = float(env.layout.obstacle_radius[0])
    centre = np.array([0.2, 0.0])
    obst = jnp.asarray([[*centre, r_obst]] + [[-0.8 + 0.5 * k, 0.9, r_obst] for k in range(env.n_obstacles - 1)],
                       jnp.float32)
    offsets = np.array([0.0, 0.02, 0.06, 0.1, 0.14])
    parked = [[-0.85, -0.85], [0.85, -0.85], [0.85, 0.85]]
    start = jnp.asarray([[[-0.5, y], *parked] for y in offsets], jnp.float32)
    accel = jnp.zeros((env.n_agents + 1, 2)).at[0, 0].set(env.config.pursuer_max_accel)
    move = jax.jit(jax.vmap(lambda pos, vel: env.move(pos, vel, accel, obst)))
    pos, vel, traj = start, jnp.zeros_like(start), [np.asarray(start[:, 0])]
    for _ in range(args.steps):
        pos, vel = move(pos, vel)
        traj.append(np.asarray(pos[:, 0]))
    traj = np.stack(traj, axis=1)  # [offsets, T + 1, 2]
    r = float(env.radius[0])
    fig, ax = plt.subplots(figsize=(7, 3.9))
    ax.add_patch(plt.Circle(centre, r_obst, color="0.25"))
    ax.add_patch(plt.Circle(centre, r_obst + r, fill=False, ls=":", color="0.5"))
    for k, y in enumerate(offsets):
        line, = ax.plot(traj[k, :, 0], traj[k, :, 1], ".-", ms=4, label=f"start {y:+.2f} off centre")
        ax.add_patch(plt.Circle(traj[k, -1], r, fill=False, color=line.get_color()))
    ax.set(xlim=(-0.55, 0.85), ylim=(-0.2, 0.55), aspect="equal",
           title=f"pursuers at full acceleration, {args.steps} steps of {env.dt:g} s, MJX contacts")
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
