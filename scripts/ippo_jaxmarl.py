"""IPPO written against JaxMARL's `MultiAgentEnv` API alone: what a JaxMARL user's own
trainer sees of this env (`mjx_pursuit.adapters.jaxmarl`). Independent PPO with one
network shared by the agents: each agent's actor and critic read its own observation
and its one-hot id; the env is reached only through `reset`, `step`, the per-agent dicts
and the spaces. GAE and the PPO loss are this package's (`mjx_pursuit.learning.losses`).

    python scripts/ippo_jaxmarl.py [--envs 64] [--steps 25] [--updates 6] [--seed 0]

prints the greedy success over 128 evaluation episodes before and after training.
"""

from __future__ import annotations

import argparse
import json
from typing import NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax

from mjx_pursuit.learning import losses


class Net(nn.Module):
    n_actions: int
    hidden: int = 64

    @nn.compact
    def __call__(self, x):
        h = nn.tanh(nn.Dense(self.hidden)(nn.tanh(nn.Dense(self.hidden)(x))))
        v = nn.tanh(nn.Dense(self.hidden)(nn.tanh(nn.Dense(self.hidden)(x))))
        return nn.Dense(self.n_actions, kernel_init=nn.initializers.orthogonal(0.01))(h), nn.Dense(1)(v)[..., 0]


class Batch(NamedTuple):
    x: jax.Array  # [T, B, N, I] network input
    action: jax.Array  # [T, B, N]
    log_prob: jax.Array  # [T, B, N]
    value: jax.Array  # [T, B, N]
    reward: jax.Array  # [T, B, N]
    done: jax.Array  # [T, B]


def _inputs(env, obs: dict) -> jax.Array:
    """Each agent's observation with its one-hot id: [B, N, O + N]."""
    x = jnp.stack([obs[a] for a in env.agents], axis=-2)
    eye = jnp.broadcast_to(jnp.eye(env.num_agents), x.shape[:-1] + (env.num_agents,))
    return jnp.concatenate([x, eye], -1)


def make_train(env, num_envs: int = 64, rollout_steps: int = 25, updates: int = 6, epochs: int = 4,
               minibatches: int = 4, lr: float = 1e-3, gamma: float = 0.95, gae_lambda: float = 0.9,
               clip: float = 0.2, ent_coef: float = 0.01):
    """A jit-able `train(key) -> params` of `updates` PPO iterations, and the network."""
    n_actions = env.action_space(env.agents[0]).n
    net = Net(n_actions)
    tx = optax.chain(optax.clip_by_global_norm(1.0), optax.adam(lr, eps=1e-5))
    step = jax.vmap(env.step)
    n_samples = num_envs * rollout_steps * env.num_agents

    def act(params, obs, key):
        x = _inputs(env, obs)
        logits, v = net.apply(params, x)
        a = jax.random.categorical(key, logits)
        return x, a, losses.categorical_log_prob(logits, a), v

    def update(carry, key):
        params, opt, obs, state = carry
        k_roll, k_perm = jax.random.split(key)

        def body(c, k):
            obs, state = c
            k_a, k_s = jax.random.split(k)
            x, a, lp, v = act(params, obs, k_a)
            actions = {agent: a[:, i] for i, agent in enumerate(env.agents)}
            obs2, state2, rewards, dones, _ = step(jax.random.split(k_s, num_envs), state, actions)
            r = jnp.stack([rewards[agent] for agent in env.agents], -1)
            return (obs2, state2), Batch(x, a, lp, v, r, dones["__all__"])

        (obs, state), b = jax.lax.scan(body, (obs, state), jax.random.split(k_roll, rollout_steps))
        _, last_v = net.apply(params, _inputs(env, obs))
        done = jnp.broadcast_to(b.done[..., None], b.reward.shape)
        # GAE per agent: agents are a batch axis like the envs.
        flat = lambda y: y.reshape(y.shape[0], -1)
        adv, target = losses.compute_gae(flat(b.reward), flat(b.value), flat(done), last_v.reshape(-1),
                                         gamma, gae_lambda)
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        data = jax.tree.map(lambda y: y.reshape((n_samples,) + y.shape[3:]),
                            (b.x, b.action, b.log_prob, adv.reshape(b.reward.shape), target.reshape(b.reward.shape)))

        def loss_fn(p, x, a, old_lp, adv, target):
            logits, v = net.apply(p, x)
            pl, _ = losses.ppo_policy_loss(logits, a, old_lp, adv, clip, ent_coef)
            return pl + 0.5 * jnp.mean((v - target) ** 2)

        def minibatch(c, idx):
            p, o = c
            g = jax.grad(loss_fn)(p, *jax.tree.map(lambda y: y[idx], data))
            u, o = tx.update(g, o, p)
            return (optax.apply_updates(p, u), o), None

        def epoch(c, k):
            perm = jax.random.permutation(k, n_samples).reshape(minibatches, -1)
            return jax.lax.scan(minibatch, c, perm)[0], None

        (params, opt), _ = jax.lax.scan(epoch, (params, opt), jax.random.split(k_perm, epochs))
        return (params, opt, obs, state), None

    def train(key):
        k_init, k_reset, k_up = jax.random.split(key, 3)
        obs, state = jax.vmap(env.reset)(jax.random.split(k_reset, num_envs))
        params = net.init(k_init, _inputs(env, obs))
        (params, *_), _ = jax.lax.scan(update, (params, tx.init(params), obs, state),
                                       jax.random.split(k_up, updates))
        return params

    return train, net


def success_rate(env, net, params, key, episodes: int = 128, greedy: bool = True) -> jax.Array:
    """Share of `episodes` envs whose first episode ends in a capture, through the
    `MultiAgentEnv` API (its `infos["captured"]`); random actions when params is None."""
    max_steps = env.env.config.max_steps
    k_reset, k_run = jax.random.split(key)
    obs, state = jax.vmap(env.reset)(jax.random.split(k_reset, episodes))
    n_actions = env.action_space(env.agents[0]).n

    def body(c, k):
        obs, state, finished, success = c
        k_a, k_s = jax.random.split(k)
        if params is None:
            a = jax.random.randint(k_a, (episodes, env.num_agents), 0, n_actions)
        else:
            a = jnp.argmax(net.apply(params, _inputs(env, obs))[0], -1)
        obs, state, _, dones, infos = jax.vmap(env.step)(
            jax.random.split(k_s, episodes), state, {agent: a[:, i] for i, agent in enumerate(env.agents)})
        first = dones["__all__"] & ~finished
        return (obs, state, finished | dones["__all__"], success | (first & infos["captured"][:, 0])), None

    init = (obs, state, jnp.zeros(episodes, bool), jnp.zeros(episodes, bool))
    (_, _, _, success), _ = jax.lax.scan(body, init, jax.random.split(k_run, max_steps))
    return success.mean()


def main(argv: list[str] | None = None) -> dict:
    from mjx_pursuit.adapters.jaxmarl import make_env

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--envs", type=int, default=64)
    p.add_argument("--steps", type=int, default=25, help="rollout steps per update")
    p.add_argument("--updates", type=int, default=6)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    env = make_env()
    train, net = make_train(env, args.envs, args.steps, args.updates)
    key = jax.random.PRNGKey(args.seed)
    params = jax.jit(train)(key)
    k_eval = jax.random.fold_in(key, 1)
    out = {"random_success": float(jax.jit(lambda k: success_rate(env, net, None, k))(k_eval)),
           "ippo_success": float(jax.jit(lambda p, k: success_rate(env, net, p, k))(params, k_eval)),
           "env_steps": args.envs * args.steps * args.updates}
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
