"""The batched pursuit env: reset, step, observation, reward, capture and collisions.

One env's functions are pure JAX on `EnvState`; `jax.vmap` batches them and `jax.jit`
compiles them. Axis order: bodies are `[N + 1, ...]` (pursuers in order, then the evader),
agents (pursuers) `[N, ...]`; a batch adds a leading `[B, ...]`.

Physics: MJX steps the scene under the acceleration actuators (`physics="mjx"`): MJX's
actuation and acceleration stages give the accelerations (on the mass matrix, its
factorisation, bias forces and actuator moments, which for such a scene do not depend on
the state and are computed once) and the step is integrated in closed form, which is
RK4's result for them, unless `closed_form_blocker` finds something in the scene that can
make them depend on the state (then `mjx.step`; see `EnvConfig.mjx_integration`). Or the
same kinematics in plain JAX (`physics="jax"`, the reference). Speed caps act through
the control: the commanded acceleration is cut so the velocity at the end of the step is
within the body's max speed (the speed is then within it throughout the step, as velocity
is linear in time). Walls act after the physics step: a body's centre is clamped to the
arena shrunk by its radius and its velocity into the wall is zeroed (an inelastic wall).
Collisions are detected from positions (SPEC §1), never by MuJoCo contacts.

Auto-reset: under `vmap` every env computes the branch it does not take, so a fresh start
built inside `step` (a scan placing N + 1 + M items) would be paid by every env at every
step. `step` can instead take a pool of starts drawn once by `sample_starts` (the rollout
draws one per env per rollout): a finished env takes a uniformly chosen pool member with a
fresh PRNG key. Every episode still starts from the start distribution; episodes that share
a pool member within one rollout share their first state (not their evader's noise).
"""

from __future__ import annotations

import contextlib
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

from mjx_pursuit.env import apf
from mjx_pursuit.env.config import EnvConfig
from mjx_pursuit.scene.layout import SceneLayout, load_model, read_layout


@struct.dataclass
class StepInfo:
    """Per-step terms, all scalars. Episode totals include this step; they describe a
    finished episode where `EnvState.done` is true."""

    reward_track: jax.Array  # float32
    reward_collide: jax.Array  # float32
    reward_step: jax.Array  # float32
    reward_success: jax.Array  # float32
    captured: jax.Array  # bool
    collisions: jax.Array  # int32, pursuers in collision this step
    episode_return: jax.Array  # float32
    episode_length: jax.Array  # int32
    episode_collisions: jax.Array  # int32


@struct.dataclass
class EnvState:
    pos: jax.Array  # [N + 1, 2] float32
    vel: jax.Array  # [N + 1, 2] float32
    obstacles: jax.Array  # [M, 3] float32: x, y, radius
    heading: jax.Array  # [] float32, the evader's wandering direction (rad)
    t: jax.Array  # [] int32, steps taken in this episode
    key: jax.Array  # PRNG key
    episode_return: jax.Array  # [] float32, running
    episode_collisions: jax.Array  # [] int32, running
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


@dataclasses.dataclass(frozen=True)
class ObsLayout:
    """Where each entity sits in a pursuer's observation (`PursuitEnv.observe`), for the
    inverse-distance features of the per-agent networks (learning/features.py)."""

    n_agents: int
    k_obstacles: int
    arena_half: float

    @property
    def obs_size(self) -> int:
        return 6 + 5 * (self.n_agents - 1) + 3 * self.k_obstacles + 5

    @property
    def n_entities(self) -> int:
        return (self.n_agents - 1) + self.k_obstacles + 1 + 4


