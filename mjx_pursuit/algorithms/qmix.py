"""QMIX (Rashid et al. 2018): per-agent Q-values mixed into Q_tot by a network that is
monotonic in each agent's Q, its weights made by hypernetworks on the global state.

One agent Q-network is shared by all pursuers (agent id in its input). It is feed-forward,
not the paper's GRU: the env's observations are complete per step (positions and
velocities), so there is no history to remember. Double-Q targets, a hard-updated target
network, epsilon-greedy exploration with a linear schedule and a replay buffer on the
device. `make_train_iteration` compiles collection and gradient steps together as a scan
(the off-policy loop of `learning.offpolicy`).
"""

from __future__ import annotations

import dataclasses

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct
from flax.training.train_state import TrainState as Optimised

from mjx_pursuit import checks
from mjx_pursuit.env.pursuit import EnvState, PursuitEnv
from mjx_pursuit.learning import losses, offpolicy, optim, replay
from mjx_pursuit.learning.networks import MLP, QNetwork, greedy
from mjx_pursuit.learning.offpolicy import td_target
from mjx_pursuit.learning.rollout import Act


@dataclasses.dataclass(frozen=True)
class QMIXConfig(offpolicy.OffPolicyConfig):
    """QMIX's fields after the shared ones (collection, replay, gamma, hidden, ...)."""

    lr: float = 5e-4
    """Adam learning rate of the agent network and the mixer together."""
    eps_start: float = 1.0
    """Epsilon of the epsilon-greedy behaviour policy at the first env step."""
    eps_end: float = 0.05
    eps_decay_steps: int = 100_000
    """Env steps (all envs counted) over which epsilon decays linearly to eps_end."""
    target_update_period: int = 200
    """Gradient steps between hard copies of the online networks into the targets."""
    mixer_embed: int = 32
    """Width of the mixing network's hidden layer (the QMIX paper's 32)."""

    def __post_init__(self):
        super().__post_init__()
        checks.require_int(self, ["eps_decay_steps", "target_update_period", "mixer_embed"])
        checks.require_positive(self, ["lr"])
        checks.require_in(self, "eps_start", 0.0, 1.0)
        checks.require_in(self, "eps_end", 0.0, 1.0)


class Mixer(nn.Module):
    """Q_tot from the agents' chosen Q-values: q [..., N], state [..., S] -> [...].

    As in the QMIX paper: the two layers' weights are single linear hypernetworks of the
    state passed through abs() (so dQ_tot/dQ_i >= 0), the first bias a linear one, the
    final bias V(s) a two-layer network (`networks.MLP`, so tanh where the paper has
    ReLU); ELU between the layers."""

    n_agents: int
    embed: int = 32

    @nn.compact
    def __call__(self, q: jax.Array, state: jax.Array) -> jax.Array:
        n, e = self.n_agents, self.embed
        w1 = jnp.abs(nn.Dense(n * e, name="hyper_w1")(state)).reshape(state.shape[:-1] + (n, e))
        b1 = nn.Dense(e, name="hyper_b1")(state)
        hidden = nn.elu(jnp.einsum("...n,...ne->...e", q, w1) + b1)
        w2 = jnp.abs(nn.Dense(e, name="hyper_w2")(state))
        v = MLP((e,), 1, name="hyper_v")(state)[..., 0]
        return (hidden * w2).sum(-1) + v


@struct.dataclass
class Networks:
    agent: QNetwork = struct.field(pytree_node=False)
    mixer: Mixer = struct.field(pytree_node=False)


@struct.dataclass
class Learner:
    online: Optimised  # {"agent": ..., "mixer": ...} and their optimiser
    target_params: dict  # the same structure

    @property
    def actor_params(self) -> dict:
        """What `greedy_policy` acts with."""
        return self.online.params["agent"]


TrainState = offpolicy.OffPolicyState  # with a `Learner`


def make_networks(env: PursuitEnv, cfg: QMIXConfig) -> Networks:
    layout = env.obs_layout if cfg.obs_features else None
    return Networks(QNetwork(env.n_actions, cfg.hidden, layout), Mixer(env.n_agents, cfg.mixer_embed))


def make_optimizer(cfg: QMIXConfig) -> optax.GradientTransformation:
    return optim.adam(cfg.lr, cfg.max_grad_norm)


def init_params(env: PursuitEnv, nets: Networks, key: jax.Array) -> dict:
    ka, km = jax.random.split(key)
    return {"agent": nets.agent.init(ka, jnp.zeros((env.n_agents, env.obs_size))),
            "mixer": nets.mixer.init(km, jnp.zeros(env.n_agents), jnp.zeros(env.state_size))}


