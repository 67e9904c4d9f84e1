"""The batched pursuit env: reset and step, composed of the scene's physics
(`env.physics`), its episode starts (`env/placement.py`), the rules (`env/rules.py`) and
what the pursuers and the critic see (`env/observation.py`).

One env's functions are pure JAX on `EnvState`; `jax.vmap` batches them and `jax.jit`
compiles them. Axis order: bodies are `[N + K, ...]` (pursuers in order, then the K
evaders), agents (pursuers) `[N, ...]`, evaders `[K, ...]`; a batch adds a leading `[B, ...]`.
With several evaders each flees by its own rule, is captured on its own and then stops;
the episode succeeds when every evader is captured (docs/task.md). A scene family plays
part of the scene each episode (`env/placement.py`); a fixed scene is the family of its
own counts, on the same code path.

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

import functools

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from mjx_pursuit.env import apf, rules
from mjx_pursuit.env.config import EnvConfig
from mjx_pursuit.env.observation import Observer, ObsLayout, StateLayout
from mjx_pursuit.env.physics import Physics, cap_norm
from mjx_pursuit.env.placement import Placement
from mjx_pursuit.scene.layout import SceneLayout, check_actuators, load_model, read_layout

_JITTED = "_jitted_"


def traced_once(method):
    """`method` jitted once per env. Every program that calls it (a training iteration, an evaluation,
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


class PursuitEnv:
    """N pursuers, K evaders (one by default), M obstacles that block; see the module docstring."""

    def __init__(self, config: EnvConfig = EnvConfig(), *, check_placement: bool = True):
        self.config = config
        self.mj_model, path = load_model(config.scene)
        """The scene as written, for rendering; `physics.model` is the one MJX steps."""
        self.layout: SceneLayout = read_layout(self.mj_model, path)
        lay = self.layout
        check_actuators(self.mj_model, lay, [config.pursuer_max_accel] * lay.n_pursuers
                        + [config.evader_max_accel] * lay.n_evaders)
        self.n_agents, self.n_evaders, self.n_obstacles = lay.n_pursuers, lay.n_evaders, lay.n_obstacles
        self.n_actions = apf.N_ACTIONS
        if (config.capture_pursuers or 0) > lay.n_pursuers:
            raise ValueError(f"EnvConfig.capture_pursuers = {config.capture_pursuers} is more than the scene's "
                             f"{lay.n_pursuers} pursuers ({path}); lower it or add pursuers")
        self.placement = Placement(config, lay)
        self.physics = Physics(self.mj_model, lay, config)
        self.dt, self.half = config.control_dt, lay.arena_half
        self.radius, self.max_speed = self.physics.radius, self.physics.max_speed  # [N + K]
        k_others = None if config.observed_pursuers is None or config.observed_pursuers >= lay.n_pursuers - 1 \
            else config.observed_pursuers
        k_evaders = config.observed_evaders if config.observed_evaders is not None \
            and config.observed_evaders < lay.n_evaders else lay.n_evaders
        k_obs = lay.n_obstacles if config.observed_obstacles is None else min(config.observed_obstacles,
                                                                              lay.n_obstacles)
        self.observer = Observer(
            ObsLayout(self.n_agents, k_obs, float(self.half), k_evaders, k_others),
            StateLayout(self.n_agents, self.n_evaders, self.n_obstacles), self.radius, self.max_speed,
            config.sensing_range, config.max_steps, k_others is not None, k_evaders < lay.n_evaders)
        self.obs_layout, self.state_layout = self.observer.obs, self.observer.state
        self.obs_size, self.state_size = self.obs_layout.obs_size, self.state_layout.size
        # Per geom: the pursuer it belongs to (-1 for none) and whether it blocks (obstacle or wall).
        pursuer_of = np.full(self.mj_model.ngeom, -1, np.int32)
        pursuer_of[lay.body_geom[:self.n_agents]] = np.arange(self.n_agents)
        blocker = np.zeros(self.mj_model.ngeom, bool)
        blocker[np.concatenate([lay.obstacle_geom, lay.wall_geom])] = True
        self._geom_pursuer, self._geom_blocker = jnp.asarray(pursuer_of), jnp.asarray(blocker)
        self._all_on = jnp.ones(self.n_agents + self.n_evaders, bool)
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
    def is_family(self) -> bool:
        """Whether some episodes play part of the scene (a scene family)."""
        return self.placement.plays_part

    @property
    def capture_need(self) -> int:
        """Pursuers that must surround an evader to capture it when the whole scene plays."""
        return int(rules.capture_need(self.config.capture_pursuers, self.n_agents, self.n_evaders))

    def check_placement(self, episodes: int = 256, max_fail: float = 0.01):
        """Raise if more than `max_fail` of `episodes` sampled starts cannot place every item."""
        self.placement.check(lambda k: self.reset(k).placement_ok, episodes, max_fail)

    def _on(self, body_on: jax.Array | None) -> jax.Array:
        return self._all_on if body_on is None else body_on

    # ------------------------------------------------------------------ what is seen
    def observe(self, pos, vel, obstacles, captured, body_on=None) -> jax.Array:
        """Each pursuer's observation [N, obs_size] (`Observer.observe`; body_on
        [N + K] defaults to all playing)."""
        return self.observer.observe(pos, vel, obstacles, captured, self._on(body_on))

    def global_state(self, pos, vel, obstacles, t, captured, body_on=None) -> jax.Array:
        """The critic's input [state_size] (`Observer.global_state`)."""
        return self.observer.global_state(pos, vel, obstacles, t, captured, self._on(body_on))

    # ------------------------------------------------------------------ rules
    def targets(self, pos: jax.Array, captured: jax.Array) -> jax.Array:
        """Each pursuer's target [N, 2]: the nearest evader not yet captured."""
        return rules.targets(pos, captured, self.n_agents)

    def captures(self, pos, obstacles, body_on=None) -> tuple[jax.Array, jax.Array]:
        """Per evader [K] bool: (surrounded, enough pursuers within d_c) (`rules.captures`)."""
        return rules.captures(pos, obstacles, self._on(body_on), self.config, self.n_agents, self.half)

    def collisions(self, pos, obstacles, body_on=None) -> jax.Array:
        """Which pursuers collide [N] bool (`rules.collisions` on MuJoCo's contacts)."""
        on = self._on(body_on)
        return rules.collisions(pos, self.radius, self.physics.contacts(pos, obstacles, on), self._geom_pursuer,
                                self._geom_blocker, self.config.safety_radius, on, self.n_agents)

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

    @traced_once
    def slot_expert_action(self, state: EnvState) -> jax.Array:
        """The improved APF expert's action for each pursuer (`apf.slot_expert_force`): each
        goes to its own slot about its target, sliding round obstacles. Pursuers that sit
        out an episode get a target of their own, so they take no slot. -> [N] int32."""
        n = self.n_agents
        target = self.targets(state.pos, state.captured)
        on = state.body_on[:n, None]
        target = jnp.where(on, target, state.pos[:n] + 1.0)
        # The target's velocity: each pursuer's nearest uncaptured evader, as `targets` picks it.
        nearest = jnp.argmin(jnp.linalg.norm(target[:, None] - state.pos[None, n:], axis=-1), axis=1)
        target_vel = jnp.where(on, state.vel[n:][nearest], 0.0)
        force = apf.slot_expert_force(state.pos[:n], state.vel[:n], target, target_vel, state.obstacles,
                                      half=self.half)
        return apf.force_to_action(force, self.config.apf_static_force)

    def evader_accel(self, state: EnvState, heading: jax.Array) -> jax.Array:
        """Each evader's acceleration [K, 2] for its wandering heading [K]: its own flee
        force plus wandering, capped."""
        cfg, n = self.config, self.n_agents
        force = jax.vmap(lambda e: apf.evader_force(
            e, state.pos[:n], state.obstacles, half=self.half,
            flee_gain=cfg.flee_gain, flee_range=cfg.flee_range, k_rep=cfg.k_rep, d0=cfg.d0))(state.pos[n:])
        wander = cfg.wander_accel * cfg.evader_max_accel * jnp.stack([jnp.cos(heading), jnp.sin(heading)], -1)
        return cap_norm(force + wander, jnp.full(heading.shape, cfg.evader_max_accel))

    # ------------------------------------------------------------------ reset and step
    @traced_once
    def reset(self, key: jax.Array) -> EnvState:
        """A fresh episode. key: a PRNG key -> EnvState with done False and zero reward."""
        key, k_place, k_head = jax.random.split(key, 3)
        body_on, obstacle_on = self.placement.counts(jax.random.fold_in(k_place, 1))
        pos, obstacles, ok = self.placement.place(k_place, jnp.concatenate([body_on, obstacle_on]))
        pos, obstacles = pos.astype(jnp.float32), obstacles.astype(jnp.float32)
        vel = jnp.zeros_like(pos)
        t = jnp.zeros((), jnp.int32)
        zero_f, zero_i = jnp.zeros((), jnp.float32), jnp.zeros((), jnp.int32)
        no = jnp.zeros((), bool)
        captured = ~body_on[self.n_agents:]  # evaders that sit out count as captured
        info = StepInfo(zero_f, zero_f, zero_f, zero_f, no, no, zero_i, zero_i, zero_f, zero_i, zero_i, no)
        heading = jax.random.uniform(k_head, (self.n_evaders,), minval=-jnp.pi, maxval=jnp.pi)
        return EnvState(
            pos=pos, vel=vel, obstacles=obstacles, heading=heading, captured=captured, body_on=body_on, t=t,
            key=key, episode_return=zero_f, episode_collisions=zero_i, episode_near=no, placement_ok=ok,
            obs=self.observe(pos, vel, obstacles, captured, body_on),
            global_state=self.global_state(pos, vel, obstacles, t, captured, body_on),
            reward=zero_f, done=no, info=info)

    def sample_starts(self, key: jax.Array, count: int) -> EnvState:
        """`count` fresh episode starts, stacked: EnvState [count] (a pool for `autoreset`)."""
        return jax.vmap(self.reset)(jax.random.split(key, count))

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
        moving = jnp.concatenate([state.body_on[:n], free])  # bodies that sit out stay parked
        cap = self.max_speed * moving
        pos, vel = self.physics.move(state.pos, state.vel * moving[:, None], accel, state.obstacles, cap,
                                     state.body_on)
        t = state.t + 1
        caught, near_each = self.captures(pos, state.obstacles, state.body_on)
        newly = free & caught
        captured = state.captured | newly
        success = jnp.all(captured)
        near = jnp.all(near_each | state.captured)
        n_coll = self.collisions(pos, state.obstacles, state.body_on).sum().astype(jnp.int32)
        closer = rules.nearest_free(state.pos, free, n) - rules.nearest_free(pos, free, n)
        r = rules.team_reward(cfg, closer, state.body_on[:n], n_coll, t, newly)
        reward = r.total
        done = success | (t >= cfg.max_steps)
        if cfg.collision_terminal:
            done = done | (n_coll > 0)
        info = StepInfo(
            reward_track=r.track, reward_collide=r.collide, reward_step=r.step, reward_success=r.success,
            captured=success, near=near,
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
