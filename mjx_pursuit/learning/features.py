"""Inverse-distance features of a pursuer's observation, for the per-agent networks.

The APF expert's action is the direction of a sum of terms that grow like 1/d^3 near an
obstacle, a wall or another pursuer, which a tanh MLP learns slowly from raw relative
positions. These features restate what the observation already
holds in the form such terms are sums of: for every observed entity (the other pursuers,
the obstacles, the evader and the four walls, whose offsets follow from the pursuer's own
position) the unit vector to it times the inverse first, second and third powers of its
surface distance, each compressed by sign(x) log(1 + |x|). No gain, range or cut-off of
the expert is in them; the network still has to learn how the terms combine and when
each matters. `ObsLayout.split` (env/pursuit.py) takes the observation apart.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mjx_pursuit.env.observation import ObsLayout

POWERS = (1, 2, 3)
MIN_DISTANCE = 0.01  # surface distances are clipped here, as the expert's are


def feature_size(layout: ObsLayout) -> int:
    """Features per observation: a unit vector times each inverse power, per entity."""
    return layout.n_entities * 2 * len(POWERS)


def entity_offsets(obs: jax.Array, layout: ObsLayout) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Offsets from the pursuer to every entity [..., E, 2], their radii [..., E] (0 for
    walls) and whether each is present [..., E] (unseen obstacles, empty pursuer slots and
    captured evaders are zero rows, radius 0)."""
    own, others, obst, evaders = layout.split(obs)
    own = own[..., :2]
    zero = jnp.zeros_like(own[..., 0])
    # Walls at x = -h, x = +h, y = -h, y = +h: offsets along their normals.
    walls = jnp.stack([
        jnp.stack([-layout.arena_half - own[..., 0], zero], -1),
        jnp.stack([layout.arena_half - own[..., 0], zero], -1),
        jnp.stack([zero, -layout.arena_half - own[..., 1]], -1),
        jnp.stack([zero, layout.arena_half - own[..., 1]], -1),
    ], -2)
    offsets = jnp.concatenate([others[..., :2], obst[..., :2], evaders[..., :2], walls], -2)
    radii = jnp.concatenate([others[..., 4], obst[..., 2], evaders[..., 4], jnp.zeros(walls.shape[:-1])], -1)
    present = jnp.concatenate([radii[..., :-4] > 0, jnp.ones(walls.shape[:-1], bool)], -1)
    return offsets, radii, present


def inverse_distance_features(obs: jax.Array, layout: ObsLayout) -> jax.Array:
    """[..., O] -> [..., feature_size(layout)]: per entity, unit vector times surface
    distance^-p for p in POWERS, sign-log compressed; zeros for absent entities."""
    offsets, radii, present = entity_offsets(obs, layout)
    dist = jnp.linalg.norm(offsets, axis=-1)
    unit = offsets / jnp.maximum(dist, 1e-6)[..., None]
    surface = jnp.maximum(dist - radii, MIN_DISTANCE)[..., None]
    f = jnp.concatenate([unit * surface ** (-p) for p in POWERS], -1) * present[..., None]
    f = jnp.sign(f) * jnp.log1p(jnp.abs(f))
    return f.reshape(obs.shape[:-1] + (feature_size(layout),))
