"""The batched pursuit env: reset, step, observation, reward, capture and collisions.

One env's functions are pure JAX on `EnvState`; `jax.vmap` batches them and `jax.jit`
compiles them. Axis order: bodies are `[N + K, ...]` (pursuers in order, then the K
evaders), agents (pursuers) `[N, ...]`, evaders `[K, ...]`; a batch adds a leading `[B, ...]`.
With several evaders each flees by its own rule, is captured on its own (`captures`) and
then stops; the episode succeeds when every evader is captured (docs/task.md).

A scene family (`EnvConfig.pursuer_counts` / `obstacle_counts` / `evader_counts`) plays
part of the scene each episode: the first n pursuers, k evaders and m obstacles, the counts
drawn per episode, so envs of one batch have different counts in one compiled program. The
rest sit out far outside the arena with their contacts switched off (their geoms' margin
is set so far below zero in that env's model that no contact of theirs is ever active),
and every rule, observation and loss leaves them out: an absent pursuer's observation is
all zeros, absent obstacles have radius 0 and absent evaders count as captured.

Physics: MJX steps the scene with MuJoCo's contacts and constraint solver on, so no body
passes through an obstacle, a wall or another body; it stops at the surface and slides
along it (frictionless contacts). One control step of `control_dt` is a `lax.scan` of
`mjx.step` substeps of the scene's timestep. Obstacles are mocap bodies: each env's
obstacle positions go into its `mocap_pos`. Speed caps act through the control: in every
substep the commanded acceleration is cut so the velocity at the substep's end is within
the body's max speed. Collisions are MuJoCo's contacts between a pursuer and an obstacle
or a wall (plus pursuers closer than 2 d_s); capture is a surround (`surrounded`).

Stepping and reset are apart, as in JaxMARL: `step` is the transition alone, and
`autoreset(env, starts)` wraps it so that a finished env starts again. Under `vmap` every
env computes the branch it does not take, so a fresh start built inside the step (a scan
placing N + 1 + M items) would be paid by every env at every step; the wrapper instead
takes a pool of starts drawn once by `sample_starts` (the rollout draws one per env per
rollout): a finished env takes a uniformly chosen pool member with a fresh PRNG key. Every
episode still starts from the start distribution; episodes that share a pool member
within one rollout share their first state (not their evader's noise).
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import functools
import io

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

with contextlib.redirect_stdout(io.StringIO()):  # MJX prints when its optional warp backend is absent
    from mujoco import mjx
    from mujoco.mjx._src import collision_driver, constraint, forward, smooth, solver

from mjx_pursuit.env import apf
from mjx_pursuit.env.config import EnvConfig
from mjx_pursuit.scene.layout import SceneError, SceneLayout, load_model, physics_model, read_layout

_JITTED = "_jitted_"


def traced_once(method):
    """`method` jitted once per env. Every program that calls it (an epoch, an evaluation,
    pretraining's expert rollout) then reuses one trace of it per input signature, the MJX
    step's above all, instead of tracing it again; XLA inlines the call, so each program
    compiles as before. The jitted function is kept in the env's `__dict__` (left out when
    the env is copied or pickled), so an env's attributes are fixed once it has been called."""
    attr = f"{_JITTED}{method.__qualname__}"

    @functools.wraps(method)
    def call(self, *args, **kwargs):
        fn = self.__dict__.get(attr)
        if fn is None:
            fn = self.__dict__[attr] = jax.jit(functools.partial(method, self))
        return fn(*args, **kwargs)
    return call


@struct.dataclass
class StepInfo:
    """Per-step terms, all scalars. Episode totals include this step; they describe a
    finished episode where `EnvState.done` is true."""

    reward_track: jax.Array  # float32
    reward_collide: jax.Array  # float32
    reward_step: jax.Array  # float32
    reward_success: jax.Array  # float32
    captured: jax.Array  # bool, every evader is captured (success)
    near: jax.Array  # bool, enough pursuers within d_c of every uncaptured evader (the looser rule)
    evaders_captured: jax.Array  # int32, evaders captured by the end of this step
    collisions: jax.Array  # int32, pursuers in collision this step
    episode_return: jax.Array  # float32
    episode_length: jax.Array  # int32
    episode_collisions: jax.Array  # int32
    episode_near: jax.Array  # bool, `near` held at some step of the episode


@struct.dataclass
class EnvState:
    pos: jax.Array  # [N + K, 2] float32
    vel: jax.Array  # [N + K, 2] float32
    obstacles: jax.Array  # [M, 3] float32: x, y, radius
    heading: jax.Array  # [K] float32, each evader's wandering direction (rad)
    captured: jax.Array  # [K] bool, evaders captured so far this episode (they stand still)
    body_on: jax.Array  # [N + K] bool, the bodies this episode plays (all but in a scene family)
    t: jax.Array  # [] int32, steps taken in this episode
    key: jax.Array  # PRNG key
    episode_return: jax.Array  # [] float32, running
    episode_collisions: jax.Array  # [] int32, running
    episode_near: jax.Array  # [] bool, running
    placement_ok: jax.Array  # [] bool, every spawn point and obstacle found a valid place
    obs: jax.Array  # [N, obs_size] float32
    global_state: jax.Array  # [state_size] float32
    reward: jax.Array  # [] float32, of the step that led here (0 after reset)
    done: jax.Array  # [] bool, that step ended the episode (this state is a fresh reset)
    info: StepInfo


