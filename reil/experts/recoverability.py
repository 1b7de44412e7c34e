"""Could any controller have saved a take-over? A diagnostic of SPEC 3's supervisor rule.

The supervisor takes over on the first state outside `D_good`, but with 0.02 s steps the agent
can leave `D_good` far past its edge: the pole at 13.5 degrees turning outward at 2 rad/s (15
degrees is a failure), or the cart at |x| = 2 running outward at 2.5 m/s with 0.4 m of track
left. When a take-over ends in a fall, either the supervisor failed or the state it was handed
was already lost. `savable` tells the two apart: it asks whether *some* controller keeps the
cart-pole up for `horizon` steps from the take-over state - the expert itself, a saturated LQR
controller, full force for the first k steps and then either of them, and a cross-entropy
search over the first 60 steps' actions. A state none of them saves is lost as far as we can
tell; `pole_lost` gives a proof for the pole-angle case. `experiments/analyze_takeovers.py
--oracle` applies it to a ReIL run's take-overs.
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg

from reil.envs.cartpole import THETA_FAIL, cartpole_failed, cartpole_step
from reil.supervisors.cartpole import SPEC_D_GOOD, DGood, in_d_good

HORIZON = 500  # steps a saved state must stay up (10 s, as `train_expert.recoveries` checks)
FULL_FORCE_STEPS = 40  # the full-force prefixes tried: 0..40 steps (0.8 s)
SEARCH_STEPS, SEARCH_SAMPLES, SEARCH_ITERS = 60, 2048, 8  # cross-entropy search over the first 1.2 s
NEVER = 10**6  # `rollout`'s hand-back step where the state never gets back inside


def rollout(policy, states, horizon: int, xs=None, d: DGood = SPEC_D_GOOD):
    """Roll `policy(state_batch, x_t) -> action` out from `states` for `horizon` steps, where
    `x_t` is row t of `xs` (scanned, e.g. action noise) or the step index t when `xs` is None.
    Returns `(up, back)`: the steps each state stays up (no failure), and the step at which it
    is first back inside `d` scaled by `d.handback` with no failure before - where a take-over
    that started there would hand back - or `NEVER`. Traceable; vectorised over the leading
    axes of `states`."""
    xs = jnp.arange(horizon) if xs is None else xs

    def step(carry, x):
        s, alive, n, back, t = carry
        s2 = cartpole_step(s, policy(s, x))
        alive = alive & ~cartpole_failed(s2)
        back = jnp.where(alive & (back == NEVER) & in_d_good(s2, d, d.handback), t + 1, back)
        return (s2, alive, n + alive, back, t + 1), None

    batch = states.shape[:-1]
    init = (states, jnp.ones(batch, bool), jnp.zeros(batch, jnp.int32), jnp.full(batch, NEVER, jnp.int32),
            jnp.zeros((), jnp.int32))
    (_, _, n, back, _), _ = jax.lax.scan(step, init, xs, length=horizon)
    return n, back


def _safe_back(up, back, horizon):
    """A hand-back step counts only where the controller also keeps the state up for `horizon`."""
    return jnp.where(up >= horizon, back, NEVER)


def steps_up(policy, states, horizon: int, xs=None):
    """The steps each state stays up under `policy` (`rollout`'s first answer)."""
    return rollout(policy, states, horizon, xs)[0]


def pole_lost(states, max_steps: int = 60) -> np.ndarray:
    """True where no force within 30 N stops the pole before 15 degrees.

    The angle's dynamics do not depend on the cart's position or speed, and the angular
    acceleration falls monotonically with the force pushing the cart under the pole. So full
    force toward the lean gives, step by step, the smallest possible angle and angular speed
    until the pole turns back: by induction on the Euler step, since below 15 degrees the next
    angular speed grows with the angle (gravity) and with the angular speed. If the pole passes
    15 degrees before turning back under full force, it does so under every action sequence
    (`tests/test_recoverability.py` checks this against 4,000 random force sequences).
    """
    s = jnp.asarray(states, jnp.float32)
    push = jnp.sign(s[..., 2:3])

    def step(carry, _):
        s, lost, turned = carry
        s2 = cartpole_step(s, push)
        lost = lost | (~turned & (jnp.abs(s2[..., 2]) > THETA_FAIL))
        turned = turned | (s2[..., 2] * s2[..., 3] < 0)
        return (s2, lost, turned), None

    turned0 = s[..., 2] * s[..., 3] < 0
    (_, lost, _), _ = jax.lax.scan(step, (s, jnp.zeros(s.shape[:-1], bool), turned0), None, length=max_steps)
    return np.asarray(lost)


LQR_WEIGHTS = ((1.0, 1.0, 100.0, 10.0), 1.0)  # diag(Q) over (x, x_dot, theta, theta_dot), and R


@functools.lru_cache(maxsize=1)
def lqr_gain() -> np.ndarray:
    """Discrete LQR gain of the Euler step linearised at upright. The weights favour the angle
    (any stabilising gain would serve; this one is a second, model-based controller beside the
    expert). `u = clip(-K s, -1, 1)`."""
    with jax.ensure_compile_time_eval():  # also when first called inside a jitted rollout
        zero_s, zero_a = jnp.zeros(4, jnp.float32), jnp.zeros(1, jnp.float32)
        a = np.asarray(jax.jacobian(lambda s: cartpole_step(s, zero_a))(zero_s), np.float64)
        b = np.asarray(jax.jacobian(lambda u: cartpole_step(zero_s, u))(zero_a), np.float64)
    q, r = np.diag(LQR_WEIGHTS[0]), LQR_WEIGHTS[1] * np.eye(1)
    p = scipy.linalg.solve_discrete_are(a, b, q, r)
    return np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)


