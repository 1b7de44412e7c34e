"""Replay memory `D_mem` as a pytree of fixed-size device arrays.

Fixed shapes let insertion and sampling live inside `jit`/`lax.scan`/`vmap` (the 50 updates
per environment step are one compiled call). Rows are raw facts of the interaction - who
acted (`f_demo`, `f_demo_next`), the task reward, `terminated` - never derived flags or
rewards: those are computed from the rows by `reil.algorithms.flags` at update time.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp


class Batch(NamedTuple):
    obs: jax.Array
    action: jax.Array
    r_task: jax.Array
    next_obs: jax.Array
    terminated: jax.Array
    f_demo: jax.Array
    f_demo_next: jax.Array


class ReplayBuffer(NamedTuple):
    data: Batch  # each field has leading dimension `capacity`
    size: jax.Array  # rows filled, <= capacity
    ptr: jax.Array  # next row to write (ring)
    demo_idx: jax.Array  # ring of row indices whose f_demo == 1 (HG-DAgger samples these)
    demo_size: jax.Array
    demo_ptr: jax.Array


# One replay memory lives whole in device memory and is written whole into every checkpoint
# (after every episode; `reil.data.rundir`, serialised in host memory first), so it must fit
# beside its serialised copy on a modest machine: 4 GiB is a sixth of the development machine's
# 23 GiB, and 40x the paper's CartPole memory (60,000 rows of 14 floats is 3.4 MB).
MEMORY_LIMIT_BYTES = 4 * 2**30


def row_bytes(obs_dim: int, act_dim: int) -> int:
    """Bytes of one row of `buffer_init`'s memory: obs, next_obs, action, four scalars, the demo ring."""
    return 4 * (2 * int(obs_dim) + int(act_dim) + 4) + 4


def check_memory_size(capacity: int, obs_dim: int, act_dim: int) -> None:
    """A memory of `capacity` rows must fit `MEMORY_LIMIT_BYTES`: one ValueError line otherwise,
    before anything is allocated or written."""
    need = int(capacity) * row_bytes(obs_dim, act_dim)
    if need > MEMORY_LIMIT_BYTES:
        most = MEMORY_LIMIT_BYTES // row_bytes(obs_dim, act_dim)
        raise ValueError(f"buffer_capacity={capacity} rows of {row_bytes(obs_dim, act_dim)} bytes is {need / 2**30:.1f} GiB, "
                         f"over the replay memory's limit of {MEMORY_LIMIT_BYTES / 2**30:.0f} GiB "
                         f"(reil.data.buffer.MEMORY_LIMIT_BYTES); at most {most} rows here")


def buffer_init(capacity: int, obs_dim: int, act_dim: int) -> ReplayBuffer:
    f = jnp.float32
    data = Batch(
        obs=jnp.zeros((capacity, obs_dim), f), action=jnp.zeros((capacity, act_dim), f),
        r_task=jnp.zeros((capacity,), f), next_obs=jnp.zeros((capacity, obs_dim), f),
        terminated=jnp.zeros((capacity,), f), f_demo=jnp.zeros((capacity,), f),
        f_demo_next=jnp.zeros((capacity,), f),
    )
    z = lambda: jnp.zeros((), jnp.int32)  # noqa: E731 - distinct arrays: the memory is donated
    return ReplayBuffer(data, z(), z(), jnp.zeros((capacity,), jnp.int32), z(), z())


def capacity(buf: ReplayBuffer) -> int:
    return buf.data.r_task.shape[0]


def buffer_add(buf: ReplayBuffer, row: Batch) -> ReplayBuffer:
    """Append one transition (fields without the leading dimension)."""
    cap = capacity(buf)
    data = jax.tree.map(lambda a, x: a.at[buf.ptr].set(jnp.asarray(x, a.dtype)), buf.data, row)
    is_demo = jnp.asarray(row.f_demo, jnp.float32) > 0.5
    demo_idx = jnp.where(is_demo, buf.demo_idx.at[buf.demo_ptr].set(buf.ptr), buf.demo_idx)
    demo_ptr = jnp.where(is_demo, (buf.demo_ptr + 1) % cap, buf.demo_ptr)
    demo_size = jnp.where(is_demo, jnp.minimum(buf.demo_size + 1, cap), buf.demo_size)
    return ReplayBuffer(data, jnp.minimum(buf.size + 1, cap), (buf.ptr + 1) % cap, demo_idx, demo_size, demo_ptr)


def buffer_sample(buf: ReplayBuffer, key: jax.Array, batch_size, supervisor_only: bool = False) -> Batch:
    """Uniform minibatch over all rows, or over supervisor rows only. `batch_size` may be a
    shape, e.g. `(n_updates, batch)` to draw every minibatch of a call in one gather.

    A supervisor-row index can go stale once the ring overwrites its row; the learner weights
    BC by the sampled row's own `f_demo`, so a stale agent row then counts zero.
    """
    shape = (batch_size,) if isinstance(batch_size, int) else tuple(batch_size)
    if supervisor_only:
        j = jax.random.randint(key, shape, 0, jnp.maximum(buf.demo_size, 1))
        idx = buf.demo_idx[j]
    else:
        idx = jax.random.randint(key, shape, 0, jnp.maximum(buf.size, 1))
    return jax.tree.map(lambda a: a[idx], buf.data)
