"""reil-ask in the Python interaction loop (`run_episode(asking=...)`, `OnlineLearner.asking`):
the same asked take-overs as the CartPole engine's `env_transition`, step for step, and a run of
`reil train` on a task outside the paper that asks."""
from __future__ import annotations

import json

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import reil  # noqa: F401  (registers environments)
from reil.interaction.loop import Asking, ZeroAgent, run_episode
from reil.interaction.online import OnlineLearner, step_to_row
from reil.supervisors.cartpole import DGoodSupervisor, in_d_good, make_d_good


def _zero(obs):
    return np.zeros(1, np.float32)


def _loop_walk(asks, n_steps, ask_steps=3, x0=0.0, d_good=None):
    """`n_steps` loop steps from the upright state at cart position `x0` with zero actions
    (agent and supervisor), `asks` the predictor; returns the episode's steps."""
    env = gym.make("reil/ContinuousCartPole-v0")
    state = [x0, 0.0, 0.0, 0.0]
    sup = DGoodSupervisor(_zero, d_good or make_d_good())
    ep = run_episode(env, ZeroAgent(1), sup, seed=0, max_steps=n_steps, reset_options={"low": state, "high": state},
                     asking=Asking(asks, ask_steps))
    return ep.steps


def _engine_walk(asks, n_steps, ask_steps=3, x0=0.0, d_good=None):
    """The same walk through the engine's `env_transition` (`_walk` of test_takeover_predictor)."""
    from reil.bench.cartpole import make_protocol
    from reil.protocols.cartpole import env_transition, fresh_env

    p, _ = make_protocol("reil-ask", 50_000, dict(ask_steps=ask_steps), d_good=d_good)
    env = jax.tree.map(lambda x: x[0], fresh_env(p, np.array([[x0, 0.0, 0.0, 0.0]], np.float32)))
    a, noise, resets = jnp.zeros(1), jnp.zeros((2, 1), jnp.float32), jnp.zeros((4, 4), jnp.float32)
    f, asked = [], []
    for _ in range(n_steps):
        env, _, log = env_transition(p, env, a, a, noise, resets, lambda obs: jnp.asarray(asks(obs)))
        f.append(int(log.f_demo))
        asked.append(bool(log.asked))
    return f, asked


def test_an_asked_takeover_in_the_loop_gives_the_supervisor_ask_steps_steps_then_its_own_rule():
    steps = _loop_walk(lambda obs: True, 10)[:9]  # the 10th, the budget's last, cannot ask
    # inside D_good the rule hands back at once: agent, 3 asked supervisor steps, agent, ...
    assert [s.f_demo for s in steps] == [0, 1, 1, 1, 0, 1, 1, 1, 0]
    assert [s.asked for s in steps] == [True, False, False, False, True, False, False, False, True]
    assert ([s.f_demo for s in steps], [s.asked for s in steps]) == _engine_walk(lambda obs: True, 9)
    steps = _loop_walk(lambda obs: False, 6)
    assert [s.f_demo for s in steps] == [0] * 6 and not any(s.asked for s in steps)  # it never asks


def test_after_an_asked_takeover_the_rule_remembers_that_the_supervisor_drove():
    """Hysteresis (hand back inside half of D_good): at x = 1.5, inside D_good but outside the
    hand-back box, the rule alone never takes over; after an asked take-over it keeps control, as
    the engine's rule does (`drives(next_obs, f_demo)`): `Supervisor.drive_asked`."""
    d = make_d_good("spec", 0.5)
    steps = _loop_walk(lambda obs: True, 9, x0=1.5, d_good=d)
    assert [s.f_demo for s in steps] == [0] + [1] * 8
    assert ([s.f_demo for s in steps], [s.asked for s in steps]) == _engine_walk(lambda obs: True, 9, x0=1.5, d_good=d)


@pytest.mark.parametrize("ask_cut", [True, False])
def test_the_row_before_an_asked_takeover_is_cut_only_with_ask_cut(ask_cut):
    """`ask_cut=True`: the stored row before an asked take-over has `f_demo_next = 1` (the cut,
    `r_int`); False: 0, the critic bootstraps on. Either way the supervisor drives next."""
    from reil.algorithms.config import make_config
    from reil.interaction.train import make_learner

    env = gym.make("reil/ContinuousCartPole-v0")
    config = make_config("reil-ask", "cartpole", ask_steps=3, ask_cut=ask_cut, updates_per_step=0)
    online = OnlineLearner(make_learner(config, env), seed=0)
    state = [0.0] * 4
    ep = run_episode(env, ZeroAgent(1), DGoodSupervisor(_zero), max_steps=3, reset_options={"low": state, "high": state},
                     asking=Asking(lambda obs: True, config.ask_steps), on_step=online.observe)
    first, second = ep.steps[:2]
    assert (first.f_demo, first.asked, first.f_demo_next, second.f_demo) == (0, True, 1, 1)
    stored = np.asarray(online.buffer.data.f_demo_next)[:3]
    np.testing.assert_array_equal(stored, [float(ask_cut), 1.0, 1.0])
    assert float(step_to_row(first, ask_cut).f_demo_next) == float(ask_cut)


