"""The layers every network here is made of: a tanh MLP with orthogonal initialisation,
and the two-layer embedding the entity networks give each row.

`dtype` is the dtype the hidden layers compute and keep activations in (parameters stay
float32; an MLP's output layer computes in float32): bfloat16 halves the activation
traffic that bounds a PPO update on a GPU.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np


class MLP(nn.Module):
    hidden: Sequence[int]
    out: int
    out_scale: float = 1.0  # orthogonal gain of the last layer
    dtype: Any = jnp.float32  # hidden layers' computation and activations; parameters are float32

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for h in self.hidden:
            x = nn.tanh(nn.Dense(h, kernel_init=nn.initializers.orthogonal(np.sqrt(2)), dtype=self.dtype)(x))
        # The head computes in float32: logits and values keep their precision (PPO ratios,
        # greedy ties, value targets), at the cost of one small layer.
        return nn.Dense(self.out, kernel_init=nn.initializers.orthogonal(self.out_scale), dtype=jnp.float32)(x)


class Embed(nn.Module):
    """Two tanh layers of `width`: [..., F] -> [..., width]."""

    width: int
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, x):
        init = nn.initializers.orthogonal(np.sqrt(2))
        x = nn.tanh(nn.Dense(self.width, kernel_init=init, dtype=self.dtype)(x))
        return nn.tanh(nn.Dense(self.width, kernel_init=init, dtype=self.dtype)(x))
