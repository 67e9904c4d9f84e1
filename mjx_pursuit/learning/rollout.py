"""The one rollout: a `lax.scan` over the batched env that returns a `Transition`.

Axis order everywhere in learning: [T, B, N, ...] (time, env batch, agent).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from mjx_pursuit.env.pursuit import EnvState, PursuitEnv


class Transition(NamedTuple):
    obs: jax.Array  # [T, B, N, O] observation the action was chosen on
    global_state: jax.Array  # [T, B, S]
    action: jax.Array  # [T, B, N] int32
    log_prob: jax.Array  # [T, B, N] of the action under the behaviour policy
    value: jax.Array  # [T, B] critic value (denormalised) of global_state
    reward: jax.Array  # [T, B] team reward of the step
    done: jax.Array  # [T, B] bool, the step ended its episode
    success: jax.Array  # [T, B] bool, the step captured
    episode_return: jax.Array  # [T, B] the finished episode's return where done
    episode_length: jax.Array  # [T, B] int32, the finished episode's length where done


class Act(NamedTuple):
    action: jax.Array  # [B, N] int32
    log_prob: jax.Array  # [B, N]
    value: jax.Array  # [B]


ActFn = Callable[[EnvState, jax.Array], Act]


def rollout(env: PursuitEnv, act: ActFn, states: EnvState, key: jax.Array, n_steps: int,
            pooled_resets: bool = True) -> tuple[EnvState, Transition]:
    """Step the batch `states` [B] for n_steps under `act`; returns the last states and
    the Transition [n_steps, B, ...].

    pooled_resets: envs that finish start again from a pool of B starts drawn once for
    this rollout (`PursuitEnv.step`'s `starts`); False builds every fresh start inside
    the step, which under vmap every env pays at every step."""
    k_pool, key = jax.random.split(key)
    starts = env.sample_starts(k_pool, states.t.shape[0]) if pooled_resets else None
    step = jax.vmap(lambda s, a: env.step(s, a, starts=starts))

    def body(states, k):
        a = act(states, k)
        nxt = step(states, a.action)
        tr = Transition(
            obs=states.obs, global_state=states.global_state, action=a.action,
            log_prob=a.log_prob, value=a.value, reward=nxt.reward, done=nxt.done,
            success=nxt.info.captured & nxt.done,
            episode_return=nxt.info.episode_return, episode_length=nxt.info.episode_length)
        return nxt, tr

    return jax.lax.scan(body, states, jax.random.split(key, n_steps))


def episode_summary(tr: Transition) -> dict[str, jax.Array]:
    """Mean over the episodes that finished inside a rollout (NaN-free: 0 when none)."""
    n = jnp.maximum(tr.done.sum(), 1)
    return {
        "episodes": tr.done.sum(),
        "train_success_rate": tr.success.sum() / n,
        "train_episode_return": jnp.where(tr.done, tr.episode_return, 0.0).sum() / n,
        "train_episode_length": jnp.where(tr.done, tr.episode_length, 0).sum() / n,
    }
