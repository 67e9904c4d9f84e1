"""The one unroll: a `lax.scan` of a policy over a batched step function. Training's
rollouts, evaluation, rendering and the benchmarks all step the env through `unroll`;
what each keeps of a step is its `record` function.

Axis order everywhere in learning: [T, B, N, ...] (time, env batch, agent).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from mjx_pursuit.env.pursuit import EnvState, PursuitEnv, autoreset


class Transition(NamedTuple):
    obs: jax.Array  # [T, B, N, O] observation the action was chosen on
    global_state: jax.Array  # [T, B, S]
    action: jax.Array  # [T, B, N] int32
    reward: jax.Array  # [T, B] team reward of the step
    done: jax.Array  # [T, B] bool, the step ended its episode
    success: jax.Array  # [T, B] bool, the step captured
    episode_return: jax.Array  # [T, B] the finished episode's return where done
    episode_length: jax.Array  # [T, B] int32, the finished episode's length where done
    extras: Any = ()  # [T, B, ...] what the behaviour policy kept of each choice (`Act.extras`)


class Act(NamedTuple):
    """A behaviour policy's choice for a batch: the actions and whatever its learner keeps
    of them (MAPPO: the log-probability and the critic's value; most keep nothing)."""

    action: jax.Array  # [B, N] int32
    extras: Any = ()  # a pytree of [B, ...] arrays


ActFn = Callable[[EnvState, jax.Array], Act]
StepFn = Callable[[EnvState, jax.Array], EnvState]  # (states [B], actions [B, N]) -> states [B]
RecordFn = Callable[[EnvState, Act, EnvState], object]  # (before, act, after) -> what a step keeps


def transition(before: EnvState, a: Act, after: EnvState) -> Transition:
    """A training step's record (`after` is past the auto-reset where the step was done)."""
    return Transition(
        obs=before.obs, global_state=before.global_state, action=a.action, reward=after.reward,
        done=after.done, success=after.info.captured & after.done,
        episode_return=after.info.episode_return, episode_length=after.info.episode_length, extras=a.extras)


def unroll(step: StepFn, act: ActFn, states: EnvState, keys: jax.Array,
           record: RecordFn = transition) -> tuple[EnvState, object]:
    """Step the batch `states` [B] once per key of `keys` [T] under `act`: at step t the
    policy sees the states and keys[t], `step` moves them. Returns the last states and
    the stacked records [T, ...]."""

    def body(states, k):
        a = act(states, k)
        nxt = step(states, a.action)
        return nxt, record(states, a, nxt)

    return jax.lax.scan(body, states, keys)


def policy_act(policy: Callable[[EnvState, jax.Array], jax.Array]) -> ActFn:
    """An `ActFn` of a policy that gives actions only ((states, key) -> [B, N] int32)."""

    return lambda states, key: Act(policy(states, key))


def rollout(env: PursuitEnv, act: ActFn, states: EnvState, key: jax.Array, n_steps: int,
            pooled_resets: bool = True) -> tuple[EnvState, Transition]:
    """Training's rollout: `unroll` with auto-reset for n_steps; returns the last states
    and the Transition [n_steps, B, ...].

    pooled_resets: envs that finish start again from a pool of B starts drawn once for
    this rollout (`autoreset`'s `starts`); False builds every fresh start inside the step,
    which under vmap every env pays at every step."""
    k_pool, key = jax.random.split(key)
    starts = env.sample_starts(k_pool, states.t.shape[0]) if pooled_resets else None
    return unroll(jax.vmap(autoreset(env, starts)), act, states, jax.random.split(key, n_steps))


def episode_summary(tr: Transition) -> dict[str, jax.Array]:
    """Mean over the episodes that finished inside a rollout (NaN-free: 0 when none)."""
    n = jnp.maximum(tr.done.sum(), 1)
    return {
        "episodes": tr.done.sum(),
        "train_success_rate": tr.success.sum() / n,
        "train_episode_return": jnp.where(tr.done, tr.episode_return, 0.0).sum() / n,
        "train_episode_length": jnp.where(tr.done, tr.episode_length, 0).sum() / n,
    }
