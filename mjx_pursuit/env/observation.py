"""What the pursuers and the critic see: each pursuer's observation (paper §3.2 (2)) and
the global state, their layouts (`ObsLayout`, `StateLayout`) and the functions that
build them. The layouts are the one definition of both vectors: the env writes them
through `join`, and every network and critic reads them through `split`.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np


@dataclasses.dataclass(frozen=True)
class ObsLayout:
    """The layout of a pursuer's observation, in this order: own pos, vel, radius, max
    speed (OWN); per other-pursuer slot, rel. pos, rel. vel, radius (OTHER each: every
    other pursuer in index order, or the `k_others` nearest, nearest first); per observed
    obstacle, nearest first, rel. pos and radius (OBSTACLE each, zeros when unseen); per
    evader, in index order, rel. pos, rel. vel, radius (EVADER each, zeros once captured).
    A row of zeros (radius 0) is an absent entity. `join` builds an observation from its
    parts and `split` takes one apart: the env and the networks' features
    (learning/features.py) both go through them."""

    n_agents: int
    k_obstacles: int
    arena_half: float
    n_evaders: int = 1
    """Evader slots: every evader, or the nearest `observed_evaders`."""
    k_others: int | None = None
    """Other-pursuer slots; None: every other pursuer (N - 1)."""

    OWN, OTHER, OBSTACLE, EVADER = 6, 5, 3, 5

    @property
    def n_others(self) -> int:
        return self.n_agents - 1 if self.k_others is None else self.k_others

    @property
    def obs_size(self) -> int:
        return (self.OWN + self.OTHER * self.n_others + self.OBSTACLE * self.k_obstacles
                + self.EVADER * self.n_evaders)

    @property
    def n_entities(self) -> int:
        """Entities an observation tells of: the other-pursuer slots, the obstacle slots,
        the evaders and the four walls."""
        return self.n_others + self.k_obstacles + self.n_evaders + 4

    def join(self, own: jax.Array, others: jax.Array, obstacles: jax.Array, evaders: jax.Array) -> jax.Array:
        """[..., OWN], [..., n_others, OTHER], [..., k_obstacles, OBSTACLE], [..., K, EVADER]
        -> [..., obs_size]."""
        lead = own.shape[:-1]
        return jnp.concatenate([own, others.reshape(lead + (-1,)), obstacles.reshape(lead + (-1,)),
                                evaders.reshape(lead + (-1,))], -1)

    @staticmethod
    def playing(obs: jax.Array) -> jax.Array:
        """[..., obs_size] -> [...] bool: whether the pursuer plays (its own radius is not
        0; in a scene family the observation of one that sits out is all zeros)."""
        return obs[..., 4] > 0

    def split(self, obs: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
        """The inverse of `join`: obs [..., obs_size] -> (own, others, obstacles, evaders)."""
        if obs.shape[-1] != self.obs_size:
            raise ValueError(f"observation has {obs.shape[-1]} features, the layout expects {self.obs_size}")
        lead, n, k = obs.shape[:-1], self.n_others, self.k_obstacles
        ends = np.cumsum([self.OWN, self.OTHER * n, self.OBSTACLE * k])
        return (obs[..., :ends[0]], obs[..., ends[0]:ends[1]].reshape(lead + (n, self.OTHER)),
                obs[..., ends[1]:ends[2]].reshape(lead + (k, self.OBSTACLE)),
                obs[..., ends[2]:].reshape(lead + (self.n_evaders, self.EVADER)))


class GlobalParts(NamedTuple):
    """The global state taken apart (`StateLayout.split`), each with the state's leading axes."""

    pos: jax.Array  # [..., N + K, 2]
    vel: jax.Array  # [..., N + K, 2]
    radius: jax.Array  # [..., N + K]: 0 for a captured evader or a pursuer that sits out
    obstacles: jax.Array  # [..., M, 3]: x, y, radius (0: sits out)
    time: jax.Array  # [..., 1]: the episode's time fraction t / T_max


