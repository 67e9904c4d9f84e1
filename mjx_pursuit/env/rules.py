"""The task's rules (docs/task.md): who each pursuer chases, surround and capture,
collisions, and the team reward (paper §3.2 (5)).

Pure functions on one env's arrays; `jax.vmap` batches them. Bodies are `[N + K, ...]`
(the N pursuers in order, then the K evaders), obstacles `[M, 3]` (x, y, footprint
radius; radius 0 is an obstacle that sits out), and `body_on [N + K]` says which bodies
the episode plays (all of them but in a scene family).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from mjx_pursuit.env.config import EnvConfig
from mjx_pursuit.env.physics import Contacts


def targets(pos: jax.Array, captured: jax.Array, n: int) -> jax.Array:
    """Each pursuer's target [N, 2]: the nearest evader not yet captured (any evader once
    all are). pos [N + K, 2], captured [K]."""
    gap = jnp.linalg.norm(pos[:n, None] - pos[None, n:], axis=-1)  # [N, K]
    gap = jnp.where(captured[None] & ~jnp.all(captured), jnp.inf, gap)
    return pos[n:][jnp.argmin(gap, axis=1)]


def nearest_free(pos: jax.Array, free: jax.Array, n: int) -> jax.Array:
    """Each pursuer's distance [N] to its nearest evader among the `free` [K]."""
    gap = jnp.linalg.norm(pos[:n, None] - pos[None, n:], axis=-1)  # [N, K]
    return jnp.min(jnp.where(free[None], gap, jnp.inf), axis=1)


def surrounded(evader: jax.Array, pursuers: jax.Array, obstacles: jax.Array, half: float,
               radius: float, need: int | jax.Array | None = None) -> jax.Array:
    """Whether the pursuers surround the evader within `radius`: at least `need` of them
    (None: all) within it, and no open side, i.e. the largest angular gap between the
    directions from the evader to the pursuers within it is below 180 degrees, where an
    obstacle or a wall within `radius` of the evader closes the directions in which it
    lies within that radius.

    evader [2]; pursuers [N, 2]; obstacles [M, 3]. -> [] bool.
    Covered directions are intervals [start, start + width] (a pursuer's has width 0). The
    largest gap is at least 180 degrees exactly when, for some interval's end e, no
    interval meets the open half-circle (e, e + 180 degrees)."""
    two_pi = 2 * jnp.pi
    rel = pursuers - evader
    within = jnp.linalg.norm(rel, axis=-1) < radius
    near = within.sum() >= (pursuers.shape[0] if need is None else need)
    ang_p = jnp.arctan2(rel[:, 1], rel[:, 0])
    # Obstacles: the directions in which the disc lies within `radius` of the evader.
    off = obstacles[:, :2] - evader
    dist = jnp.maximum(jnp.linalg.norm(off, axis=-1), 1e-9)
    r = obstacles[:, 2]
    tangent = jnp.arcsin(jnp.clip(r / dist, 0.0, 1.0))
    cut = jnp.arccos(jnp.clip((dist**2 + radius**2 - r**2) / (2 * dist * radius), -1.0, 1.0))
    half_obst = jnp.where(dist <= r, jnp.pi, jnp.where(dist**2 - r**2 <= radius**2, tangent, cut))
    obst_on = dist - r < radius
    centre_obst = jnp.arctan2(off[:, 1], off[:, 0])
    # Walls at +-half: within `radius` they close acos(gap / radius) either side of their normal.
    gaps = jnp.stack([half - evader[0], half - evader[1], half + evader[0], half + evader[1]])
    centre_wall = jnp.array([0.0, 0.5, 1.0, -0.5]) * jnp.pi
    half_wall = jnp.arccos(jnp.clip(gaps / radius, -1.0, 1.0))
    wall_on = gaps < radius
    start = jnp.concatenate([ang_p, centre_obst - half_obst, centre_wall - half_wall])
    width = jnp.concatenate([jnp.zeros_like(ang_p), 2 * half_obst, 2 * half_wall])
    on = jnp.concatenate([within, obst_on, wall_on])
    end = start + width
    # ds[j, k]: where interval k starts, measured from interval j's end, in [0, 2 pi).
    ds = jnp.mod(start[None, :] - end[:, None], two_pi)
    w = width[None, :]
    meets = ((ds < jnp.pi) & ((ds > 0) | (w > 0))) | (ds + w > two_pi)
    meets = meets & on[None, :]
    open_side = jnp.any(on & ~jnp.any(meets, axis=1))
    return near & ~open_side


