"""`reil record` builds a dataset with an online learner; `reil train --offline` trains from it
and writes a run directory that `reil eval` runs."""
from __future__ import annotations

import json

import numpy as np

from reil.cli.main import main
from reil.data.dataset import load_transitions
from reil.data.rundir import RunDir


def test_record_then_offline_training_gives_a_checkpoint_that_eval_runs(tmp_path, capsys):
    ds = str(tmp_path / "ds")
    assert main(["record", "cartpole", "--episodes", "3", "--dataset", ds, "--run-dir", str(tmp_path / "rec"),
                 "--set", "updates_per_step=2", "--max-steps", "60"]) == 0
    rec = RunDir.open(tmp_path / "rec")
    assert len(rec.read_metrics()) == 3 and rec.checkpoint_path.exists()  # the online learner was checkpointed
    tr = load_transitions(ds)
    assert tr.episodes == 3

    run = tmp_path / "off"
    assert main(["train", "--offline", ds, "--run-dir", str(run), "--set", "updates_per_step=2", "--no-progress"]) == 0
    rd = RunDir.open(run)
    assert rd.run["offline"]["rows"] == len(tr) and rd.run["offline"]["updates"] == 2 * len(tr)
    _, counters = rd.load_checkpoint(_template(rd))
    assert counters["env_steps"] == len(tr) and counters["supervised_steps"] == int(tr.f_demo.sum())

    capsys.readouterr()
    assert main(["eval", str(run), "--episodes", "2"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["episodes"] == 2 and len(out["episode_lengths"]) == 2


def test_offline_memory_holds_every_dataset_row_with_its_flags(tmp_path):
    import gymnasium as gym

    import reil  # noqa: F401
    from reil.cli.offline import memory_from_transitions
    from reil.data.dataset import DatasetWriter
    from reil.interaction.loop import run_episode
    from reil.supervisors.cartpole import DGoodSupervisor
    from reil.interaction.loop import ZeroAgent

    env = gym.make("reil/ContinuousCartPole-v0")
    w = DatasetWriter.open(tmp_path / "ds", env, "cartpole")
    for i in range(2):
        w.append_episode(run_episode(env, ZeroAgent(1), DGoodSupervisor(), seed=i, max_steps=40).steps, seed=i)
    tr = load_transitions(tmp_path / "ds")
    buf = memory_from_transitions(tr, 100)
    n = len(tr)
    assert int(buf.size) == n and int(buf.demo_size) == int(tr.f_demo.sum())
    np.testing.assert_array_equal(np.asarray(buf.data.f_demo_next)[:n], tr.f_demo_next)
    np.testing.assert_array_equal(np.asarray(buf.data.terminated)[:n], tr.terminated)
    demo_rows = np.asarray(buf.demo_idx)[:int(buf.demo_size)]
    assert (np.asarray(buf.data.f_demo)[demo_rows] == 1).all()


def _template(rd):
    from reil.interaction.evaluate import load_online

    _, env, online, _ = load_online(rd)
    env.close()
    return online.state, online.buffer
