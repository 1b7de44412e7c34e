"""SPEC 2 flags, rewards and critic targets on hand-built episodes."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from reil.algorithms import flags as F
from reil.algorithms.config import make_config
from reil.algorithms.reil import Learner
from reil.data.buffer import Batch

# a hand-built 7-step episode: agent, agent, [take-over] sup, sup, [hand-back] agent, agent, task end
F_DEMO = np.array([0, 0, 1, 1, 0, 0, 0], np.float32)
TERMINATED = np.array([0, 0, 0, 0, 0, 0, 1], np.float32)


def next_flags(f_demo):
    # f_demo_next: the controller of the following step; at the episode end, the same
    return np.append(f_demo[1:], f_demo[-1])


def test_omega_int_marks_last_agent_step_before_takeover():
    fl = F.compute_flags(F_DEMO, next_flags(F_DEMO), TERMINATED)
    np.testing.assert_array_equal(fl.omega_int, [0, 1, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(fl.omega_task, [0, 0, 0, 0, 0, 0, 1])
    np.testing.assert_array_equal(fl.omega_mix, [0, 1, 0, 0, 0, 0, 1])


def test_handback_keeps_bootstrapping():
    fl = F.compute_flags(F_DEMO, next_flags(F_DEMO), TERMINATED)
    assert fl.omega_mix[3] == 0  # sup -> agent at step 3 -> 4


def test_iarl_never_cuts_at_takeover_and_pays_one_minus_f_demo():
    fl = F.compute_flags(F_DEMO, next_flags(F_DEMO), TERMINATED, use_omega_int=False)
    np.testing.assert_array_equal(fl.omega_mix, TERMINATED)
    r = F.reward(np.ones(7), F_DEMO, fl, kind="iarl", r_int=123.0)
    np.testing.assert_array_equal(r, 1 - F_DEMO)


def test_reil_reward_is_r_int_at_takeover_only():
    fl = F.compute_flags(F_DEMO, next_flags(F_DEMO), TERMINATED)
    r = F.reward(np.full(7, 2.0), F_DEMO, fl, kind="reil", r_int=-5.0)
    np.testing.assert_array_equal(r, [2, -5, 2, 2, 2, 2, 2])


def _batch(f_demo, terminated, r_task=None, obs_dim=4):
    n = len(f_demo)
    rng = np.random.default_rng(0)
    return Batch(obs=jnp.asarray(rng.standard_normal((n, obs_dim)), jnp.float32),
                 action=jnp.asarray(rng.uniform(-1, 1, (n, 1)), jnp.float32),
                 r_task=jnp.ones(n) if r_task is None else jnp.asarray(r_task, jnp.float32),
                 next_obs=jnp.asarray(rng.standard_normal((n, obs_dim)), jnp.float32),
                 terminated=jnp.asarray(terminated), f_demo=jnp.asarray(f_demo),
                 f_demo_next=jnp.asarray(next_flags(np.asarray(f_demo))))


def noise(n, seed=0):
    return jnp.asarray(np.random.default_rng(seed).standard_normal((n, 1)), jnp.float32)


@pytest.fixture(scope="module")
def learner_and_state():
    learner = Learner(make_config("reil", "cartpole", r_int=0.25), 4, 1)
    return learner, learner.init(jax.random.PRNGKey(0))


def test_target_is_exactly_r_int_without_bootstrap_at_takeover(learner_and_state):
    learner, state = learner_and_state
    y = np.asarray(learner.critic_targets(state, _batch(F_DEMO, TERMINATED), noise(7)))
    assert y[1] == np.float32(0.25)  # exactly r_int: no gamma * Q' term at all


def test_target_bootstraps_at_handback_and_cuts_at_task_end(learner_and_state):
    learner, state = learner_and_state
    b = _batch(F_DEMO, TERMINATED)
    y = np.asarray(learner.critic_targets(state, b, noise(7)))
    assert y[6] == np.float32(1.0)  # task end: R_task only
    # hand-back row 3 and ordinary rows bootstrap: y = 1 + gamma * min Q' (nonzero at init)
    for i in (0, 2, 3, 4, 5):
        assert abs(y[i] - 1.0) > 1e-4


def test_time_limit_truncation_does_not_cut(learner_and_state):
    # a truncated last step is stored with terminated = 0 and f_demo_next = f_demo
    learner, state = learner_and_state
    f = np.zeros(3, np.float32)
    y = np.asarray(learner.critic_targets(state, _batch(f, np.zeros(3, np.float32)), noise(3)))
    assert abs(y[2] - 1.0) > 1e-4


def test_target_matches_equation_with_explicit_next_q(learner_and_state):
    learner, state = learner_and_state
    b = _batch(F_DEMO, TERMINATED)
    eps = noise(7, seed=3)
    c = learner.config
    smoothing = jnp.clip(c.target_noise * eps, -c.target_noise_clip, c.target_noise_clip)
    a2 = jnp.clip(learner.pi(state.actor_target, b.next_obs) + smoothing, -1, 1)
    next_q = np.min(np.asarray(learner.q(state.critic_target, b.next_obs, a2)), axis=0)
    om_mix = np.array([0, 1, 0, 0, 0, 0, 1])
    r = np.array([1, 0.25, 1, 1, 1, 1, 1])
    np.testing.assert_allclose(learner.critic_targets(state, b, eps), r + c.gamma * (1 - om_mix) * next_q, rtol=1e-6)


@pytest.mark.parametrize("r_int", [100.0, 250.0])
def test_config_violating_r_int_constraint_is_rejected(r_int):
    with pytest.raises(ValueError, match="r_int"):
        make_config("reil", "cartpole", r_int=r_int)  # bound is 1 / (1 - 0.99) = 100


def test_config_within_r_int_constraint_is_accepted():
    assert make_config("reil", "cartpole", r_int=99.0).r_int == 99.0