def capture_need(capture_pursuers: int | None, n_on, k_on):
    """Pursuers that must surround an evader to capture it, when the episode plays n_on
    pursuers and k_on evaders: `capture_pursuers` (at most n_on), or ceil(n_on / k_on)."""
    if capture_pursuers:
        return jnp.minimum(capture_pursuers, n_on)
    return -(-n_on // jnp.maximum(k_on, 1))


def captures(pos: jax.Array, obstacles: jax.Array, body_on: jax.Array, cfg: EnvConfig, n: int,
             half: float) -> tuple[jax.Array, jax.Array]:
    """Per evader [K] bool: (surrounded by at least `capture_need` pursuers within d_c,
    that many within d_c at all). Pursuers that sit out are parked far from every evader."""
    need = capture_need(cfg.capture_pursuers, body_on[:n].sum(), body_on[n:].sum())
    near = jnp.sum(jnp.linalg.norm(pos[None, :n] - pos[n:, None], axis=-1) < cfg.capture_radius, 1)
    caught = jax.vmap(lambda e: surrounded(e, pos[:n], obstacles, half, cfg.capture_radius, need))(pos[n:])
    return caught, near >= need


def collisions(pos: jax.Array, radius: jax.Array, contacts: Contacts, geom_pursuer: jax.Array,
               geom_blocker: jax.Array, safety_radius: float, body_on: jax.Array, n: int) -> jax.Array:
    """Which pursuers collide [N] bool: touching an obstacle, a wall or another pursuer by
    MuJoCo's contacts (a contact counts when active: dist below its margin), or with the
    pursuer's centre within d_s of a blocker's surface, or closer than 2 d_s to another
    pursuer (centre to centre). Pursuers that sit out never do.

    radius [N + K]; geom_pursuer [ngeom]: the pursuer each geom belongs to (-1 for none);
    geom_blocker [ngeom]: whether it is an obstacle or a wall."""
    p = pos[:n]
    pair = jnp.linalg.norm(p[:, None] - p[None], axis=-1) < 2 * safety_radius
    pair = jnp.any(pair & ~jnp.eye(n, dtype=bool), axis=1)
    ids = geom_pursuer[contacts.geom]  # [C, 2], -1 where the geom is no pursuer's
    who = jnp.max(ids, axis=1)
    blocks = jnp.any(geom_blocker[contacts.geom], axis=1) & (who >= 0)
    reach = jnp.where(blocks, jnp.maximum(contacts.margin, safety_radius - radius[jnp.maximum(who, 0)]),
                      contacts.margin)
    hit = (blocks | (jnp.min(ids, axis=1) >= 0)) & (contacts.dist < reach)  # [C]
    slots = jnp.where(ids >= 0, ids, n)  # a pursuer-pursuer contact marks both
    touching = jnp.zeros(n + 1, bool).at[slots[:, 0]].max(hit).at[slots[:, 1]].max(hit)[:n]
    return (pair | touching) & body_on[:n]


class Reward(NamedTuple):
    """The team reward's terms, scalars; `total` is their sum."""

    track: jax.Array
    collide: jax.Array
    step: jax.Array
    success: jax.Array

    @property
    def total(self) -> jax.Array:
        return (self.track + self.collide + self.step + self.success).astype(jnp.float32)


def team_reward(cfg: EnvConfig, closer: jax.Array, playing: jax.Array, colliding: int | jax.Array,
                t: jax.Array, newly_captured: jax.Array) -> Reward:
    """R = sum_i (w_track (d_i,t-1 - d_i,t) + r_collide_i + r_step_i) + r_success over the
    pursuers that play: closer [N] each one's distance gained on its nearest free evader,
    playing [N] bool, `colliding` the pursuers in collision, t the step just taken (1 for
    the first), newly_captured [K] the evaders this step captured (r_success each)."""
    f32 = jnp.float32
    return Reward(
        track=(cfg.w_track * jnp.sum(jnp.where(playing, closer, 0.0))).astype(f32),
        collide=(-cfg.w_collide * jnp.asarray(colliding, f32)).astype(f32),
        step=(-cfg.w_step * playing.sum() * t.astype(f32) / cfg.max_steps).astype(f32),
        success=(cfg.r_success * newly_captured.sum().astype(f32)).astype(f32),
    )