def closed_form_blocker(model: mujoco.MjModel) -> str | None:
    """Why `model`'s step may differ from the closed form, or None: with RK4 selected and
    nothing that can make the accelerations depend on position, velocity or time, one RK4
    step under a held control is exactly p + v dt + a dt^2 / 2, v + a dt, with `a` from a
    single forward pass. Checked: the integrator, joint types, springs, damping, fluid
    forces, gravity compensation, tendons, flexes, plugins, constraints and the actuators'
    gain, bias, dynamics and transmission."""
    checks = [
        (model.opt.integrator != mujoco.mjtIntegrator.mjINT_RK4, "the scene's integrator is not RK4"),
        (np.any(model.jnt_type != mujoco.mjtJoint.mjJNT_SLIDE), "a joint other than slide"),
        (any(np.any(getattr(model, f, 0)) for f in (
            "jnt_stiffness", "jnt_stiffnesspoly", "dof_damping", "dof_dampingpoly")), "joint springs or damping"),
        (any(np.any(getattr(model, f, 0)) for f in ("actuator_damping", "actuator_dampingpoly")),
         "actuator damping"),
        (model.opt.density > 0 or model.opt.viscosity > 0, "fluid forces (density or viscosity)"),
        (np.any(model.body_gravcomp), "gravity compensation"),
        (model.ntendon > 0 or model.nflex > 0 or model.nplugin > 0, "tendons, flexes or plugins"),
        (not model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONSTRAINT, "constraints are enabled"),
        (np.any(model.actuator_dyntype != mujoco.mjtDyn.mjDYN_NONE), "actuator dynamics"),
        (np.any(model.actuator_gaintype != mujoco.mjtGain.mjGAIN_FIXED), "a non-fixed actuator gain"),
        (np.any(model.actuator_biastype != mujoco.mjtBias.mjBIAS_NONE), "an actuator bias"),
        (np.any(model.actuator_trntype != mujoco.mjtTrn.mjTRN_JOINT), "a non-joint transmission"),
    ]
    return next((why for bad, why in checks if bad), None)


