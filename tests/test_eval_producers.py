"""`reil eval RUN_DIR` reads the run directory of every producer of the flat-vector family:
`reil train cartpole` (the engine), `reil teleop cartpole`, `reil record cartpole`, `reil train
--offline` and a `reil.ReIL` run on a Gymnasium env the project did not write. (Navigation's
producers: tests/test_nav_run.py.)"""
import json

import numpy as np
import pytest

from reil.cli.main import main


def eval_json(capsys, run_dir, episodes=2):
    capsys.readouterr()
    assert main(["eval", str(run_dir), "--episodes", str(episodes)]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["episodes"] == episodes and len(out["episode_lengths"]) == episodes
    return out


def test_eval_reads_train_teleop_record_and_offline_run_directories(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    monkeypatch.setenv("SDL_AUDIODRIVER", "dummy")
    fast = ["--set", "updates_per_step=1"]
    assert main(["train", "cartpole", "--run-dir", str(tmp_path / "train"), "--budget", "80", "--no-progress",
                 *fast]) == 0
    # nobody presses a key: the agent drives one episode until the pole falls
    assert main(["teleop", "cartpole", "--episodes", "1", "--run-dir", str(tmp_path / "teleop"),
                 "--dataset", str(tmp_path / "teleop-ds"), "--speed", "20", "--no-gamepad", *fast]) == 0
    assert main(["record", "cartpole", "--episodes", "2", "--dataset", str(tmp_path / "ds"),
                 "--run-dir", str(tmp_path / "record"), "--max-steps", "40", *fast]) == 0
    assert main(["train", "--offline", str(tmp_path / "ds"), "--run-dir", str(tmp_path / "offline"),
                 "--no-progress", *fast]) == 0
    for producer in ("train", "teleop", "record", "offline"):
        out = eval_json(capsys, tmp_path / producer)
        assert out["task"] == "cartpole" and out["trained_env_steps"] > 0, producer


def test_eval_reads_a_python_api_run_on_a_gymnasium_env(tmp_path, capsys):
    import gymnasium as gym

    import reil

    sup = reil.Supervisor.from_functions(lambda obs: np.zeros(1, np.float32), takes_over=lambda obs: obs[0] < 0.0)
    agent = reil.ReIL(gym.make("Pendulum-v1"), sup, reward_bounds=(-16.3, 0.0), run_dir=tmp_path / "api",
                      config={"updates_per_step": 1})
    agent.learn(total_env_steps=400)
    out = eval_json(capsys, tmp_path / "api", episodes=1)
    assert out["task"] == "Pendulum-v1" and out["episode_lengths"] == [200]


def test_eval_of_an_api_run_on_an_unregistered_env_is_one_line(tmp_path, capsys):
    import json as _json

    from reil.data.atomic import atomic_write
    from reil.data.rundir import RunDir

    rd = RunDir.create(tmp_path / "x", {"task": "my-robot", "algo": "reil", "seed": 0, "budget": 0,
                                       "config": {}, "env": {"id": None}})
    atomic_write(rd.checkpoint_path, b"\x80")
    assert main(["eval", str(rd.path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "neither a reil task nor a registered Gymnasium id" in err
    assert _json.loads((rd.path / "run.json").read_text())["task"] == "my-robot"
