"""Entity networks: an actor and a centralised critic that read a set of entities, so one
set of parameters runs on scenes with any number of pursuers and obstacles.

The actor sees each entity of a pursuer's observation (the other pursuers, the observed
obstacles, the evader, the four walls) as one row: its offset, relative velocity, radius
and inverse-distance features (learning/features.py). A small network per kind embeds each
row; a masked mean and max over each kind's rows pool them, so the order within a kind does
not matter and an absent entity (an unseen obstacle slot, radius 0) changes nothing. The
pursuer's own state and the pooled kinds go through an MLP to the logits. No one-hot agent
id: the policy is the same function for every pursuer, whatever their number.

The critic reads the global state the same way: each pursuer and obstacle as a row (its
position, and offset from the evader), pooled per kind, with the evader's own row and the
episode's time fraction.

Neither network's parameter shapes depend on the counts; the env's layout only tells them
how to take an input apart.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from mjx_pursuit.env.pursuit import ObsLayout
from mjx_pursuit.learning.features import POWERS, entity_offsets, inverse_distance_features

KINDS = ("pursuers", "obstacles", "evader", "walls")
ROW = 5 + 2 * len(POWERS)  # offset (2), relative velocity (2), radius, inverse-distance features


def entity_rows(obs: jax.Array, layout: ObsLayout) -> tuple[jax.Array, jax.Array, jax.Array]:
    """obs [..., O] -> (own [..., OWN], rows [..., E, ROW], present [..., E]): one row per
    entity in `ObsLayout.n_entities` order (other pursuers, obstacle slots, evader, walls)."""
    own, others, obst, evader = layout.split(obs)
    offsets, radii, present = entity_offsets(obs, layout)
    lead = obs.shape[:-1]
    vel = jnp.concatenate([others[..., 2:4], jnp.zeros(lead + (layout.k_obstacles, 2)), evader[..., None, 2:4],
                           jnp.zeros(lead + (4, 2))], -2)
    inv = inverse_distance_features(obs, layout).reshape(lead + (layout.n_entities, 2 * len(POWERS)))
    rows = jnp.concatenate([offsets, vel, radii[..., None], inv], -1)
    return own, rows, present


def kind_slices(layout: ObsLayout) -> dict[str, slice]:
    """Where each kind's rows lie among `entity_rows`' E rows."""
    ends = np.cumsum([layout.n_agents - 1, layout.k_obstacles, 1, 4])
    starts = np.concatenate([[0], ends[:-1]])
    return {k: slice(int(a), int(b)) for k, a, b in zip(KINDS, starts, ends, strict=True)}


def masked_pool(h: jax.Array, mask: jax.Array) -> jax.Array:
    """Mean and max over the rows axis (-2) of h [..., R, D] where mask [..., R] holds:
    [..., 2 D]; zeros where no row does. Rows outside the mask never reach the output."""
    m = mask[..., None]
    count = m.sum(-2)
    mean = jnp.where(m, h, 0).sum(-2) / jnp.maximum(count, 1)
    big = jnp.where(m, h, -jnp.inf).max(-2, initial=-jnp.inf)
    return jnp.concatenate([mean, jnp.where(count > 0, big, 0)], -1)


class _Embed(nn.Module):
    width: int
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, x):
        init = nn.initializers.orthogonal(np.sqrt(2))
        x = nn.tanh(nn.Dense(self.width, kernel_init=init, dtype=self.dtype)(x))
        return nn.tanh(nn.Dense(self.width, kernel_init=init, dtype=self.dtype)(x))


def _head(x, hidden: Sequence[int], out: int, out_scale: float, dtype):
    from mjx_pursuit.learning.networks import MLP

    return MLP(tuple(hidden), out, out_scale=out_scale, dtype=dtype)(x)


class EntityActor(nn.Module):
    """One policy shared by all pursuers over the entities each observes:
    obs [..., N, O] -> logits [..., N, A]. `input(obs)` builds the rows (flattened, with
    their mask, to [..., N, I]); `__call__(x, built=True)` takes them ready made."""

    n_actions: int
    layout: ObsLayout
    hidden: Sequence[int] = (100, 100)
    embed: int = 64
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
        parts = [_Embed(self.embed, self.dtype, name="own")(own)]
        for kind, sl in kind_slices(self.layout).items():
            h = _Embed(self.embed, self.dtype, name=kind)(rows[..., sl, :])
            parts.append(masked_pool(h, present[..., sl]))
        return _head(jnp.concatenate(parts, -1), self.hidden, self.n_actions, 0.01, self.dtype)


class EntityCritic(nn.Module):
    """Centralised value over the global state's entities: [..., S] -> [...]. The state is
    `PursuitEnv.global_state`: positions, velocities and radii of the N pursuers and the
    evader, the M obstacles (x, y, r), the time fraction."""

    n_agents: int
    n_obstacles: int
    hidden: Sequence[int] = (100, 100)
    embed: int = 64
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, state: jax.Array) -> jax.Array:
        n, m = self.n_agents, self.n_obstacles
        lead = state.shape[:-1]
        b = n + 1
        pos = state[..., :2 * b].reshape(lead + (b, 2))
        vel = state[..., 2 * b:4 * b].reshape(lead + (b, 2))
        radius = state[..., 4 * b:5 * b]
        obst = state[..., 5 * b:5 * b + 3 * m].reshape(lead + (m, 3))
        t = state[..., -1:]
        evader = pos[..., n:, :]
        bodies = jnp.concatenate([pos, pos - evader, vel, radius[..., None]], -1)  # [..., N + 1, 7]
        obstacles = jnp.concatenate([obst[..., :2], obst[..., :2] - evader, obst[..., 2:]], -1)  # [..., M, 5]
        pursuers = _Embed(self.embed, self.dtype, name="pursuers")(bodies[..., :n, :])
        parts = [_Embed(self.embed, self.dtype, name="evader")(jnp.concatenate([bodies[..., n, :], t], -1)),
                 masked_pool(pursuers, jnp.ones(lead + (n,), bool)),
                 masked_pool(_Embed(self.embed, self.dtype, name="obstacles")(obstacles), obst[..., 2] > 0)]
        return _head(jnp.concatenate(parts, -1), self.hidden, 1, 1.0, self.dtype)[..., 0]
