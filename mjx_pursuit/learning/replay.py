"""The replay buffer, and the off-policy loop on it that QMIX and MADDPG share.

The buffer lives on the device: a `flax.struct` dataclass of arrays preallocated at
[capacity, ...], written as a ring. `insert` and `sample` are pure and jit-able, so
collection, insertion and the gradient steps compile into one program.

The loop (`make_train_epoch`) is the off-policy counterpart of MAPPO's epoch: collect with
the one `rollout`, insert, take gradient steps on uniform samples, scanned. An algorithm
supplies its config (an `OffPolicyConfig`), a behaviour policy and one gradient step.

Written here rather than taken from flashbax: flashbax 0.1.3 (the newest) depends on
chex and tensorstore, neither in this project, and its flat buffer is this ring plus
sequence handling that feed-forward agents do not need.

Axis order: a stored transition is one env step of one env, `[..., N, ...]` for agents.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from mjx_pursuit.env.pursuit import EnvState, PursuitEnv
from mjx_pursuit.learning import checks
from mjx_pursuit.learning.rollout import ActFn, Transition, episode_summary, rollout


@dataclasses.dataclass(frozen=True)
class OffPolicyConfig:
    """The collection, replay and loop fields every off-policy algorithm here has; QMIX's
    and MADDPG's configs extend it."""

    num_envs: int = 64
    """Envs stepped in parallel (B)."""
    rollout_steps: int = 10
    """Steps per env collected per update (T); B * T transitions enter the buffer."""
    buffer_capacity: int = 100_000
    """Transitions kept in the replay buffer (oldest overwritten)."""
    batch_size: int = 256
    """Transitions per gradient step."""
    updates_per_rollout: int = 4
    """Gradient steps after each collection."""
    learning_starts: int = 2_000
    """No gradient step until the buffer holds this many transitions."""
    gamma: float = 0.95
    """Discount (paper Table 1)."""
    max_grad_norm: float = 10.0
    """Gradients are clipped to this global norm (per optimiser)."""
    hidden: Sequence[int] = (100, 100, 100)
    """Hidden layers of every network but QMIX's mixer (paper Table 1)."""
    obs_features: bool = True
    """Per-agent networks also see the observation's inverse-distance features."""
    updates_per_epoch: int = 10
    """Collection+gradient iterations compiled into one scanned call between logs."""

    def __post_init__(self):
        checks.require_int(self, ["num_envs", "rollout_steps", "buffer_capacity", "batch_size",
                                  "updates_per_rollout", "updates_per_epoch"])
        checks.require_int(self, ["learning_starts"], low=0)
        checks.require_in(self, "gamma", 0.0, 1.0)
        checks.require_positive(self, ["max_grad_norm"])
        checks.require_widths(self, "hidden")
        if self.env_steps_per_update > self.buffer_capacity:
            raise ValueError(f"{type(self).__name__}.buffer_capacity = {self.buffer_capacity} must hold one "
                             f"collection (num_envs * rollout_steps = {self.env_steps_per_update})")
        object.__setattr__(self, "hidden", tuple(self.hidden))

    @property
    def env_steps_per_update(self) -> int:
        return self.num_envs * self.rollout_steps


class Sample(NamedTuple):
    """Transitions, any leading shape [...]."""

    obs: jax.Array  # [..., N, O]
    global_state: jax.Array  # [..., S]
    action: jax.Array  # [..., N] int32
    reward: jax.Array  # [...] team reward
    done: jax.Array  # [...] bool, the step ended its episode (nothing is bootstrapped across it)
    next_obs: jax.Array  # [..., N, O] (a fresh episode's where done: masked out by done)
    next_global_state: jax.Array  # [..., S]


@struct.dataclass
class ReplayBuffer:
    data: Sample  # every leaf [capacity, ...]
    pointer: jax.Array  # [] int32, the slot the next transition is written to
    count: jax.Array  # [] int32, slots holding data (at most capacity)

    @property
    def capacity(self) -> int:
        return self.data.reward.shape[0]


