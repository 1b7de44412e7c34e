"""MLP actor and twin critics (SPEC 3: 4-100-100, SiLU, tanh-squashed action).

Layers are initialised like PyTorch's `nn.Linear` (weights and biases uniform in
+-1/sqrt(fan_in)), the networks of the authors' runs and of `shared/reference`: Flax's
default (LeCun normal, zero bias) starts the 1e-6-learning-rate actor from a different place.
"""
from __future__ import annotations

from typing import Callable, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

ACTIVATION_FNS: dict[str, Callable] = {"silu": nn.silu, "relu": nn.relu, "tanh": jnp.tanh, "elu": nn.elu}


def _torch_uniform(fan_in: int):
    bound = 1.0 / jnp.sqrt(jnp.maximum(fan_in, 1))

    def init(key, shape, dtype=jnp.float32):
        return jax.random.uniform(key, shape, dtype, -bound, bound)

    return init


class TorchDense(nn.Module):
    features: int

    @nn.compact
    def __call__(self, x):
        fan_in = x.shape[-1]
        kernel = self.param("kernel", _torch_uniform(fan_in), (fan_in, self.features))
        bias = self.param("bias", _torch_uniform(fan_in), (self.features,))
        return x @ kernel + bias


class MLP(nn.Module):
    hidden: Sequence[int]
    out: int
    activation: str = "silu"

    @nn.compact
    def __call__(self, x):
        act = ACTIVATION_FNS[self.activation]
        for h in self.hidden:
            x = act(TorchDense(h)(x))
        return TorchDense(self.out)(x)


class Actor(nn.Module):
    """Deterministic policy `pi(s)` within `[low, high]`."""

    act_dim: int
    hidden: Sequence[int] = (100, 100)
    activation: str = "silu"
    squash: str = "tanh"
    low: float | Sequence[float] = -1.0
    high: float | Sequence[float] = 1.0

    @nn.compact
    def __call__(self, obs):
        u = MLP(self.hidden, self.act_dim, self.activation)(obs)
        low, high = jnp.asarray(self.low, jnp.float32), jnp.asarray(self.high, jnp.float32)
        if self.squash == "tanh":
            return low + (jnp.tanh(u) + 1.0) * 0.5 * (high - low)
        return jnp.clip(u, low, high)


class Critic(nn.Module):
    """`Q(s, a)`; the learner holds two stacked copies (twin critics)."""

    hidden: Sequence[int] = (100, 100)
    activation: str = "silu"

    @nn.compact
    def __call__(self, obs, action):
        return MLP(self.hidden, 1, self.activation)(jnp.concatenate([obs, action], axis=-1))[..., 0]
