"""MADDPG (Lowe et al. 2017) for discrete actions: a deterministic-policy-gradient
actor-critic made differentiable through Gumbel-softmax samples of the actor's logits.

One actor is shared by all pursuers (agent id in its input) and one centralised critic
Q(s, a_1..a_N) scores the team reward: the agents share it, so MADDPG's per-agent critics
would all learn the same function. The critic is `networks.Critic` on the global state
concatenated with every agent's one-hot (or relaxed) action. Each agent's policy gradient
is taken as in MADDPG: its own action relaxed from the actor, the others' from the buffer.
Target networks follow by soft updates (tau); exploration samples from the actor, mixed
with uniform actions with probability explore_eps. `make_train_iteration` compiles collection
and gradient steps together as a scan (the off-policy loop of `learning.offpolicy`).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import optax
from flax import struct
from flax.training.train_state import TrainState as Optimised

from mjx_pursuit import checks
from mjx_pursuit.env.pursuit import EnvState, PursuitEnv
from mjx_pursuit.learning import losses, offpolicy, optim, replay
from mjx_pursuit.learning.networks import ActorCritic, greedy, make_actor_critic
from mjx_pursuit.learning.offpolicy import td_target
from mjx_pursuit.learning.rollout import Act


@dataclasses.dataclass(frozen=True)
class MADDPGConfig(offpolicy.OffPolicyConfig):
    """MADDPG's fields after the shared ones (collection, replay, gamma, hidden, ...).
    Each gradient step is one critic step and then one actor step."""

    actor_lr: float = 5e-4
    """Adam learning rate of the actor."""
    critic_lr: float = 1e-3
    """Adam learning rate of the critic."""
    tau: float = 0.01
    """Soft target update rate per gradient step."""
    temperature: float = 1.0
    """Gumbel-softmax temperature of the relaxed actions."""
    straight_through: bool = True
    """Feed the critic one-hot samples with the relaxed sample's gradient (straight-through
    Gumbel-softmax); False feeds the relaxed sample itself."""
    explore_eps: float = 0.05
    """Probability of a uniform action instead of a sample from the actor while collecting."""
    logit_reg: float = 1e-3
    """Weight of the mean squared logits in the actor loss (MADDPG's reference code), which
    keeps the logits from running off to where the relaxation has no gradient."""

    def __post_init__(self):
        super().__post_init__()
        checks.require_positive(self, ["actor_lr", "critic_lr", "temperature"])
        checks.require_non_negative(self, ["logit_reg"])
        checks.require_in(self, "tau", 0.0, 1.0, low_open=True)
        checks.require_in(self, "explore_eps", 0.0, 1.0)


Networks = ActorCritic  # the shared Actor and a Critic, which here reads `critic_input`


@struct.dataclass
class Learner:
    actor: Optimised  # the shared actor's parameters and optimiser
    critic: Optimised
    target_actor_params: dict
    target_critic_params: dict

    @property
    def actor_params(self) -> dict:
        """What `greedy_policy` acts with."""
        return self.actor.params


TrainState = offpolicy.OffPolicyState  # with a `Learner`


def make_networks(env: PursuitEnv, cfg: MADDPGConfig) -> Networks:
    return make_actor_critic(env, cfg.hidden, cfg.obs_features)


def greedy_policy(nets: Networks, actor_params):
    """Deterministic evaluation policy: argmax of the actor. (states, key) -> [B, N]."""
    return greedy(nets.actor, actor_params)


def make_optimizers(cfg: MADDPGConfig) -> tuple[optax.GradientTransformation, optax.GradientTransformation]:
    return optim.adam(cfg.actor_lr, cfg.max_grad_norm), optim.adam(cfg.critic_lr, cfg.max_grad_norm)


def critic_input(global_state: jax.Array, actions: jax.Array) -> jax.Array:
    """The critic's input [..., S + N * A] from states [..., S] and one-hot or relaxed
    actions [..., N, A] (leading axes broadcast)."""
    flat = actions.reshape(actions.shape[:-2] + (-1,))
    lead = jnp.broadcast_shapes(global_state.shape[:-1], flat.shape[:-1])
    return jnp.concatenate([jnp.broadcast_to(global_state, lead + global_state.shape[-1:]),
                            jnp.broadcast_to(flat, lead + flat.shape[-1:])], axis=-1)


def init_params(env: PursuitEnv, nets: Networks, key: jax.Array) -> tuple[dict, dict]:
    ka, kc = jax.random.split(key)
    n, a = env.n_agents, env.n_actions
    return (nets.actor.init(ka, jnp.zeros((n, env.obs_size))),
            nets.critic.init(kc, critic_input(jnp.zeros(env.state_size), jnp.zeros((n, a)))))


def init_train_state(env: PursuitEnv, cfg: MADDPGConfig, key: jax.Array) -> TrainState:
    k_init, key = jax.random.split(key)
    actor_params, critic_params = init_params(env, make_networks(env, cfg), k_init)
    opt_a, opt_c = make_optimizers(cfg)
    copy = lambda p: jax.tree.map(jnp.copy, p)  # targets get their own buffers: the iteration donates its input
    learner = Learner(optim.train_state(actor_params, opt_a), optim.train_state(critic_params, opt_c),
                      copy(actor_params), copy(critic_params))
    return offpolicy.init_state(env, cfg, learner, key)


def gumbel_softmax(key: jax.Array, logits: jax.Array, temperature: float, straight_through: bool) -> jax.Array:
    """A relaxed categorical sample [..., A] of logits [..., A]: softmax((logits + g) / t)
    with Gumbel noise g; straight-through gives the one-hot of its argmax in the forward
    pass and the relaxed sample's gradient in the backward pass."""
    soft = jax.nn.softmax((logits + jax.random.gumbel(key, logits.shape)) / temperature)
    if not straight_through:
        return soft
    hard = jax.nn.one_hot(jnp.argmax(soft, -1), logits.shape[-1], dtype=soft.dtype)
    return hard + soft - jax.lax.stop_gradient(soft)


def critic_loss(nets: Networks, cfg: MADDPGConfig, critic_params, target_actor_params, target_critic_params,
                batch: replay.Sample, key: jax.Array):
    """Half the squared TD error of Q(s, a) on a batch [M, ...], the next actions sampled
    from the target actor. Returns loss, metrics."""
    n_actions = nets.actor.n_actions
    q = nets.critic.apply(critic_params, critic_input(batch.global_state, jax.nn.one_hot(batch.action, n_actions)))
    next_logits = nets.actor.apply(target_actor_params, batch.next_obs)
    next_a = gumbel_softmax(key, next_logits, cfg.temperature, cfg.straight_through)
    q_next = nets.critic.apply(target_critic_params, critic_input(batch.next_global_state, next_a))
    target = td_target(batch.reward, batch.done, q_next, cfg.gamma)
    return losses.value_loss(q, None, target, None), {"q": q.mean(), "td_abs": jnp.abs(q - target).mean()}


def actor_loss(nets: Networks, cfg: MADDPGConfig, actor_params, critic_params, batch: replay.Sample,
               key: jax.Array):
    """-Q through each agent's relaxed action (the others' from the buffer), averaged
    over agents and batch [M, ...], plus the logit penalty. Returns loss, metrics."""
    logits = nets.actor.apply(actor_params, batch.obs)  # [M, N, A]
    n = logits.shape[-2]
    relaxed = gumbel_softmax(key, logits, cfg.temperature, cfg.straight_through)
    taken = jax.nn.one_hot(batch.action, logits.shape[-1])
    own = jnp.eye(n, dtype=bool)[:, None, :, None]  # [N(i), 1, N, 1]: agent i's row is the policy's
    joint = jnp.where(own, relaxed[None], taken[None])  # [N, M, N, A]
    q = nets.critic.apply(critic_params, critic_input(batch.global_state[None], joint))  # [N, M]
    loss = -q.mean() + cfg.logit_reg * (logits**2).mean()
    return loss, {"actor_q": q.mean(), "entropy": losses.categorical_entropy(logits).mean()}


def sample_act(nets: Networks, actor_params, explore_eps: float, n_actions: int):
    """The behaviour policy: a sample from the actor, or with probability explore_eps a
    uniform action, per agent."""
    def act(states: EnvState, key: jax.Array) -> Act:
        logits = nets.actor.apply(actor_params, states.obs)  # [B, N, A]
        k_pi, k_coin, k_rand = jax.random.split(key, 3)
        action = jax.random.categorical(k_pi, logits).astype(jnp.int32)
        rand = jax.random.randint(k_rand, action.shape, 0, n_actions, dtype=jnp.int32)
        action = jnp.where(jax.random.uniform(k_coin, action.shape) < explore_eps, rand, action)
        return Act(action)

    return act


def make_train_iteration(env: PursuitEnv, cfg: MADDPGConfig):
    """jit of `updates_per_iteration` MADDPG updates (collect, then `updates_per_rollout`
    critic-then-actor steps, soft target updates after each): TrainState -> (TrainState, metrics)."""
    nets = make_networks(env, cfg)
    critic_grad = jax.value_and_grad(lambda c, ta, tc, b, k: critic_loss(nets, cfg, c, ta, tc, b, k), has_aux=True)
    actor_grad = jax.value_and_grad(lambda a, c, b, k: actor_loss(nets, cfg, a, c, b, k), has_aux=True)

    def behaviour(learner: Learner, env_steps):
        return sample_act(nets, learner.actor_params, cfg.explore_eps, env.n_actions), {}

    def grad_step(ln: Learner, batch: replay.Sample, key, step):
        del step
        k_c, k_a = jax.random.split(key)
        (lc, mc), gc = critic_grad(ln.critic.params, ln.target_actor_params, ln.target_critic_params, batch, k_c)
        critic = ln.critic.apply_gradients(grads=gc)
        (la, ma), ga = actor_grad(ln.actor.params, critic.params, batch, k_a)
        actor = ln.actor.apply_gradients(grads=ga)
        ln = Learner(actor, critic, offpolicy.soft_update(ln.target_actor_params, actor.params, cfg.tau),
                     offpolicy.soft_update(ln.target_critic_params, critic.params, cfg.tau))
        return ln, dict(mc, **ma, critic_loss=lc, actor_loss=la, critic_grad_norm=optax.tree.norm(gc),
                        actor_grad_norm=optax.tree.norm(ga))

    return offpolicy.make_train_iteration(env, cfg, behaviour, grad_step)