def test_a_person_is_prompted_not_made_to_drive():
    """A `HumanSupervisor` declines `drive_asked`: the agent keeps driving, and no ask is
    recorded (the teleop window's prompt asks the person, who decides with Space)."""
    import pygame

    from reil.supervisors.human import CARTPOLE_CONTROLS, HumanSupervisor, KeyboardTeleop

    pygame.init()
    env = gym.make("reil/ContinuousCartPole-v0")
    state = [0.0] * 4
    ep = run_episode(env, ZeroAgent(1), HumanSupervisor([KeyboardTeleop(CARTPOLE_CONTROLS)]), max_steps=5,
                     reset_options={"low": state, "high": state}, asking=Asking(lambda obs: True, 3))
    assert [s.f_demo for s in ep.steps] == [0] * 5 and ep.asked_takeovers == 0


def test_the_loop_accepts_ask_within_and_still_refuses_the_protocol_switches():
    from reil.algorithms.config import make_config
    from reil.interaction.online import check_loop_config

    check_loop_config(make_config("reil-ask", "cartpole"))
    with pytest.raises(ValueError, match="success_rule='mean_segment'.*CartPole protocol"):
        check_loop_config(make_config("reil-ask", "cartpole", success_rule="mean_segment"))


def test_reil_ask_through_reil_train_asks_as_the_engine_does(tmp_path):
    """Parity: a short reil-ask CartPole run of the Python loop (`new_run` + `train`, as
    tests/test_bench_cartpole.py's loop side) against the engine, seed 3, 300 steps, 2 updates
    per step: the same `f_demo` on every step, the same asks per episode and on every step (the
    loop's asks read off its memory: an agent step followed by a supervisor step while the next
    state is inside D_good, where the rule alone would not take over). Asking within 1 step, so
    that the predictor says yes and no (16 asks, then none, among 133 agent steps, and forced
    take-overs and falls besides); within 20, the untrained critic asks at every agent step."""
    from reil.algorithms.config import make_config
    from reil.bench import cartpole as bench
    from reil.interaction.train import make_learner, new_run, train

    # with the cut, the memory shows where the agent asked (`f_demo_next = 1` inside D_good)
    seed, budget, overrides = 3, 300, {"updates_per_step": 2, "ask_within": 1, "ask_cut": True}
    vec = bench.run_algo("reil-ask", [seed], budget, chunk=budget, overrides=overrides, keep_state=True)
    log = vec["log"]
    active = np.asarray(log.active)[:, 0]
    f_engine, asked_engine = np.asarray(log.f_demo)[active, 0], np.asarray(log.asked)[active, 0]
    last = np.asarray(log.last)[active, 0]

    rd = new_run("cartpole", "reil-ask", seed, tmp_path / "loop", overrides, budget)
    train(rd, progress=False)
    rows = rd.read_metrics()
    fresh = OnlineLearner(make_learner(make_config("reil-ask", "cartpole", **overrides),
                                       gym.make("reil/ContinuousCartPole-v0")), seed)
    (_, buffer), counters = rd.load_checkpoint((fresh.state, fresh.buffer))
    b = jax.tree.map(np.asarray, buffer.data)
    f_loop = b.f_demo[:budget].astype(np.int8)
    asked_loop = (b.f_demo[:budget] == 0) & (b.f_demo_next[:budget] == 1) & in_d_good(b.next_obs[:budget])

    agent_steps = int((f_engine == 0).sum())
    assert 0 < asked_engine.sum() < agent_steps and last.sum() > 1, "setup changed: the predictor says yes and no"
    np.testing.assert_array_equal(f_loop, f_engine)
    np.testing.assert_array_equal(asked_loop, asked_engine)
    per_episode = [int(a.sum()) for a in np.split(asked_engine, np.flatnonzero(last)[:-1] + 1)]
    assert [r["asked_takeovers"] for r in rows] == per_episode
    assert counters["supervised_steps"] == vec["runs"][0]["supervised_steps"]


def _theta(obs) -> float:
    return float(np.arctan2(obs[1], obs[0]))


