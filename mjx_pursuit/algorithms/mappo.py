"""MAPPO: one shared actor, a centralised critic, PPO clipping, GAE and value
normalisation. `make_train_iteration` compiles rollout and update together as a scan.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
from flax import struct
from flax.training.train_state import TrainState as Optimised

from mjx_pursuit import catalog, checks
from mjx_pursuit.env.observation import ObsLayout
from mjx_pursuit.env.pursuit import EnvState, PursuitEnv
from mjx_pursuit.learning import losses, optim
from mjx_pursuit.learning.networks import COMPUTE_DTYPES, ActorCritic, greedy, make_actor_critic
from mjx_pursuit.learning.rollout import Act, Transition, episode_summary, rollout


@dataclasses.dataclass(frozen=True)
class PPOConfig(checks.Config):
    num_envs: int = 256
    """Envs stepped in parallel (B)."""
    rollout_steps: int = 50
    """Steps per env per update (T)."""
    epochs: int = 4
    """Passes over each rollout."""
    minibatches: int = 4
    actor_lr: float = 3e-4
    critic_lr: float = 1e-3
    gamma: float = 0.95
    gae_lambda: float = 0.9
    clip: float = 0.2
    value_clip: float | None = 0.2
    ent_coef: float = 0.01
    max_grad_norm: float = 1.0
    value_norm: bool = True
    hidden: Sequence[int] = (100, 100, 100)
    obs_features: bool = True
    """The actor also sees the observation's inverse-distance features (learning/features)."""
    network: str | None = None
    """'entity' (any number of pursuers, evaders and obstacles; learning/entity.py) or
    'mlp' (the paper's fixed-size network, which Table 2 and the density sweep train).
    None is the method's default (`TrainConfig.algo`): entity networks for MAPPO from
    scratch, MLPs after pretraining from APF, where each learned better (docs/performance.md);
    entity where no method says. A config.json written before networks could be chosen
    has no such key and reads as 'mlp'."""
    combiner: str = "pool"
    """How entity networks combine each kind's rows: 'pool' (masked mean and max) or
    'attention' (multi-head, the pursuer's own embedding as the query); see
    docs/performance.md for which learned better."""
    compute_dtype: str = "float32"
    """What the networks compute in ('float32' or 'bfloat16'; parameters, losses and
    optimiser stay float32), in BC / BCTD pretraining, the rollout and the update alike."""
    updates_per_iteration: int = 10
    """PPO updates (rollout, then `epochs` passes) compiled into one call of the training
    loop's iteration, between its evaluations and checkpoints."""
    # --- fine-tuning a pretrained start (each off by default; docs/demonstrations.md) ---
    critic_warmup_updates: int = 0
    """Updates at the start in which only the critic learns (the actor's learning rate is
    0), so that a critic fitted to the expert's states first fits the actor's own."""
    actor_ramp_updates: int = 0
    """Updates after the warm-up over which the actor's learning rate rises linearly from 0
    to actor_lr."""
    ent_target: float | None = None
    """Entropy control: the entropy bonus's weight starts at ent_coef and is multiplied by
    exp(ent_adapt * (ent_target - entropy)) after each update, holding the policy's
    entropy (nats per agent-step) near this. None: a fixed ent_coef."""
    ent_adapt: float = 1.0
    kl_coef: float = 0.0
    """Weight lambda_0 of KL(start || policy) on the rollout's states, the start being the
    actor the run began from (the clone, after pretraining): kickstarting toward it."""
    kl_decay: float = 1.0
    """lambda_1: the KL term's weight at update k is kl_coef * kl_decay**k."""
    guide_steps: int = 0
    """Jump start: in the first h steps of each episode the start actor acts (greedily)
    instead of the policy, h = guide_steps at the first update and shrinking linearly to
    0 over guide_updates updates. Guided steps are left out of the policy loss."""
    guide_updates: int = 0

    def __post_init__(self):
        checks.require_int(self, ["num_envs", "rollout_steps", "epochs", "minibatches", "updates_per_iteration"])
        checks.require_int(self, ["critic_warmup_updates", "actor_ramp_updates", "guide_steps", "guide_updates"], 0)
        checks.require_positive(self, ["actor_lr", "critic_lr", "clip", "max_grad_norm"])
        checks.require_non_negative(self, ["kl_coef", "ent_adapt"])
        checks.require_in(self, "kl_decay", 0.0, 1.0)
        if self.ent_target is not None:
            checks.require_non_negative(self, ["ent_target"])
        if self.guide_steps and not self.guide_updates:
            raise ValueError("PPOConfig: guide_steps needs guide_updates > 0, the updates over which the guide "
                             "hands over to the policy")
        checks.require_in(self, "gamma", 0.0, 1.0)
        checks.require_in(self, "gae_lambda", 0.0, 1.0)
        checks.require_non_negative(self, ["ent_coef"])
        if self.value_clip is not None:
            checks.require_positive(self, ["value_clip"])
        checks.require_widths(self, "hidden")
        checks.require_one_of(self, "compute_dtype", COMPUTE_DTYPES)
        if self.network is not None:
            checks.require_one_of(self, "network", catalog.NETWORKS)
        checks.require_one_of(self, "combiner", catalog.COMBINERS)
        if (self.num_envs * self.rollout_steps) % self.minibatches:
            raise ValueError(
                f"PPOConfig: num_envs * rollout_steps = {self.num_envs * self.rollout_steps} must be "
                f"divisible by minibatches = {self.minibatches}")
        object.__setattr__(self, "hidden", tuple(self.hidden))

    @property
    def env_steps_per_update(self) -> int:
        return self.num_envs * self.rollout_steps

    @property
    def steps_per_update(self) -> int:
        """Gradient steps of each optimiser per PPO update."""
        return self.epochs * self.minibatches


