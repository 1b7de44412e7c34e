"""`reil train --offline` on a navigation dataset: the episodes become the sequence memory
(each with the demonstration the protocol's `next_demo` rule gives it), the sequence learner trains offline,
and the navigation run directory it writes is what `reil eval` evaluates with the supervisor
watching."""
from __future__ import annotations

import json

import gymnasium as gym
import numpy as np

import reil  # noqa: F401
from reil.cli.main import main
from reil.data.dataset import DatasetWriter, load_transitions
from reil.data.rundir import RunDir
from reil.interaction.loop import ZeroAgent, run_episode
from reil.supervisors.base import AlwaysInControl
from reil.supervisors.nav import NavSupervisor
from reil.protocols.nav import NavRun

TINY = ["--latent", "8", "--tc-length", "4", "--tc-filters", "4", "--critic-hidden", "8", "--batch-size", "2",
        "--memory", "2"]


def _dataset(path) -> list[int]:
    """Episode 0: the expert drives TH to success; episode 1: a zero agent, cut after 5 steps."""
    env = gym.make("reil/NavTargetHitting-v0")
    w = DatasetWriter.open(path, env, "nav-th")
    ep0 = run_episode(env, ZeroAgent(2), AlwaysInControl(NavSupervisor()), seed=0, max_steps=40, keep_info=True)
    assert ep0.steps[-1].info["success"]
    ep1 = run_episode(env, ZeroAgent(2), NavSupervisor(), seed=1, max_steps=5)
    for i, ep in enumerate((ep0, ep1)):
        w.append_episode(ep.steps, seed=i)
    env.close()
    return [len(ep0), len(ep1)]


def test_offline_nav_dataset_trains_a_run_directory_that_eval_reports_nav_metrics(tmp_path, capsys):
    ds, run = tmp_path / "ds", tmp_path / "off"
    lengths = _dataset(ds)
    assert main(["train", "--offline", str(ds), "--run-dir", str(run), "--epochs", "2", *TINY]) == 0
    out = capsys.readouterr().out
    assert "2 episodes (1 successful" in out and "\rupdates " in out  # progress, in updates, then the summary

    rd = RunDir.open(run)
    assert rd.run["task"] == "nav-th" and rd.run["nav"]["settings"]["latent"] == 8
    nav = NavRun(rd, resume=False)
    tr = load_transitions(ds)
    assert nav.counters["episodes"] == 2 and nav.counters["env_steps"] == len(tr) == sum(lengths)
    assert nav.counters["supervised_steps"] == int(tr.f_demo.sum())
    # episode 0 had no earlier success; episode 1 is paired with episode 0 as executed
    assert int(nav.memory.size) == 2
    np.testing.assert_array_equal(np.asarray(nav.memory.data.demo_len), [0, lengths[0]])
    np.testing.assert_array_equal(np.asarray(nav.memory.data.ep_len), lengths)
    np.testing.assert_array_equal(np.asarray(nav.memory.data.f_demo[1, :lengths[0]]), 1.0)
    assert nav.demos["th"] is not None and len(nav.demos["th"]["action"]) == lengths[0]  # conditions evaluation
    # 2 epochs x ceil(2 / 2) updates, rounded up to one compiled chunk
    assert json.loads((run / "summary.json").read_text())["updates"] == nav.learner.chunk_blocks * nav.learner.updates_per_block

    capsys.readouterr()
    assert main(["eval", str(run), "--episodes", "1"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for k in ("episode_length", "angular_acceleration", "supervised_steps", "action_error", "successes"):
        assert k in out
    assert out["task"] == "nav-th" and out["episodes"] == 1 and 1 <= out["episode_length"] <= 75
    assert out["successes"] + out["failures"] <= 1
    assert len(RunDir.open(run).read_metrics()) == 0  # eval wrote nothing


def test_offline_refuses_epochs_for_cartpole_and_unknown_navigation_settings(tmp_path, capsys):
    _dataset(tmp_path / "nav")
    assert main(["train", "--offline", str(tmp_path / "nav"), "--run-dir", str(tmp_path / "r"),
                 "--set", "no_such_field=0.2", *TINY]) == 2
    assert "unknown navigation setting(s) no_such_field" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()

    env = gym.make("reil/ContinuousCartPole-v0")
    w = DatasetWriter.open(tmp_path / "cp", env, "cartpole")
    w.append_episode(run_episode(env, ZeroAgent(1), _cartpole_sup(), seed=0,
                                 max_steps=10).steps)
    assert main(["train", "--offline", str(tmp_path / "cp"), "--run-dir", str(tmp_path / "c"), "--epochs", "3"]) == 2
    assert "--epochs is for navigation datasets" in capsys.readouterr().err
    assert main(["train", "--offline", str(tmp_path / "cp"), "--run-dir", str(tmp_path / "c"), "--latent", "3"]) == 2
    assert "--latent: navigation options" in capsys.readouterr().err


def _cartpole_sup():
    from reil.supervisors.cartpole import DGoodSupervisor

    return DGoodSupervisor()