def _cap_norm(v: jax.Array, cap: jax.Array) -> jax.Array:
    """Scale each row of v [..., 2] down to norm at most cap [...]."""
    norm = jnp.linalg.norm(v, axis=-1, keepdims=True)
    return v * jnp.minimum(1.0, cap[..., None] / jnp.maximum(norm, 1e-9))


def _substeps(control_dt: float, physics_dt: float, path: str) -> int:
    """How many physics steps make one control step; an error unless a whole number."""
    k = round(control_dt / physics_dt)
    if k < 1 or abs(k * physics_dt - control_dt) > 1e-9 * control_dt:
        raise SceneError(f"{path}: option timestep {physics_dt:g} must divide the control period "
                         f"EnvConfig.control_dt = {control_dt:g}")
    return k


def _sort_rows(keys: jax.Array, values: jax.Array) -> jax.Array:
    """values [R, M, F] reordered along M by ascending keys [R, M] (ties by index).
    Ranks by pairwise comparison and a one-hot contraction: for the handful of obstacles
    a scene has, cheaper under vmap than a sort or top_k (fused elementwise, no sort kernel)."""
    m = keys.shape[-1]
    idx = jnp.arange(m)
    before = (keys[:, None, :] < keys[:, :, None]) | (
        (keys[:, None, :] == keys[:, :, None]) & (idx[None, :] < idx[:, None]))  # [R, j, i]: i before j
    rank = before.sum(-1)  # [R, M]
    onehot = (rank[..., None] == idx).astype(values.dtype)  # [R, j, slot]
    return (onehot[..., None] * values[:, :, None, :]).sum(axis=1)


_OFF_MARGIN = -1e4
"""A sitting-out geom's contact margin: its contacts' distance minus their margin stays
positive, so none is ever active (MJX's contact rows are active where that is negative)."""

_PLACEMENT_FAILURE: dict[tuple, float] = {}
"""`PursuitEnv.check_placement`'s verdicts in this process, by geometry and config."""


@dataclasses.dataclass(frozen=True)
class ObsLayout:
    """The layout of a pursuer's observation (`PursuitEnv.observe`), in this order: own
    pos, vel, radius, max speed (OWN); per other-pursuer slot, rel. pos, rel. vel, radius
    (OTHER each: every other pursuer in index order, or the `k_others` nearest, nearest
    first); per observed obstacle, nearest first, rel. pos and radius (OBSTACLE each, zeros
    when unseen); per evader, in index order, rel. pos, rel. vel, radius (EVADER each,
    zeros once captured). A row of zeros (radius 0) is an absent entity. `join` builds an
    observation from its parts and `split` takes one apart: the env and the networks'
    features (learning/features.py) both go through them."""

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


def constant_stages_blocker(model: mujoco.MjModel) -> str | None:
    """Why some of MJX's per-step stages could change with the state in `model`, or None.
    With slide joints only, bodies translate without turning, so the mass matrix and its
    factorisation, the com-based quantities, bias and passive forces and actuator moments
    are the same in every state, provided nothing else makes forces depend on position or
    velocity: no springs or damping, fluid forces, tendons, flexes or plugins, and fixed-gain
    actuators without bias or dynamics on joints. Then a substep runs only kinematics,
    collision, constraints, actuation, acceleration, the solver and Euler (`_substep`)."""
    checks = [
        (model.opt.integrator != mujoco.mjtIntegrator.mjINT_EULER, "the scene's integrator is not Euler"),
        (np.any(model.jnt_type != mujoco.mjtJoint.mjJNT_SLIDE), "a joint other than slide"),
        (any(np.any(getattr(model, f, 0)) for f in (
            "jnt_stiffness", "jnt_stiffnesspoly", "dof_damping", "dof_dampingpoly")), "joint springs or damping"),
        (any(np.any(getattr(model, f, 0)) for f in ("actuator_damping", "actuator_dampingpoly")),
         "actuator damping"),
        (model.opt.density > 0 or model.opt.viscosity > 0, "fluid forces (density or viscosity)"),
        (model.ntendon > 0 or model.nflex > 0 or model.nplugin > 0, "tendons, flexes or plugins"),
        (np.any(model.actuator_dyntype != mujoco.mjtDyn.mjDYN_NONE), "actuator dynamics"),
        (np.any(model.actuator_gaintype != mujoco.mjtGain.mjGAIN_FIXED), "a non-fixed actuator gain"),
        (np.any(model.actuator_biastype != mujoco.mjtBias.mjBIAS_NONE), "an actuator bias"),
        (np.any(model.actuator_trntype != mujoco.mjtTrn.mjTRN_JOINT), "a non-joint transmission"),
    ]
    return next((why for bad, why in checks if bad), None)


