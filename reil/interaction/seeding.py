"""Every random number of a run is a pure function of `(seed, episode)` or `(seed, env_step)`.

So a resumed run needs only its counters to continue exactly, and the vectorised benchmark can
draw the very same reset states and exploration noise as `reil train` for the same seed:
- reset of episode `e`: `env.reset(seed=episode_seed(seed, e))`;
- exploration noise of global environment step `g`: row `g` of `noise_table(seed, ...)`;
- learner updates after global step `g`: `train_key(seed, g)`.
"""
from __future__ import annotations

import jax
import numpy as np

NOISE_CHUNK = 10_000  # noise rows are generated in chunks: row g lives in chunk g // NOISE_CHUNK


def episode_seed(seed: int, episode: int) -> int:
    """The `env.reset(seed=...)` of episode `episode` (0-based)."""
    return int(np.random.SeedSequence([seed, episode, 0]).generate_state(1)[0])


def _noise_chunk(seed: int, chunk: int, act_dim: int) -> np.ndarray:
    return np.random.default_rng(np.random.SeedSequence([seed, chunk, 1])).standard_normal((NOISE_CHUNK, act_dim))


def noise_table(seed: int, start: int, n: int, act_dim: int) -> np.ndarray:
    """Standard-normal exploration noise of global steps `start .. start+n-1`, shape (n, act_dim)."""
    if n <= 0:
        return np.zeros((0, act_dim))
    first, last = start // NOISE_CHUNK, (start + n - 1) // NOISE_CHUNK
    rows = np.concatenate([_noise_chunk(seed, c, act_dim) for c in range(first, last + 1)])
    off = start - first * NOISE_CHUNK
    return rows[off:off + n]


class StepNoise:
    """The loop's noise source: `standard_normal(shape)` returns the row of the next global step."""

    def __init__(self, seed: int, act_dim: int, start: int = 0):
        self.seed, self.act_dim, self.g = seed, act_dim, start
        self._chunk_id, self._chunk = -1, None

    def standard_normal(self, shape) -> np.ndarray:
        c = self.g // NOISE_CHUNK
        if c != self._chunk_id:
            self._chunk_id, self._chunk = c, _noise_chunk(self.seed, c, self.act_dim)
        row = self._chunk[self.g - c * NOISE_CHUNK]
        self.g += 1
        return row.reshape(shape)


def learner_key(seed: int) -> jax.Array:
    return jax.random.PRNGKey(seed)


def train_key(seed: int, env_step: int) -> jax.Array:
    """The key of the learner updates that follow global environment step `env_step` (0-based)."""
    return jax.random.fold_in(jax.random.PRNGKey(seed), env_step)


# ---------------------------------------------------------------------- named streams
# Resets beside the training episodes' (`episode_seed(seed, e)`) come from the same function at
# an index offset, one offset per stream, so that no two streams of one seed meet in a run of
# fewer than a million episodes.
DEMO_EPISODE_OFFSET = 1_000_000
"""Whole-task supervisor demonstrations (the CartPole `-pretrained` phase, whose noise is that of
seed `seed + DEMO_EPISODE_OFFSET`; navigation's "expert" demonstrations and offline BC data)."""
PRETRAIN_BC_STREAM = -1 & 0x7FFFFFFF
"""`pretrain_key`'s stream: BC pre-training on the demonstrations (the `-pretrained` variants)."""
EVAL_EPISODE_OFFSET = 2_000_000
"""Evaluation episodes (`reil eval`, the navigation offline rows)."""
QUEUE_EPISODE_OFFSET = 3_000_000
"""The tasks of `reil run --tasks` (`reil.protocols.nav.run_task_queue`)."""
EPOCHS_STREAM = 0x7E90C
"""`epochs_key`'s stream: beside `train_key(seed, g)`, which folds in environment steps."""
OFFLINE_STREAM = 0x0FF
"""`offline_key`'s stream (`reil train --offline`, navigation offline training)."""


def pretrain_key(seed: int) -> jax.Array:
    """The key of a run's BC pre-training updates (`Learner.pretrain_bc`)."""
    return jax.random.fold_in(learner_key(seed), PRETRAIN_BC_STREAM)


def demo_episode_seed(seed: int, index: int) -> int:
    """The reset of whole-task demonstration `index` of run seed `seed`."""
    return episode_seed(seed, DEMO_EPISODE_OFFSET + index)


def eval_episode_seed(seed: int, index: int) -> int:
    """The reset of evaluation episode `index` under evaluation seed `seed`."""
    return episode_seed(seed, EVAL_EPISODE_OFFSET + index)


def queue_episode_seed(seed: int, index: int) -> int:
    """The reset of the `index`-th task of a task queue."""
    return episode_seed(seed, QUEUE_EPISODE_OFFSET + index)


def epochs_key(seed: int, episode: int) -> jax.Array:
    """The key of the between-episode epochs after episode `episode` (navigation, SPEC 4)."""
    return jax.random.fold_in(jax.random.fold_in(learner_key(seed), EPOCHS_STREAM), episode)


def offline_key(seed: int) -> jax.Array:
    """The key of a run's offline updates (fold in the update or chunk index)."""
    return jax.random.fold_in(learner_key(seed), OFFLINE_STREAM)
