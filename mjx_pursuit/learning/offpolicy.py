"""The off-policy loop that QMIX and MADDPG share, the counterpart of MAPPO's iteration:
collect with the one `rollout`, insert into the replay buffer (`learning.replay`), take
gradient steps on uniform samples, all scanned into one compiled iteration. An algorithm
supplies its config (an `OffPolicyConfig`), a behaviour policy and one gradient step.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from mjx_pursuit import checks
from mjx_pursuit.env.pursuit import EnvState, PursuitEnv
from mjx_pursuit.learning.replay import ReplayBuffer, Sample, from_rollout, init_for_env, insert, sample
from mjx_pursuit.learning.rollout import ActFn, episode_summary, rollout


@dataclasses.dataclass(frozen=True)
class OffPolicyConfig(checks.Config):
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
    updates_per_iteration: int = 10
    """Updates (collection, then gradient steps) compiled into one call of the training
    loop's iteration, between its evaluations and checkpoints."""

    def __post_init__(self):
        checks.require_int(self, ["num_envs", "rollout_steps", "buffer_capacity", "batch_size",
                                  "updates_per_rollout", "updates_per_iteration"])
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


def make_train_iteration(env: PursuitEnv, cfg: OffPolicyConfig, behaviour: Behaviour, grad_step: GradStep):
    """jit of cfg.updates_per_iteration updates of `make_update`: OffPolicyState ->
    (OffPolicyState, metrics). Episode metrics are weighted by the episodes each iteration
    finished (`episodes` is their sum); the others are averaged."""
    update = make_update(env, cfg, behaviour, grad_step)

    def iteration(ts):
        ts, m = jax.lax.scan(update, ts, None, length=cfg.updates_per_iteration)
        w = m.pop("episodes")
        total = jnp.maximum(w.sum(), 1)
        out = {k: (v * w).sum() / total if k in EPISODE_METRICS else v.mean() for k, v in m.items()}
        return ts, out | {"episodes": w.sum()}

    return jax.jit(iteration, donate_argnums=0)
