"""Run directories: determinism under a seed, exact resume, NaN guard, the one-line summary."""
import json

import jax
import numpy as np
import pytest

from reil.data.rundir import RunDir
from reil.interaction import online as online_mod
from reil.interaction.train import TrainingDiverged, new_run, train

FAST = {"updates_per_step": 4}


def rows_without_time(rd):
    return [{k: v for k, v in r.items() if k != "wall_time_s"} for r in rd.read_metrics()]


def final_actor(rd):
    from reil.interaction.evaluate import load_online

    return load_online(rd)[2].state.actor


def test_same_seed_gives_identical_first_episodes(tmp_path):
    a = new_run("cartpole", "reil", 3, tmp_path / "a", FAST, budget=300)
    b = new_run("cartpole", "reil", 3, tmp_path / "b", FAST, budget=300)
    train(a, progress=False)
    train(b, progress=False)
    assert rows_without_time(a) == rows_without_time(b)
    for x, y in zip(jax.tree.leaves(final_actor(a)), jax.tree.leaves(final_actor(b))):
        np.testing.assert_array_equal(x, y)


def test_other_seed_gives_other_episodes(tmp_path):
    a = new_run("cartpole", "reil", 3, tmp_path / "a", FAST, budget=200)
    b = new_run("cartpole", "reil", 4, tmp_path / "b", FAST, budget=200)
    train(a, progress=False)
    train(b, progress=False)
    assert rows_without_time(a) != rows_without_time(b)


def test_resume_continues_exactly_like_an_uninterrupted_run(tmp_path):
    full = new_run("cartpole", "reil", 5, tmp_path / "full", FAST, budget=400)
    s_full = train(full, progress=False)
    part = new_run("cartpole", "reil", 5, tmp_path / "part", FAST, budget=400)
    s1 = train(part, progress=False, stop_after_episodes=4)
    assert not s1["finished"] and s1["episodes"] == 4
    # a crash after the metrics row but before the next checkpoint leaves an extra row behind
    with open(part.path / "metrics.jsonl", "a") as f:
        f.write(json.dumps({"episode": 99}) + "\n")
    s2 = train(RunDir.open(part.path), progress=False)
    assert rows_without_time(part) == rows_without_time(full)
    assert {k: s2[k] for k in ("env_steps", "supervised_steps", "episodes", "success")} == \
           {k: s_full[k] for k in ("env_steps", "supervised_steps", "episodes", "success")}
    for x, y in zip(jax.tree.leaves(final_actor(part)), jax.tree.leaves(final_actor(full))):
        np.testing.assert_array_equal(x, y)


def test_nan_loss_stops_training_and_keeps_last_good_checkpoint(tmp_path, monkeypatch):
    rd = new_run("cartpole", "reil", 0, tmp_path / "nan", FAST, budget=2000)
    train(rd, progress=False, stop_after_episodes=2)
    good = rd.checkpoint_path.read_bytes()
    original = online_mod.OnlineLearner.observe
    poison_at = rd.read_metrics()[-1]["env_steps_total"] + 1  # inside the first resumed episode

    def poisoned(self, step, n_updates=None):
        if self.env_steps == poison_at:
            self.state = self.state._replace(critic=jax.tree.map(lambda x: x * np.nan, self.state.critic))
        return original(self, step, n_updates)

    monkeypatch.setattr(online_mod.OnlineLearner, "observe", poisoned)
    with pytest.raises(TrainingDiverged, match="NaN"):
        train(RunDir.open(rd.path), progress=False)
    assert rd.checkpoint_path.read_bytes() == good
    assert len(rd.read_metrics()) == 2


