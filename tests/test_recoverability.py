"""The take-over oracle (`reil.experts.recoverability`): rollouts, the pole-lost proof, LQR."""
import math

import jax.numpy as jnp
import numpy as np

from reil.envs.cartpole import THETA_FAIL, cartpole_failed, cartpole_step
from reil.supervisors.cartpole import ExpertPolicy
from reil.supervisors.cartpole import SPEC_D_GOOD, in_d_good, make_d_good
from reil.experts.recoverability import HORIZON, NEVER, lqr_gain, lqr_policy, pole_lost, rollout, savable, steps_up

DEG = math.pi / 180.0
UPRIGHT = [0.0, 0.0, 0.01, 0.0]
LOST_POLE = [0.0, 0.0, 14.0 * DEG, 2.0]  # 1 degree from failure, turning outward at 2 rad/s
SLOW_POLE = [0.0, 0.0, 12.0 * DEG, 0.3]


def _numpy_steps_up(state, action, horizon):
    s, n = np.asarray(state, np.float32), 0
    for _ in range(horizon):
        s = cartpole_step(s, np.asarray([action], np.float32))
        if cartpole_failed(s):
            break
        n += 1
    return n


def test_steps_up_counts_steps_before_the_failure_like_the_env_loop():
    states = np.array([[0.0, 0.0, 0.1, 0.0], [0.0, 0.0, -0.05, 0.5], [2.3, 1.0, 0.0, 0.0]], np.float32)
    for a in (-1.0, 0.0, 0.7):
        got = np.asarray(steps_up(lambda s, t: jnp.full(s.shape[:-1] + (1,), a), jnp.asarray(states), 100))
        assert got.tolist() == [_numpy_steps_up(s, a, 100) for s in states]
    # the scanned input reaches the policy: a policy that reads it as its action
    xs = jnp.ones((100, 3, 1))
    assert np.array_equal(np.asarray(steps_up(lambda s, x: x, jnp.asarray(states), 100, xs)),
                          [_numpy_steps_up(s, 1.0, 100) for s in states])


def test_rollout_hand_back_step_is_the_first_step_back_inside_d_good():
    # the pole at 12.5 degrees falling back at 1 rad/s, no force: inside D_good after a few steps
    state = np.array([0.0, 0.0, 12.5 * DEG, -1.0], np.float32)
    for d in (SPEC_D_GOOD, make_d_good("spec", 0.5)):
        s, want = state, NEVER
        for t in range(1, 200):
            s = cartpole_step(s, np.zeros(1, np.float32))
            if cartpole_failed(s):
                break
            if in_d_good(s, d, d.handback):
                want = t
                break
        up, back = rollout(lambda s, t: jnp.zeros(s.shape[:-1] + (1,)), jnp.asarray(state[None]), 200, d=d)
        assert int(back[0]) == want
        if d is SPEC_D_GOOD:
            assert 1 <= want < 200
    # a state that falls before it gets back never hands back
    up, back = rollout(lambda s, t: jnp.zeros(s.shape[:-1] + (1,)), jnp.asarray([LOST_POLE], jnp.float32), 50)
    assert int(back[0]) == NEVER and int(up[0]) < 5


def test_pole_lost_is_a_proof_no_action_sequence_keeps_the_pole_up():
    assert pole_lost(np.array([LOST_POLE, SLOW_POLE, UPRIGHT], np.float32)).tolist() == [True, False, False]
    # the claim behind it: whatever the forces, the lost pole passes 15 degrees within 10 steps
    rng = np.random.default_rng(0)
    seqs = np.concatenate([rng.uniform(-1, 1, (2000, 10)), np.sign(rng.uniform(-1, 1, (2000, 10))),
                           np.ones((1, 10)), -np.ones((1, 10))])
    s = np.tile(np.asarray(LOST_POLE, np.float32), (len(seqs), 1))
    passed = np.zeros(len(seqs), bool)
    for t in range(10):
        s = cartpole_step(s, seqs[:, t:t + 1].astype(np.float32))
        passed |= np.abs(s[:, 2]) > THETA_FAIL
    assert passed.all()
    # and the slow one is turned back below 15 degrees by pushing under it
    s, steps = np.asarray(SLOW_POLE, np.float32), 0
    while s[2] * s[3] >= 0:
        s, steps = cartpole_step(s, np.ones(1, np.float32)), steps + 1
        assert abs(s[2]) <= THETA_FAIL and steps < 20


def test_lqr_stabilises_the_linearised_and_the_real_cart_pole():
    k = lqr_gain()
    assert k.shape == (1, 4)
    eps = 1e-3
    a = np.stack([(cartpole_step(eps * e, np.zeros(1)) - cartpole_step(-eps * e, np.zeros(1))) / (2 * eps)
                  for e in np.eye(4)], axis=1)
    b = ((cartpole_step(np.zeros(4), eps * np.ones(1)) - cartpole_step(np.zeros(4), -eps * np.ones(1))) / (2 * eps))[:, None]
    assert np.max(np.abs(np.linalg.eigvals(a - b @ k))) < 1.0
    starts = jnp.asarray(np.random.default_rng(1).uniform(-0.05, 0.05, (50, 4)), jnp.float32)
    assert np.all(np.asarray(steps_up(lqr_policy, starts, 3000)) == 3000)


def test_savable_tells_lost_states_from_savable_ones():
    expert = ExpertPolicy()
    r = savable(np.array([UPRIGHT, SLOW_POLE, LOST_POLE], np.float32), expert._act, expert.params)
    assert r["savable"].tolist() == [True, True, False]
    assert r["pole_lost"].tolist() == [False, False, True]
    assert r["expert"][0] == HORIZON and r["lqr"][0] == HORIZON
    # the lost state went through the search too, and nothing kept it up
    assert all(r[k][2] < 5 for k in ("expert", "lqr", "full_force_then_expert", "full_force_then_lqr", "search"))
    assert r["search"][:2].tolist() == [0, 0]  # searched only where the others failed
    # hand-backs: the upright state is inside after one step; the slow pole comes back; the lost one never
    assert r["expert_back"][0] == 1 and r["fastest_back"][0] == 1
    assert r["fastest_back"][1] <= r["expert_back"][1] < 100
    assert r["expert_back"][2] == NEVER and r["fastest_back"][2] == NEVER
