"""Continuous cart-pole physics (SPEC 3) against an independent derivation, thresholds, API."""
import math

import gymnasium as gym
import jax.numpy as jnp
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import reil  # noqa: F401
from reil.envs.cartpole import cartpole_failed, cartpole_step


def lagrangian_accelerations(state, force, g=9.8, M=1.0, m=0.1, l=0.5):
    """Solve the cart-pole equations of motion (uniform pole, half length l) as a 2x2 system:
    (M+m) xdd + m l cos(th) thdd = F + m l thd^2 sin(th);  cos(th) xdd + (4/3) l thdd = g sin(th)."""
    _, _, th, thd = state
    A = np.array([[M + m, m * l * math.cos(th)], [math.cos(th), 4.0 / 3.0 * l]])
    b = np.array([force + m * l * thd**2 * math.sin(th), g * math.sin(th)])
    return np.linalg.solve(A, b)


@pytest.mark.parametrize("state,a", [((0.0, 0.0, 0.1, 0.0), 0.0), ((0.3, -0.5, -0.2, 1.0), 0.7),
                                     ((-1.0, 2.0, 0.25, -3.0), -1.0)])
def test_physics_matches_independent_equations_of_motion(state, a):
    s = np.array(state, np.float64)
    xdd, thdd = lagrangian_accelerations(s, 30.0 * a)
    expected = np.array([s[0] + 0.02 * s[1], s[1] + 0.02 * xdd, s[2] + 0.02 * s[3], s[3] + 0.02 * thdd])
    np.testing.assert_allclose(cartpole_step(s, np.array([a])), expected, rtol=1e-10, atol=1e-12)


def test_physics_is_the_same_function_on_numpy_and_jax():
    s = np.array([[0.1, 0.2, -0.05, 0.3], [0.0, -1.0, 0.2, -0.5]], np.float32)
    a = np.array([[0.5], [-0.3]], np.float32)
    np.testing.assert_allclose(np.asarray(cartpole_step(jnp.asarray(s), jnp.asarray(a))), cartpole_step(s, a),
                               rtol=1e-5, atol=1e-7)  # NumPy's and XLA's float32 sin/cos differ by ulps, CPU by CPU


def test_action_is_clipped_to_unit_interval():
    s = np.array([0.0, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(cartpole_step(s, np.array([5.0])), cartpole_step(s, np.array([1.0])))


@pytest.mark.parametrize("state,failed", [((2.39, 0, 0, 0), False), ((2.41, 0, 0, 0), True), ((-2.41, 0, 0, 0), True),
                                          ((0, 0, math.radians(14.9), 0), False), ((0, 0, math.radians(15.1), 0), True),
                                          ((0, 0, -math.radians(15.1), 0), True)])
def test_failure_thresholds_are_2_4_m_and_15_degrees(state, failed):
    assert bool(cartpole_failed(np.array(state))) is failed


def test_registered_env_passes_check_env_and_truncates_at_3000():
    env = gym.make("reil/ContinuousCartPole-v0")
    check_env(env.unwrapped)
    assert env.spec.max_episode_steps == 3000
    obs, _ = env.reset(seed=3)
    assert obs.shape == (4,) and obs.dtype == np.float32 and np.all(np.abs(obs) <= 0.05)
    assert env.action_space.shape == (1,) and env.action_space.low[0] == -1 and env.action_space.high[0] == 1


def test_failing_step_terminates_with_reward_one():
    env = gym.make("reil/ContinuousCartPole-v0")
    env.reset(seed=0)
    for _ in range(200):
        _, r, term, trunc, _ = env.step(np.array([1.0], np.float32))
        assert r == 1.0
        if term:
            break
    assert term and not trunc


def test_reset_is_deterministic_per_seed():
    env = gym.make("reil/ContinuousCartPole-v0")
    a, _ = env.reset(seed=11)
    b, _ = env.reset(seed=11)
    np.testing.assert_array_equal(a, b)


def test_non_finite_action_is_rejected():
    env = gym.make("reil/ContinuousCartPole-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan], np.float32))