Networks = ActorCritic


def work_bytes(cfg: PPOConfig, env_bytes: float) -> float:
    """Bytes one iteration holds beyond its TrainState, for one seed: per env step of the
    rollout, the rollout itself (a) and its share of one minibatch's activations
    (b / minibatches), in units of one env's state (`env_bytes`), with a and b fitted to
    the compiled iteration's memory analysis (docs/performance.md "Memory")."""
    a, b = (5.3, 73.0) if cfg.network == "entity" else (4.3, 8.5)
    return cfg.num_envs * cfg.rollout_steps * (a + b / cfg.minibatches) * env_bytes


class Extras(NamedTuple):
    """What MAPPO's behaviour policy keeps of each choice (`Act.extras`)."""

    log_prob: jax.Array  # [B, N] of the action under the behaviour policy
    value: jax.Array  # [B] the critic's value (denormalised) of the global state
    guided: jax.Array  # [B] bool: the start actor chose the step's actions (`guide_steps`)


@struct.dataclass
class TrainState:
    actor: Optimised  # the shared actor's parameters and optimiser
    critic: Optimised
    value_norm: losses.ValueNorm
    env_states: EnvState  # [B]
    key: jax.Array
    env_steps: jax.Array  # [] float32: env steps so far (float, so long runs cannot overflow int32)
    episodes: jax.Array  # [] float32, training episodes finished
    start_actor: dict  # the actor's parameters at the start: the KL term's and the guide's policy
    ent_coef: jax.Array  # [] the entropy bonus's weight (adapted under `ent_target`)

    @property
    def actor_params(self):
        """What `greedy_policy` acts with (the name every learner's TrainState has)."""
        return self.actor.params


def make_networks(env: PursuitEnv, cfg: PPOConfig) -> Networks:
    return make_actor_critic(env, cfg.hidden, cfg.obs_features, cfg.compute_dtype, cfg.network or "entity",
                             cfg.combiner)


def make_optimizers(cfg: PPOConfig):
    """The actor's and the critic's optimisers (the same objects for the same config). The
    actor's rate is 0 through the critic warm-up, then ramps up over `actor_ramp_updates`."""
    per = cfg.steps_per_update
    actor = optim.adam(cfg.actor_lr, cfg.max_grad_norm, 1e-5, warmup_steps=cfg.actor_ramp_updates * per,
                       hold_steps=cfg.critic_warmup_updates * per)
    return actor, optim.adam(cfg.critic_lr, cfg.max_grad_norm, 1e-5)


def init_params(env: PursuitEnv, nets: Networks, key: jax.Array) -> tuple[dict, dict]:
    ka, kc = jax.random.split(key)
    obs = jnp.zeros((env.n_agents, env.obs_size))
    return nets.actor.init(ka, obs), nets.critic.init(kc, jnp.zeros(env.state_size))


def init_train_state(env: PursuitEnv, cfg: PPOConfig, key: jax.Array, actor_params=None,
                     critic_params=None, value_norm: losses.ValueNorm | None = None) -> TrainState:
    """A fresh TrainState; pretrained parameters (BC / BCTD) may be passed in."""
    nets = make_networks(env, cfg)
    k_init, k_env, key = jax.random.split(key, 3)
    a0, c0 = init_params(env, nets, k_init)
    opt_a, opt_c = make_optimizers(cfg)
    actor_params = a0 if actor_params is None else actor_params
    return TrainState(
        actor=optim.train_state(actor_params, opt_a),
        critic=optim.train_state(c0 if critic_params is None else critic_params, opt_c),
        value_norm=value_norm if value_norm is not None else losses.ValueNorm.create(),
        env_states=jax.vmap(env.reset)(jax.random.split(k_env, cfg.num_envs)),
        key=key,
        env_steps=jnp.zeros((), jnp.float32),
        episodes=jnp.zeros((), jnp.float32),
        start_actor=jax.tree.map(jnp.copy, actor_params),  # its own buffers: the actor's are donated
        ent_coef=jnp.asarray(cfg.ent_coef, jnp.float32),
    )


