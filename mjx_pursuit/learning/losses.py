"""GAE, value normalisation and the losses, one copy each for every algorithm.

We write GAE here rather than take rlax's: rlax's estimator works on one trajectory
with a discount per step, which is the same recursion; ours scans [T, B] at once with
the env's auto-reset `done` mask, and the TD target of BCTD is this same function.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


def compute_gae(reward: jax.Array, value: jax.Array, done: jax.Array, last_value: jax.Array,
                gamma: float, lam: float) -> tuple[jax.Array, jax.Array]:
    """Generalised advantage estimation over a rollout with auto-reset.

    Args:
      reward, value, done: [T, B]; done[t] means step t ended its episode, so nothing
        is bootstrapped across it (episode-limit ends included: the critic sees time).
      last_value: [B], the value of the state after the last step.
    Returns: (advantages [T, B], value targets = advantages + value [T, B]).
    """
    def body(carry, x):
        adv_next, v_next = carry
        r, v, d = x
        keep = 1.0 - d.astype(r.dtype)
        delta = r + gamma * v_next * keep - v
        adv = delta + gamma * lam * keep * adv_next
        return (adv, v), adv

    init = (jnp.zeros_like(last_value), last_value)
    _, adv = jax.lax.scan(body, init, (reward, value, done), reverse=True)
    return adv, adv + value


@struct.dataclass
class ValueNorm:
    """Running mean and variance of value targets (MAPPO's value normalisation): the
    critic predicts normalised values; `denormalize` maps them back."""

    mean: jax.Array  # []
    mean_sq: jax.Array  # []
    weight: jax.Array  # [] debiasing weight of the exponential averages
    beta: float = struct.field(pytree_node=False, default=0.99999)

    @classmethod
    def create(cls, beta: float = 0.99999) -> ValueNorm:
        # Three distinct buffers: the train state is donated, and a buffer shared by two
        # leaves cannot be donated twice.
        return cls(*(jnp.zeros((), jnp.float32) for _ in range(3)), beta)

    def update(self, x: jax.Array) -> ValueNorm:
        b = self.beta
        return self.replace(mean=b * self.mean + (1 - b) * x.mean(),
                            mean_sq=b * self.mean_sq + (1 - b) * (x**2).mean(),
                            weight=b * self.weight + (1 - b))

    def stats(self) -> tuple[jax.Array, jax.Array]:
        w = jnp.maximum(self.weight, 1e-5)
        mean, mean_sq = self.mean / w, self.mean_sq / w
        return mean, jnp.sqrt(jnp.maximum(mean_sq - mean**2, 1e-2))

    def normalize(self, x: jax.Array) -> jax.Array:
        mean, std = self.stats()
        return (x - mean) / std

    def denormalize(self, x: jax.Array) -> jax.Array:
        mean, std = self.stats()
        return x * std + mean


def categorical_log_prob(logits: jax.Array, action: jax.Array) -> jax.Array:
    """log pi(action) for logits [..., A] and integer actions [...]."""
    logp = jax.nn.log_softmax(logits)
    return jnp.take_along_axis(logp, action[..., None], axis=-1)[..., 0]


def categorical_entropy(logits: jax.Array) -> jax.Array:
    logp = jax.nn.log_softmax(logits)
    return -(jnp.exp(logp) * logp).sum(-1)


def categorical_kl(p_logits: jax.Array, q_logits: jax.Array) -> jax.Array:
    """KL(p || q) of categoricals given by logits [..., A] -> [...]."""
    logp, logq = jax.nn.log_softmax(p_logits), jax.nn.log_softmax(q_logits)
    return (jnp.exp(logp) * (logp - logq)).sum(-1)


def masked_mean(x: jax.Array, mask: jax.Array | None, axis: int | None = None) -> jax.Array:
    """The mean of x over `axis` (every axis for None), of the entries where mask holds
    (all of them for None); zero where none does. mask lines up with x's leading axes
    and holds for its trailing ones alike: a mask [..., R] of rows h [..., R, D]."""
    if mask is None:
        return x.mean(axis)
    m = jnp.broadcast_to(jnp.reshape(mask, mask.shape + (1,) * (x.ndim - mask.ndim)), x.shape)
    return jnp.where(m, x, 0).sum(axis) / jnp.maximum(m.sum(axis), 1)


def ppo_policy_loss(logits: jax.Array, action: jax.Array, old_log_prob: jax.Array,
                    advantage: jax.Array, clip: float, ent_coef: float,
                    mask: jax.Array | None = None) -> tuple[jax.Array, dict]:
    """PPO's clipped surrogate with an entropy bonus. logits [..., A]; action,
    old_log_prob, advantage [...] (one advantage per agent-step); mask [...] the
    agent-steps that count (None: all). Returns loss, metrics."""
    log_prob = categorical_log_prob(logits, action)
    ratio = jnp.exp(log_prob - old_log_prob)
    surrogate = jnp.minimum(ratio * advantage, jnp.clip(ratio, 1 - clip, 1 + clip) * advantage)
    entropy = masked_mean(categorical_entropy(logits), mask)
    loss = -masked_mean(surrogate, mask) - ent_coef * entropy
    return loss, {
        "policy_loss": -masked_mean(surrogate, mask),
        "entropy": entropy,
        "approx_kl": masked_mean((ratio - 1) - jnp.log(ratio), mask),
        "clip_fraction": masked_mean(jnp.abs(ratio - 1) > clip, mask),
    }


def value_loss(pred: jax.Array, old_pred: jax.Array, target: jax.Array, clip: float | None) -> jax.Array:
    """Half the mean squared error to `target`, PPO-clipped around `old_pred` if clip."""
    err = (pred - target) ** 2
    if clip is not None:
        clipped = old_pred + jnp.clip(pred - old_pred, -clip, clip)
        err = jnp.maximum(err, (clipped - target) ** 2)
    return 0.5 * err.mean()


def bc_loss(logits: jax.Array, expert_action: jax.Array, smoothing: float = 0.0,
            mask: jax.Array | None = None) -> tuple[jax.Array, jax.Array]:
    """Cross-entropy to the expert's actions, with the target spread by `smoothing` over
    all actions (label smoothing), and the accuracy of argmax. [..., A], [...]; mask [...]
    the agent-steps that count (None: all)."""
    n = logits.shape[-1]
    target = jax.nn.one_hot(expert_action, n) * (1.0 - smoothing) + smoothing / n
    loss = masked_mean(-(target * jax.nn.log_softmax(logits)).sum(-1), mask)
    acc = masked_mean(jnp.argmax(logits, -1) == expert_action, mask)
    return loss, acc
