"""Parameters with their optimiser: `flax.training.train_state.TrainState`, built here once
per setting, so every algorithm takes its gradient steps through `apply_gradients`.

The optimiser is static data of a TrainState (part of its tree structure, compared when a
compiled program is looked up), so `adam` returns the same object for the same setting:
a TrainState restored from a checkpoint then runs the programs compiled for a fresh one.
"""

from __future__ import annotations

import functools

import jax.numpy as jnp
import optax
from flax.training.train_state import TrainState


@functools.cache
def adam(lr: float, max_grad_norm: float, eps: float = 1e-8, decay_steps: int | None = None,
         warmup_steps: int = 0, hold_steps: int = 0) -> optax.GradientTransformation:
    """Adam after clipping the gradients to `max_grad_norm` (global norm). The learning rate
    is 0 for `hold_steps` gradient steps (the parameters stay exactly as they are), then
    `lr`, ramped linearly from 0 over `warmup_steps` and, with `decay_steps`, decayed to 0
    by a cosine over that many steps after the hold and the ramp."""
    schedule = optax.cosine_decay_schedule(lr, decay_steps) if decay_steps else optax.constant_schedule(lr)
    if warmup_steps:
        schedule = optax.join_schedules([optax.linear_schedule(0.0, lr, warmup_steps), schedule], [warmup_steps])
    if hold_steps:
        schedule = optax.join_schedules([optax.constant_schedule(0.0), schedule], [hold_steps])
    return optax.chain(optax.clip_by_global_norm(max_grad_norm), optax.adam(schedule, eps=eps))


def train_state(params, tx: optax.GradientTransformation) -> TrainState:
    """A fresh TrainState of `params` under `tx` (no apply_fn: the networks are applied by
    their modules, and a TrainState's static fields must compare equal across builds)."""
    return TrainState.create(apply_fn=None, params=params, tx=tx).replace(step=jnp.zeros((), jnp.int32))