def init(example: Sample, capacity: int) -> ReplayBuffer:
    """An empty buffer for transitions shaped like `example` (one transition, no
    leading axis; arrays or `jax.ShapeDtypeStruct`s)."""
    if capacity < 1:
        raise ValueError(f"replay capacity must be at least 1, got {capacity}")
    data = jax.tree.map(lambda x: jnp.zeros((capacity,) + tuple(x.shape), x.dtype), example)
    return ReplayBuffer(data, jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32))


def init_for_env(env: PursuitEnv, capacity: int) -> ReplayBuffer:
    """An empty buffer for `env`'s transitions."""
    n, o, s = env.n_agents, env.obs_size, env.state_size
    f = lambda *shape: jax.ShapeDtypeStruct(shape, jnp.float32)
    return init(Sample(f(n, o), f(s), jax.ShapeDtypeStruct((n,), jnp.int32), f(),
                       jax.ShapeDtypeStruct((), jnp.bool_), f(n, o), f(s)), capacity)


def insert(buffer: ReplayBuffer, batch: Sample) -> ReplayBuffer:
    """Write B transitions [B, ...] at the pointer, wrapping around: once the buffer is
    full the oldest are overwritten. B must not exceed the capacity (one scatter
    with repeated slots would leave which write wins unspecified)."""
    b, cap = batch.reward.shape[0], buffer.capacity
    if b > cap:
        raise ValueError(f"cannot insert {b} transitions at once into a replay buffer of capacity {cap}")
    slots = (buffer.pointer + jnp.arange(b)) % cap
    data = jax.tree.map(lambda store, x: store.at[slots].set(x.astype(store.dtype)), buffer.data, batch)
    return buffer.replace(data=data, pointer=(buffer.pointer + b) % cap, count=jnp.minimum(buffer.count + b, cap))


def sample(buffer: ReplayBuffer, key: jax.Array, batch_size: int) -> Sample:
    """Uniform sample, with replacement, of batch_size stored transitions [batch_size, ...].
    From an empty buffer it returns the zeros of slot 0 (callers gate on `count`)."""
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(buffer.count, 1))
    return jax.tree.map(lambda x: x[idx], buffer.data)


def from_rollout(tr: Transition, last: EnvState) -> Sample:
    """Flatten a rollout [T, B, ...] and the states after it [B] into T * B transitions.
    The next observation of step t is step t + 1's (the last states' for the final step)."""
    next_obs = jnp.concatenate([tr.obs[1:], last.obs[None]])
    next_gs = jnp.concatenate([tr.global_state[1:], last.global_state[None]])
    flat = lambda x: x.reshape((-1,) + x.shape[2:])
    return Sample(*map(flat, (tr.obs, tr.global_state, tr.action, tr.reward, tr.done, next_obs, next_gs)))


def td_target(reward: jax.Array, done: jax.Array, next_value: jax.Array, gamma: float) -> jax.Array:
    """The one-step TD target r + gamma (1 - done) V(s'), all [...]; no gradient flows
    into it."""
    return jax.lax.stop_gradient(reward + gamma * (1.0 - done.astype(reward.dtype)) * next_value)


def soft_update(target, online, tau: float):
    """Polyak averaging of parameter trees: tau * online + (1 - tau) * target."""
    return jax.tree.map(lambda t, o: tau * o + (1.0 - tau) * t, target, online)


def tree_where(pred: jax.Array, on_true, on_false):
    """Choose between two pytrees of the same structure by a scalar bool (under jit)."""
    return jax.tree.map(lambda a, b: jnp.where(pred, a, b), on_true, on_false)


# ---------------------------------------------------------------------- the off-policy loop
@struct.dataclass
class OffPolicyState:
    """The TrainState of every off-policy algorithm: the algorithm's `learner` (its
    networks, targets and optimiser states) and the loop's own state."""

    learner: Any  # the algorithm's struct; it has an `actor_params` attribute
    buffer: ReplayBuffer
    env_states: EnvState  # [B]
    key: jax.Array
    env_steps: jax.Array  # [] float32
    episodes: jax.Array  # [] float32, training episodes finished
    grad_steps: jax.Array  # [] int32, gradient steps taken (the skipped ones not counted)

    @property
    def actor_params(self):
        """What the algorithm's `greedy_policy` acts with, under the name every TrainState has."""
        return self.learner.actor_params


