"""Minari datasets written one episode at a time: plain `minari.load_dataset` opens them after
every episode, after a `kill -9`, and a foreign or corrupt dataset gives a one-line error."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import gymnasium as gym
import minari
import numpy as np
import pytest

import reil  # noqa: F401
from reil.cli.main import main
from reil.data.dataset import DatasetError, DatasetWriter, load_transitions, locate
from reil.interaction.loop import run_episode
from reil.supervisors.cartpole import DGoodSupervisor
from reil.interaction.loop import ZeroAgent


@pytest.fixture
def datasets_root(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "datasets"))
    return tmp_path / "datasets"


def record(spec, n, max_steps=40):
    env = gym.make("reil/ContinuousCartPole-v0")
    w = DatasetWriter.open(spec, env, "cartpole")
    eps = []
    for i in range(n):
        ep = run_episode(env, ZeroAgent(1), DGoodSupervisor(), seed=i, max_steps=max_steps)
        w.append_episode(ep.steps, seed=i)
        eps.append(ep)
    return w, eps


def test_plain_minari_load_dataset_opens_it_after_every_episode_with_the_step_infos(datasets_root):
    env = gym.make("reil/ContinuousCartPole-v0")
    w = DatasetWriter.open("reil/cartpole-test-v0", env, "cartpole")
    for i in range(2):
        ep = run_episode(env, ZeroAgent(1), DGoodSupervisor(), seed=i, max_steps=40)
        w.append_episode(ep.steps, seed=i)
        ds = minari.load_dataset("reil/cartpole-test-v0")
        assert ds.total_episodes == i + 1
        e = ds[i]
        T = len(ep)
        assert e.observations.shape == (T + 1, 4) and e.actions.shape == (T, 1)
        np.testing.assert_array_equal(e.infos["f_demo"], list(ep.f_demo) + [ep.steps[-1].f_demo_next])
        np.testing.assert_array_equal(e.infos["agent_action"][:T, 0], [s.agent_action[0] for s in ep.steps])
        assert np.isnan(e.infos["agent_action"][T]).all()
        np.testing.assert_array_equal(e.infos["f_s"], [0] + [int(s.f_s) for s in ep.steps])
        label_nan = np.isnan(e.infos["label"][:T, 0])
        np.testing.assert_array_equal(label_nan, [s.label is None for s in ep.steps])
    assert ds.total_steps == sum(len(minari.load_dataset("reil/cartpole-test-v0")[i].rewards) for i in range(2))


def test_rows_give_f_demo_next_within_episodes_never_across_them(tmp_path):
    _, eps = record(tmp_path / "ds", 3)
    tr = load_transitions(tmp_path / "ds")
    steps = [s for ep in eps for s in ep.steps]
    np.testing.assert_array_equal(tr.f_demo_next, [s.f_demo_next for s in steps])
    np.testing.assert_array_equal(tr.next_obs, np.stack([s.next_obs for s in steps]))
    assert tr.episodes == 3 and len(tr) == len(steps) and tr.f_demo.sum() > 0


def test_reopening_appends_to_the_same_dataset(tmp_path):
    record(tmp_path / "ds", 2)
    w, _ = record(tmp_path / "ds", 1)
    assert w.total_episodes == 3 and minari.MinariDataset(tmp_path / "ds" / "data").total_episodes == 3


def test_appending_another_task_is_refused(tmp_path):
    record(tmp_path / "ds", 1)
    with pytest.raises(DatasetError, match="task"):
        DatasetWriter.open(tmp_path / "ds", gym.make("reil/ContinuousCartPole-v0"), "other")


def test_ids_resolve_under_minari_datasets_path_and_paths_stay_paths(datasets_root, tmp_path):
    assert locate("reil/cp-v0").data_path == datasets_root / "reil" / "cp-v0" / "data"
    assert locate(str(tmp_path / "x")).data_path == tmp_path / "x" / "data"
    assert locate("./some/dir").data_path.name == "data"


def test_kill_9_while_recording_leaves_every_completed_episode_loadable(tmp_path):
    spec = str(tmp_path / "ds")
    cmd = [sys.executable, "-m", "reil.cli.main", "record", "cartpole", "--no-learn", "--episodes", "100000",
           "--dataset", spec, "--max-steps", "30"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    meta = tmp_path / "ds" / "data" / "metadata.json"
    try:
        t0 = time.time()
        while time.time() - t0 < 60:
            if meta.exists() and minari.MinariDataset(meta.parent).total_episodes >= 5:
                break
            assert proc.poll() is None, proc.stderr.read().decode()
            time.sleep(0.05)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    ds = minari.MinariDataset(meta.parent)
    n = ds.total_episodes
    assert n >= 5
    for ep in ds.iterate_episodes():  # every listed episode is complete
        assert ep.observations.shape[0] == len(ep.rewards) + 1 == ep.infos["f_demo"].shape[0]
    w = DatasetWriter.open(spec, gym.make("reil/ContinuousCartPole-v0"), "cartpole")  # and it can be resumed
    assert w.total_episodes >= n


def _plain_dataset(root, env_id, dataset_id, steps=20, seed=0):
    """A Minari dataset made by Minari's own `DataCollector` (no reil infos), under `root`."""
    import warnings

    from minari import DataCollector

    env = DataCollector(gym.make(env_id))
    env.reset(seed=seed)
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            env.reset()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        os.environ["MINARI_DATASETS_PATH"] = str(root)
        try:
            env.create_dataset(dataset_id, algorithm_name="random")
        finally:
            del os.environ["MINARI_DATASETS_PATH"]
    return root / dataset_id


