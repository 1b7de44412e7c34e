"""The SPEC 4 navigation metrics on hand-made trajectories."""
import math

import numpy as np
import pytest

from reil.metrics import nav
from reil.metrics.stats import welch_t_test


def test_angular_acceleration_counts_the_first_step_from_rest():
    # |0.4-0| + |0.4-0.4| + |0-0.4| + |-0.4-0| = 1.2 over T = 4
    assert nav.angular_acceleration([0.4, 0.4, 0.0, -0.4]) == pytest.approx(0.3)


def test_angular_acceleration_is_zero_for_a_constant_turn_started_elsewhere():
    assert nav.angular_acceleration([0.2, 0.2, 0.2], omega_before=0.2) == 0.0


def test_action_error_scales_each_component_by_twice_its_bound():
    agent = np.array([[0.1, 0.4], [0.0, 0.0]])
    labels = np.array([[-0.1, -0.4], [0.0, 0.0]])
    # step 1: (0.2/0.2, 0.8/0.8) -> squared norm 2; step 2: 0 -> sqrt(2/2) = 1
    assert nav.action_error(agent, labels) == pytest.approx(1.0)


def test_action_error_uses_only_labelled_agent_steps():
    agent = np.array([[0.05, 0.0], [0.1, 0.4], [0.0, 0.0]])
    labels = np.array([[0.0, 0.0], [0.0, 0.0], [np.nan, np.nan]])
    f_demo = [0, 1, 0]
    # only step 0 counts: (0.05 / 0.2)^2 = 0.0625 -> 0.25
    assert nav.action_error(agent, labels, f_demo) == pytest.approx(0.25)


def test_action_error_is_nan_without_labelled_agent_steps():
    assert math.isnan(nav.action_error(np.zeros((2, 2)), np.zeros((2, 2)), [1, 1]))


def test_supervised_steps_counts_demo_flags():
    assert nav.supervised_steps([0, 1, 1, 0, 1]) == 3


def test_episode_metrics_combines_all_four():
    actions = np.array([[0.1, 0.0], [0.1, 0.4], [0.1, 0.4]])
    agent = np.array([[0.1, 0.0], [0.1, 0.0], [0.1, 0.4]])
    labels = np.array([[0.1, 0.2], [0.1, 0.4], [0.1, 0.4]])
    m = nav.episode_metrics(actions, f_demo=[0, 1, 0], agent_actions=agent, labels=labels)
    assert m["episode_length"] == 3
    assert m["angular_acceleration"] == pytest.approx(0.4 / 3)
    assert m["supervised_steps"] == 1
    # agent steps 0 and 2: errors (0, -0.2/0.8) and (0, 0) -> sqrt(0.0625 / 2)
    assert m["action_error"] == pytest.approx(math.sqrt(0.0625 / 2))


def test_summarize_gives_mean_and_sample_std_and_skips_nan():
    eps = [{"episode_length": 40.0, "action_error": 0.2},
           {"episode_length": 44.0, "action_error": float("nan")},
           {"episode_length": 36.0, "action_error": 0.4}]
    s = nav.summarize(eps)
    assert s["episode_length"]["mean"] == pytest.approx(40.0)
    assert s["episode_length"]["std"] == pytest.approx(4.0)  # ddof=1
    assert s["action_error"]["mean"] == pytest.approx(0.3)
    assert s["action_error"]["n"] == 2
    assert math.isnan(nav.summarize([{"episode_length": 1.0}])["episode_length"]["std"])


def test_summarize_runs_weights_each_run_equally():
    run_a = [{"episode_length": 10.0}] * 9
    run_b = [{"episode_length": 20.0}]
    s = nav.summarize_runs([run_a, run_b])
    assert s["episode_length"]["mean"] == pytest.approx(15.0)


def test_welch_t_test_matches_the_unequal_variance_formula():
    a = np.array([35.1, 36.0, 34.8, 35.6, 35.9])
    b = np.array([40.2, 38.1, 43.0, 41.7])
    out = welch_t_test(a, b)
    va, vb = a.var(ddof=1) / len(a), b.var(ddof=1) / len(b)
    t = (a.mean() - b.mean()) / math.sqrt(va + vb)
    assert out["t"] == pytest.approx(t)
    assert 0.0 < out["p"] < 0.05


def test_welch_t_test_with_a_constant_sample_is_defined_and_quiet():
    import warnings

    timeouts = [75.0] * 20  # e.g. every offline episode timing out
    other = [56.0, 61.0, 49.0, 58.0, 60.0]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # scipy's precision-loss warning would fail the test
        out = welch_t_test(other, timeouts)
    t = (np.mean(other) - 75.0) / math.sqrt(np.var(other, ddof=1) / len(other))
    assert out["t"] == pytest.approx(t)
    assert 0.0 < out["p"] < 0.01
    assert welch_t_test([3.0, 3.0], [3.0, 3.0]) == {"t": None, "p": None}  # both constant: undefined
    assert welch_t_test([1.0, float("nan")], [2.0, 3.0]) == {"t": None, "p": None}  # one value left


def test_welch_difference_is_the_mean_difference_with_the_welch_interval():
    from scipy import stats

    from reil.metrics.stats import welch_difference

    a = np.array([35.1, 36.0, 34.8, 35.6, 35.9])
    b = np.array([40.2, 38.1, 43.0, 41.7])
    out = welch_difference(a, b)
    va, vb = a.var(ddof=1) / len(a), b.var(ddof=1) / len(b)
    df = (va + vb) ** 2 / (va ** 2 / (len(a) - 1) + vb ** 2 / (len(b) - 1))  # Welch-Satterthwaite
    half = stats.t.ppf(0.975, df) * math.sqrt(va + vb)
    d = a.mean() - b.mean()
    assert out["diff"] == pytest.approx(d)
    assert out["ci"] == pytest.approx([d - half, d + half])
    assert welch_difference([3.0, 3.0], [3.0, 3.0]) == {"diff": None, "ci": None}
    one = welch_difference([1.0, 2.0, 3.0], [5.0] * 4)  # one constant side: the other's variance alone
    assert one["ci"][0] < -3.0 < one["ci"][1]
