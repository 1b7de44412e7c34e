"""reil-ask's take-over predictor (`reil.algorithms.takeover`) and the engine's asked take-overs."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from reil.algorithms.config import make_config
from reil.algorithms.takeover import steps_to_takeover, takeover_near


@pytest.mark.parametrize("k", [1, 5, 10, 37, 250])
def test_the_value_of_k_steps_before_a_takeover_reads_back_as_k(k):
    gamma = 0.99
    q = sum(gamma ** i for i in range(k))  # R_task = r_int = 1 on each of the k steps, then the cut
    np.testing.assert_allclose(float(steps_to_takeover(q, gamma)), k, rtol=1e-4)
    assert bool(takeover_near(q * (1 - 1e-6), gamma, k)) and not bool(takeover_near(q * 1.001, gamma, k))
    # another per-step reward r scales Q and nothing else
    np.testing.assert_allclose(float(steps_to_takeover(2.5 * q, gamma, r_step=2.5)), k, rtol=1e-4)


def test_never_corrected_is_infinite_and_a_nonpositive_value_is_now():
    assert float(steps_to_takeover(1 / (1 - 0.99), 0.99)) == np.inf
    assert float(steps_to_takeover(150.0, 0.99)) == np.inf
    assert float(steps_to_takeover(0.0, 0.99)) == 0.0 and float(steps_to_takeover(-3.0, 0.99)) == 0.0


def test_reil_ask_is_a_variant_and_needs_a_critic():
    c = make_config("reil-ask", "cartpole")
    assert c.ask_within > 0 and c.ask_steps >= 1 and c.critic
    # the defaults chosen on seeds 100-104 (docs/results/cartpole-ask): no cut at an asked take-over
    assert (c.ask_within, c.ask_steps, c.ask_cut) == (10, 1, False)
    assert make_config("reil", "cartpole").ask_within == 0  # the paper's ReIL never asks
    with pytest.raises(ValueError, match="ask_within needs a critic"):
        make_config("reil-only-bc", "cartpole", ask_within=5)
    with pytest.raises(ValueError, match="ask_steps must be >= 1"):
        make_config("reil-ask", "cartpole", ask_steps=0)


def _walk(asks, n_steps, ask_steps=3):
    """`n_steps` engine steps from upright with zero actions (the pole stays up for a while),
    `asks` the predictor; returns the `f_demo` per step and the `asked` flags."""
    from reil.bench.cartpole import make_protocol
    from reil.protocols.cartpole import env_transition, fresh_env

    p, _ = make_protocol("reil-ask", 50_000, dict(ask_steps=ask_steps))
    env = jax.tree.map(lambda x: x[0], fresh_env(p, np.zeros((1, 4), np.float32)))
    a, noise, resets = jnp.zeros(1), jnp.zeros((2, 1), jnp.float32), jnp.zeros((4, 4), jnp.float32)
    f, asked = [], []
    for _ in range(n_steps):
        env, row, log = env_transition(p, env, a, a, noise, resets, asks)
        f.append(int(log.f_demo))
        asked.append(bool(log.asked))
    return f, asked


def test_an_asked_takeover_gives_the_supervisor_ask_steps_steps_then_its_own_rule():
    f, asked = _walk(lambda obs: jnp.asarray(True), 9, ask_steps=3)
    # inside D_good the rule hands back at once: agent, 3 asked supervisor steps, agent, ...
    assert f == [0, 1, 1, 1, 0, 1, 1, 1, 0]
    assert asked == [True, False, False, False, True, False, False, False, True]
    f, asked = _walk(lambda obs: jnp.asarray(False), 6)
    assert f == [0] * 6 and not any(asked)  # a predictor that sees nothing never asks


def test_the_step_before_an_asked_takeover_is_cut_as_the_paper_cuts():
    from reil.bench.cartpole import make_protocol
    from reil.protocols.cartpole import env_transition, fresh_env

    p, _ = make_protocol("reil-ask", 50_000, dict(ask_cut=True))
    env = jax.tree.map(lambda x: x[0], fresh_env(p, np.zeros((1, 4), np.float32)))
    a = jnp.zeros(1)
    _, row, log = env_transition(p, env, a, a, jnp.zeros((2, 1), jnp.float32), jnp.zeros((4, 4), jnp.float32),
                                 lambda obs: jnp.asarray(True))
    assert (float(row.f_demo), float(row.f_demo_next), bool(log.asked)) == (0.0, 1.0, True)  # Omega_int = 1


def test_ask_cut_false_hides_the_asked_takeover_from_the_critic_only():
    """`ask_cut=False`: the row before an asked take-over bootstraps on (`f_demo_next` as the
    agent's), while who drives is unchanged: the supervisor still drives the next step."""
    from reil.bench.cartpole import make_protocol
    from reil.protocols.cartpole import env_transition, fresh_env

    p, _ = make_protocol("reil-ask", 50_000, dict(ask_cut=False))
    env = jax.tree.map(lambda x: x[0], fresh_env(p, np.zeros((1, 4), np.float32)))
    a = jnp.zeros(1)
    env2, row, log = env_transition(p, env, a, a, jnp.zeros((2, 1), jnp.float32), jnp.zeros((4, 4), jnp.float32),
                                    lambda obs: jnp.asarray(True))
    assert (float(row.f_demo), float(row.f_demo_next), bool(log.asked), int(env2.f_demo)) == (0.0, 0.0, True, 1)


# ----------------------------------------------------------------- scoring the predictor
def test_steps_to_event_counts_the_drive_to_the_next_takeover_or_fall():
    from reil.metrics.takeover import steps_to_event

    f = [0, 0, 0, 1, 1, 0, 0]
    # agent steps 0-2 end at the take-over at step 3 (3, 2, 1 steps left, this one included)
    out = steps_to_event(f, fell=True)
    np.testing.assert_array_equal(out[:3], [3, 2, 1])
    assert np.isnan(out[3:5]).all()  # the supervisor's steps are not predicted
    np.testing.assert_array_equal(out[5:], [2, 1])  # the fall after the last step ends the drive
    assert np.isinf(steps_to_event(f, fell=False)[5:]).all()  # a time limit ends at no event


def test_episode_counts_score_the_critic_against_what_happened_next():
    from reil.algorithms.takeover import value_threshold
    from reil.metrics.takeover import episode_counts, precision_recall

    g = 0.99
    f = [0, 0, 0, 0, 0, 0, 1, 0, 0]  # take-over at step 6 (truth within 2: steps 4 and 5)
    low, high = value_threshold(g, 2) * 0.999, value_threshold(g, 2) * 1.001  # "within 2" or not
    v = [high, high, low, high, low, low, 0.0, high, high]  # TP 4, 5; FP 2; TN 0, 1, 3, 7, 8
    c = episode_counts(v, f, False, g, first_step=998, ks=(2,), bin_steps=1000)
    assert c == {"2": [[0, 0, 0, 2], [2, 1, 0, 3]]}  # steps 998-999 in bin 0, the rest in bin 1
    pr = precision_recall(c["2"])
    assert pr["precision"] == pytest.approx(2 / 3) and pr["recall"] == 1.0 and pr["steps"] == 8
    # a second episode that falls adds to the same rows: its last two agent steps are positives
    # (k = 2, 1), the first (k = 3) is not: TN, TP, FN
    episode_counts([high, low, high], [0, 0, 0], True, g, first_step=1007, ks=(2,), into=c)
    assert c["2"][1] == [2 + 1, 1, 0 + 1, 3 + 1]
    assert precision_recall([[0, 0, 0, 5]]) == {"precision": None, "recall": None, "positives": 0, "steps": 5}


def test_the_bench_counts_takeovers_asks_and_falls_as_the_step_log_has_them():
    """Per run: forced + asked take-overs are the log's agent-to-supervisor switches inside an
    episode, asked the log's asks, falls its terminations; the predictor's counts cover every
    agent step of the finished episodes."""
    from reil.bench.cartpole import run_algo

    out = run_algo("reil-ask", [3], 400, chunk=100, overrides=dict(updates_per_step=2, ask_within=20),
                   success_len=3000, keep_state=True)
    (run,), log = out["runs"], out["log"]
    a = np.asarray(log.active)[:, 0]
    f, last = np.asarray(log.f_demo)[a, 0].astype(int), np.asarray(log.last)[a, 0]
    starts = np.flatnonzero(np.concatenate([[True], last[:-1]]))  # each episode's first step
    switch = (f[1:] == 1) & (f[:-1] == 0)
    switch[starts[1:] - 1] = False  # an episode that starts supervised is no take-over
    assert run["forced_takeovers"] + run["asked_takeovers"] == int(switch.sum())
    assert run["asked_takeovers"] == int(np.asarray(log.asked)[a, 0].sum()) > 0
    assert run["falls"] == int(np.asarray(log.terminated)[a, 0].sum())
    for k in ("forced_takeovers", "asked_takeovers", "falls"):  # per episode, for curves over the run
        assert len(run[f"episode_{k}"]) == run["episodes"] and sum(run[f"episode_{k}"]) == run[k]
    n_agent = sum(n - s for n, s in zip(run["episode_lengths"], run["episode_supervised_steps"]))
    assert all(sum(r[0] + r[1] + r[2] + r[3] for r in rows) == n_agent for rows in run["predictor"].values())
    assert "predictor" not in run_algo("hg-dagger", [3], 60, chunk=30, success_len=3000)["runs"][0]