def test_a_minari_dataset_without_box_spaces_is_refused_in_one_line(tmp_path, capsys):
    path = _plain_dataset(tmp_path / "root", "CartPole-v1", "foreign/cartpole-v0")  # Discrete actions
    rc = main(["train", "--offline", str(path), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and "action space Discrete" in err and "Box" in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_every_episode_names_its_source_and_minari_reads_the_provenance(tmp_path, monkeypatch):
    from reil.robots import JoyTeleop, robot_supervisor
    from reil.supervisors.cartpole import expert_record
    from reil.supervisors.human import CARTPOLE_CONTROLS

    monkeypatch.setenv("REIL_AUTHOR", "Ada")
    env = gym.make("reil/ContinuousCartPole-v0")
    expert = DGoodSupervisor()
    w = DatasetWriter.open(tmp_path / "ds", env, "cartpole")
    w.begin_source(expert, algorithm="reil", seed=3)
    w.append_episode(run_episode(env, ZeroAgent(1), expert, seed=0, max_steps=10).steps, seed=0)
    # a second session, another person at a joystick, no learner
    person = robot_supervisor([JoyTeleop(CARTPOLE_CONTROLS)])
    w2 = DatasetWriter.open(tmp_path / "ds", env, "cartpole", author="Bob", description="Bob's evening session")
    w2.begin_source(person, algorithm=None, seed=None)
    for i in (1, 2):
        w2.append_episode(run_episode(env, ZeroAgent(1), person, seed=i, max_steps=5).steps, seed=i)

    ds = minari.MinariDataset(tmp_path / "ds" / "data")
    meta = ds.storage.metadata
    assert meta["author"] == {"Ada", "Bob"}
    a, b = meta["reil"]["sources"]
    assert a["supervisor_kind"] == "expert" and a["supervisor_id"] == f"sha256:{expert_record()['sha256']}"
    assert (a["author"], a["algorithm"], a["seed"], a["reil_version"]) == ("Ada", "reil", 3, reil.__version__)
    assert b == {"author": "Bob", "supervisor_kind": "person", "supervisor_id": "Bob", "algorithm": None, "seed": None,
                 "reil_version": reil.__version__, "description": "Bob's evening session"}
    assert "expert" in meta["algorithm_name"] and "person" in meta["algorithm_name"]
    assert [m["source"] for m in ds.storage.get_episode_metadata(range(3))] == [0, 1, 1]


def test_a_dataset_named_by_a_path_gets_an_id_minari_parses(tmp_path):
    for folder, want in (("my ds", "my_ds-v0"), ("teleop.run", "teleop_run-v0"), ("kept-v3", "kept-v3")):
        record(tmp_path / folder, 1, max_steps=5)
        ds = minari.MinariDataset(tmp_path / folder / "data")
        assert ds.spec.dataset_id == want and ds.spec.version == int(want.rsplit("-v", 1)[1])


def test_an_old_dataset_with_an_unversioned_id_is_repaired_when_appended_to(tmp_path):
    import json

    record(tmp_path / "old", 1, max_steps=5)
    meta_path = tmp_path / "old" / "data" / "metadata.json"
    meta = json.loads(meta_path.read_text())
    meta["dataset_id"] = "old"  # what datasets named by a path held before
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(TypeError):
        minari.MinariDataset(meta_path.parent).spec
    record(tmp_path / "old", 1, max_steps=5)
    assert minari.MinariDataset(meta_path.parent).spec.dataset_id == "old-v0"


def test_a_cut_episode_ends_truncated(tmp_path):
    _, eps = record(tmp_path / "ds", 2, max_steps=7)
    assert all(ep.cut for ep in eps)  # the supervisor keeps CartPole up for 7 steps
    for e in minari.MinariDataset(tmp_path / "ds" / "data").iterate_episodes():
        assert bool(e.truncations[-1]) and not e.terminations[-1] and not e.truncations[:-1].any()


@pytest.mark.parametrize("damage", ["metadata", "hdf5", "missing"])
def test_a_corrupt_or_missing_dataset_is_refused_in_one_line(tmp_path, capsys, damage):
    record(tmp_path / "ds", 1)
    data = tmp_path / "ds" / "data"
    if damage == "metadata":
        (data / "metadata.json").write_text("{not json")
    elif damage == "hdf5":
        (data / "main_data.hdf5").write_bytes(b"garbage" * 100)
    target = tmp_path / ("nowhere" if damage == "missing" else "ds")
    rc = main(["train", "--offline", str(target), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("reil train: error:")
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
