"""Every random number of a run is a pure function of `(seed, episode, step)`.

So a resumed run needs only its counters to continue exactly, and the vectorised benchmark can
draw the very same reset states and exploration noise as `reil train` for the same seed.
"""
from __future__ import annotations

import jax
import numpy as np


def episode_seed(seed: int, episode: int) -> int:
    """The `env.reset(seed=...)` of episode `episode` (0-based)."""
    return int(np.random.SeedSequence([seed, episode, 0]).generate_state(1)[0])


def noise_rng(seed: int, episode: int) -> np.random.Generator:
    """Exploration noise of one episode: one `standard_normal(act_dim)` draw per step."""
    return np.random.default_rng(np.random.SeedSequence([seed, episode, 1]))


def learner_key(seed: int) -> jax.Array:
    return jax.random.PRNGKey(seed)


def train_key(seed: int, env_step: int) -> jax.Array:
    """The key of the learner updates that follow environment step `env_step`."""
    return jax.random.fold_in(jax.random.PRNGKey(seed), env_step)