def init_train_state(env: PursuitEnv, cfg: QMIXConfig, key: jax.Array) -> TrainState:
    k_init, key = jax.random.split(key)
    params = init_params(env, make_networks(env, cfg), k_init)
    # The target gets its own buffers: the compiled iteration donates its input.
    learner = Learner(optim.train_state(params, make_optimizer(cfg)), jax.tree.map(jnp.copy, params))
    return offpolicy.init_state(env, cfg, learner, key)


def mix(mixer: Mixer, mixer_params, q: jax.Array, state: jax.Array) -> jax.Array:
    """Q_tot [...] of the agents' chosen Q-values q [..., N] in global states [..., S]."""
    return mixer.apply(mixer_params, q, state)


def double_q_next(q_online_next: jax.Array, q_target_next: jax.Array) -> jax.Array:
    """Each agent's next-state value for the target: the target net's Q [..., N, A] at
    the online net's argmax. -> [..., N]."""
    best = jnp.argmax(q_online_next, -1)
    return jnp.take_along_axis(q_target_next, best[..., None], -1)[..., 0]


def epsilon(cfg: QMIXConfig, env_steps: jax.Array) -> jax.Array:
    return optax.linear_schedule(cfg.eps_start, cfg.eps_end, cfg.eps_decay_steps)(env_steps)


def epsilon_greedy_act(nets: Networks, agent_params, eps: jax.Array, n_actions: int):
    """The behaviour policy: per agent, a uniform action with probability eps, else the
    argmax of its Q."""
    def act(states: EnvState, key: jax.Array) -> Act:
        q = nets.agent.apply(agent_params, states.obs)  # [B, N, A]
        k_coin, k_rand = jax.random.split(key)
        rand = jax.random.randint(k_rand, q.shape[:-1], 0, n_actions, dtype=jnp.int32)
        explore = jax.random.uniform(k_coin, q.shape[:-1]) < eps
        action = jnp.where(explore, rand, jnp.argmax(q, -1).astype(jnp.int32))
        return Act(action)

    return act


def greedy_policy(nets: Networks, agent_params):
    """Deterministic evaluation policy: each agent's argmax Q. (states, key) -> [B, N]."""
    return greedy(nets.agent, agent_params)


def loss_fn(nets: Networks, cfg: QMIXConfig, params: dict, target_params: dict, batch: replay.Sample):
    """Half the squared TD error of Q_tot on a batch [M, ...]. Returns loss, metrics."""
    q = nets.agent.apply(params["agent"], batch.obs)  # [M, N, A]
    q_taken = jnp.take_along_axis(q, batch.action[..., None], -1)[..., 0]  # [M, N]
    q_tot = mix(nets.mixer, params["mixer"], q_taken, batch.global_state)
    q_next = double_q_next(nets.agent.apply(params["agent"], batch.next_obs),
                           nets.agent.apply(target_params["agent"], batch.next_obs))
    q_tot_next = mix(nets.mixer, target_params["mixer"], q_next, batch.next_global_state)
    target = td_target(batch.reward, batch.done, q_tot_next, cfg.gamma)
    loss = losses.value_loss(q_tot, None, target, None)
    return loss, {"q_tot": q_tot.mean(), "td_abs": jnp.abs(q_tot - target).mean()}


def make_train_iteration(env: PursuitEnv, cfg: QMIXConfig):
    """jit of `updates_per_iteration` QMIX updates (collect, then `updates_per_rollout`
    gradient steps with a hard target copy every `target_update_period`):
    TrainState -> (TrainState, metrics)."""
    nets = make_networks(env, cfg)
    grad_fn = jax.value_and_grad(lambda p, t, b: loss_fn(nets, cfg, p, t, b), has_aux=True)

    def behaviour(learner: Learner, env_steps):
        eps = epsilon(cfg, env_steps)
        return epsilon_greedy_act(nets, learner.actor_params, eps, env.n_actions), {"epsilon": eps}

    def grad_step(learner: Learner, batch: replay.Sample, key, step):
        del key  # the loss is deterministic
        (loss, m), g = grad_fn(learner.online.params, learner.target_params, batch)
        online = learner.online.apply_gradients(grads=g)
        target = offpolicy.tree_where(step % cfg.target_update_period == 0, online.params, learner.target_params)
        return Learner(online, target), dict(m, loss=loss, grad_norm=optax.tree.norm(g))

    return offpolicy.make_train_iteration(env, cfg, behaviour, grad_step)
