"""`reil record` builds a dataset with an online learner; `reil train --offline` trains from it
and writes a run directory that `reil eval` runs. A plain Minari dataset (Minari's own
`DataCollector`, no reil infos) trains as behaviour cloning on all steps, or is refused in one
line when its spaces do not fit the task."""
from __future__ import annotations

import json

import numpy as np
import pytest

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
    capsys.readouterr()
    assert main(["train", "--offline", ds, "--run-dir", str(run), "--set", "updates_per_step=2", "--no-progress"]) == 0
    rd = RunDir.open(run)
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert f"| {2 * len(tr)} updates |" in line and "updates/s)" in line  # the summary says the rate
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


def _collect(root, env_id, dataset_id, steps=60, seed=0):
    """A plain Minari dataset, made by Minari's own `DataCollector` (minari 0.5) with random
    actions: no reil infos, no provenance but Minari's."""
    import os
    import warnings

    import gymnasium as gym
    import minari

    import reil  # noqa: F401  (registers reil/ContinuousCartPole-v0)

    env = minari.DataCollector(gym.make(env_id))
    env.action_space.seed(seed)
    env.reset(seed=seed)
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            env.reset()
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # Minari's advice to name an author, a permalink...
            env.create_dataset(dataset_id, algorithm_name="random", author="someone else")
    finally:
        if old is None:
            del os.environ["MINARI_DATASETS_PATH"]
        else:
            os.environ["MINARI_DATASETS_PATH"] = old
    return root / dataset_id


@pytest.mark.slow
def test_a_plain_minari_dataset_trains_offline_as_behaviour_cloning_on_all_steps(tmp_path, capsys):
    path = _collect(tmp_path / "root", "reil/ContinuousCartPole-v0", "plain/cartpole-v0")
    tr = load_transitions(path, plain=True)
    assert not tr.intervention and (tr.f_demo == 1).all() and (tr.f_demo_next == 1).all()
    assert tr.meta["reil"]["env_id"] == "reil/ContinuousCartPole-v0"

    run = tmp_path / "off"
    assert main(["train", "--offline", str(path), "--run-dir", str(run), "--set", "updates_per_step=1",
                 "--no-progress"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no reil intervention infos" in err[0] and f"all {len(tr)} steps" in err[0]
    rd = RunDir.open(run)
    assert rd.run["task"] == "cartpole" and rd.run["offline"]["intervention_infos"] is False
    _, counters = rd.load_checkpoint(_template(rd))
    assert counters["env_steps"] == len(tr) == counters["supervised_steps"]


def test_a_plain_dataset_whose_spaces_do_not_fit_the_task_is_refused_in_one_line(tmp_path, capsys):
    path = _collect(tmp_path / "root", "Pendulum-v1", "plain/pendulum-v0", steps=5)
    for argv, says in ((["train", "--offline", str(path)], "which no task runs; name the task"),
                       (["train", "cartpole", "--offline", str(path)], "does not fit task cartpole: observations (3,)")):
        assert main([*argv, "--run-dir", str(tmp_path / "r"), "--no-progress"]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and says in err and "Traceback" not in err
        assert not (tmp_path / "r").exists()


def test_the_progress_bar_counts_its_unit_to_the_total(capsys):
    from reil.interaction.progress import ProgressBar

    bar = ProgressBar(2000, "updates", description="offline cartpole reil")
    for done in (1000, 2000):
        bar.update(done)
    bar.close()
    out = capsys.readouterr().out
    assert "offline cartpole reil" in out and "2000/2000" in out and "updates" in out
    quiet = ProgressBar(10, "updates", enabled=False)
    quiet.update(10)
    quiet.close()
    assert capsys.readouterr().out == ""
