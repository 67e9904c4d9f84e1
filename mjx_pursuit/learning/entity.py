"""Entity networks: an actor and a centralised critic that read a set of entities, so one
set of parameters runs on scenes with any number of pursuers and obstacles.

The actor sees each entity of a pursuer's observation (the other pursuers, the observed
obstacles, the evaders, the four walls) as one row: its offset, relative velocity, radius
and inverse-distance features (learning/features.py). A small network per kind embeds each
row; each kind's rows are combined, so the order within a kind does not matter and an
absent entity (an unseen obstacle slot, a captured evader: radius 0) changes nothing. The
combiner is `pool` (a masked mean and max over the rows) or `attention` (the pursuer's
own embedding as the query of multi-head attention over the rows, masked). The
pursuer's own state and the combined kinds go through an MLP to the logits. No one-hot agent
id: the policy is the same function for every pursuer, whatever their number.

The critic reads the global state the same way: each pursuer and obstacle as a row (its
position, and offset from the nearest uncaptured evader), combined per kind (attention's
query is a learned vector there), with the
evaders' rows (and the episode's time fraction) averaged over those not yet captured.

Neither network's parameter shapes depend on the counts (pursuers, obstacles, evaders); the env's layout only tells them
how to take an input apart.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from mjx_pursuit.catalog import COMBINERS
from mjx_pursuit.env.observation import ObsLayout, StateLayout
from mjx_pursuit.learning.features import POWERS, entity_offsets, inverse_distance_features
from mjx_pursuit.learning.layers import MLP, Embed
from mjx_pursuit.learning.losses import masked_mean

KINDS = ("pursuers", "obstacles", "evader", "walls")
"""The row kinds, in `ObsLayout.n_entities` order (the evader kind holds all K evaders)."""
ROW = 5 + 2 * len(POWERS)  # offset (2), relative velocity (2), radius, inverse-distance features


def entity_rows(obs: jax.Array, layout: ObsLayout) -> tuple[jax.Array, jax.Array, jax.Array]:
    """obs [..., O] -> (own [..., OWN], rows [..., E, ROW], present [..., E]): one row per
    entity in `ObsLayout.n_entities` order (other pursuers, obstacle slots, evader, walls)."""
    own, others, obst, evaders = layout.split(obs)
    offsets, radii, present = entity_offsets(obs, layout)
    lead = obs.shape[:-1]
    vel = jnp.concatenate([others[..., 2:4], jnp.zeros(lead + (layout.k_obstacles, 2)), evaders[..., 2:4],
                           jnp.zeros(lead + (4, 2))], -2)
    inv = inverse_distance_features(obs, layout).reshape(lead + (layout.n_entities, 2 * len(POWERS)))
    rows = jnp.concatenate([offsets, vel, radii[..., None], inv], -1)
    return own, rows, present


def kind_slices(layout: ObsLayout) -> dict[str, slice]:
    """Where each kind's rows lie among `entity_rows`' E rows."""
    ends = np.cumsum([layout.n_others, layout.k_obstacles, layout.n_evaders, 4])
    starts = np.concatenate([[0], ends[:-1]])
    return {k: slice(int(a), int(b)) for k, a, b in zip(KINDS, starts, ends, strict=True)}


def masked_pool(h: jax.Array, mask: jax.Array) -> jax.Array:
    """Mean and max over the rows axis (-2) of h [..., R, D] where mask [..., R] holds:
    [..., 2 D]; zeros where no row does. Rows outside the mask never reach the output."""
    m = mask[..., None]
    big = jnp.where(m, h, -jnp.inf).max(-2, initial=-jnp.inf)
    return jnp.concatenate([masked_mean(h, mask, axis=-2), jnp.where(m.sum(-2) > 0, big, 0)], -1)


class Combine(nn.Module):
    """A kind's rows h [..., R, D], where mask [..., R] holds, as one vector. 'pool':
    `masked_pool`, [..., 2 D]. 'attention': `heads`-head dot-product attention from query
    [..., Q] (a learned vector when None) over the rows, [..., D]; masked rows get weight 0
    exactly and contribute no value, and no row at all gives zeros."""

    kind: str = "pool"
    heads: int = 4
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, h: jax.Array, mask: jax.Array, query: jax.Array | None = None) -> jax.Array:
        if self.kind not in COMBINERS:
            raise ValueError(f"combiner must be one of {COMBINERS}, got {self.kind!r}")
        if self.kind == "pool":
            return masked_pool(h, mask)
        width = h.shape[-1]
        if width % self.heads:
            raise ValueError(f"attention: the embedding width {width} must be divisible by heads = {self.heads}")
        if query is None:
            seed = self.param("query", nn.initializers.normal(1.0), (width,))
            query = jnp.broadcast_to(seed, h.shape[:-2] + (width,))
        split = lambda x: x.reshape(x.shape[:-1] + (self.heads, width // self.heads))  # noqa: E731
        q = split(nn.Dense(width, dtype=self.dtype, name="q")(query))  # [..., H, d]
        k = split(nn.Dense(width, dtype=self.dtype, name="k")(h))  # [..., R, H, d]
        v = split(jnp.where(mask[..., None], nn.Dense(width, dtype=self.dtype, name="v")(h), 0))
        logits = jnp.einsum("...hd,...rhd->...hr", q, k) / np.sqrt(width // self.heads)
        logits = jnp.where(mask[..., None, :], logits, -1e9)
        w = jax.nn.softmax(logits.astype(jnp.float32), -1).astype(v.dtype)  # exp(-1e9) is 0: masked rows weigh 0
        out = jnp.einsum("...hr,...rhd->...hd", w, v).reshape(h.shape[:-2] + (width,))
        return nn.tanh(nn.Dense(width, dtype=self.dtype, name="out")(out)) * mask.any(-1, keepdims=True)


class EntityActor(nn.Module):
    """One policy shared by all pursuers over the entities each observes:
    obs [..., N, O] -> logits [..., N, A]. `input(obs)` builds the rows (flattened, with
    their mask, to [..., N, I]); `__call__(x, built=True)` takes them ready made."""

    n_actions: int
    layout: ObsLayout
    hidden: Sequence[int] = (100, 100)
    embed: int = 64
    combiner: str = "pool"
    dtype: Any = jnp.float32

    def input(self, obs: jax.Array) -> jax.Array:
        own, rows, present = entity_rows(obs, self.layout)
        lead = obs.shape[:-1]
        return jnp.concatenate([own, rows.reshape(lead + (-1,)), present.astype(rows.dtype)], -1).astype(self.dtype)

    @nn.compact
    def __call__(self, obs: jax.Array, built: bool = False) -> jax.Array:
        x = obs if built else self.input(obs)
        own_n, e = self.layout.OWN, self.layout.n_entities
        lead = x.shape[:-1]
        own = x[..., :own_n]
        rows = x[..., own_n:own_n + e * ROW].reshape(lead + (e, ROW))
        present = x[..., own_n + e * ROW:] > 0.5
        me = Embed(self.embed, self.dtype, name="own")(own)
        parts = [me]
        for kind, sl in kind_slices(self.layout).items():
            h = Embed(self.embed, self.dtype, name=kind)(rows[..., sl, :])
            parts.append(Combine(self.combiner, dtype=self.dtype, name=f"{kind}_combine")(h, present[..., sl], me))
        return MLP(tuple(self.hidden), self.n_actions, out_scale=0.01, dtype=self.dtype)(jnp.concatenate(parts, -1))


class EntityCritic(nn.Module):
    """Centralised value over the global state's entities: [..., S] -> [...]. The state is
    laid out by the env's `layout` (`StateLayout`): positions, velocities and radii of the
    N pursuers and the K evaders (radius 0 once captured), the M obstacles (x, y, r), the
    time fraction."""

    layout: StateLayout
    hidden: Sequence[int] = (100, 100)
    embed: int = 64
    combiner: str = "pool"
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, state: jax.Array) -> jax.Array:
        n, k = self.layout.n_agents, self.layout.n_evaders
        lead = state.shape[:-1]
        pos, vel, radius, obst, t = self.layout.split(state)
        free = radius[..., n:] > 0  # [..., K] the evaders not yet captured

        def from_nearest_free(xy):  # [..., R, 2] -> offsets from each row's nearest free evader
            gap = jnp.linalg.norm(xy[..., :, None, :] - pos[..., None, n:, :], axis=-1)  # [..., R, K]
            pick = jnp.argmin(jnp.where(free[..., None, :], gap, jnp.inf), axis=-1)
            return xy - jnp.take_along_axis(pos[..., n:, :], pick[..., None], axis=-2)

        bodies = jnp.concatenate([pos, from_nearest_free(pos), vel, radius[..., None]], -1)  # [..., N + K, 7]
        obstacles = jnp.concatenate([obst[..., :2], from_nearest_free(obst[..., :2]), obst[..., 2:]], -1)
        pursuers = Embed(self.embed, self.dtype, name="pursuers")(bodies[..., :n, :])
        evaders = jnp.concatenate([bodies[..., n:, :], jnp.broadcast_to(t[..., None, :], lead + (k, 1))], -1)
        combine = lambda name: Combine(self.combiner, dtype=self.dtype, name=name)  # noqa: E731
        parts = [masked_mean(Embed(self.embed, self.dtype, name="evader")(evaders), free, axis=-2),
                 combine("pursuers_combine")(pursuers, radius[..., :n] > 0),  # radius 0: sitting out (a family)
                 combine("obstacles_combine")(Embed(self.embed, self.dtype, name="obstacles")(obstacles),
                                              obst[..., 2] > 0)]
        return MLP(tuple(self.hidden), 1, dtype=self.dtype)(jnp.concatenate(parts, -1))[..., 0]
