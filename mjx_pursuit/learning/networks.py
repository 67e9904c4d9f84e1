"""The networks every algorithm builds from: the shared actor and the centralised critic
(paper Table 1: hidden (100, 100, 100)), their pair `ActorCritic`, a per-agent Q-network,
and `greedy`, the evaluation policy of any per-agent network.

Per-agent networks (the actor, QMIX's agent network) see the observation plus the agent's
one-hot id and, when given the observation's `ObsLayout`, its inverse-distance features
(`learning/features.py`); the critic sees the global state.

`dtype` is the dtype the hidden layers compute and keep activations in (parameters stay
float32; the output layer computes in float32): bfloat16 halves the activation traffic
that bounds a PPO update on a GPU.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
from flax import struct
from jax.tree_util import Partial

from mjx_pursuit import catalog
from mjx_pursuit.env.observation import ObsLayout
from mjx_pursuit.env.pursuit import PursuitEnv
from mjx_pursuit.learning.entity import EntityActor, EntityCritic
from mjx_pursuit.learning.features import inverse_distance_features
from mjx_pursuit.learning.layers import MLP

COMPUTE_DTYPES = {"float32": jnp.float32, "bfloat16": jnp.bfloat16}


def with_agent_id(obs: jax.Array) -> jax.Array:
    """Append a one-hot agent id: obs [..., N, O] -> [..., N, O + N]."""
    n = obs.shape[-2]
    eye = jnp.broadcast_to(jnp.eye(n, dtype=obs.dtype), obs.shape[:-1] + (n,))
    return jnp.concatenate([obs, eye], axis=-1)


def agent_input(obs: jax.Array, layout: ObsLayout | None) -> jax.Array:
    """What a per-agent network sees: obs [..., N, O] with its inverse-distance features
    (when `layout` is given) and the one-hot agent id appended."""
    if layout is not None:
        obs = jnp.concatenate([obs, inverse_distance_features(obs, layout)], axis=-1)
    return with_agent_id(obs)


class Actor(nn.Module):
    """One policy shared by all pursuers: obs [..., N, O] -> logits [..., N, A].

    `input(obs)` is what the MLP sees ([..., N, I]: `agent_input` in the dtype the first layer
    casts it to anyway); `__call__(x, built=True)` takes it ready made, so an update that
    passes over the same samples epoch after epoch builds it once.
    """

    n_actions: int
    hidden: Sequence[int] = (100, 100, 100)
    layout: ObsLayout | None = None  # None: raw observation only
    dtype: Any = jnp.float32

    def input(self, obs: jax.Array) -> jax.Array:
        first = self.dtype if self.hidden else jnp.float32  # without hidden layers the float32 head comes first
        return agent_input(obs, self.layout).astype(first)

    @nn.compact
    def __call__(self, obs: jax.Array, built: bool = False) -> jax.Array:
        x = obs if built else self.input(obs)
        return MLP(self.hidden, self.n_actions, out_scale=0.01, dtype=self.dtype)(x)


class Critic(nn.Module):
    """Centralised value on the global state: [..., S] -> [...] (normalised scale)."""

    hidden: Sequence[int] = (100, 100, 100)
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, state: jax.Array) -> jax.Array:
        return MLP(self.hidden, 1, dtype=self.dtype)(state)[..., 0]


class QNetwork(nn.Module):
    """A per-agent Q-network (obs plus agent id -> Q per action), for value-based
    baselines: obs [..., N, O] -> [..., N, A]."""

    n_actions: int
    hidden: Sequence[int] = (100, 100, 100)
    layout: ObsLayout | None = None

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        return MLP(self.hidden, self.n_actions)(agent_input(obs, self.layout))


@struct.dataclass
class ActorCritic:
    """The shared actor and a centralised critic (MAPPO's; MADDPG's critic reads the
    global state with the actions appended)."""

    actor: nn.Module = struct.field(pytree_node=False)  # Actor or EntityActor
    critic: nn.Module = struct.field(pytree_node=False)  # Critic or EntityCritic

    @property
    def any_counts(self) -> bool:
        """Whether the parameters run on scenes with other numbers of pursuers and obstacles."""
        return isinstance(self.actor, EntityActor)


NETWORKS = catalog.NETWORKS


def make_actor_critic(env: PursuitEnv, hidden: Sequence[int], obs_features: bool = True,
                      compute_dtype: str = "float32", network: str = "mlp", combiner: str = "pool") -> ActorCritic:
    """The pair for `env`'s agents. network 'mlp': the paper's MLPs, the actor's input with
    the inverse-distance features when `obs_features`; 'entity': the entity networks
    (learning/entity.py, which always read the features, combining each kind's rows by
    `combiner`, 'pool' or 'attention'). `compute_dtype` ('float32' or
    'bfloat16') is what the hidden layers compute in."""
    dtype = COMPUTE_DTYPES[compute_dtype]
    if network == "entity":
        return ActorCritic(EntityActor(env.n_actions, env.obs_layout, tuple(hidden), combiner=combiner, dtype=dtype),
                           EntityCritic(env.state_layout, tuple(hidden), combiner=combiner, dtype=dtype))
    if network != "mlp":
        raise ValueError(f"network must be one of {NETWORKS}, got {network!r}")
    layout = env.obs_layout if obs_features else None
    return ActorCritic(Actor(env.n_actions, tuple(hidden), layout, dtype), Critic(tuple(hidden), dtype))


def _argmax_actions(net: nn.Module, params, states, key) -> jax.Array:
    return jnp.argmax(net.apply(params, states.obs), -1).astype(jnp.int32)


def greedy(net: nn.Module, params) -> Partial:
    """The deterministic evaluation policy of a per-agent network (an actor's logits or
    a Q-network's values): each agent's argmax. (states, key) -> actions [B, N] int32.

    A `jax.tree_util.Partial` whose leaves are the parameters: passed to a compiled
    function as an argument (`runs.evaluate.compile_with_policy`), one program serves every
    checkpoint of the same network and scene."""
    return Partial(functools.partial(_argmax_actions, net), params)
