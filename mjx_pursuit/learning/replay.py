"""The replay buffer of the off-policy algorithms (the loop on it is `learning.offpolicy`).

The buffer lives on the device: a `flax.struct` dataclass of arrays preallocated at
[capacity, ...], written as a ring. `insert` and `sample` are pure and jit-able, so
collection, insertion and the gradient steps compile into one program.

Written here rather than taken from flashbax: flashbax 0.1.3 (the newest) depends on
chex and tensorstore, neither in this project, and its flat buffer is this ring plus
sequence handling that feed-forward agents do not need.

Axis order: a stored transition is one env step of one env, `[..., N, ...]` for agents.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from mjx_pursuit.env.pursuit import EnvState, PursuitEnv
from mjx_pursuit.learning.rollout import Transition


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
