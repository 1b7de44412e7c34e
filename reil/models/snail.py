"""MimeticSNAIL (SPEC 5): a demonstration-conditioned SNAIL for the actor and the critic.

Per frame: encoder (CNN for 30x40 RGB, MLP for vector observations) -> 100-d latent, plus
`f_demo_{t-1}` (and optionally `a_{t-1}`) -> TCBlock(75, 30) -> AttentionBlock(16, 16) with
ALiBi over restarting time indices -> TCBlock(75, 30) -> head. Channels 101 -> 311 -> 327 -> 537.

A sequence is the demonstration followed by the current episode, padded at the *end* only: the
model is causal, so right padding never reaches a real frame, and a fresh inference cache (zero
conv buffers) is exactly the zero left-padding of the full pass.

Two ways to run the same parameters:
  * `model.apply(params, inputs)`: the full sequence `(B, T, ...)` (training);
  * `model.apply(params, inputs_t, cache, method=MimeticSNAIL.step)`: one frame `(B, ...)` with a
    cache (per-dense-block conv buffers, attention K/V/t), for the 2 Hz control loop.
Both compute the same numbers (tests/test_snail.py checks it to float32 tolerance).
"""
from __future__ import annotations

import math
from typing import NamedTuple, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

from reil.models.mlp import TorchDense, _torch_uniform


class Inputs(NamedTuple):
    """Per-frame model inputs; `(B, T, ...)` for the full pass, `(B, ...)` for `step`."""

    obs: jax.Array  # images (..., H, W, C) HWC, uint8 or float in [0, 1]; or vectors (..., obs_dim)
    f_demo_prev: jax.Array  # (...,) who acted on the previous frame of the segment
    t: jax.Array  # (...,) time index, [1..T_demo, 1..t]
    prev_action: jax.Array | None = None  # (..., act_dim), only read when the model has prev_action=True
    action: jax.Array | None = None  # (..., act_dim), the critic's query action a_t


class SNAILCache(NamedTuple):
    conv1: tuple  # per dense block of the first TCBlock: ring buffer (B, dilation, C_in)
    conv2: tuple  # the same for the second TCBlock
    k: jax.Array  # (B, capacity, key_size)
    v: jax.Array  # (B, capacity, value_size)
    t: jax.Array  # (B, capacity) time indices of the cached frames
    pos: jax.Array  # () frames processed since the cache was made


def n_dense_blocks(length: int) -> int:
    return max(1, math.ceil(math.log2(length)))


class DenseBlock(nn.Module):
    """Kernel-2 dilated causal convolution pair, gated `tanh * sigmoid`, concatenated to its input.

    `y_t = W_now x_t + W_past x_{t-d} + b`; filter and gate are one matrix of 2*filters columns.
    """

    in_features: int
    dilation: int
    filters: int

    def setup(self):
        # PyTorch Conv1d init: fan_in = in_channels * kernel_size.
        init = _torch_uniform(2 * self.in_features)
        shape = (self.in_features, 2 * self.filters)
        self.w_now = self.param("w_now", init, shape)
        self.w_past = self.param("w_past", init, shape)
        self.b = self.param("b", init, (2 * self.filters,))

    def _gate(self, now, past):
        z = now @ self.w_now + past @ self.w_past + self.b
        f, g = jnp.split(z, 2, axis=-1)
        return jnp.tanh(f) * nn.sigmoid(g)

    def __call__(self, x):
        d, n = self.dilation, x.shape[1]
        past = jnp.pad(x, ((0, 0), (d, 0), (0, 0)))[:, :n]
        return jnp.concatenate([x, self._gate(x, past)], axis=-1)

    def step(self, x, buf, pos):
        # Ring of the last `d` inputs: slot pos % d holds frame pos - d (zeros before the start).
        slot = pos % self.dilation
        past = jax.lax.dynamic_index_in_dim(buf, slot, axis=1, keepdims=False)
        buf = jax.lax.dynamic_update_index_in_dim(buf, x, slot, axis=1)
        return jnp.concatenate([x, self._gate(x, past)], axis=-1), buf


class TCBlock(nn.Module):
    """ceil(log2 L) dense blocks, dilations 1, 2, ..., 2^(n-1): every lag 0..2^n - 1 is reachable.

    SNAIL's paper-literal dilations 2, 4, ..., 2^n reach only even lags (SPEC 5).
    """

    in_features: int
    length: int
    filters: int

    def setup(self):
        self.blocks = [DenseBlock(self.in_features + i * self.filters, 2**i, self.filters)
                       for i in range(n_dense_blocks(self.length))]

    @property
    def out_features(self) -> int:
        return self.in_features + n_dense_blocks(self.length) * self.filters

    def __call__(self, x):
        for blk in self.blocks:
            x = blk(x)
        return x

    def step(self, x, bufs, pos):
        new = []
        for blk, buf in zip(self.blocks, bufs):
            x, buf = blk.step(x, buf, pos)
            new.append(buf)
        return x, tuple(new)