def sample_act(nets: Networks, actor_params, critic_params, value_norm, value_norm_on: bool,
               guide_params=None, guide_h: jax.Array | int = 0):
    """The behaviour policy: sample from the actor, value from the critic (denormalised).
    With `guide_params`, the greedy actions of that actor in an episode's first `guide_h`
    steps instead."""
    def act(states: EnvState, key: jax.Array) -> Act:
        logits = nets.actor.apply(actor_params, states.obs)
        action = jax.random.categorical(key, logits).astype(jnp.int32)
        guided = jnp.zeros(states.t.shape, bool)
        if guide_params is not None:
            guided = states.t < guide_h
            guide = jnp.argmax(nets.actor.apply(guide_params, states.obs), -1).astype(jnp.int32)
            action = jnp.where(guided[:, None], guide, action)
        v = nets.critic.apply(critic_params, states.global_state)
        v = value_norm.denormalize(v) if value_norm_on else v
        return Act(action, Extras(losses.categorical_log_prob(logits, action), v, guided))

    return act


def updates_done(cfg: PPOConfig, ts: TrainState) -> jax.Array:
    """PPO updates `ts` has taken (the critic takes `steps_per_update` gradient steps in each)."""
    return ts.critic.step // cfg.steps_per_update


def guide_horizon(cfg: PPOConfig, update: jax.Array) -> jax.Array:
    """h of the jump start at `update`: guide_steps shrinking linearly to 0 over
    guide_updates updates (rounded up, so the guide acts for guide_steps at update 0)."""
    if not cfg.guide_steps:
        return jnp.zeros((), jnp.int32)
    left = jnp.clip(1.0 - update / cfg.guide_updates, 0.0, 1.0)
    return jnp.ceil(cfg.guide_steps * left - 1e-6).astype(jnp.int32)


def kl_weight(cfg: PPOConfig, update: jax.Array) -> jax.Array:
    """The KL term's weight at `update`: kl_coef * kl_decay**update."""
    return cfg.kl_coef * jnp.asarray(cfg.kl_decay, jnp.float32) ** update


def adapt_ent_coef(cfg: PPOConfig, coef: jax.Array, entropy: jax.Array) -> jax.Array:
    """The entropy weight after an update whose mean entropy was `entropy`."""
    if cfg.ent_target is None:
        return coef
    return coef * jnp.exp(cfg.ent_adapt * (cfg.ent_target - entropy))


def explained_variance(pred: jax.Array, target: jax.Array) -> jax.Array:
    """1 - Var(target - pred) / Var(target): 1 for a perfect critic, 0 for a constant one."""
    return 1.0 - jnp.var(target - pred) / jnp.maximum(jnp.var(target), 1e-8)


def greedy_policy(nets: Networks, actor_params):
    """Deterministic evaluation policy: argmax of the actor. (states, key) -> [B, N]."""
    return greedy(nets.actor, actor_params)


