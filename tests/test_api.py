"""The public Python API (`reil.ReIL`, `reil.Supervisor.from_functions`, `reil.load_policy`,
`reil.register_task`) on Pendulum-v1, a Gymnasium env the project did not write, with a
scripted supervisor: energy-shaping swing-up, PD control near upright."""
from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

import reil
from reil.algorithms.config import general_config
from reil.tasks import unregister_task

PENDULUM_BOUNDS = (-16.2736044, 0.0)  # -(pi^2 + 0.1 * 8^2 + 0.001 * 2^2) .. 0
BUDGET = 3000  # 15 episodes of 200 steps


def theta(obs) -> float:
    return float(np.arctan2(obs[1], obs[0]))


def swing_up(obs) -> np.ndarray:
    """Energy pumping towards the upright energy, PD near upright (Pendulum-v1's dynamics:
    theta'' = 15 sin(theta) + 3 u, energy theta'^2 / 6 + 5 cos(theta))."""
    th, thd = theta(obs), float(obs[2])
    if np.cos(th) > 0.85:
        return np.clip([-(10.0 * th + 2.0 * thd)], -2.0, 2.0)
    energy = thd ** 2 / 6 + 5 * np.cos(th)
    return np.clip([2.0 * (5.0 - energy) * thd], -2.0, 2.0)


def make_supervisor():
    # take over once the pendulum leans 0.5 rad, hand back only when it is nearly still upright
    return reil.Supervisor.from_functions(
        swing_up, takes_over=lambda o: abs(theta(o)) > 0.5,
        hands_back=lambda o: abs(theta(o)) < 0.1 and abs(float(o[2])) < 0.5)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("api") / "pendulum"
    agent = reil.ReIL(gym.make("Pendulum-v1"), make_supervisor(), reward_bounds=PENDULUM_BOUNDS, run_dir=run_dir)
    summary = agent.learn(total_env_steps=BUDGET)
    return agent, summary, run_dir


def test_scripted_supervisor_swings_pendulum_up_and_holds_it():
    env = gym.make("Pendulum-v1")
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        for _ in range(200):
            obs, *_ = env.step(swing_up(obs))
        assert abs(theta(obs)) < 0.05


def test_supervised_steps_per_episode_fall_on_pendulum(trained):
    agent, summary, _ = trained
    rows = agent.rd.read_metrics()
    assert summary["env_steps"] == BUDGET and summary["episodes"] == len(rows) == 15
    sup = [r["supervised_steps"] for r in rows]
    first, last = np.mean(sup[:3]), np.mean(sup[-3:])
    assert last < 0.8 * first, sup


def test_api_run_directory_is_reil_trains(trained):
    _, summary, run_dir = trained
    run = json.loads((run_dir / "run.json").read_text())
    assert run["task"] == "Pendulum-v1" and run["budget"] == BUDGET and run["env"]["obs_dim"] == 3
    cfg = reil.ReILConfig.from_dict(run["config"])
    assert cfg.r_int < PENDULUM_BOUNDS[0] / (1 - cfg.gamma) and cfg.actor_lr == 3e-4
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    assert [r["episode"] for r in rows] == list(range(15))
    assert {"length", "supervised_steps", "agent_segments", "env_steps_total", "losses/critic"} <= set(rows[-1])
    assert list((run_dir / "tb").glob("events.out.tfevents.*"))
    assert (run_dir / "checkpoint.msgpack").stat().st_size > 0
    assert json.loads((run_dir / "summary.json").read_text())["env_steps"] == BUDGET


def test_load_policy_gives_bounded_actions_of_the_action_shape(trained, tmp_path):
    agent, _, run_dir = trained
    policy = reil.load_policy(run_dir)
    env = gym.make("Pendulum-v1")
    obs, _ = env.reset(seed=3)
    a = policy(obs)
    assert isinstance(a, np.ndarray) and a.shape == env.action_space.shape
    assert np.all(a >= env.action_space.low) and np.all(a <= env.action_space.high)
    batch = np.stack([env.observation_space.sample() for _ in range(5)])
    assert policy(batch).shape == (5, 1)
    np.testing.assert_allclose(policy(batch), agent.policy(batch), rtol=1e-6)
    file_policy = reil.load_policy(agent.save_policy(tmp_path / "actor.msgpack"))
    np.testing.assert_allclose(file_policy(batch), policy(batch), rtol=1e-6)
    with pytest.raises(ValueError, match="shape"):
        policy(np.zeros(4))


def _one_line(excinfo) -> str:
    msg = str(excinfo.value)
    assert "\n" not in msg and msg
    return msg