def softplus_inverse(y: float) -> float:
    return y + math.log(-math.expm1(-y))


class AttentionBlock(nn.Module):
    """Single-head causal attention with ALiBi, `softmax(QK^T/sqrt(k) - m|t_i - t_j| + M) V`.

    The full `|t_i - t_j|` matrix is built from the time indices: with `t` restarting at 1 where
    the episode starts, the usual row-independent ALiBi shortcut (bias = -m (i - j)) would be wrong.
    `m = softplus(m_raw)` keeps the slope positive whatever the optimiser does.
    """

    in_features: int
    key_size: int = 16
    value_size: int = 16
    slope_init: float = 0.1

    def setup(self):
        self.query = TorchDense(self.key_size)
        self.key = TorchDense(self.key_size)
        self.value = TorchDense(self.value_size)
        self.m_raw = self.param("m_raw", lambda _: jnp.asarray(softplus_inverse(self.slope_init), jnp.float32))

    @property
    def slope(self):
        return nn.softplus(self.m_raw)

    def _qkv(self, x):
        return self.query(x) / math.sqrt(self.key_size), self.key(x), self.value(x)

    def __call__(self, x, t):
        q, k, v = self._qkv(x)
        n = x.shape[1]
        logits = jnp.einsum("bik,bjk->bij", q, k) - self.slope * jnp.abs(t[:, :, None] - t[:, None, :])
        causal = jnp.tril(jnp.ones((n, n), bool))
        w = jax.nn.softmax(jnp.where(causal, logits, -jnp.inf), axis=-1)
        return jnp.concatenate([x, jnp.einsum("bij,bjv->biv", w, v)], axis=-1)

    def step(self, x, t, ck, cv, ct, pos):
        q, k, v = self._qkv(x)
        ck = jax.lax.dynamic_update_index_in_dim(ck, k, pos, axis=1)
        cv = jax.lax.dynamic_update_index_in_dim(cv, v, pos, axis=1)
        ct = jax.lax.dynamic_update_index_in_dim(ct, t, pos, axis=1)
        logits = jnp.einsum("bk,bjk->bj", q, ck) - self.slope * jnp.abs(t[:, None] - ct)
        valid = jnp.arange(ck.shape[1]) <= pos
        w = jax.nn.softmax(jnp.where(valid[None], logits, -jnp.inf), axis=-1)
        return jnp.concatenate([x, jnp.einsum("bj,bjv->bv", w, cv)], axis=-1), (ck, cv, ct)


class CNNEncoder(nn.Module):
    """3x30x40 -> conv 16 4x4/2 -> conv 32 4x4/2 (6x8x32 = 1536) -> FC 100 -> FC 100.

    Frames are encoded independently (no BatchNorm: batch statistics over time leak the future).
    """

    latent: int = 100

    @nn.compact
    def __call__(self, x):
        if x.dtype == jnp.uint8:
            x = x.astype(jnp.float32) / 255.0
        lead = x.shape[:-3]
        x = x.reshape((-1,) + x.shape[-3:])
        x = nn.relu(nn.Conv(16, (4, 4), strides=(2, 2), padding="VALID")(x))
        x = nn.relu(nn.Conv(32, (4, 4), strides=(2, 2), padding="VALID")(x))
        x = x.reshape(x.shape[0], -1)
        x = nn.relu(TorchDense(self.latent)(x))
        x = nn.relu(TorchDense(self.latent)(x))
        return x.reshape(lead + (self.latent,))


class MLPEncoder(nn.Module):
    """Vector observations (CartPole) -> FC 100 -> FC 100, so the same sequence model applies."""

    latent: int = 100

    @nn.compact
    def __call__(self, x):
        x = nn.relu(TorchDense(self.latent)(x.astype(jnp.float32)))
        return nn.relu(TorchDense(self.latent)(x))


