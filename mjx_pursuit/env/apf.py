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


def _wrap_angle(a: jax.Array) -> jax.Array:
    """Angles (any shape) wrapped into [-pi, pi)."""
    return jnp.mod(a + jnp.pi, 2 * jnp.pi) - jnp.pi


def _cap_speed(v: jax.Array, cap: float) -> jax.Array:
    """Vectors [..., 2] scaled down to norm at most `cap`."""
    norm = jnp.linalg.norm(v, axis=-1, keepdims=True)
    return v * jnp.minimum(1.0, cap / jnp.maximum(norm, 1e-9))


def encircle_slots(bearing: jax.Array, target: jax.Array, half: float, *, wall_reach: float,
                   wall_min_angle: float) -> jax.Array:
    """Each pursuer's slot angle about its target, spread so that the team closes every side.

    Pursuers that share a target keep their cyclic order about it. In the open their slots
    are spaced 2 pi / n and the ring is turned to the pursuers' bearings (the circular mean
    of each bearing less its slot's offset), so the total turn is small. When the target is
    within `wall_reach` of a wall, or of two walls in a corner, and the side the walls close
    is wider than 2 * wall_min_angle, the walls take that side: the n slots divide the open
    arc into n + 1 equal gaps, and no pursuer is sent against the wall.

    bearing: [N] angles from each pursuer's target to it; target: [N, 2]. Returns [N].
    """
    n = bearing.shape[0]
    idx = jnp.arange(n)
    same = jnp.all(jnp.abs(target[:, None] - target[None]) < 1e-6, axis=-1)  # [N, N]
    count = same.sum(axis=1)

    def rank_by(a):  # rank among the pursuers of the same target, ties broken by index
        before = (a[None] < a[:, None]) | ((a[None] == a[:, None]) & (idx[None] < idx[:, None]))
        return (same & before).sum(axis=1)

    step = 2 * jnp.pi / count
    offset = bearing - step * rank_by(bearing)
    turn = jnp.arctan2(same @ jnp.sin(offset), same @ jnp.cos(offset))
    ring = turn + step * rank_by(bearing)

    # The nearer wall on each axis; a wall within reach closes acos(gap / reach) about its normal.
    gap_x, gap_y = half - jnp.abs(target[:, 0]), half - jnp.abs(target[:, 1])
    normal_x = jnp.where(target[:, 0] > 0, 0.0, jnp.pi)
    normal_y = jnp.where(target[:, 1] > 0, 0.5 * jnp.pi, -0.5 * jnp.pi)
    half_x = jnp.arccos(jnp.clip(gap_x / wall_reach, 0.0, 1.0))
    half_y = jnp.arccos(jnp.clip(gap_y / wall_reach, 0.0, 1.0))
    on_x, on_y = half_x > wall_min_angle, half_y > wall_min_angle
    ccw = _wrap_angle(normal_y - normal_x) > 0  # in a corner, the closed side runs x -> y
    lo = jnp.where(on_x & on_y, jnp.where(ccw, normal_x - half_x, normal_y - half_y),
                   jnp.where(on_x, normal_x - half_x, normal_y - half_y))
    hi = jnp.where(on_x & on_y, jnp.where(ccw, normal_y + half_y, normal_x + half_x),
                   jnp.where(on_x, normal_x + half_x, normal_y + half_y))
    arc = 2 * jnp.pi - (hi - lo)
    walled = hi + arc * (rank_by(jnp.mod(bearing - hi, 2 * jnp.pi)) + 1) / (count + 1)
    return jnp.where(on_x | on_y, walled, ring)