def surrounded(evader: jax.Array, pursuers: jax.Array, obstacles: jax.Array, half: float,
               radius: float, need: int | None = None) -> jax.Array:
    """Whether the pursuers surround the evader within `radius` (docs/task.md): at least
    `need` of them (None: all) within it, and no open side, i.e. the largest angular gap
    between the directions from the evader to the pursuers within it is below 180 degrees,
    where an obstacle or a wall within `radius` of the evader closes the directions in
    which it lies within that radius.

    evader [2]; pursuers [N, 2]; obstacles [M, 3] (x, y, footprint radius). -> [] bool.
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


class PursuitEnv:
    """N pursuers, K evaders (one by default), M obstacles that block; see the module docstring."""

    def __init__(self, config: EnvConfig = EnvConfig(), *, check_placement: bool = True):
        self.config = config
        self.mj_model, path = load_model(config.scene)
        self.layout: SceneLayout = read_layout(self.mj_model, path)
        lay = self.layout
        self.physics_model = physics_model(self.mj_model, lay)
        """The model MJX steps (cylinder obstacles collide as capsules); `mj_model` is drawn."""
        self.n_agents = lay.n_pursuers
        self.n_evaders = lay.n_evaders
        self.n_obstacles = lay.n_obstacles
        self.n_actions = apf.N_ACTIONS
        self.k_obs = lay.n_obstacles if config.observed_obstacles is None else min(
            config.observed_obstacles, lay.n_obstacles)
        self.k_others = None if config.observed_pursuers is None or config.observed_pursuers >= lay.n_pursuers - 1 \
            else config.observed_pursuers
        """Other-pursuer slots when fewer than N - 1 (the nearest are seen), else None: all."""
        self.k_evaders = None if config.observed_evaders is None or config.observed_evaders >= lay.n_evaders \
            else config.observed_evaders
        """Evader slots when fewer than K (the nearest uncaptured are seen), else None: all."""
        if (config.capture_pursuers or 0) > lay.n_pursuers:
            raise ValueError(f"EnvConfig.capture_pursuers = {config.capture_pursuers} is more than the scene's "
                             f"{lay.n_pursuers} pursuers ({path}); lower it or add pursuers")
        self.count_ranges = {}
        """Per kind ('pursuers', 'obstacles', 'evaders'): the (lo, hi) counts an episode plays."""
        for kind, have, rng in (("pursuers", lay.n_pursuers, config.pursuer_counts),
                                ("obstacles", lay.n_obstacles, config.obstacle_counts),
                                ("evaders", lay.n_evaders, config.evader_counts)):
            lo, hi = rng or (have, have)
            if hi > have:
                raise ValueError(f"EnvConfig.{kind[:-1]}_counts = {rng} asks for up to {hi} {kind} but scene "
                                 f"{path} has {have}; build the scene with the family's largest counts")
            self.count_ranges[kind] = (lo, hi)
        self.is_family = any(r[0] != r[1] or r[1] != have for r, have in zip(
            self.count_ranges.values(), (lay.n_pursuers, lay.n_obstacles, lay.n_evaders), strict=True))
        """Whether episodes play part of the scene (a scene family)."""
        self.dt = config.control_dt
        self.n_substeps = _substeps(config.control_dt, lay.physics_dt, path)
        self.half = lay.arena_half
        n, k = self.n_agents, self.n_evaders
        self.radius = jnp.asarray(lay.body_radius)  # [N + K]
        self.obstacle_radius = jnp.asarray(lay.obstacle_radius)  # [M]
        self.max_speed = jnp.array([config.pursuer_max_speed] * n + [config.evader_max_speed] * k, jnp.float32)
        self.obs_layout = ObsLayout(n, self.k_obs, float(self.half), self.k_evaders or k, self.k_others)
        self.obs_size = self.obs_layout.obs_size
        self.state_size = 5 * (n + k) + 3 * self.n_obstacles + 1
        self._check_geometry()
        if self.physics_model.opt.disableflags & (mujoco.mjtDisableBit.mjDSBL_CONTACT
                                                  | mujoco.mjtDisableBit.mjDSBL_CONSTRAINT):
            raise SceneError(f"{path}: contacts or constraints are disabled in <option><flag>; obstacles, walls "
                             "and bodies block only through them")
        self.mjx_model = mjx.put_model(self.physics_model)
        self.constant_stages = config.mjx_substep == "auto" and constant_stages_blocker(self.physics_model) is None
        """Whether a substep skips the stages whose results cannot change (else `mjx.step`)."""
        self._mjx_data = self._stages_once() if self.constant_stages else mjx.make_data(self.mjx_model)
        # Per geom: the pursuer it belongs to (-1 for none) and whether it blocks (obstacle or wall).
        pursuer_of = np.full(self.mj_model.ngeom, -1, np.int32)
        pursuer_of[lay.body_geom[:n]] = np.arange(n)
        blocker = np.zeros(self.mj_model.ngeom, bool)
        blocker[np.concatenate([lay.obstacle_geom, lay.wall_geom])] = True
        self._geom_pursuer, self._geom_blocker = jnp.asarray(pursuer_of), jnp.asarray(blocker)
        if check_placement:
            self.check_placement()

    def __getstate__(self):
        """A copied or pickled env leaves its jitted functions behind, `traced_once`'s and the
        cached properties' (they are bound to this env and cannot be pickled), and makes its
        own on first use."""
        lazy = {name for cls in type(self).__mro__ for name, v in vars(cls).items()
                if isinstance(v, functools.cached_property)}
        return {k: v for k, v in self.__dict__.items() if not k.startswith(_JITTED) and k not in lazy}

    @property
    def capture_need(self) -> int:
        """Pursuers that must surround an evader to capture it when the whole scene plays:
        `capture_pursuers`, or ceil(N / K)."""
        return self._capture_need(self.n_agents, self.n_evaders)

    def _capture_need(self, n_on, k_on):
        if self.config.capture_pursuers:
            return jnp.minimum(self.config.capture_pursuers, n_on) if self.is_family else self.config.capture_pursuers
        return -(-n_on // jnp.maximum(k_on, 1)) if self.is_family else -(-n_on // k_on)

    def _stages_once(self) -> mjx.Data:
        """MJX data holding what the skipped stages compute, from C MuJoCo's forward pass at
        the reference pose (contacts off there: the substeps collide for themselves)."""
        quiet = copy.copy(self.physics_model)
        quiet.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
        data = mujoco.MjData(quiet)
        mujoco.mj_forward(quiet, data)
        return mjx.put_data(self.physics_model, data)

    def _substep(self, d: mjx.Data, m: mjx.Model | None = None) -> mjx.Data:
        """One physics step of model m (default: the scene's): `mjx.step`, or, where the
        constant stages hold, the stages of it that can change: kinematics, collision,
        constraints, actuation, acceleration, the constraint solver and the Euler update
        (tests/test_env.py: equal to `mjx.step`)."""
        m = self.mjx_model if m is None else m
        if not self.constant_stages:
            return mjx.step(m, d)
        d = collision_driver.collision(m, smooth.kinematics(m, d))
        d = constraint.make_constraint(m, d)
        d = forward.fwd_acceleration(m, forward.fwd_actuation(m, d))
        return forward.euler(m, solver.solve(m, d))

    # ------------------------------------------------------------------ validation
    def _check_geometry(self):
        cfg, lay = self.config, self.layout
        free = 2 * (self.half - cfg.spawn_margin - float(lay.body_radius.max()))
        if free <= 0:
            raise ValueError(
                f"{lay.path}: the arena (half side {self.half}) leaves no room to spawn bodies "
                f"with spawn_margin {cfg.spawn_margin}; enlarge geom 'arena' or lower the margin")
        # A disc-packing bound: beyond ~55% cover, random placement almost never succeeds.
        cover = sum(3.14159 * (r + cfg.obstacle_clearance / 2) ** 2 for r in lay.obstacle_radius)
        cover += (lay.n_pursuers + lay.n_evaders) * 3.14159 * (cfg.spawn_separation / 2) ** 2
        if cover > 0.55 * (2 * self.half) ** 2:
            raise ValueError(
                f"{lay.path}: {lay.n_obstacles} obstacles of radius up to {lay.obstacle_radius.max():.2f} "
                f"with clearance {cfg.obstacle_clearance} and {lay.n_pursuers + lay.n_evaders} spawn points cannot fit "
                f"in a {2 * self.half:g} x {2 * self.half:g} arena; use fewer or smaller obstacles, "
                "a smaller clearance or a larger arena")

    def check_placement(self, episodes: int = 256, max_fail: float = 0.01):
        """Sample episode starts and raise if too many could not place every item. The
        verdict depends on the geometry and the config alone, so an env built again for
        the same ones (a trainer, then evaluation) reuses it instead of compiling again."""
        lay = self.layout
        key = (self.config.replace(scene=None), float(self.half), tuple(np.asarray(lay.body_radius).tolist()),
               tuple(np.asarray(lay.obstacle_radius).tolist()), episodes)
        if key not in _PLACEMENT_FAILURE:
            keys = jax.random.split(jax.random.PRNGKey(12345), episodes)
            ok = jax.jit(jax.vmap(lambda k: self.reset(k).placement_ok))(keys)
            _PLACEMENT_FAILURE[key] = 1.0 - float(ok.mean())
        fail = _PLACEMENT_FAILURE[key]
        if fail > max_fail:
            raise ValueError(
                f"{self.layout.path}: in {fail:.0%} of {episodes} sampled episode starts the "
                f"{self.n_obstacles} obstacles and {self.n_agents + self.n_evaders} spawn points could not be "
                "placed without overlap; use fewer or smaller obstacles or smaller "
                "obstacle_clearance / spawn_separation")

    # ------------------------------------------------------------------ reset
    def _park(self) -> np.ndarray:
        """Where bodies [N + K] and obstacles [M] that sit out an episode wait: apart from
        one another, far outside the arena."""
        h, nb, m = self.half, self.n_agents + self.n_evaders, self.n_obstacles
        return np.concatenate([np.stack([3 * h + 0.3 * np.arange(nb), np.full(nb, 3 * h)], 1),
                               np.stack([3 * h + 0.3 * np.arange(m), np.full(m, -3 * h)], 1)]).astype(np.float32)

    def _counts(self, key: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Which bodies [N + K] and obstacles [M] an episode plays: the first n, k and m,
        drawn per episode from the config's ranges (all of them but in a scene family)."""
        n, k, m = self.n_agents, self.n_evaders, self.n_obstacles
        if not self.is_family:
            return jnp.ones(n + k, bool), jnp.ones(m, bool)
        draw = [jax.random.randint(kk, (), lo, hi + 1) for kk, (lo, hi) in zip(
            jax.random.split(key, 3), (self.count_ranges[c] for c in ("pursuers", "evaders", "obstacles")),
            strict=True)]
        return (jnp.concatenate([jnp.arange(n) < draw[0], jnp.arange(k) < draw[1]]), jnp.arange(m) < draw[2])

    def _place(self, key: jax.Array, on: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        """Spawn points [N + K, 2] and obstacles [M, 3] (x, y, footprint radius), placed one
        after another at the first of `placement_tries` uniform candidates that keeps every
        gap; items not `on` [N + K + M] are parked (radius 0) and ignored by the others."""
        cfg, lay = self.config, self.layout
        nb, m = lay.n_pursuers + lay.n_evaders, lay.n_obstacles
        total = nb + m
        k_pos = key
        obst_r = self.obstacle_radius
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
            lim = self.half - extent[idx]
            cand = jax.random.uniform(k, (cfg.placement_tries, 2), minval=-lim, maxval=lim)
            dist = jnp.linalg.norm(cand[:, None] - xy[None], axis=-1)  # [C, total]
            need = radius[idx] + radius + gap[idx]
            good = jnp.all((dist >= need[None]) | ~placed[None], axis=1)  # [C]
            choice = jnp.argmax(good)
            xy = xy.at[idx].set(cand[choice])
            return (xy, placed.at[idx].set(on[idx])), good[choice] | ~on[idx]

        keys = jax.random.split(k_pos, total)
        init = (jnp.zeros((total, 2)), jnp.zeros(total, bool))
        (xy, _), ok = jax.lax.scan(place_one, init, (jnp.arange(total), keys))
        if self.is_family:
            xy = jnp.where(on[:, None], xy, jnp.asarray(self._park()))
            obst_r = jnp.where(on[nb:], obst_r, 0.0)
        obstacles = jnp.concatenate([xy[nb:], obst_r[:, None]], axis=1)
        return xy[:nb], obstacles, jnp.all(ok)

    @traced_once
    def reset(self, key: jax.Array) -> EnvState:
        """A fresh episode. key: a PRNG key -> EnvState with done False and zero reward."""
        key, k_place, k_head = jax.random.split(key, 3)
        body_on, obstacle_on = self._counts(jax.random.fold_in(k_place, 1))
        pos, obstacles, ok = self._place(k_place, jnp.concatenate([body_on, obstacle_on]))
        vel = jnp.zeros_like(pos)
        t = jnp.zeros((), jnp.int32)
        zero_f, zero_i = jnp.zeros((), jnp.float32), jnp.zeros((), jnp.int32)
        no = jnp.zeros((), bool)
        captured = ~body_on[self.n_agents:]  # evaders that sit out count as captured
        info = StepInfo(zero_f, zero_f, zero_f, zero_f, no, no, zero_i, zero_i, zero_f, zero_i, zero_i, no)
        heading = jax.random.uniform(k_head, (self.n_evaders,), minval=-jnp.pi, maxval=jnp.pi)
        return EnvState(
            pos=pos.astype(jnp.float32),
            vel=vel.astype(jnp.float32),
            obstacles=obstacles.astype(jnp.float32),
            heading=heading,
            captured=captured,
            body_on=body_on,
            t=t,
            key=key,
            episode_return=zero_f,
            episode_collisions=zero_i,
            episode_near=jnp.zeros((), bool),
            placement_ok=ok,
            obs=self.observe(pos, vel, obstacles, captured, body_on),
            global_state=self.global_state(pos, vel, obstacles, t, captured, body_on),
            reward=zero_f,
            done=jnp.zeros((), bool),
            info=info,
        )

    def sample_starts(self, key: jax.Array, count: int) -> EnvState:
        """`count` fresh episode starts, stacked: EnvState [count] (a pool for `step`)."""
        return jax.vmap(self.reset)(jax.random.split(key, count))

    # ------------------------------------------------------------------ observation
    def observe(self, pos: jax.Array, vel: jax.Array, obstacles: jax.Array, captured: jax.Array,
                body_on: jax.Array | None = None) -> jax.Array:
        """Each pursuer's observation (paper §3.2 (2)), [N, obs_size] as `ObsLayout` lays
        it out: the other pursuers (or the nearest `observed_pursuers`), the nearest
        `observed_obstacles` obstacles within sensing range and the evaders not yet
        captured (captured [K] bool). In a scene family, pursuers not `body_on` [N + K]
        are zero rows, and their own observations are all zeros."""
        n = self.n_agents
        p, v = pos[:n], vel[:n]
        own = jnp.concatenate(
            [p, v, jnp.broadcast_to(self.radius[:n, None], (n, 1)), self.max_speed[:n, None]], axis=1)
        others_idx = jnp.array([[j for j in range(n) if j != i] for i in range(n)], jnp.int32).reshape(n, n - 1)
        if self.k_others is not None:  # the nearest, nearest first
            gap = jnp.linalg.norm(p[others_idx] - p[:, None], axis=-1)  # [N, N-1]
            if self.is_family:
                gap = jnp.where(body_on[others_idx], gap, jnp.inf)
            others_idx = jnp.take_along_axis(others_idx, jax.lax.top_k(-gap, self.k_others)[1], axis=1)
        rel_p = p[others_idx] - p[:, None]  # [N, n_others, 2]
        rel_v = v[others_idx] - v[:, None]
        others = jnp.concatenate([rel_p, rel_v, self.radius[others_idx][..., None]], axis=-1)  # [N, n_others, 5]
        if self.is_family:
            others = jnp.where(body_on[others_idx][..., None], others, 0.0)
        e = slice(n, None)
        evaders = jnp.concatenate(
            [pos[None, e] - p[:, None], vel[None, e] - v[:, None],
             jnp.broadcast_to(self.radius[None, e, None], (n, self.n_evaders, 1))], axis=-1)  # [N, K, 5]
        evaders = jnp.where(captured[None, :, None], 0.0, evaders)
        if self.k_evaders is not None:  # the nearest free ones, nearest first (zero rows if fewer)
            gap = jnp.where(captured[None], jnp.inf, jnp.linalg.norm(evaders[..., :2], axis=-1))  # [N, K]
            pick = jax.lax.top_k(-gap, self.k_evaders)[1]
            evaders = jnp.take_along_axis(evaders, pick[..., None], axis=1)
        seen = jnp.zeros((n, 0, ObsLayout.OBSTACLE), jnp.float32)
        if self.k_obs:
            rel_o = obstacles[None, :, :2] - p[:, None]  # [N, M, 2]
            surface = jnp.linalg.norm(rel_o, axis=-1) - obstacles[None, :, 2]  # [N, M]
            feat = jnp.concatenate(
                [rel_o, jnp.broadcast_to(obstacles[None, :, 2:], (n, self.n_obstacles, 1)),
                 surface[..., None]], axis=-1)  # [N, M, 4]
            feat = _sort_rows(surface, feat)[:, :self.k_obs]  # nearest first, [N, K, 4]
            seen = feat[..., :3] * (feat[..., 3:] <= self.config.sensing_range)
        obs = self.obs_layout.join(own, others, seen, evaders).astype(jnp.float32)
        return jnp.where(body_on[:n, None], obs, 0.0) if self.is_family else obs

    def global_state(self, pos, vel, obstacles, t, captured, body_on: jax.Array | None = None) -> jax.Array:
        """The centralised critic's input [state_size]: all positions, velocities and
        radii (bodies in order; a captured evader's radius, and in a scene family a
        sitting-out pursuer's, reads 0), obstacles (x, y, r), and the episode's time fraction."""
        radius = self.radius.at[self.n_agents:].multiply(~captured)
        if self.is_family:
            radius = radius.at[:self.n_agents].multiply(body_on[:self.n_agents])
        return jnp.concatenate([
            pos.ravel(), vel.ravel(), radius, obstacles.ravel(),
            (t / self.config.max_steps)[None],
        ]).astype(jnp.float32)

    # ------------------------------------------------------------------ dynamics
    def _data(self, pos: jax.Array, vel: jax.Array, obstacles: jax.Array) -> mjx.Data:
        """MJX data holding bodies at pos, vel [N + K, 2] and obstacles [M, 3]."""
        lay, d = self.layout, self._mjx_data
        return d.replace(
            qpos=d.qpos.at[lay.qpos_adr].set(pos),
            qvel=d.qvel.at[lay.qvel_adr].set(vel),
            mocap_pos=d.mocap_pos.at[lay.obstacle_mocap, :2].set(obstacles[:, :2]),
        )

    def _model(self, body_on: jax.Array | None, obstacles: jax.Array) -> mjx.Model:
        """The MJX model one env steps: the scene's, where in a scene family the geoms of
        the bodies not `body_on` [N + K] and of the absent obstacles (radius 0) never touch."""
        if not self.is_family or body_on is None:
            return self.mjx_model
        lay, margin = self.layout, self.mjx_model.geom_margin
        margin = margin.at[lay.body_geom].set(jnp.where(body_on, margin[lay.body_geom], _OFF_MARGIN))
        margin = margin.at[lay.obstacle_geom].set(
            jnp.where(obstacles[:, 2] > 0, margin[lay.obstacle_geom], _OFF_MARGIN))
        return self.mjx_model.replace(geom_margin=margin)

    def move(self, pos, vel, accel, obstacles, max_speed=None, body_on=None):
        """One control step of the bodies under commanded accelerations, all [N + K, 2],
        among obstacles [M, 3]: `n_substeps` MJX steps with contacts, the speed capped in
        each at max_speed [N + K] (default: each body's own; 0 holds a body still). In a
        scene family, bodies not `body_on` [N + K] touch nothing. -> (pos, vel)."""
        lay = self.layout
        cap = self.max_speed if max_speed is None else max_speed
        if self.config.physics == "pass_through":
            return self._pass_through(pos, vel, accel, cap, body_on)
        h = lay.physics_dt
        per_accel = jnp.asarray(lay.ctrl_per_accel)
        m = self._model(body_on, obstacles)

        def substep(d, _):
            v = d.qvel[lay.qvel_adr]
            a = (_cap_norm(v + accel * h, cap) - v) / h
            d = d.replace(ctrl=d.ctrl.at[lay.ctrl_adr].set(a * per_accel))
            return self._substep(d, m), None

        d, _ = jax.lax.scan(substep, self._data(pos, vel, obstacles), None, length=self.n_substeps)
        return d.qpos[lay.qpos_adr], d.qvel[lay.qvel_adr]

    def _pass_through(self, pos, vel, accel, cap, body_on=None):
        """The reference without contacts: closed-form point-mass kinematics over the
        control period, speed capped, walls clamping (bodies that sit out stay parked);
        bodies pass through obstacles."""
        before = pos
        accel = (_cap_norm(vel + accel * self.dt, cap) - vel) / self.dt
        pos, vel = pos + vel * self.dt + 0.5 * accel * self.dt**2, vel + accel * self.dt
        lim = self.half - self.radius[:, None]
        hit_low, hit_high = pos <= -lim, pos >= lim
        pos = jnp.clip(pos, -lim, lim)
        vel = jnp.where((hit_low & (vel < 0)) | (hit_high & (vel > 0)), 0.0, vel)
        if self.is_family and body_on is not None:
            pos = jnp.where(body_on[:, None], pos, before)
        return pos, vel

    def contacts(self, pos: jax.Array, obstacles: jax.Array, body_on: jax.Array | None = None):
        """MuJoCo's contact candidates for bodies at pos [N + K, 2] among obstacles [M, 3]:
        (geom [C, 2] int, dist [C] surface to surface, includemargin [C]), one per candidate
        pair, in the order MJX's collision driver makes them."""
        m = self._model(body_on, obstacles)
        d = self._data(pos, jnp.zeros_like(pos), obstacles)
        d = mjx.collision(m, mjx.kinematics(m, d))
        c = d._impl.contact
        return c.geom, c.dist, c.includemargin

    # ------------------------------------------------------------------ rules
    def targets(self, pos: jax.Array, captured: jax.Array) -> jax.Array:
        """Each pursuer's target [N, 2]: the nearest evader not yet captured (any evader
        once all are)."""
        n = self.n_agents
        gap = jnp.linalg.norm(pos[:n, None] - pos[None, n:], axis=-1)  # [N, K]
        gap = jnp.where(captured[None] & ~jnp.all(captured), jnp.inf, gap)
        return pos[n:][jnp.argmin(gap, axis=1)]

    @traced_once
    def expert_action(self, state: EnvState) -> jax.Array:
        """The APF expert's action for each pursuer: attraction to its target (`targets`).
        -> [N] int32."""
        cfg, n = self.config, self.n_agents
        force = apf.expert_force(
            state.pos[:n], state.vel[:n], self.targets(state.pos, state.captured), state.obstacles,
            k_att=cfg.k_att, k_rep=cfg.k_rep, d0=cfg.d0, k_damp=cfg.k_damp,
            agent_range=cfg.agent_repulsion_range, half=self.half if cfg.apf_walls else None)
        return apf.force_to_action(force, cfg.apf_static_force)

    def evader_accel(self, state: EnvState, heading: jax.Array) -> jax.Array:
        """Each evader's acceleration [K, 2] for its wandering heading [K]: its own flee
        force plus wandering, capped."""
        cfg, n = self.config, self.n_agents
        force = jax.vmap(lambda e: apf.evader_force(
            e, state.pos[:n], state.obstacles, half=self.half,
            flee_gain=cfg.flee_gain, flee_range=cfg.flee_range, k_rep=cfg.k_rep, d0=cfg.d0))(state.pos[n:])
        wander = cfg.wander_accel * cfg.evader_max_accel * jnp.stack([jnp.cos(heading), jnp.sin(heading)], -1)
        return _cap_norm(force + wander, jnp.full(heading.shape, cfg.evader_max_accel))

    def captures(self, pos: jax.Array, obstacles: jax.Array,
                 body_on: jax.Array | None = None) -> tuple[jax.Array, jax.Array]:
        """Per evader [K] bool: (surrounded by at least `capture_need` pursuers within
        d_c, that many within d_c at all). In a scene family the need is that of the
        pursuers and evaders the episode plays (`body_on` [N + K])."""
        cfg, n = self.config, self.n_agents
        need = self.capture_need
        if self.is_family and body_on is not None:  # the parked bodies are far from every evader
            need = self._capture_need(body_on[:n].sum(), body_on[n:].sum())
        near = jnp.sum(jnp.linalg.norm(pos[None, :n] - pos[n:, None], axis=-1) < cfg.capture_radius, 1)
        caught = jax.vmap(lambda e: surrounded(e, pos[:n], obstacles, self.half, cfg.capture_radius,
                                               need))(pos[n:])
        return caught, near >= need

    def collisions(self, pos: jax.Array, obstacles: jax.Array, body_on: jax.Array | None = None) -> jax.Array:
        """Which pursuers collide [N] bool: touching an obstacle, a wall or another pursuer
        by MuJoCo's contacts (`contacts`), or closer than d_s to a blocker's surface, or
        closer than 2 d_s to another pursuer (centre to centre). Pursuers that sit out an
        episode of a scene family never do."""
        geom, dist, margin = self.contacts(pos, obstacles, body_on)
        hit = self.collisions_from_contacts(pos, geom, dist, margin)
        return hit & body_on[:self.n_agents] if self.is_family and body_on is not None else hit

    def collisions_from_contacts(self, pos, geom, dist, margin) -> jax.Array:
        """`collisions` given the contact candidates: a contact counts when it is active
        (dist below its margin) or, against a blocker, when the pursuer's centre is within
        d_s of the surface."""
        ds, n = self.config.safety_radius, self.n_agents
        p = pos[:n]
        pair = jnp.linalg.norm(p[:, None] - p[None], axis=-1) < 2 * ds
        pair = jnp.any(pair & ~jnp.eye(n, dtype=bool), axis=1)
        ids = self._geom_pursuer[geom]  # [C, 2], -1 where the geom is no pursuer's
        who = jnp.max(ids, axis=1)
        blocks = jnp.any(self._geom_blocker[geom], axis=1) & (who >= 0)
        reach = jnp.where(blocks, jnp.maximum(margin, ds - self.radius[jnp.maximum(who, 0)]), margin)
        hit = (blocks | (jnp.min(ids, axis=1) >= 0)) & (dist < reach)  # [C]
        slots = jnp.where(ids >= 0, ids, n)  # a pursuer-pursuer contact marks both
        touching = jnp.zeros(n + 1, bool).at[slots[:, 0]].max(hit).at[slots[:, 1]].max(hit)[:n]
        return pair | touching

    # ------------------------------------------------------------------ step
    @traced_once
    def step(self, state: EnvState, actions: jax.Array) -> EnvState:
        """One control step for pursuer actions [N] int32, without reset: the returned
        state is the one the step reached, with its reward, `done` and, in `info`, the
        episode's totals so far (the finished episode's where done). `autoreset` wraps
        it for training."""
        cfg, n = self.config, self.n_agents
        key, k_turn, _ = jax.random.split(state.key, 3)  # the third: `autoreset`'s
        heading = state.heading + cfg.wander_turn * jax.random.normal(k_turn, state.heading.shape)
        a_p = apf.ACTION_DIRECTIONS[actions] * cfg.pursuer_max_accel  # [N, 2]
        accel = jnp.concatenate([a_p, self.evader_accel(state, heading)], axis=0)
        free = ~state.captured  # [K]: the evaders still fleeing; a captured one is held still
        moving = free if not self.is_family else jnp.concatenate([state.body_on[:n], free])
        cap = self.max_speed.at[-moving.shape[0]:].multiply(moving)
        still = state.vel.at[-moving.shape[0]:].multiply(moving[:, None])
        pos, vel = self.move(state.pos, still, accel, state.obstacles, cap, state.body_on)
        t = state.t + 1
        on = state.body_on[:n]  # the pursuers this episode plays

        # Tracking: each pursuer's distance to its nearest free evader, before and after.
        def nearest(p):
            gap = jnp.linalg.norm(p[:n, None] - p[None, n:], axis=-1)  # [N, K]
            return jnp.min(jnp.where(free[None], gap, jnp.inf), axis=1)

        caught, near_each = self.captures(pos, state.obstacles, state.body_on)
        newly = free & caught
        captured = state.captured | newly
        success = jnp.all(captured)
        near = jnp.all(near_each | state.captured)
        colliding = self.collisions(pos, state.obstacles, state.body_on)
        n_coll = colliding.sum().astype(jnp.int32)
        closer = nearest(state.pos) - nearest(pos)
        r_track = cfg.w_track * jnp.sum(jnp.where(on, closer, 0.0) if self.is_family else closer)
        r_collide = -cfg.w_collide * n_coll.astype(jnp.float32)
        n_on = on.sum() if self.is_family else n
        r_step = -cfg.w_step * n_on * t.astype(jnp.float32) / cfg.max_steps
        r_success = cfg.r_success * newly.sum().astype(jnp.float32)
        reward = (r_track + r_collide + r_step + r_success).astype(jnp.float32)
        done = success | (t >= cfg.max_steps)
        if cfg.collision_terminal:
            done = done | (n_coll > 0)
        info = StepInfo(
            reward_track=r_track.astype(jnp.float32),
            reward_collide=r_collide,
            reward_step=r_step.astype(jnp.float32),
            reward_success=r_success.astype(jnp.float32),
            captured=success,
            near=near,
            evaders_captured=(captured & state.body_on[n:]).sum().astype(jnp.int32),
            collisions=n_coll,
            episode_return=state.episode_return + reward,
            episode_length=t,
            episode_collisions=state.episode_collisions + n_coll,
            episode_near=state.episode_near | near,
        )
        return EnvState(
            pos=pos, vel=vel, obstacles=state.obstacles, heading=heading, captured=captured,
            body_on=state.body_on, t=t, key=key,
            episode_return=info.episode_return, episode_collisions=info.episode_collisions,
            episode_near=info.episode_near, placement_ok=state.placement_ok,
            obs=self.observe(pos, vel, state.obstacles, captured, state.body_on),
            global_state=self.global_state(pos, vel, state.obstacles, t, captured, state.body_on),
            reward=reward, done=done, info=info)

    # ------------------------------------------------------------------ batched
    @functools.cached_property
    def batch_reset(self):
        """jit(vmap(reset)): keys [B] -> EnvState with a leading batch axis."""
        return jax.jit(jax.vmap(self.reset))

    @functools.cached_property
    def batch_step(self):
        """jit(vmap(autoreset(self))): (EnvState [B], actions [B, N]) -> EnvState [B]."""
        return jax.jit(jax.vmap(autoreset(self)))


def autoreset(env: PursuitEnv, starts: EnvState | None = None):
    """`env.step` with auto-reset: (state, actions) -> state. When the step ends the
    episode, the returned state is a fresh episode carrying the step's reward, done=True
    and the finished episode's totals in `info`.

    starts: None builds the fresh episode here (`env.reset`); a pool EnvState [P] from
    `sample_starts` (not batched with the env) gives it a uniformly chosen member instead,
    far cheaper under vmap (module docstring)."""

    def step(state: EnvState, actions: jax.Array) -> EnvState:
        stepped = env.step(state, actions)
        k_reset = jax.random.split(state.key, 3)[2]  # the key `step` leaves for the reset
        if starts is None:
            fresh = env.reset(k_reset)
        else:
            k_pick, k_fresh = jax.random.split(k_reset)
            pick = jax.random.randint(k_pick, (), 0, starts.t.shape[0])
            fresh = jax.tree.map(lambda x: x[pick], starts).replace(key=k_fresh)
        fresh = fresh.replace(reward=stepped.reward, done=stepped.done, info=stepped.info)
        return jax.tree.map(lambda a, b: jax.lax.select(stepped.done, a, b), fresh, stepped)

    return step