class MimeticSNAIL(nn.Module):
    """The actor (`head="actor"`: `(a, f_tf_logit)`) or one critic (`head="critic"`: `Q`).

    The critic's query action `a_t` enters at the head, concatenated to the frame's SNAIL
    features (scaled to [-1, 1]) and followed by one hidden layer, not into the causal trunk: in
    one full pass every frame is its own query, and an action fed into the trunk at frame t
    would leak into the history of frames > t (where the executed action belongs). The hidden
    layer is a deviation from SNAIL's linear head: a Q linear in `a` has a constant `dQ/da` and
    would push the actor to the action bounds.
    """

    head: str = "actor"
    act_dim: int = 2
    low: Sequence[float] = (-0.1, -0.4)
    high: Sequence[float] = (0.1, 0.4)
    encoder: str = "cnn"
    latent: int = 100
    prev_action: bool = False
    tc_length: int = 75
    tc_filters: int = 30
    key_size: int = 16
    value_size: int = 16
    critic_hidden: int = 100
    slope_init: float = 0.1
    critic_action: str = "scaled"
    """How the critic's query action enters its head: "scaled" to [-1, 1] per dimension (ours),
    or "raw", in the action's own units (m/s, rad/s), as the authors' critic takes it
    (`SequenceLearner.critic_action` says what that changes)."""

    @property
    def in_features(self) -> int:
        return self.latent + 1 + (self.act_dim if self.prev_action else 0)

    def setup(self):
        if self.head not in ("actor", "critic"):
            raise ValueError(f"head must be 'actor' or 'critic', got {self.head!r}")
        if self.critic_action not in ("scaled", "raw"):
            raise ValueError(f"critic_action must be 'scaled' or 'raw', got {self.critic_action!r}")
        self.enc = {"cnn": CNNEncoder, "mlp": MLPEncoder}[self.encoder](self.latent)
        c0 = self.in_features
        self.tc1 = TCBlock(c0, self.tc_length, self.tc_filters)
        c1 = c0 + n_dense_blocks(self.tc_length) * self.tc_filters
        self.attn = AttentionBlock(c1, self.key_size, self.value_size, self.slope_init)
        c2 = c1 + self.value_size
        self.tc2 = TCBlock(c2, self.tc_length, self.tc_filters)
        if self.head == "actor":
            self.out = TorchDense(self.act_dim + 1)
        else:
            self.hidden = TorchDense(self.critic_hidden) if self.critic_hidden > 0 else None
            self.out = TorchDense(1)

    # ------------------------------------------------------------------ pieces
    def _frame_input(self, inp: Inputs):
        parts = [self.enc(inp.obs), inp.f_demo_prev[..., None].astype(jnp.float32)]
        if self.prev_action:
            parts.append(self._scale(inp.prev_action))
        return jnp.concatenate(parts, axis=-1)

    def _scale(self, a):
        low, high = jnp.asarray(self.low, jnp.float32), jnp.asarray(self.high, jnp.float32)
        return (a - (low + high) / 2.0) / ((high - low) / 2.0)

    def _head(self, h, inp: Inputs):
        if self.head == "actor":
            z = self.out(h)
            low, high = jnp.asarray(self.low, jnp.float32), jnp.asarray(self.high, jnp.float32)
            a = low + (jnp.tanh(z[..., : self.act_dim]) + 1.0) * 0.5 * (high - low)
            return a, z[..., self.act_dim]
        a = self._scale(inp.action) if self.critic_action == "scaled" else inp.action.astype(jnp.float32)
        z = jnp.concatenate([h, a], axis=-1)
        if self.hidden is not None:
            z = nn.relu(self.hidden(z))
        return self.out(z)[..., 0]

    # ------------------------------------------------------------------ full pass
    def stages(self, inp: Inputs) -> dict:
        """Every stage's output `(B, T, C)`: input (101), tc1 (311), attention (327), tc2 (537)."""
        x0 = self._frame_input(inp)
        x1 = self.tc1(x0)
        x2 = self.attn(x1, inp.t.astype(jnp.float32))
        x3 = self.tc2(x2)
        return {"input": x0, "tc1": x1, "attention": x2, "tc2": x3}

    def __call__(self, inp: Inputs):
        return self._head(self.stages(inp)["tc2"], inp)

    # ------------------------------------------------------------------ cached step
    def step(self, inp: Inputs, cache: SNAILCache):
        """One frame per batch element; returns `(output, new_cache)`."""
        x = self._frame_input(inp)
        x, conv1 = self.tc1.step(x, cache.conv1, cache.pos)
        x, (k, v, t) = self.attn.step(x, inp.t.astype(jnp.float32), cache.k, cache.v, cache.t, cache.pos)
        x, conv2 = self.tc2.step(x, cache.conv2, cache.pos)
        return self._head(x, inp), SNAILCache(conv1, conv2, k, v, t, cache.pos + 1)

    def slope(self):
        return self.attn.slope


def init_cache(model: MimeticSNAIL, batch: int, capacity: int) -> SNAILCache:
    """An empty cache for `capacity` frames (demonstration plus episode) per batch element."""
    nb, f = n_dense_blocks(model.tc_length), model.tc_filters
    c0 = model.in_features
    c1 = c0 + nb * f
    c2 = c1 + model.value_size

    def bufs(c):
        return tuple(jnp.zeros((batch, 2**i, c + i * f), jnp.float32) for i in range(nb))

    return SNAILCache(
        conv1=bufs(c0), conv2=bufs(c2),
        k=jnp.zeros((batch, capacity, model.key_size), jnp.float32),
        v=jnp.zeros((batch, capacity, model.value_size), jnp.float32),
        t=jnp.zeros((batch, capacity), jnp.float32),
        pos=jnp.zeros((), jnp.int32),
    )


__all__ = ["MimeticSNAIL", "Inputs", "SNAILCache", "init_cache", "DenseBlock", "TCBlock", "AttentionBlock",
           "CNNEncoder", "MLPEncoder", "n_dense_blocks"]