@dataclasses.dataclass(frozen=True)
class StateLayout:
    """The layout of the centralised critic's input: the positions, velocities and radii
    of the N pursuers and K evaders (bodies in order), the M obstacles (x, y, r) and the
    episode's time fraction, in `GlobalParts`' order."""

    n_agents: int
    n_evaders: int
    n_obstacles: int

    @property
    def n_bodies(self) -> int:
        return self.n_agents + self.n_evaders

    @property
    def size(self) -> int:
        return 5 * self.n_bodies + 3 * self.n_obstacles + 1

    def join(self, parts: GlobalParts) -> jax.Array:
        """GlobalParts of one state -> [size] float32."""
        return jnp.concatenate([parts.pos.ravel(), parts.vel.ravel(), parts.radius, parts.obstacles.ravel(),
                                parts.time]).astype(jnp.float32)

    def split(self, state: jax.Array) -> GlobalParts:
        """The inverse of `join`: [..., size] -> GlobalParts."""
        if state.shape[-1] != self.size:
            raise ValueError(f"global state has {state.shape[-1]} features, the layout expects {self.size}")
        lead, b, m = state.shape[:-1], self.n_bodies, self.n_obstacles
        ends = np.cumsum([2 * b, 2 * b, b, 3 * m])
        return GlobalParts(state[..., :ends[0]].reshape(lead + (b, 2)),
                           state[..., ends[0]:ends[1]].reshape(lead + (b, 2)), state[..., ends[1]:ends[2]],
                           state[..., ends[2]:ends[3]].reshape(lead + (m, 3)), state[..., ends[3]:])


RANK_LIMIT = 32
"""The most candidates `nearest` ranks by pairwise comparison on the CPU; above it,
`lax.top_k` selects. Pairwise ranks cost M^2 per row but fuse into elementwise code, far
cheaper under vmap than a top_k for a scene's handful of obstacles; past 32 candidates
XLA's CPU backend rewrites their reduction into a slower form and top_k wins
(docs/performance.md)."""

ACCELERATOR_RANK_LIMIT = 8
"""`RANK_LIMIT` off the CPU. Past 8 candidates XLA's GPU backend emits the ranks' sum as a
reduction kernel that spills registers, which ptxas takes from seconds to a minute to
compile: most of a 32-pursuer swarm's compile (docs/performance.md)."""


def rank_limit() -> int:
    """The most candidates `nearest` ranks pairwise on JAX's default backend."""
    return RANK_LIMIT if jax.default_backend() == "cpu" else ACCELERATOR_RANK_LIMIT


def rank_rows(keys: jax.Array) -> jax.Array:
    """Each key's place [R, M] in its row of keys [R, M] in ascending order, ties by index:
    by pairwise comparison."""
    idx = jnp.arange(keys.shape[-1])
    before = (keys[:, None, :] < keys[:, :, None]) | (
        (keys[:, None, :] == keys[:, :, None]) & (idx[None, :] < idx[:, None]))  # [R, j, i]: i before j
    return before.sum(-1)


def nearest(keys: jax.Array, k: int, by: str | None = None) -> jax.Array:
    """The indices [R, k] of the k least keys [R, M] of each row, least first, ties by
    index; `by` "ranks" (pairwise) or "top_k", both picking the same (None: ranks up to
    `rank_limit()` candidates). What each pursuer senses nearest goes through here."""
    by = by or ("top_k" if keys.shape[-1] > rank_limit() else "ranks")
    if by not in ("ranks", "top_k"):
        raise ValueError(f"nearest: by must be 'ranks' or 'top_k', got {by!r}")
    if by == "top_k":
        return jax.lax.top_k(-keys, k)[1]
    return jnp.argmax(rank_rows(keys)[:, None, :] == jnp.arange(k)[None, :, None], axis=-1)


def take_rows(values: jax.Array, pick: jax.Array) -> jax.Array:
    """values [R, M, ...] at the indices pick [R, k] of each row -> [R, k, ...]."""
    return jnp.take_along_axis(values, pick.reshape(pick.shape + (1,) * (values.ndim - 2)), axis=1)