def test_metrics_rows_have_the_documented_fields(tmp_path):
    rd = new_run("cartpole", "reil", 1, tmp_path / "m", FAST, budget=150)
    s = train(rd, progress=False)
    rows = rd.read_metrics()
    assert rows and s["finished"] and s["env_steps"] == 150
    for k in ("episode", "length", "supervised_steps", "agent_segments", "env_steps_total",
              "supervised_steps_total", "wall_time_s"):
        assert k in rows[-1]
    assert rows[-1]["env_steps_total"] == sum(r["length"] for r in rows)
    assert rows[-1]["supervised_steps_total"] == sum(r["supervised_steps"] for r in rows)
    for r in rows:
        assert sum(r["agent_segments"]) + r["supervised_steps"] == r["length"]
    assert json.loads((rd.path / "summary.json").read_text())["env_steps"] == 150
    assert list((rd.path / "tb").glob("events.out.tfevents.*"))


def test_pretrained_variant_demonstrates_first_and_counts_those_steps(tmp_path):
    rd = new_run("cartpole", "reil-pretrained", 2, tmp_path / "pre",
                 {"updates_per_step": 2, "pretrain_demo_steps": 120, "pretrain_updates": 50}, budget=300)
    s = train(rd, progress=False)
    rows = rd.read_metrics()
    # the demonstration steps come before the first IIL episode and count in both totals
    assert rows[0]["env_steps_total"] == 120 + rows[0]["length"]
    assert rows[0]["supervised_steps_total"] == 120 + rows[0]["supervised_steps"]
    assert s["env_steps"] == 300
    from reil.interaction.evaluate import load_online

    buf = load_online(rd)[2].buffer
    assert int(buf.demo_size) >= 120  # every demonstration row is a supervisor row


def test_a_run_keeps_the_supervisor_it_was_started_with(tmp_path):
    # run.json records the rule and the expert (path and SHA-256); a resume uses that expert or
    # refuses, so an upgrade that ships another expert cannot change a run's supervisor half-way
    import shutil

    from pathlib import Path

    from reil.supervisors.cartpole import (FIRST_EXPERT, PAPER_D_GOOD, expert_path, expert_record, make_d_good,
                                         run_supervisor)

    rd = new_run("cartpole", "reil", 0, tmp_path / "shipped", FAST, budget=100)
    assert rd.run["supervisor"] == {"d_good": "spec", "handback": 1.0, "expert": expert_record()}
    other = tmp_path / "experts" / "first.msgpack"
    other.parent.mkdir()
    first = Path(__file__).parents[1] / "docs/results/cartpole/diagnostics/experts/expert-s0.msgpack"
    for suffix in (".msgpack", ".json"):
        shutil.copy(first.with_suffix(suffix), other.with_suffix(suffix))
    rd = new_run("cartpole", "reil", 0, tmp_path / "first", FAST, budget=400, supervisor={"d_good": "paper"},
                 expert=other)
    assert rd.run["supervisor"]["expert"]["sha256"] == FIRST_EXPERT["sha256"]
    sup = run_supervisor(rd.run["supervisor"])
    assert sup.d_good == PAPER_D_GOOD and sup.policy.params is not None
    train(rd, progress=False, stop_after_episodes=2)
    moved = tmp_path / "moved.msgpack"
    for suffix in (".msgpack", ".json"):
        other.with_suffix(suffix).rename(moved.with_suffix(suffix))
    with pytest.raises(ValueError, match="give its checkpoint with --expert PATH"):
        train(RunDir.open(rd.path), progress=False)  # not at its path, and the shipped one is another
    with pytest.raises(ValueError, match="is another"):
        train(RunDir.open(rd.path), progress=False, expert=expert_path())
    s = train(RunDir.open(rd.path), progress=False, expert=moved)
    assert s["finished"] and s["episodes"] > 2
    # a run from before runs recorded their supervisor had SPEC 3's rule and the first expert
    assert run_supervisor(None, moved).d_good == make_d_good()
    with pytest.raises(ValueError, match="SHA-256 45947e112d18"):
        run_supervisor(None)
    with pytest.raises(ValueError, match="unknown D_good"):
        new_run("cartpole", "reil", 0, tmp_path / "bad", FAST, supervisor={"d_good": "loose"})
    assert not (tmp_path / "bad").exists()
    with pytest.raises(ValueError, match="only CartPole runs"):
        new_run("nav-oa", "reil", 0, tmp_path / "nav", expert=moved)

