"""The take-over predictor: how many steps the agent will drive before it is corrected, read
off ReIL's own critic (the paper's future work: "predict and propose supervisor interventions
before the agent makes a mistake").

With a task reward `R_task = r` on every step and `r_int = r` on the step before a take-over,
where the critic stops bootstrapping (CartPole: `r = 1`), an agent that drives `k` more steps
(this one included) before the supervisor takes over or the task ends is worth

    Q(s, pi(s)) = r (1 + gamma + ... + gamma^(k-1)) = r (1 - gamma^k) / (1 - gamma),

so `k = log(1 - (1 - gamma) Q / r) / log(gamma)`, and `k = inf` once `Q >= r / (1 - gamma)` (the
value of never being corrected). docs/concepts.md has the derivation. `Q` is the smaller of the
twin critics, as the TD3 target is: the cautious reading of two estimates.
"""
from __future__ import annotations

import jax.numpy as jnp


def steps_to_takeover(q, gamma: float, r_step: float = 1.0):
    """Predicted agent steps until the next take-over (or task end) from `Q(s, pi(s))`: `inf`
    where Q is at or above the never-corrected value, 0 where it is at or below 0."""
    x = 1.0 - (1.0 - gamma) * q / r_step
    k = jnp.log(jnp.clip(x, 1e-30, 1.0)) / jnp.log(gamma)
    return jnp.where(x <= 0.0, jnp.inf, jnp.where(q <= 0.0, 0.0, k))


def value_threshold(gamma: float, within: int, r_step: float = 1.0) -> float:
    """The value of driving exactly `within` steps before a correction: `r (1 - gamma^within) /
    (1 - gamma)`; `steps_to_takeover(q) <= within` exactly where `q` is at or below it."""
    return r_step * (1.0 - gamma ** within) / (1.0 - gamma)


def takeover_near(q, gamma: float, within: int, r_step: float = 1.0):
    """Whether a take-over is predicted within `within` steps: `k <= within`, i.e.
    `Q <= value_threshold(gamma, within)` (no logarithm on the hot path). NumPy or JAX."""
    return q <= value_threshold(gamma, within, r_step)
