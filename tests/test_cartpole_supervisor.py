"""The simulated CartPole supervisor: D_good take-over/hand-back, the shipped expert."""
import json
import math
import subprocess
import sys

import gymnasium as gym
import jax.numpy as jnp
import numpy as np
import pytest

import reil  # noqa: F401
from reil.interaction.loop import run_episode
from reil.models.policy import actor_from_meta, actor_meta, load_policy
from reil.supervisors.cartpole import (PAPER_D_GOOD, DGoodSupervisor, ExpertPolicy, expert_path, in_d_good,
                                     make_d_good, supervisor_drives)
from reil.experts.train_expert import _noise, balance_successes


class Misguided:
    """A bad agent: the expert fed a cart position 2.3 m off, so it wanders out of D_good and
    is pulled back by the supervisor again and again (further off, it runs out so fast that the
    shipped expert cannot stop the cart before the track ends)."""

    def __init__(self):
        self.expert = ExpertPolicy()

    def reset(self):
        pass

    def act(self, obs):
        return self.expert(obs - np.array([2.3, 0, 0, 0], np.float32))


def test_d_good_bounds():
    assert in_d_good(np.array([1.99, 2.99, math.radians(11.9), 3.99]))
    for i, v in enumerate([2.01, 3.01, math.radians(12.1), 4.01]):
        s = np.zeros(4)
        s[i] = v
        assert not in_d_good(s) and not in_d_good(-s)


def test_paper_d_good_bounds_only_position_and_angle():
    fast = np.array([1.99, 30.0, math.radians(11.9), -40.0])  # velocities far outside SPEC 3's bounds
    assert in_d_good(fast, PAPER_D_GOOD) and not in_d_good(fast)
    for i, v in [(0, 2.01), (2, math.radians(12.1))]:
        s = np.zeros(4)
        s[i] = v
        assert not in_d_good(s, PAPER_D_GOOD) and not in_d_good(-s, PAPER_D_GOOD)


def test_hand_back_scale_is_hysteresis_on_hand_built_states():
    d = make_d_good("spec", 0.5)  # hand back only inside |x| < 1, |x_dot| < 1.5, |theta| < 6 deg, |theta_dot| < 2
    out, between, inner = (np.array([0.0, 0.0, math.radians(a), 0.0]) for a in (13.0, 9.0, 3.0))
    drives = lambda s, driving: bool(supervisor_drives(s, np.bool_(driving), d))  # noqa: E731
    assert drives(out, False) and drives(out, True)  # takes over outside D_good, keeps control there
    assert not drives(between, False)  # inside D_good: no take-over ...
    assert drives(between, True)  # ... but once driving it keeps control until the inner box
    assert not drives(inner, True) and not drives(inner, False)
    spec = make_d_good()  # SPEC 3: memoryless, hands back on the first step inside
    assert not supervisor_drives(between, np.bool_(True), spec)
    # the stateful supervisor applies the same rule step by step and forgets it at each reset
    sup = DGoodSupervisor(policy=lambda obs: np.zeros(1), d_good=d)
    assert [sup.wants_control(s) for s in (between, out, between, between, inner, between)] == [
        False, True, True, True, False, False]
    sup.wants_control(out)
    sup.reset(between)
    assert not sup.wants_control(between)


@pytest.mark.parametrize("name, scale", [("spec", 0.0), ("spec", 1.5), ("spec", float("nan")), ("gym", 1.0)])
def test_bad_supervisor_rules_are_refused(name, scale):
    with pytest.raises(ValueError):
        make_d_good(name, scale)


def test_supervisor_takes_over_exactly_on_leaving_d_good_and_hands_back_on_reentry():
    env = gym.make("reil/ContinuousCartPole-v0")
    agent = Misguided()
    ep = run_episode(env, agent, DGoodSupervisor(), seed=0, max_steps=1000)
    f_demo = ep.f_demo
    expected = np.array([0 if in_d_good(s.obs) else 1 for s in ep.steps])
    np.testing.assert_array_equal(f_demo, expected)
    assert f_demo.sum() > 0, "the pushing agent must provoke take-overs"
    assert np.sum(np.diff(f_demo) == -1) >= 2, "the supervisor must hand back"
    # f_demo_next is the next step's controller, so flags are computed from recorded facts
    for a, b in zip(ep.steps[:-1], ep.steps[1:]):
        assert a.f_demo_next == b.f_demo
    # while the supervisor drives, the executed action is the expert's (no noise here)
    expert = ExpertPolicy()
    for s in ep.steps:
        if s.f_demo:
            np.testing.assert_allclose(s.action, np.clip(expert(s.obs), -1, 1), atol=1e-6)
        else:
            np.testing.assert_array_equal(s.action, s.agent_action)
        np.testing.assert_allclose(s.agent_action, np.clip(agent.act(s.obs), -1, 1), atol=1e-6)
        assert s.label is not None