def lqr_policy(s, _=None):
    return jnp.clip(-(s @ jnp.asarray(lqr_gain(), jnp.float32).T), -1.0, 1.0)


def _full_force_then(states, tail, horizon, d):
    """Over `k` steps of full force (+1 or -1) followed by `tail`, k = 0..40: the best survival,
    and the earliest hand-back among the combinations that keep the state up for `horizon`."""
    ks, signs = jnp.arange(FULL_FORCE_STEPS + 1), jnp.array([-1.0, 1.0])

    def one(s0, k, sign):
        return rollout(lambda s, t: jnp.where(t < k, jnp.full(s.shape[:-1] + (1,), sign), tail(s)), s0, horizon, d=d)

    up, back = jax.vmap(jax.vmap(jax.vmap(one, (None, None, 0)), (None, 0, None)), (0, None, None))(states, ks, signs)
    up, back = up.reshape(states.shape[0], -1), back.reshape(states.shape[0], -1)
    return jnp.max(up, axis=1), jnp.min(_safe_back(up, back, horizon), axis=1)


def _search(s0, key, tail, horizon):
    """Cross-entropy search over the first SEARCH_STEPS actions (held for 2 steps each), `tail`
    after; returns the best survival found."""
    knots = SEARCH_STEPS // 2

    def score(u):
        return steps_up(lambda s, t: jnp.where(t < SEARCH_STEPS, u[jnp.minimum(t // 2, knots - 1)][None], tail(s)),
                        s0, horizon)

    def iteration(carry, k):
        mu, sd, best = carry
        u = jnp.clip(mu + sd * jax.random.normal(k, (SEARCH_SAMPLES, knots)), -1.0, 1.0)
        sc = jax.vmap(score)(u)
        elite = u[jnp.argsort(-sc)[: SEARCH_SAMPLES // 10]]
        return (elite.mean(0), elite.std(0) + 0.05, jnp.maximum(best, sc.max())), None

    init = (jnp.zeros(knots), jnp.ones(knots), jnp.zeros((), jnp.int32))
    (_, _, best), _ = jax.lax.scan(iteration, init, jax.random.split(key, SEARCH_ITERS))
    return best


@functools.partial(jax.jit, static_argnums=(0, 3, 4))
def _cheap(expert_act, expert_params, states, horizon, d):
    expert = lambda s: expert_act(expert_params, s)  # noqa: E731
    up_e, back_e = rollout(lambda s, t: expert(s), states, horizon, d=d)
    up_l, back_l = rollout(lqr_policy, states, horizon, d=d)
    up_fe, back_fe = _full_force_then(states, expert, horizon, d)
    up_fl, back_fl = _full_force_then(states, lqr_policy, horizon, d)
    fastest = jnp.minimum(jnp.minimum(_safe_back(up_e, back_e, horizon), _safe_back(up_l, back_l, horizon)),
                          jnp.minimum(back_fe, back_fl))
    return {"expert": up_e, "lqr": up_l, "full_force_then_expert": up_fe, "full_force_then_lqr": up_fl,
            "expert_back": back_e, "fastest_back": fastest}


@functools.partial(jax.jit, static_argnums=(0, 4))
def _searched(expert_act, expert_params, states, key, horizon):
    expert = lambda s: expert_act(expert_params, s)  # noqa: E731
    k1, k2 = jax.random.split(key)
    return jnp.maximum(jax.vmap(lambda s: _search(s, k1, expert, horizon))(states),
                       jax.vmap(lambda s: _search(s, k2, lqr_policy, horizon))(states))


SURVIVAL_KEYS = ("expert", "lqr", "full_force_then_expert", "full_force_then_lqr", "search")


def savable(states, expert_act, expert_params, horizon: int = HORIZON, search: bool = True, seed: int = 0,
            d: DGood = SPEC_D_GOOD) -> dict:
    """Per take-over state, NumPy arrays:

    - `SURVIVAL_KEYS`: steps survived under each controller (`search` only where the others
      failed, if `search`; 0 elsewhere);
    - `savable`: some controller kept it up for `horizon` steps; `pole_lost`: provably not;
    - `expert_back`: the step at which the deterministic expert would hand back under `d`;
      `fastest_back`: the earliest hand-back among the controllers that also keep it up for
      `horizon` (an upper bound on the quickest safe recovery); `NEVER` where none.
    """
    s = jnp.asarray(np.asarray(states, np.float32).reshape(-1, 4))
    out = {k: np.asarray(v) for k, v in _cheap(expert_act, expert_params, s, horizon, d).items()}
    ok = np.any([out[k] >= horizon for k in SURVIVAL_KEYS[:-1]], axis=0)
    out["search"] = np.zeros(len(s), np.int32)
    if search and (~ok).any():
        out["search"][~ok] = np.asarray(_searched(expert_act, expert_params, s[~ok], jax.random.PRNGKey(seed), horizon))
        ok = ok | (out["search"] >= horizon)
    out["pole_lost"] = pole_lost(s)
    out["savable"] = ok
    return out