def slot_expert_force(
    pursuer_pos: jax.Array,
    pursuer_vel: jax.Array,
    evader_pos: jax.Array,
    evader_vel: jax.Array,
    obstacles: jax.Array,
    *,
    half: float,
    r_slot: float = 0.15,
    k_radial: float = 4.0,
    k_tangent: float = 2.0,
    follow: float = 0.5,
    lead: float = 0.0,
    max_speed: float = 1.0,
    k_vel: float = 2.0,
    k_rep: float = 0.1,
    d0: float = 0.1,
    k_vortex: float = 10.0,
    k_agent: float = 1.5,
    agent_range: float = 0.15,
    wall_reach: float = 0.24,
    wall_min_angle: float = 0.3,
    wall_margin: float = 0.07,
) -> jax.Array:
    """An encircling expert: each pursuer goes to its own slot about the evader, so the team
    closes in from every side where `expert_force` sends all of them at its centre.

    Slots (`encircle_slots`) lie on a circle of radius r_slot, well inside d_c, about the
    evader led by `lead` seconds of its velocity, and are kept `wall_margin` inside the
    walls. A pursuer moves in polar coordinates about the evader: radially at k_radial per
    unit of radius error and round it at k_tangent * r_slot per radian of slot error, so
    one on the wrong side circles round instead of driving the evader off. To that it adds
    `follow` times the evader's velocity, caps the sum at max_speed, and tracks it with
    force k_vel (v_desired - v), which also damps the second-order body.

    Obstacles repel by the repulsion law (surface distance, k_rep, d0), plus a vortex: the
    repulsion turned by 90 degrees toward the side of the desired velocity, times k_vortex,
    so a pursuer slides round an obstacle rather than stopping at its local minimum. The
    range is short: contacts already stop the bodies, and a long range only keeps
    pursuers from slots beside an obstacle. The walls repel with k_rep and d0, the other
    pursuers with k_agent within agent_range (centre distance). Absent obstacles (radius 0)
    are ignored.

    pursuer_pos, pursuer_vel: [N, 2]; evader_pos, evader_vel: the evader's [2], or each
    pursuer's target's [N, 2] (pursuers that share a target share its slots); obstacles:
    [M, 3] (x, y, radius). Returns [N, 2]; `force_to_action` makes it actions.
    """
    n = pursuer_pos.shape[0]
    target = jnp.broadcast_to(evader_pos, (n, 2))
    target_vel = jnp.broadcast_to(evader_vel, (n, 2))
    centre = jnp.clip(target + lead * target_vel, -half, half)
    rel = pursuer_pos - centre
    rho = jnp.linalg.norm(rel, axis=-1)
    bearing = jnp.arctan2(rel[:, 1], rel[:, 0])
    slot = encircle_slots(bearing, centre, half, wall_reach=wall_reach, wall_min_angle=wall_min_angle)
    goal = centre + r_slot * jnp.stack([jnp.cos(slot), jnp.sin(slot)], axis=-1)
    goal = jnp.clip(goal, -half + wall_margin, half - wall_margin) - centre
    r_goal = jnp.linalg.norm(goal, axis=-1)
    slot_error = _wrap_angle(jnp.arctan2(goal[:, 1], goal[:, 0]) - bearing)
    radial = rel / jnp.maximum(rho, 1e-6)[:, None]
    tangent = jnp.stack([-radial[:, 1], radial[:, 0]], axis=-1)
    v_slot = (k_radial * (r_goal - rho))[:, None] * radial + (k_tangent * r_goal * slot_error)[:, None] * tangent
    v_want = _cap_speed(follow * target_vel + _cap_speed(v_slot, max_speed), max_speed)
    f = k_vel * (v_want - pursuer_vel)

    offset = pursuer_pos[:, None, :] - obstacles[None, :, :2]  # [N, M, 2]
    surface = jnp.linalg.norm(offset, axis=-1) - obstacles[None, :, 2]
    surface = jnp.where(obstacles[None, :, 2] > 0, surface, jnp.inf)
    push = repulsion(offset, surface, k_rep, d0)  # [N, M, 2]
    swirl = jnp.stack([-push[..., 1], push[..., 0]], axis=-1)
    side = jnp.where(jnp.sum(swirl * v_want[:, None], axis=-1, keepdims=True) < 0, -1.0, 1.0)
    f += (push + k_vortex * side * swirl).sum(axis=1)
    f += wall_repulsion(pursuer_pos, half, k_rep, d0)

    between = pursuer_pos[:, None] - pursuer_pos[None]  # [N, N, 2], from j to i
    dist = jnp.where(jnp.eye(n, dtype=bool), jnp.inf, jnp.linalg.norm(between, axis=-1))
    f += repulsion(between, dist, k_agent, agent_range).sum(axis=1)
    return f