def test_shipped_expert_balances_3000_steps_from_reset():
    # the bar is 95 of 100 (checked when the expert is made); CI checks a sample
    params, meta, _ = load_policy(expert_path())

    assert balance_successes(actor_from_meta(meta).apply, params, n_trials=40, seed=777) >= 38
    assert meta["trained_with"]["command"].startswith("reil expert train cartpole")
    # the metadata is `actor_meta` of the actor it rebuilds: the writers' one format
    assert actor_meta(actor_from_meta(meta), trained_with=meta["trained_with"]) == meta


def test_expert_check_reports_balance_and_edge_recoveries():
    # `reil expert check` is the command behind the docs' "100/100 from reset, 152/200 edge states, 91/100 parked";
    # the edge figure is where take-overs start, and 150 is what `reil expert train` requires
    r = subprocess.run([sys.executable, "-m", "reil", "expert", "check", "cartpole", "--trials", "4"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["trials"] == 4 and out["balanced_3000_steps"] == 4
    assert out["edge_trials"] == 200 and 150 <= out["edge_recovered"] <= 200
    # with the cart parked just outside D_good the shipped expert brings it back inside within
    # 50 steps in 91 of 100 states (the trainer requires 50; the first shipped expert managed 42)
    assert out["parked_trials"] == 100 and out["parked_handed_back_within_50"] == 91
    # near upright it pushes with 0.57 on average, a bang-bang habit (the LQR: 0.16)
    # (rounded to 3 decimals by the report, here against a figure measured on another CPU)
    assert out["upright_scale"] == 0.05 and out["upright_mean_abs_action"] == pytest.approx(0.572, abs=1e-3)
    # under the protocol's 0.2 noise on the supervisor's actions it still recovers them
    r = subprocess.run([sys.executable, "-m", "reil", "expert", "check", "cartpole", "--trials", "4", "--noise", "0.2"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["noise"] == 0.2 and out["balanced_3000_steps"] == 4 and 150 <= out["edge_recovered"] <= 200


def test_parked_handbacks_counts_states_brought_back_inside_d_good():
    from reil.experts.recoverability import lqr_policy
    from reil.experts.train_expert import parked_handbacks

    # doing nothing leaves the cart drifting outwards: never back inside
    assert parked_handbacks(lambda params, s: jnp.zeros(s.shape[:-1] + (1,)), None) == 0
    # a controller that steers the cart to the centre brings every parked state back
    assert parked_handbacks(lambda params, s: lqr_policy(s), None) == 100


def test_expert_check_noise_is_really_added():
    params, meta, _ = load_policy(expert_path())
    act = actor_from_meta(meta).apply
    assert balance_successes(act, params, n_trials=8, seed=777) == 8
    assert balance_successes(act, params, n_trials=8, seed=777, noise_std=5.0) < 8  # near bang-bang at random
    for bad in (-0.1, float("nan")):
        with pytest.raises(ValueError):
            balance_successes(act, params, n_trials=8, noise_std=bad)
    with pytest.raises(ValueError, match="noise form"):
        balance_successes(act, params, n_trials=8, noise_std=0.2, noise_form="gauss")
    with pytest.raises(ValueError, match=r"in \[0, 1\]"):
        balance_successes(act, params, n_trials=8, noise_std=1.5, noise_form="mixture")


def test_expert_check_mixture_noise_is_the_loops_blend():
    # The authors' form: the action is (1 - w) a + w U(-1, 1), made by the loop's own functions.
    # At w = 1 the expert's action is gone, so the trials are a uniform random policy and fall.
    params, meta, _ = load_policy(expert_path())
    act = actor_from_meta(meta).apply
    kw = _noise(0.2, 777, 5, 3, "mixture")
    assert kw["gain"] == pytest.approx(0.8)
    assert np.all(np.abs(np.asarray(kw["noise"])) <= 0.2) and kw["noise"].shape == (5, 3, 1)
    assert _noise(0.0, 777, 5, 3, "mixture") == {}
    assert balance_successes(act, params, n_trials=8, seed=777, noise_std=0.2, noise_form="mixture") == 8
    assert balance_successes(act, params, n_trials=8, seed=777, noise_std=1.0, noise_form="mixture") == 0


def test_expert_trainer_that_misses_its_targets_keeps_its_best_checkpoint_and_fails(tmp_path):
    # 2,500 steps are far too few for an expert: the run ends at --max-steps without meeting the
    # three targets, still leaves its best checkpoint, says so and exits 1 (a user must not ship it)
    out = tmp_path / "e.msgpack"
    r = subprocess.run([sys.executable, "-m", "reil", "expert", "train", "cartpole", "--max-steps", "2500",
                        "--set", "actor_lr=0.0005", "--upright-target", "0.3", "--out", str(out)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 1, r.stderr
    assert "did not meet its targets" in r.stderr
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert res["met_targets"] is False and res["env_steps"] >= 2000
    _, meta, _ = load_policy(out)
    assert meta["trained_with"]["met_targets"] is False
    assert meta["trained_with"]["parked_handed_back_within_50"] == res["parked_handed_back_within_50"]
    # the trainer records the same four checks under the same names as `reil expert check`
    assert res["edge_trials"] == 200 and 0 <= res["upright_mean_abs_action"] <= 1.0
    # --set changes the expert's TD3 settings and the checkpoint says so
    assert meta["trained_with"]["td3"]["actor_lr"] == 0.0005 and meta["trained_with"]["td3"]["batch_size"] == 128
    assert meta["trained_with"]["upright_target"] == 0.3
    assert meta["trained_with"]["command"] == "reil expert train cartpole --seed 0 --set actor_lr=0.0005 --upright-target 0.3"


def test_lqr_expert_checkpoint_is_the_saturated_lqr_and_works_as_a_supervisor(tmp_path):
    from reil.experts.recoverability import lqr_policy

    out = tmp_path / "lqr.msgpack"
    r = subprocess.run([sys.executable, "-m", "reil", "expert", "lqr", "cartpole", "--out", str(out)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    printed = json.loads(r.stdout)
    assert printed["checkpoint"] == str(out) and printed["Q_diag"] == [1.0, 1.0, 100.0, 10.0]
    params, meta, act = load_policy(out)
    assert meta["hidden"] == [] and meta["squash"] == "clip"
    assert meta["trained_with"]["command"] == "reil expert lqr cartpole"
    # the checkpoint's actor is clip(-K s, -1, 1): equal to the oracle's controller, saturating
    # on large states and linear near upright
    s = np.random.default_rng(0).normal(0.0, [1.0, 1.0, 0.3, 2.0], (256, 4)).astype(np.float32)
    a = np.asarray(act(params, s))
    # two programs for -K s, whose terms reach about 5: a few float32 steps there are 1e-6 or more
    np.testing.assert_allclose(a, np.asarray(lqr_policy(jnp.asarray(s))), rtol=1e-5, atol=1e-5)
    assert (np.abs(a) == 1.0).any() and (np.abs(a) < 1.0).any()
    # as the supervisor's policy it takes over outside D_good and acts with the LQR's action
    sup = DGoodSupervisor(ExpertPolicy(out))
    far = np.array([0.0, 0.0, 0.25, 0.0], np.float32)
    # (the pole 14 degrees to the right: full force to the right, under the lean)
    assert sup.wants_control(far) and float(sup.act(far)[0]) == 1.0
    # `reil expert check` takes it like any checkpoint: it hands back every parked cart
    r = subprocess.run([sys.executable, "-m", "reil", "expert", "check", "cartpole", "--trials", "4", "--path", str(out)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    checked = json.loads(r.stdout)
    assert checked["parked_handed_back_within_50"] == 100 and checked["upright_mean_abs_action"] == pytest.approx(0.164, abs=1e-3)


def test_upright_effort_is_the_mean_push_near_upright():
    from reil.experts.train_expert import upright_effort

    # doing nothing pushes 0, bang-bang pushes 1, a linear law in between and in proportion
    assert upright_effort(lambda p, s: jnp.zeros(s.shape[:-1] + (1,)), None) == 0.0
    assert upright_effort(lambda p, s: jnp.sign(s[..., 2:3]), None) == 1.0
    half = upright_effort(lambda p, s: s[..., 2:3] / (0.05 * 12 * math.pi / 180), None)  # |U(-1, 1)|: 0.5
    assert abs(half - 0.5) < 0.03


def test_expert_trainer_stops_only_once_the_upright_target_is_met_too(tmp_path, monkeypatch):
    # the gate itself, on a report that meets the other three targets from the first check on:
    # with the upright effort above the target the run goes on to --max-steps and fails; at or
    # under it the first check ends the run (the checks' own figures are tested above)
    import reil.experts.train_expert as te

    report = {"balanced_3000_steps": 100, "edge_recovered": 160, "parked_handed_back_within_50": 90,
              "upright_mean_abs_action": 0.5}
    monkeypatch.setattr(te, "expert_report", lambda act_fn, params: dict(report))
    quiet = dict(max_steps=300, eval_every=100, log=lambda *_: None)
    missed = te.train_cartpole_expert(tmp_path / "a.msgpack", upright_target=0.3, **quiet)
    assert missed["met_targets"] is False and missed["env_steps"] < 300
    met = te.train_cartpole_expert(tmp_path / "b.msgpack", upright_target=0.5, **quiet)
    assert met["met_targets"] is True and met["env_steps"] < 200
    assert te.train_cartpole_expert(tmp_path / "c.msgpack", **quiet)["met_targets"] is True  # no fourth target
    with pytest.raises(ValueError, match="upright target"):
        te.train_cartpole_expert(tmp_path / "d.msgpack", upright_target=1.5, **quiet)
