"""Episode starts: which of the scene's bodies and obstacles an episode plays, and where
its spawn points and obstacles go.

A scene plays the first n of its pursuers, k of its evaders and m of its obstacles, the
counts drawn per episode from `EnvConfig.pursuer_counts` / `evader_counts` /
`obstacle_counts` (docs/task.md). A fixed scene is the family of one count each, its
whole self; a scene family draws other counts per episode, so envs of one batch play
different counts in one compiled program. What an episode does not play waits parked far
outside the arena (radius 0 for obstacles), and every rule, observation and loss leaves
it out.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from mjx_pursuit.env.config import EnvConfig
from mjx_pursuit.scene.layout import SceneLayout

KINDS = ("pursuers", "evaders", "obstacles")
"""The kinds of item an episode plays a count of, in the order they are drawn."""


class Placement:
    """Counts and spawn placement for one scene and config; the geometry is checked at
    construction (ValueError naming the fix)."""

    def __init__(self, config: EnvConfig, layout: SceneLayout):
        self.config, self.layout = config, layout
        have = {"pursuers": layout.n_pursuers, "evaders": layout.n_evaders, "obstacles": layout.n_obstacles}
        asked = {"pursuers": config.pursuer_counts, "evaders": config.evader_counts,
                 "obstacles": config.obstacle_counts}
        self.count_ranges: dict[str, tuple[int, int]] = {}
        """Per kind: the (lo, hi) counts an episode plays; (have, have) plays the whole scene."""
        for kind in KINDS:
            lo, hi = asked[kind] or (have[kind], have[kind])
            if hi > have[kind]:
                raise ValueError(f"EnvConfig.{kind[:-1]}_counts = {asked[kind]} asks for up to {hi} {kind} but "
                                 f"scene {layout.path} has {have[kind]}; build the scene with the family's "
                                 "largest counts")
            self.count_ranges[kind] = (lo, hi)
        self.plays_part = any(self.count_ranges[k] != (have[k], have[k]) for k in KINDS)
        """Whether some episodes play part of the scene (a scene family)."""
        self._check_geometry()

    def _check_geometry(self):
        cfg, lay = self.config, self.layout
        half = lay.arena_half
        free = 2 * (half - cfg.spawn_margin - float(lay.body_radius.max()))
        if free <= 0:
            raise ValueError(
                f"{lay.path}: the arena (half side {half}) leaves no room to spawn bodies "
                f"with spawn_margin {cfg.spawn_margin}; enlarge geom 'arena' or lower the margin")
        # A disc-packing bound: beyond ~55% cover, random placement almost never succeeds.
        cover = sum(3.14159 * (r + cfg.obstacle_clearance / 2) ** 2 for r in lay.obstacle_radius)
        cover += (lay.n_pursuers + lay.n_evaders) * 3.14159 * (cfg.spawn_separation / 2) ** 2
        if cover > 0.55 * (2 * half) ** 2:
            raise ValueError(
                f"{lay.path}: {lay.n_obstacles} obstacles of radius up to {lay.obstacle_radius.max():.2f} "
                f"with clearance {cfg.obstacle_clearance} and {lay.n_pursuers + lay.n_evaders} spawn points cannot fit "
                f"in a {2 * half:g} x {2 * half:g} arena; use fewer or smaller obstacles, "
                "a smaller clearance or a larger arena")

    def park(self) -> np.ndarray:
        """Where bodies [N + K] and obstacles [M] that sit out an episode wait: apart from
        one another, far outside the arena."""
        lay = self.layout
        h, nb, m = lay.arena_half, lay.n_pursuers + lay.n_evaders, lay.n_obstacles
        return np.concatenate([np.stack([3 * h + 0.3 * np.arange(nb), np.full(nb, 3 * h)], 1),
                               np.stack([3 * h + 0.3 * np.arange(m), np.full(m, -3 * h)], 1)]).astype(np.float32)

    def counts(self, key: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Which bodies [N + K] and obstacles [M] an episode plays: the first n, k and m,
        drawn from the count ranges."""
        lay = self.layout
        draw = dict(zip(KINDS, [jax.random.randint(kk, (), lo, hi + 1) for kk, (lo, hi) in zip(
            jax.random.split(key, 3), (self.count_ranges[c] for c in KINDS), strict=True)], strict=True))
        return (jnp.concatenate([jnp.arange(lay.n_pursuers) < draw["pursuers"],
                                 jnp.arange(lay.n_evaders) < draw["evaders"]]),
                jnp.arange(lay.n_obstacles) < draw["obstacles"])

    def place(self, key: jax.Array, on: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        """Spawn points [N + K, 2] and obstacles [M, 3] (x, y, footprint radius), placed one
        after another at the first of `placement_tries` uniform candidates that keeps every
        gap, and whether every item found a place; items not `on` [N + K + M] are parked
        (radius 0) and ignored by the others."""
        cfg, lay = self.config, self.layout
        nb, m = lay.n_pursuers + lay.n_evaders, lay.n_obstacles
        total = nb + m
        obst_r = jnp.asarray(lay.obstacle_radius)
        is_obst = jnp.arange(total) >= nb
        radius = jnp.concatenate([jnp.zeros(nb), obst_r])  # spawn points are points
        body_r = float(lay.body_radius.max())
        # The extent each item keeps from the walls.
        extent = jnp.where(is_obst, radius, cfg.spawn_margin + body_r)
        # gap[a, b]: required distance between the edges of items a and b.
        gap = jnp.where(
            is_obst[:, None] | is_obst[None, :],
            cfg.obstacle_clearance + jnp.where(is_obst[:, None] & is_obst[None, :], 0.0, body_r),
            cfg.spawn_separation,
        )

        def place_one(carry, inp):
            xy, placed = carry  # [total, 2], [total] bool
            idx, k = inp
            lim = lay.arena_half - extent[idx]
            cand = jax.random.uniform(k, (cfg.placement_tries, 2), minval=-lim, maxval=lim)
            dist = jnp.linalg.norm(cand[:, None] - xy[None], axis=-1)  # [C, total]
            need = radius[idx] + radius + gap[idx]
            good = jnp.all((dist >= need[None]) | ~placed[None], axis=1)  # [C]
            choice = jnp.argmax(good)
            xy = xy.at[idx].set(cand[choice])
            return (xy, placed.at[idx].set(on[idx])), good[choice] | ~on[idx]

        keys = jax.random.split(key, total)
        init = (jnp.zeros((total, 2)), jnp.zeros(total, bool))
        (xy, _), ok = jax.lax.scan(place_one, init, (jnp.arange(total), keys))
        xy = jnp.where(on[:, None], xy, jnp.asarray(self.park()))
        obst_r = jnp.where(on[nb:], obst_r, 0.0)
        obstacles = jnp.concatenate([xy[nb:], obst_r[:, None]], axis=1)
        return xy[:nb], obstacles, jnp.all(ok)

    def check(self, placed: Callable[[jax.Array], jax.Array], episodes: int = 256, max_fail: float = 0.01):
        """Raise ValueError if in more than `max_fail` of `episodes` sampled starts some
        item found no place; placed: a reset key -> whether that start placed every item.
        The verdict depends on the geometry and the config alone, so an env built again for
        the same ones (a trainer, then evaluation) reuses it instead of compiling again."""
        lay = self.layout
        key = (self.config.replace(scene=None), float(lay.arena_half), tuple(np.asarray(lay.body_radius).tolist()),
               tuple(np.asarray(lay.obstacle_radius).tolist()), episodes)
        if key not in _PLACEMENT_FAILURE:
            keys = jax.random.split(jax.random.PRNGKey(12345), episodes)
            _PLACEMENT_FAILURE[key] = 1.0 - float(jax.jit(jax.vmap(placed))(keys).mean())
        fail = _PLACEMENT_FAILURE[key]
        if fail > max_fail:
            raise ValueError(
                f"{lay.path}: in {fail:.0%} of {episodes} sampled episode starts the {lay.n_obstacles} obstacles "
                f"and {lay.n_pursuers + lay.n_evaders} spawn points could not be placed without overlap; use fewer "
                "or smaller obstacles or smaller obstacle_clearance / spawn_separation")


_PLACEMENT_FAILURE: dict[tuple, float] = {}
"""`Placement.check`'s verdicts in this process, by geometry and config."""