def obstacle_features(p: jax.Array, obstacles: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Each pursuer's view of every obstacle, for pursuer positions p [N, 2] and obstacles
    [M, 3]: the distance to its surface [N, M] and the features [N, M, 4] (relative x, y,
    radius, surface distance)."""
    rel = obstacles[None, :, :2] - p[:, None]  # [N, M, 2]
    surface = jnp.linalg.norm(rel, axis=-1) - obstacles[None, :, 2]
    radius = jnp.broadcast_to(obstacles[None, :, 2:], surface.shape + (1,))
    return surface, jnp.concatenate([rel, radius, surface[..., None]], axis=-1)


@dataclasses.dataclass(frozen=True)
class Observer:
    """Builds the observations and the global state of one scene. radius, max_speed:
    the bodies' [N + K]; `obs` and `state` are the two layouts; `sensing_range` the
    distance beyond which obstacles are zero-padded."""

    obs: ObsLayout
    state: StateLayout
    radius: jax.Array
    max_speed: jax.Array
    sensing_range: float
    max_steps: int
    nearest_others: bool
    """Whether the other-pursuer slots hold the nearest (fewer than N - 1), not all in order."""
    nearest_evaders: bool
    """Whether the evader slots hold the nearest uncaptured (fewer than K), not all in order."""

    def observe(self, pos: jax.Array, vel: jax.Array, obstacles: jax.Array, captured: jax.Array,
                body_on: jax.Array) -> jax.Array:
        """Each pursuer's observation [N, obs_size] as `ObsLayout` lays it out: the other
        pursuers (or the nearest `k_others`), the nearest `k_obstacles` obstacles within
        sensing range and the evaders not yet captured (captured [K] bool). Pursuers not
        `body_on` [N + K] are zero rows, and their own observations are all zeros."""
        lay, n, k = self.obs, self.state.n_agents, self.state.n_evaders
        p, v = pos[:n], vel[:n]
        own = jnp.concatenate(
            [p, v, jnp.broadcast_to(self.radius[:n, None], (n, 1)), self.max_speed[:n, None]], axis=1)
        others_idx = jnp.array([[j for j in range(n) if j != i] for i in range(n)], jnp.int32).reshape(n, n - 1)
        if self.nearest_others:  # the nearest playing ones, nearest first
            gap = jnp.where(body_on[others_idx], jnp.linalg.norm(p[others_idx] - p[:, None], axis=-1), jnp.inf)
            others_idx = take_rows(others_idx, nearest(gap, lay.n_others))
        rel_p = p[others_idx] - p[:, None]  # [N, n_others, 2]
        rel_v = v[others_idx] - v[:, None]
        others = jnp.concatenate([rel_p, rel_v, self.radius[others_idx][..., None]], axis=-1)  # [N, n_others, 5]
        others = jnp.where(body_on[others_idx][..., None], others, 0.0)
        e = slice(n, None)
        evaders = jnp.concatenate(
            [pos[None, e] - p[:, None], vel[None, e] - v[:, None],
             jnp.broadcast_to(self.radius[None, e, None], (n, k, 1))], axis=-1)  # [N, K, 5]
        evaders = jnp.where(captured[None, :, None], 0.0, evaders)
        if self.nearest_evaders:  # the nearest free ones, nearest first (zero rows if fewer)
            gap = jnp.where(captured[None], jnp.inf, jnp.linalg.norm(evaders[..., :2], axis=-1))  # [N, K]
            evaders = take_rows(evaders, nearest(gap, lay.n_evaders))
        seen = jnp.zeros((n, 0, ObsLayout.OBSTACLE), jnp.float32)
        if lay.k_obstacles:
            surface, feat = obstacle_features(p, obstacles)
            feat = take_rows(feat, nearest(surface, lay.k_obstacles))  # nearest first, [N, K, 4]
            seen = feat[..., :3] * (feat[..., 3:] <= self.sensing_range)
        obs = lay.join(own, others, seen, evaders).astype(jnp.float32)
        return jnp.where(body_on[:n, None], obs, 0.0)

    def global_state(self, pos, vel, obstacles, t, captured, body_on: jax.Array) -> jax.Array:
        """The centralised critic's input [StateLayout.size]: a captured evader's radius, and
        a sitting-out pursuer's, read 0."""
        n = self.state.n_agents
        radius = self.radius.at[n:].multiply(~captured).at[:n].multiply(body_on[:n])
        return self.state.join(GlobalParts(pos, vel, radius, obstacles, (t / self.max_steps)[None]))
