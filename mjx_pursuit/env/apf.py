"""Artificial potential fields: the pursuers' expert and the evader's flee rule (docs/task.md).

Pure functions on one env's arrays; `jax.vmap` batches them. Bodies are a leading axis.
Repulsion law (the standard form the paper describes), at distance d below a range d0:

    F_rep = k (1/d - 1/d0) / d^2 * u,   u the unit vector from the source to the agent.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

_S = 1.0 / jnp.sqrt(2.0)
# The 9 discrete actions (paper §3.2 (3)) as unit directions; static first.
ACTION_DIRECTIONS = jnp.array(
    [
        [0.0, 0.0],  # static
        [0.0, 1.0],  # up
        [0.0, -1.0],  # down
        [-1.0, 0.0],  # left
        [1.0, 0.0],  # right
        [_S, _S],  # up-right
        [_S, -_S],  # down-right
        [-_S, -_S],  # down-left
        [-_S, _S],  # up-left
    ],
    dtype=jnp.float32,
)
N_ACTIONS = 9
_MIN_DIST = 1e-2  # distances are clamped here so forces stay finite on contact


def repulsion(offset: jax.Array, dist: jax.Array, gain: float, d0: float) -> jax.Array:
    """Repulsive force on an agent from sources at `offset` = agent - source.

    Args:
      offset: [..., 2] vectors from each source to the agent (their direction is used).
      dist: [...] the distance the law is evaluated at (centre or surface distance).
    Returns: [..., 2], zero where dist >= d0.
    """
    norm = jnp.linalg.norm(offset, axis=-1, keepdims=True)
    unit = offset / jnp.maximum(norm, 1e-6)
    return repulsion_magnitude(dist, gain, d0)[..., None] * unit


def repulsion_magnitude(dist: jax.Array, gain: float, d0: float) -> jax.Array:
    """|F_rep| at distance `dist` (any shape); zero at and beyond d0."""
    d = jnp.maximum(dist, _MIN_DIST)
    return jnp.where(dist < d0, gain * (1.0 / d - 1.0 / d0) / d**2, 0.0)


def obstacle_repulsion(pos: jax.Array, obstacles: jax.Array, gain: float, d0: float) -> jax.Array:
    """Sum of obstacle repulsions on each agent, by surface distance.

    pos: [A, 2]; obstacles: [M, 3] (x, y, radius). Returns [A, 2].
    """
    offset = pos[:, None, :] - obstacles[None, :, :2]  # [A, M, 2]
    surface = jnp.linalg.norm(offset, axis=-1) - obstacles[None, :, 2]  # [A, M]
    return repulsion(offset, surface, gain, d0).sum(axis=1)


def wall_repulsion(pos: jax.Array, half: float, gain: float, d0: float) -> jax.Array:
    """Repulsion of the four walls at +-half on each agent. pos: [A, 2] -> [A, 2]."""
    # Per axis: the wall at -half pushes +, the wall at +half pushes -.
    return repulsion_magnitude(pos + half, gain, d0) - repulsion_magnitude(half - pos, gain, d0)


def expert_force(
    pursuer_pos: jax.Array,
    pursuer_vel: jax.Array,
    target: jax.Array,
    obstacles: jax.Array,
    *,
    k_att: float,
    k_rep: float,
    d0: float,
    k_damp: float,
    agent_range: float,
    half: float | None = None,
) -> jax.Array:
    """The pursuers' APF force F = F_att + sum F_rep - k_damp v.

    Sources of repulsion: obstacles (surface distance, range d0), the other pursuers
    (centre distance, range agent_range) and, when `half` is given, the walls at +-half
    (range d0). pursuer_pos, pursuer_vel: [N, 2]; target: the evader [2], or each
    pursuer's own [N, 2]; obstacles: [M, 3]. Returns [N, 2].
    """
    f = k_att * (target - pursuer_pos)
    f += obstacle_repulsion(pursuer_pos, obstacles, k_rep, d0)
    if half is not None:
        f += wall_repulsion(pursuer_pos, half, k_rep, d0)
    offset = pursuer_pos[:, None] - pursuer_pos[None]  # [N, N, 2], from j to i
    dist = jnp.linalg.norm(offset, axis=-1)
    n = pursuer_pos.shape[0]
    dist = jnp.where(jnp.eye(n, dtype=bool), jnp.inf, dist)  # no self-repulsion
    f += repulsion(offset, dist, k_rep, agent_range).sum(axis=1)
    return f - k_damp * pursuer_vel


def force_to_action(force: jax.Array, static_below: float) -> jax.Array:
    """The discrete action closest in direction to each force. [..., 2] -> [...] int32."""
    scores = force @ ACTION_DIRECTIONS[1:].T  # [..., 8]; argmax of cosine = of dot product
    moving = jnp.argmax(scores, axis=-1).astype(jnp.int32) + 1
    return jnp.where(jnp.linalg.norm(force, axis=-1) < static_below, 0, moving).astype(jnp.int32)


def evader_force(
    evader_pos: jax.Array,
    pursuer_pos: jax.Array,
    obstacles: jax.Array,
    *,
    half: float,
    flee_gain: float,
    flee_range: float,
    k_rep: float,
    d0: float,
) -> jax.Array:
    """The evader's flee force: pursuers within flee_range (centre distance), obstacles
    and walls, all by the repulsion law. evader_pos: [2] -> [2]."""
    e = evader_pos[None]
    offset = e - pursuer_pos  # [N, 2]
    f = repulsion(offset, jnp.linalg.norm(offset, axis=-1), flee_gain, flee_range).sum(axis=0)
    f += obstacle_repulsion(e, obstacles, k_rep, d0)[0]
    f += wall_repulsion(e, half, k_rep, d0)[0]
    return f