def make_update_parts(env: PursuitEnv, cfg: PPOConfig):
    """The two halves of a PPO update, for `make_update` and for timing each alone:
    collect(ts) -> (ts, tr, last_v, k_perm), the rollout under the current policy (the
    TrainState gets the new env states and key; k_perm is the key that shuffles the
    minibatches), and learn(ts, tr, last_v, k_perm) -> (ts, metrics): GAE, value
    normalisation and `epochs` x `minibatches` gradient steps."""
    nets = make_networks(env, cfg)
    n_samples = cfg.num_envs * cfg.rollout_steps
    mb_size = n_samples // cfg.minibatches

    def loss_fn(params, batch: Transition, actor_in, adv, target, old_v_norm, start_actor, ent_coef, kl_w):
        actor_params, critic_params = params
        logits = nets.actor.apply(actor_params, actor_in, built=True)  # [M, N, A]
        adv_agents = jnp.broadcast_to(adv[:, None], batch.action.shape)
        mask = ObsLayout.playing(batch.obs)  # pursuers sitting out an episode get no loss
        own = mask & ~batch.extras.guided[:, None]  # the guide's steps are not the policy's to learn
        pl, metrics = losses.ppo_policy_loss(logits, batch.action, batch.extras.log_prob, adv_agents,
                                             cfg.clip, ent_coef, own)
        if cfg.kl_coef:
            start_logits = jax.lax.stop_gradient(nets.actor.apply(start_actor, actor_in, built=True))
            kl = losses.masked_mean(losses.categorical_kl(start_logits, logits), mask)
            pl = pl + kl_w * kl
            metrics = dict(metrics, kl_loss=kl)
        v = nets.critic.apply(critic_params, batch.global_state)
        vl = losses.value_loss(v, old_v_norm, target, cfg.value_clip)
        return pl + vl, dict(metrics, value_loss=vl)

    grad_fn = jax.grad(loss_fn, has_aux=True)

    def collect(ts: TrainState):
        key, k_roll, k_perm = jax.random.split(ts.key, 3)
        guide = ts.start_actor if cfg.guide_steps else None
        act = sample_act(nets, ts.actor.params, ts.critic.params, ts.value_norm, cfg.value_norm, guide,
                         guide_horizon(cfg, updates_done(cfg, ts)))
        env_states, tr = rollout(env, act, ts.env_states, k_roll, cfg.rollout_steps)
        last_v = act(env_states, k_roll).extras.value
        return ts.replace(env_states=env_states, key=key), tr, last_v, k_perm

    def learn(ts: TrainState, tr: Transition, last_v: jax.Array, k_perm: jax.Array):
        adv, target = losses.compute_gae(tr.reward, tr.extras.value, tr.done, last_v, cfg.gamma, cfg.gae_lambda)
        # How well the critic knew these states before this update's steps: diagnostics.
        seen = {"explained_variance": explained_variance(tr.extras.value, target),
                "value_rmse": jnp.sqrt(jnp.mean((target - tr.extras.value) ** 2)), "adv_std": adv.std(),
                "guided_fraction": tr.extras.guided.mean()}
        vn = ts.value_norm.update(target) if cfg.value_norm else ts.value_norm
        norm = vn.normalize if cfg.value_norm else (lambda x: x)
        target_n, old_v_n = norm(target), norm(tr.extras.value)
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)

        # The actor's input is built once here, not in each of the epochs x minibatches steps.
        actor_in = nets.actor.input(tr.obs)
        flat = jax.tree.map(lambda x: x.reshape((n_samples,) + x.shape[2:]),
                            (tr, actor_in, adv, target_n, old_v_n))

        kl_w = kl_weight(cfg, updates_done(cfg, ts))

        def epoch(carry, k):
            def minibatch(carry, idx):
                actor, critic = carry
                grads, m = grad_fn((actor.params, critic.params), *jax.tree.map(lambda x: x[idx], flat),
                                   ts.start_actor, ts.ent_coef, kl_w)
                return (actor.apply_gradients(grads=grads[0]), critic.apply_gradients(grads=grads[1])), m

            perm = jax.random.permutation(k, n_samples).reshape(cfg.minibatches, mb_size)
            return jax.lax.scan(minibatch, carry, perm)

        (actor, critic), m = jax.lax.scan(epoch, (ts.actor, ts.critic), jax.random.split(k_perm, cfg.epochs))
        metrics = jax.tree.map(jnp.mean, m)
        metrics.update(episode_summary(tr))
        # KL(start || policy) after the update, on the rollout's first states (one per env): a
        # sample of 1/T of the rollout, so the diagnostic costs the update next to nothing.
        first = actor_in[0]
        kl_start = losses.masked_mean(losses.categorical_kl(
            nets.actor.apply(ts.start_actor, first, built=True),
            nets.actor.apply(actor.params, first, built=True)), ObsLayout.playing(tr.obs[0]))
        metrics.update(seen, kl_to_start=kl_start, kl_weight=kl_w, ent_coef=ts.ent_coef)
        ts = ts.replace(actor=actor, critic=critic, value_norm=vn, env_steps=ts.env_steps + n_samples,
                        episodes=ts.episodes + tr.done.sum(),
                        ent_coef=adapt_ent_coef(cfg, ts.ent_coef, metrics["entropy"]))
        return ts, metrics

    return collect, learn


def make_update(env: PursuitEnv, cfg: PPOConfig):
    """One PPO update: rollout, GAE, `epochs` x `minibatches` gradient steps.
    TrainState -> (TrainState, metrics)."""
    collect, learn = make_update_parts(env, cfg)

    def update(ts: TrainState, _):
        return learn(*collect(ts))

    return update


def make_train_iteration(env: PursuitEnv, cfg: PPOConfig):
    """jit of `updates_per_iteration` PPO updates: TrainState -> (TrainState, metrics),
    metrics averaged over the updates that finished episodes where relevant."""
    update = make_update(env, cfg)

    def iteration(ts: TrainState):
        ts, m = jax.lax.scan(update, ts, None, length=cfg.updates_per_iteration)
        w = m["episodes"]
        out = {k: v.mean() for k, v in m.items() if not k.startswith("train_") and k != "episodes"}
        for k in ("train_success_rate", "train_episode_return", "train_episode_length"):
            out[k] = (m[k] * w).sum() / jnp.maximum(w.sum(), 1)
        out["episodes"] = w.sum()
        return ts, out

    return jax.jit(iteration, donate_argnums=0)