def test_bad_inputs_are_one_line_value_errors(tmp_path):
    sup = make_supervisor()
    with pytest.raises(ValueError, match="Box") as e:
        reil.ReIL(gym.make("CartPole-v1"), sup, reward_bounds=(1.0, 1.0), run_dir=tmp_path / "a")
    _one_line(e)
    with pytest.raises(ValueError, match="violates") as e:
        reil.ReIL(gym.make("Pendulum-v1"), sup, {"r_int": -100.0}, reward_bounds=PENDULUM_BOUNDS,
                  run_dir=tmp_path / "b")
    _one_line(e)
    with pytest.raises(ValueError, match="unknown config field") as e:
        reil.ReIL(gym.make("Pendulum-v1"), sup, {"actor_learning_rate": 1e-3}, reward_bounds=PENDULUM_BOUNDS,
                  run_dir=tmp_path / "c")
    _one_line(e)
    with pytest.raises(ValueError, match="reward_bounds") as e:
        reil.ReIL(gym.make("Pendulum-v1"), sup, run_dir=tmp_path / "d")
    _one_line(e)
    with pytest.raises(ValueError, match="Supervisor") as e:
        reil.ReIL(gym.make("Pendulum-v1"), swing_up, reward_bounds=PENDULUM_BOUNDS, run_dir=tmp_path / "e")
    _one_line(e)
    assert not any((tmp_path / d).exists() for d in "abcde")  # nothing written on bad input


def test_r_int_is_derived_from_reward_bounds_and_meets_eq6():
    c = general_config(reward_bounds=PENDULUM_BOUNDS)
    assert c.r_int < PENDULUM_BOUNDS[0] / (1 - c.gamma)
    assert general_config(r_task_min=1.0).r_int == 1.0  # CartPole's bounds give the paper's r_int
    assert general_config(reward_bounds=(0.0, 1.0), gamma=0.9).r_int < 0.0


def test_function_supervisor_takes_over_and_hands_back_with_hysteresis():
    sup = reil.Supervisor.from_functions(lambda o: [0.0], takes_over=lambda o: o > 2, hands_back=lambda o: o < 1)
    sup.reset(0)
    assert [sup.wants_control(x) for x in (0, 3, 1.5, 0.5, 1.5, 3)] == [False, True, True, False, False, True]
    plain = reil.Supervisor.from_functions(lambda o: [0.0], takes_over=lambda o: o > 2)
    assert [plain.wants_control(x) for x in (3, 1.5, 3)] == [True, False, True]


def test_register_task_round_trip_and_duplicate_names(tmp_path):
    from reil.interaction.train import new_run, train

    name = "pendulum-api-test"
    try:
        task = reil.register_task(name, "Pendulum-v1", make_supervisor, reward_bounds=PENDULUM_BOUNDS, budget=200)
        assert reil.get_task(name) is task
        with pytest.raises(ValueError, match="already registered"):
            reil.register_task(name, "Pendulum-v1", make_supervisor, reward_bounds=PENDULUM_BOUNDS)
        with pytest.raises(ValueError, match="reward_bounds"):
            reil.register_task("no-bounds", "Pendulum-v1", make_supervisor)
        task = reil.register_task(name, lambda: gym.make("Pendulum-v1"), make_supervisor,
                                  reward_bounds=PENDULUM_BOUNDS, budget=200, replace=True)
        rd = new_run(name, "reil", 0, tmp_path / "run")  # what `reil train NAME` does
        summary = train(rd, progress=False)
        assert summary["env_steps"] == 200 and summary["episodes"] == 1
        assert reil.load_policy(rd.path)(np.zeros(3)).shape == (1,)
    finally:
        unregister_task(name)
    with pytest.raises(ValueError, match="unknown environment"):
        reil.get_task(name)


def test_learn_and_resume_continue_the_episode_count(tmp_path):
    run_dir = tmp_path / "run"
    agent = reil.ReIL("Pendulum-v1", make_supervisor(), reward_bounds=PENDULUM_BOUNDS, run_dir=run_dir)
    assert agent.learn(200)["episodes"] == 1
    assert agent.learn(400)["episodes"] == 2  # a larger total continues the same run
    with pytest.raises(ValueError, match="resume"):
        reil.ReIL("Pendulum-v1", make_supervisor(), reward_bounds=PENDULUM_BOUNDS, run_dir=run_dir)
    with pytest.raises(ValueError, match="obs_dim"):
        reil.ReIL.resume(run_dir, gym.make("MountainCarContinuous-v0"), make_supervisor())
    again = reil.ReIL.resume(run_dir, gym.make("Pendulum-v1"), make_supervisor())
    assert again.counters["episodes"] == 2
    summary = again.learn(600)
    assert summary["episodes"] == 3 and summary["env_steps"] == 600
    assert [r["episode"] for r in again.rd.read_metrics()] == [0, 1, 2]
    assert json.loads((run_dir / "run.json").read_text())["budget"] == 600