def _pendulum_supervisor():
    """Energy pumping, PD near upright (tests/test_api.py's); takes over beyond 0.5 rad."""
    def act(obs):
        th, thd = _theta(obs), float(obs[2])
        if np.cos(th) > 0.85:
            return np.clip([-(10.0 * th + 2.0 * thd)], -2.0, 2.0)
        return np.clip([2.0 * (5.0 - (thd ** 2 / 6 + 5 * np.cos(th))) * thd], -2.0, 2.0)

    return reil.Supervisor.from_functions(act, takes_over=lambda o: abs(_theta(o)) > 0.5,
                                          hands_back=lambda o: abs(_theta(o)) < 0.1 and abs(float(o[2])) < 0.5)


def test_reil_ask_on_a_negative_reward_is_refused_in_one_line(tmp_path, capsys):
    """The predictor reads Q as discounted steps: Pendulum's own reward (<= 0) cannot be read so."""
    from reil.cli.main import main
    from reil.tasks import unregister_task

    reil.register_task("pendulum-neg", "Pendulum-v1", _pendulum_supervisor, reward_bounds=(-16.2736044, 0.0), budget=400)
    try:
        rc = main(["train", "pendulum-neg", "--algo", "reil-ask", "--set", "ask_within=5",
                   "--run-dir", str(tmp_path / "run"), "--no-progress"])
    finally:
        unregister_task("pendulum-neg")
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "ask_within needs a positive per-step task reward" in err[0]
    assert not (tmp_path / "run").exists()


def _pendulum_shifted():
    """Pendulum-v1 with 17 added to every reward: in [0.73, 17], so a step is worth at least 0.73."""
    import gymnasium as gym

    return gym.wrappers.TransformReward(gym.make("Pendulum-v1"), lambda r: r + 17.0)


def test_reil_train_asks_on_a_gymnasium_task_outside_the_paper(tmp_path):
    """`reil train --algo reil-ask` on Pendulum-v1 with a positive reward (a registered task, the
    Python loop): it runs and its metrics rows count the asked take-overs."""
    from reil.cli.main import main
    from reil.tasks import unregister_task

    reil.register_task("pendulum-ask", _pendulum_shifted, _pendulum_supervisor, reward_bounds=(17.0 - 16.2736044, 17.0),
                       budget=400)
    try:
        rc = main(["train", "pendulum-ask", "--algo", "reil-ask", "--set", "ask_within=5", "--set", "updates_per_step=1",
                   "--run-dir", str(tmp_path / "run"), "--no-progress"])
    finally:
        unregister_task("pendulum-ask")
    assert rc in (0, None)
    rows = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert sum(r["length"] for r in rows) == 400
    assert all("asked_takeovers" in r for r in rows) and sum(r["asked_takeovers"] for r in rows) > 0


@pytest.mark.parametrize("ask_cut", [True, False])
def test_a_recorded_asked_takeover_trains_offline_as_online(tmp_path, ask_cut):
    """The dataset keeps who asked (`asked` info), so `reil train --offline` stores the same
    `f_demo_next` as the online learner: the step before an asked take-over is cut only with
    `ask_cut`. A dataset written without the field reads as never asked."""
    import h5py

    from reil.cli.offline import memory_from_transitions
    from reil.data.dataset import DatasetWriter, load_transitions

    env = gym.make("reil/ContinuousCartPole-v0")
    state = [0.0] * 4
    ep = run_episode(env, ZeroAgent(1), DGoodSupervisor(_zero), max_steps=9,
                     reset_options={"low": state, "high": state}, asking=Asking(lambda obs: True, 3))
    w = DatasetWriter.open(tmp_path / "ds", env, "cartpole")
    w.append_episode(ep.steps, seed=0)
    tr = load_transitions(tmp_path / "ds")
    np.testing.assert_array_equal(tr.asked, [int(s.asked) for s in ep.steps])
    buf = memory_from_transitions(tr, 20, ask_cut)
    online = [float(step_to_row(s, ask_cut).f_demo_next) for s in ep.steps]
    np.testing.assert_array_equal(np.asarray(buf.data.f_demo_next)[:len(ep.steps)], online)
    assert online[0] == float(ask_cut) and tr.f_demo_next[0] == 1  # the supervisor drives next either way

    with h5py.File(tmp_path / "ds" / "data" / "main_data.hdf5", "a") as f:
        del f["episode_0/infos/asked"]  # as a dataset from before the field
    old = load_transitions(tmp_path / "ds")
    assert not old.asked.any()
    np.testing.assert_array_equal(old.f_demo_next, tr.f_demo_next)