def init_state(env: PursuitEnv, cfg: OffPolicyConfig, learner, key: jax.Array) -> OffPolicyState:
    """A fresh loop: an empty buffer and cfg.num_envs reset envs around `learner`."""
    k_env, key = jax.random.split(key)
    return OffPolicyState(
        learner=learner,
        buffer=init_for_env(env, cfg.buffer_capacity),
        env_states=jax.vmap(env.reset)(jax.random.split(k_env, cfg.num_envs)),
        key=key,
        env_steps=jnp.zeros((), jnp.float32),
        episodes=jnp.zeros((), jnp.float32),
        grad_steps=jnp.zeros((), jnp.int32),
    )


# behaviour(learner, env_steps) -> (act, metrics); grad_step(learner, batch, key, step) -> (learner, metrics).
Behaviour = Callable[[Any, jax.Array], tuple[ActFn, dict]]
GradStep = Callable[[Any, Sample, jax.Array, jax.Array], tuple[Any, dict]]

EPISODE_METRICS = ("train_success_rate", "train_episode_return", "train_episode_length")


def make_update(env: PursuitEnv, cfg: OffPolicyConfig, behaviour: Behaviour, grad_step: GradStep):
    """One off-policy iteration: roll `behaviour` out for cfg.rollout_steps per env (the one
    `rollout`) into the buffer, then cfg.updates_per_rollout `grad_step`s on uniform batches
    of cfg.batch_size (`step` counts gradient steps from 1). Until the buffer holds
    cfg.learning_starts the gradient steps are skipped: the learner is kept and their
    metrics read 0. (OffPolicyState, None) -> (OffPolicyState, metrics)."""
    def update(ts: OffPolicyState, _):
        key, k_roll, k_grad = jax.random.split(ts.key, 3)
        act, act_metrics = behaviour(ts.learner, ts.env_steps)
        env_states, tr = rollout(env, act, ts.env_states, k_roll, cfg.rollout_steps)
        buffer = insert(ts.buffer, from_rollout(tr, env_states))
        learn = buffer.count >= cfg.learning_starts

        def body(carry, k):
            learner, steps = carry
            k_batch, k_step = jax.random.split(k)
            new, m = grad_step(learner, sample(buffer, k_batch, cfg.batch_size), k_step, steps + 1)
            return (tree_where(learn, new, learner), steps + learn.astype(jnp.int32)), m

        (learner, steps), m = jax.lax.scan(body, (ts.learner, ts.grad_steps),
                                           jax.random.split(k_grad, cfg.updates_per_rollout))
        metrics = {k: jnp.where(learn, v.mean(), 0.0) for k, v in m.items()}
        metrics.update(act_metrics, **episode_summary(tr), learning=learn.astype(jnp.float32))
        ts = ts.replace(learner=learner, buffer=buffer, env_states=env_states, key=key,
                        env_steps=ts.env_steps + cfg.env_steps_per_update,
                        episodes=ts.episodes + tr.done.sum(), grad_steps=steps)
        return ts, metrics

    return update


def make_train_epoch(env: PursuitEnv, cfg: OffPolicyConfig, behaviour: Behaviour, grad_step: GradStep):
    """jit of cfg.updates_per_epoch iterations of `make_update`: OffPolicyState ->
    (OffPolicyState, metrics). Episode metrics are weighted by the episodes each iteration
    finished (`episodes` is their sum); the others are averaged."""
    update = make_update(env, cfg, behaviour, grad_step)

    def epoch(ts):
        ts, m = jax.lax.scan(update, ts, None, length=cfg.updates_per_epoch)
        w = m.pop("episodes")
        total = jnp.maximum(w.sum(), 1)
        out = {k: (v * w).sum() / total if k in EPISODE_METRICS else v.mean() for k, v in m.items()}
        return ts, out | {"episodes": w.sum()}

    return jax.jit(epoch, donate_argnums=0)