class PursuitEnv:
    """N pursuers, one evader, M cylinder obstacles; see the module docstring."""

    def __init__(self, config: EnvConfig = EnvConfig(), *, check_placement: bool = True):
        self.config = config
        self.mj_model, path = load_model(config.scene)
        self.layout: SceneLayout = read_layout(self.mj_model, path)
        lay = self.layout
        self.n_agents = lay.n_pursuers
        self.n_obstacles = lay.n_obstacles
        self.n_actions = apf.N_ACTIONS
        self.k_obs = lay.n_obstacles if config.observed_obstacles is None else min(
            config.observed_obstacles, lay.n_obstacles)
        self.dt = lay.dt
        self.half = lay.arena_half
        n = self.n_agents
        self.radius = jnp.asarray(lay.body_radius)  # [N + 1]
        self.max_speed = jnp.array([config.pursuer_max_speed] * n + [config.evader_max_speed], jnp.float32)
        self.obs_layout = ObsLayout(n, self.k_obs, float(self.half))
        self.obs_size = self.obs_layout.obs_size
        self.state_size = 5 * (n + 1) + 3 * self.n_obstacles + 1
        self._check_geometry()
        blocker = closed_form_blocker(self.mj_model)
        self.closed_form = config.physics == "mjx" and config.mjx_integration != "model" and blocker is None
        """Whether MJX's accelerations plus the closed-form update advance MJX steps (else `mjx.step`)."""
        self.constant_stages = self.closed_form and config.mjx_integration == "auto"
        """Whether the position and velocity stages' results are computed once, not every step."""
        if config.physics == "mjx":
            self.mjx_model = mjx.put_model(self.mj_model)
            self._mjx_data = self._stages_once() if self.constant_stages else mjx.make_data(self.mjx_model)
        if check_placement:
            self.check_placement()

    def _stages_once(self) -> mjx.Data:
        """MJX data holding the position and velocity stages' results. In a scene the blocker
        passes, slide joints move bodies without turning them, so what those stages compute
        (mass matrix and factorisation, bias and passive forces, actuator moments) is the same
        in every state: C MuJoCo computes it once, at the model's reference pose, and each step
        runs MJX's actuation and acceleration stages on it (tests/test_env.py: equal to
        `mjx.forward`)."""
        data = mujoco.MjData(self.mj_model)
        mujoco.mj_forward(self.mj_model, data)
        return mjx.put_data(self.mj_model, data)

    # ------------------------------------------------------------------ validation
    def _check_geometry(self):
        cfg, lay = self.config, self.layout
        free = 2 * (self.half - cfg.spawn_margin - float(lay.body_radius.max()))
        if free <= 0:
            raise ValueError(
                f"{lay.path}: the arena (half side {self.half}) leaves no room to spawn bodies "
                f"with spawn_margin {cfg.spawn_margin}; enlarge geom 'arena' or lower the margin")
        r_min = cfg.obstacle_min_radius
        too_small = [k for k, r in enumerate(lay.obstacle_max_radius) if r < r_min]
        if too_small:
            raise ValueError(
                f"{lay.path}: obstacle{too_small[0]} has radius {lay.obstacle_max_radius[too_small[0]]:.3f}, "
                f"below EnvConfig.obstacle_min_radius {r_min}; enlarge it or lower obstacle_min_radius")
        # A disc-packing bound: beyond ~55% cover, random placement almost never succeeds.
        cover = sum(3.14159 * (r + cfg.obstacle_clearance / 2) ** 2 for r in lay.obstacle_max_radius)
        cover += (lay.n_pursuers + 1) * 3.14159 * (cfg.spawn_separation / 2) ** 2
        if cover > 0.55 * (2 * self.half) ** 2:
            raise ValueError(
                f"{lay.path}: {lay.n_obstacles} obstacles of radius up to {lay.obstacle_max_radius.max():.2f} "
                f"with clearance {cfg.obstacle_clearance} and {lay.n_pursuers + 1} spawn points cannot fit "
                f"in a {2 * self.half:g} x {2 * self.half:g} arena; use fewer or smaller obstacles, "
                "a smaller clearance or a larger arena")

    def check_placement(self, episodes: int = 256, max_fail: float = 0.01):
        """Sample episode starts and raise if too many could not place every item."""
        keys = jax.random.split(jax.random.PRNGKey(12345), episodes)
        ok = jax.jit(jax.vmap(lambda k: self.reset(k).placement_ok))(keys)
        fail = 1.0 - float(ok.mean())
        if fail > max_fail:
            raise ValueError(
                f"{self.layout.path}: in {fail:.0%} of {episodes} sampled episode starts the "
                f"{self.n_obstacles} obstacles and {self.n_agents + 1} spawn points could not be "
                "placed without overlap; use fewer or smaller obstacles or smaller "
                "obstacle_clearance / spawn_separation")

    # ------------------------------------------------------------------ reset
    def _place(self, key: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        """Spawn points [N + 1, 2] and obstacles [M, 3], placed one after another at the
        first of `placement_tries` uniform candidates that keeps every gap."""
        cfg, lay = self.config, self.layout
        nb, m = lay.n_pursuers + 1, lay.n_obstacles
        total = nb + m
        k_rad, k_pos = jax.random.split(key)
        r_max = jnp.asarray(lay.obstacle_max_radius)
        obst_r = jax.random.uniform(k_rad, (m,), minval=cfg.obstacle_min_radius, maxval=r_max)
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
            return (xy, placed.at[idx].set(True)), good[choice]

        keys = jax.random.split(k_pos, total)
        init = (jnp.zeros((total, 2)), jnp.zeros(total, bool))
        (xy, _), ok = jax.lax.scan(place_one, init, (jnp.arange(total), keys))
        obstacles = jnp.concatenate([xy[nb:], obst_r[:, None]], axis=1)
        return xy[:nb], obstacles, jnp.all(ok)

    def reset(self, key: jax.Array) -> EnvState:
        """A fresh episode. key: a PRNG key -> EnvState with done False and zero reward."""
        key, k_place, k_head = jax.random.split(key, 3)
        pos, obstacles, ok = self._place(k_place)
        vel = jnp.zeros_like(pos)
        t = jnp.zeros((), jnp.int32)
        zero_f, zero_i = jnp.zeros((), jnp.float32), jnp.zeros((), jnp.int32)
        info = StepInfo(zero_f, zero_f, zero_f, zero_f, jnp.zeros((), bool), zero_i, zero_f, zero_i, zero_i)
        return EnvState(
            pos=pos.astype(jnp.float32),
            vel=vel.astype(jnp.float32),
            obstacles=obstacles.astype(jnp.float32),
            heading=jax.random.uniform(k_head, (), minval=-jnp.pi, maxval=jnp.pi),
            t=t,
            key=key,
            episode_return=zero_f,
            episode_collisions=zero_i,
            placement_ok=ok,
            obs=self.observe(pos, vel, obstacles),
            global_state=self.global_state(pos, vel, obstacles, t),
            reward=zero_f,
            done=jnp.zeros((), bool),
            info=info,
        )

    def sample_starts(self, key: jax.Array, count: int) -> EnvState:
        """`count` fresh episode starts, stacked: EnvState [count] (a pool for `step`)."""
        return jax.vmap(self.reset)(jax.random.split(key, count))

    # ------------------------------------------------------------------ observation
    def observe(self, pos: jax.Array, vel: jax.Array, obstacles: jax.Array) -> jax.Array:
        """Each pursuer's observation (paper §3.2 (2)). Returns [N, obs_size]:
        own pos, vel, radius, max speed (6); per other pursuer rel. pos, rel. vel,
        radius (5 each, in index order); the K nearest obstacles within sensing range,
        rel. pos and radius (3 each, nearest first, zero-padded); the evader's rel. pos,
        rel. vel and radius (5)."""
        n = self.n_agents
        p, v = pos[:n], vel[:n]
        own = jnp.concatenate(
            [p, v, jnp.broadcast_to(self.radius[:n, None], (n, 1)), self.max_speed[:n, None]], axis=1)
        others_idx = jnp.array([[j for j in range(n) if j != i] for i in range(n)], jnp.int32).reshape(n, n - 1)
        rel_p = p[others_idx] - p[:, None]  # [N, N-1, 2]
        rel_v = v[others_idx] - v[:, None]
        others = jnp.concatenate([rel_p, rel_v, self.radius[others_idx][..., None]], axis=-1).reshape(n, -1)
        evader = jnp.concatenate(
            [pos[n] - p, vel[n] - v, jnp.broadcast_to(self.radius[n], (n, 1))], axis=1)
        parts = [own, others]
        if self.k_obs:
            rel_o = obstacles[None, :, :2] - p[:, None]  # [N, M, 2]
            surface = jnp.linalg.norm(rel_o, axis=-1) - obstacles[None, :, 2]  # [N, M]
            feat = jnp.concatenate(
                [rel_o, jnp.broadcast_to(obstacles[None, :, 2:], (n, self.n_obstacles, 1)),
                 surface[..., None]], axis=-1)  # [N, M, 4]
            feat = _sort_rows(surface, feat)[:, :self.k_obs]  # nearest first, [N, K, 4]
            seen = feat[..., 3:] <= self.config.sensing_range
            parts.append((feat[..., :3] * seen).reshape(n, -1))
        parts.append(evader)
        return jnp.concatenate(parts, axis=1).astype(jnp.float32)

    def global_state(self, pos, vel, obstacles, t) -> jax.Array:
        """The centralised critic's input [state_size]: all positions, velocities and
        radii (bodies in order), obstacles (x, y, r), and the episode's time fraction."""
        return jnp.concatenate([
            pos.ravel(), vel.ravel(), self.radius, obstacles.ravel(),
            (t / self.config.max_steps)[None],
        ]).astype(jnp.float32)

    # ------------------------------------------------------------------ dynamics
    def _integrate(self, pos, vel, accel):
        """Advance all bodies one control period under constant acceleration [N+1, 2]."""
        if self.config.physics == "jax":
            return pos + vel * self.dt + 0.5 * accel * self.dt**2, vel + accel * self.dt
        lay = self.layout
        d = self._mjx_data
        qpos = d.qpos.at[lay.qpos_adr].set(pos)
        qvel = d.qvel.at[lay.qvel_adr].set(vel)
        ctrl = d.ctrl.at[lay.ctrl_adr].set(accel * jnp.asarray(lay.ctrl_per_accel))
        d = d.replace(qpos=qpos, qvel=qvel, ctrl=ctrl)
        if not self.closed_form:
            d = mjx.step(self.mjx_model, d)
            return d.qpos[lay.qpos_adr], d.qvel[lay.qvel_adr]
        # Accelerations from MJX, held over the step (exact; see EnvConfig).
        if self.constant_stages:
            d = mjx.fwd_acceleration(self.mjx_model, mjx.fwd_actuation(self.mjx_model, d))
            qacc = d.qacc_smooth[lay.qvel_adr]  # = qacc: the blocker rules constraints out
        else:
            qacc = mjx.forward(self.mjx_model, d).qacc[lay.qvel_adr]
        return pos + vel * self.dt + 0.5 * qacc * self.dt**2, vel + qacc * self.dt

    def move(self, pos, vel, accel):
        """Speed-capped physics step plus the walls. All [N + 1, 2]."""
        accel = (_cap_norm(vel + accel * self.dt, self.max_speed) - vel) / self.dt
        pos, vel = self._integrate(pos, vel, accel)
        lim = self.half - self.radius[:, None]
        hit_low, hit_high = pos <= -lim, pos >= lim
        pos = jnp.clip(pos, -lim, lim)
        vel = jnp.where((hit_low & (vel < 0)) | (hit_high & (vel > 0)), 0.0, vel)
        return pos, vel

    # ------------------------------------------------------------------ rules
    def expert_action(self, state: EnvState) -> jax.Array:
        """The APF expert's action for each pursuer. -> [N] int32."""
        cfg, n = self.config, self.n_agents
        force = apf.expert_force(
            state.pos[:n], state.vel[:n], state.pos[n], state.obstacles,
            k_att=cfg.k_att, k_rep=cfg.k_rep, d0=cfg.d0, k_damp=cfg.k_damp,
            agent_range=cfg.agent_repulsion_range, half=self.half if cfg.apf_walls else None)
        return apf.force_to_action(force, cfg.apf_static_force)

    def evader_accel(self, state: EnvState, heading: jax.Array) -> jax.Array:
        """The evader's acceleration [2]: flee force plus wandering, capped."""
        cfg, n = self.config, self.n_agents
        force = apf.evader_force(
            state.pos[n], state.pos[:n], state.obstacles, half=self.half,
            flee_gain=cfg.flee_gain, flee_range=cfg.flee_range, k_rep=cfg.k_rep, d0=cfg.d0)
        wander = cfg.wander_accel * cfg.evader_max_accel * jnp.stack([jnp.cos(heading), jnp.sin(heading)])
        return _cap_norm(force + wander, jnp.asarray(cfg.evader_max_accel))

    def collisions(self, pos: jax.Array, obstacles: jax.Array) -> jax.Array:
        """Which pursuers collide [N] bool: with another pursuer (centres closer than
        2 d_s), an obstacle's surface (closer than d_s) or a wall (at d_s or closer)."""
        ds, n = self.config.safety_radius, self.n_agents
        p = pos[:n]
        pair = jnp.linalg.norm(p[:, None] - p[None], axis=-1) < 2 * ds
        pair = jnp.any(pair & ~jnp.eye(n, dtype=bool), axis=1)
        surface = jnp.linalg.norm(p[:, None] - obstacles[None, :, :2], axis=-1) - obstacles[None, :, 2]
        obst = jnp.any(surface < ds, axis=1)
        wall = jnp.min(self.half - jnp.abs(p), axis=1) <= ds + 1e-6
        return pair | obst | wall

    # ------------------------------------------------------------------ step
    def step(self, state: EnvState, actions: jax.Array, auto_reset: bool = True,
             starts: EnvState | None = None) -> EnvState:
        """One control step for pursuer actions [N] int32, with auto-reset: when the step
        ends the episode, the returned state is a fresh episode carrying this step's
        reward, done=True and the finished episode's totals in `info`.

        starts: None builds the fresh episode here (`reset`); a pool EnvState [P] from
        `sample_starts` (not batched with the env) gives it a uniformly chosen member
        instead, far cheaper under vmap (module docstring). `auto_reset=False` returns
        the stepped state even when done (benchmarks use it to price the reset)."""
        cfg, n = self.config, self.n_agents
        key, k_turn, k_reset = jax.random.split(state.key, 3)
        heading = state.heading + cfg.wander_turn * jax.random.normal(k_turn, ())
        a_p = apf.ACTION_DIRECTIONS[actions] * cfg.pursuer_max_accel  # [N, 2]
        accel = jnp.concatenate([a_p, self.evader_accel(state, heading)[None]], axis=0)
        pos, vel = self.move(state.pos, state.vel, accel)
        t = state.t + 1

        d_prev = jnp.linalg.norm(state.pos[:n] - state.pos[n], axis=-1)
        d_new = jnp.linalg.norm(pos[:n] - pos[n], axis=-1)
        captured = jnp.all(d_new < cfg.capture_radius)
        colliding = self.collisions(pos, state.obstacles)
        n_coll = colliding.sum().astype(jnp.int32)
        r_track = cfg.w_track * jnp.sum(d_prev - d_new)
        r_collide = -cfg.w_collide * n_coll.astype(jnp.float32)
        r_step = -cfg.w_step * n * t.astype(jnp.float32) / cfg.max_steps
        r_success = jnp.where(captured, cfg.r_success, 0.0)
        reward = (r_track + r_collide + r_step + r_success).astype(jnp.float32)
        done = captured | (t >= cfg.max_steps)
        if cfg.collision_terminal:
            done = done | (n_coll > 0)
        info = StepInfo(
            reward_track=r_track.astype(jnp.float32),
            reward_collide=r_collide,
            reward_step=r_step.astype(jnp.float32),
            reward_success=r_success.astype(jnp.float32),
            captured=captured,
            collisions=n_coll,
            episode_return=state.episode_return + reward,
            episode_length=t,
            episode_collisions=state.episode_collisions + n_coll,
        )
        stepped = EnvState(
            pos=pos, vel=vel, obstacles=state.obstacles, heading=heading, t=t, key=key,
            episode_return=info.episode_return, episode_collisions=info.episode_collisions,
            placement_ok=state.placement_ok,
            obs=self.observe(pos, vel, state.obstacles),
            global_state=self.global_state(pos, vel, state.obstacles, t),
            reward=reward, done=done, info=info)
        if not auto_reset:
            return stepped
        if starts is None:
            fresh = self.reset(k_reset)
        else:
            k_pick, k_fresh = jax.random.split(k_reset)
            pick = jax.random.randint(k_pick, (), 0, starts.t.shape[0])
            fresh = jax.tree.map(lambda x: x[pick], starts).replace(key=k_fresh)
        fresh = fresh.replace(reward=reward, done=done, info=info)
        return jax.tree.map(lambda a, b: jax.lax.select(done, a, b), fresh, stepped)

    # ------------------------------------------------------------------ batched
    @functools.cached_property
    def batch_reset(self):
        """jit(vmap(reset)): keys [B] -> EnvState with a leading batch axis."""
        return jax.jit(jax.vmap(self.reset))

    @functools.cached_property
    def batch_step(self):
        """jit(vmap(step)): (EnvState [B], actions [B, N]) -> EnvState [B]."""
        return jax.jit(jax.vmap(self.step))


def make_mj_data(env: PursuitEnv, state: EnvState) -> mujoco.MjData:
    """An `MjData` (and obstacle geoms moved into `env.mj_model`) showing one unbatched
    state, for rendering or comparison with C MuJoCo."""
    import numpy as np

    lay = env.layout
    data = mujoco.MjData(env.mj_model)
    data.qpos[lay.qpos_adr] = np.asarray(state.pos)
    data.qvel[lay.qvel_adr] = np.asarray(state.vel)
    obst = np.asarray(state.obstacles)
    for k, g in enumerate(lay.obstacle_geom):
        env.mj_model.geom_pos[g, :2] = obst[k, :2]
        env.mj_model.geom_size[g, 0] = obst[k, 2]
    mujoco.mj_forward(env.mj_model, data)
    return data
