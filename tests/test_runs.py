"""`reil train cartpole` run directories on the CartPole engine: the same run as `reil bench
cartpole --seeds 1`, determinism under a seed, exact resume, the NaN guard, documented rows."""
import json

import jax
import numpy as np
import pytest

from reil.bench import cartpole as bench
from reil.data.atomic import atomic_write
from reil.data.rundir import RunDir
from reil.interaction.online import TrainingDiverged
from reil.interaction.train import new_run
from reil.protocols.cartpole import train_run

FAST = {"updates_per_step": 4}
CHUNK = 100  # several checkpoints in a short run


def rows_without_time(rd):
    return [{k: v for k, v in r.items() if k != "wall_time_s"} for r in rd.read_metrics()]


def final_actor(rd):
    return rd.load_checkpoint(_template(rd))[0][0].actor


def _template(rd):
    from reil.algorithms.config import ReILConfig
    from reil.protocols.cartpole import init_runs, make_protocol

    p, _ = make_protocol(ReILConfig.from_dict(rd.run["config"]), int(rd.run["budget"]))
    t = init_runs(p, [0])
    one = lambda tree: jax.tree.map(lambda x: x[0] if x.ndim else x, tree)  # noqa: E731
    return one(t.learner), one(t.buffer)


def with_success_len(rd, n):
    """A reduced success length (recorded in run.json, as a resume reads it)."""
    run = rd.run
    run["success_len"] = n
    atomic_write(rd.path / "run.json", json.dumps(run).encode())
    return RunDir.open(rd.path)


@pytest.mark.parametrize("algo,overrides", [("reil", {}), ("hg-dagger", {}),
                                            ("reil-pretrained", {"pretrain_demo_steps": 150, "pretrain_updates": 40})],
                         ids=["reil", "hg-dagger", "reil-pretrained"])
def test_reil_train_is_the_one_seed_benchmark_to_the_end_of_a_run(tmp_path, algo, overrides):
    """The paper's 50 updates per step, a success length of 80 so runs end by success: `reil train`
    and `reil bench cartpole --seeds 1 --first-seed 3` give the same counts, episode by episode."""
    budget, success_len, seed = 2500, 80, 3
    rd = with_success_len(new_run("cartpole", algo, seed, tmp_path / "t", overrides, budget=budget), success_len)
    s = train_run(rd, progress=False)
    vec = bench.run_algo(algo, [seed], budget, overrides=overrides, success_len=success_len)["runs"][0]
    assert s["finished"] and s["success"] and vec["success"], "setup changed: the run should end by success"
    assert (s["supervised_steps"], s["env_steps"], s["episodes"]) == (
        vec["supervised_steps"], vec["env_steps"], vec["episodes"])
    rows = rd.read_metrics()
    assert [r["length"] for r in rows] == vec["episode_lengths"]
    assert [r["supervised_steps"] for r in rows] == vec["episode_supervised_steps"]
    if overrides:  # the demonstrations come first and count in both totals
        assert rows[0]["env_steps_total"] == 150 + rows[0]["length"]
        assert rows[0]["supervised_steps_total"] == 150 + rows[0]["supervised_steps"]


def test_same_seed_gives_identical_runs_and_another_seed_another(tmp_path):
    a, b, c = (new_run("cartpole", "reil", s, tmp_path / n, FAST, budget=300) for s, n in ((3, "a"), (3, "b"), (4, "c")))
    for rd in (a, b, c):
        train_run(rd, progress=False, chunk=CHUNK)
    assert rows_without_time(a) == rows_without_time(b) != rows_without_time(c)
    for x, y in zip(jax.tree.leaves(final_actor(a)), jax.tree.leaves(final_actor(b))):
        np.testing.assert_array_equal(x, y)


def test_resume_continues_exactly_like_an_uninterrupted_run(tmp_path):
    full = new_run("cartpole", "reil", 5, tmp_path / "full", FAST, budget=450)
    s_full = train_run(full, progress=False, chunk=CHUNK)
    part = new_run("cartpole", "reil", 5, tmp_path / "part", FAST, budget=450)
    s1 = train_run(part, progress=False, chunk=CHUNK, stop_after_chunks=2)
    assert not s1["finished"] and 0 < s1["episodes"] < s_full["episodes"]
    assert not (part.path / "summary.json").exists()
    # a crash after a metrics row but before the next checkpoint leaves an extra row behind
    with open(part.path / "metrics.jsonl", "a") as f:
        f.write(json.dumps({"episode": 99}) + "\n")
    s2 = train_run(RunDir.open(part.path), progress=False, chunk=CHUNK)
    assert rows_without_time(part) == rows_without_time(full)
    assert {k: s2[k] for k in ("env_steps", "supervised_steps", "episodes", "success", "finished")} == \
           {k: s_full[k] for k in ("env_steps", "supervised_steps", "episodes", "success", "finished")}
    for x, y in zip(jax.tree.leaves(final_actor(part)), jax.tree.leaves(final_actor(full))):
        np.testing.assert_array_equal(x, y)


def test_nan_loss_stops_training_and_keeps_last_good_checkpoint(tmp_path):
    rd = new_run("cartpole", "reil", 0, tmp_path / "nan", FAST, budget=2000)
    train_run(rd, progress=False, chunk=CHUNK, stop_after_chunks=2)
    (state, buffer), counters = rd.load_checkpoint(_template(rd))
    poisoned = state._replace(critic=jax.tree.map(lambda x: x * np.nan, state.critic))
    rd.save_checkpoint((poisoned, buffer), counters)
    good, rows = rd.checkpoint_path.read_bytes(), rd.read_metrics()
    with pytest.raises(TrainingDiverged, match="NaN"):
        train_run(RunDir.open(rd.path), progress=False, chunk=CHUNK)
    assert rd.checkpoint_path.read_bytes() == good
    assert rd.read_metrics() == rows


def test_metrics_rows_have_the_documented_fields(tmp_path):
    rd = new_run("cartpole", "reil", 1, tmp_path / "m", FAST, budget=150)
    s = train_run(rd, progress=False, chunk=CHUNK)
    rows = rd.read_metrics()
    assert rows and s["finished"] and s["env_steps"] == 150
    for k in ("episode", "length", "supervised_steps", "agent_segments", "env_steps_total",
              "supervised_steps_total", "wall_time_s", "terminated", "cut_by_budget", "losses/critic"):
        assert k in rows[-1]
    assert rows[-1]["env_steps_total"] == sum(r["length"] for r in rows)
    assert rows[-1]["supervised_steps_total"] == sum(r["supervised_steps"] for r in rows)
    assert [r["episode"] for r in rows] == list(range(len(rows)))
    for r in rows:
        assert sum(r["agent_segments"]) + r["supervised_steps"] == r["length"]
    assert all(r["terminated"] for r in rows[:-1]) and rows[-1]["cut_by_budget"] != rows[-1]["terminated"]
    assert json.loads((rd.path / "summary.json").read_text())["env_steps"] == 150
    assert list((rd.path / "tb").glob("events.out.tfevents.*"))


def test_a_checkpoint_the_engine_did_not_write_is_refused(tmp_path):
    rd = new_run("cartpole", "reil", 0, tmp_path / "old", FAST, budget=300)
    train_run(rd, progress=False, chunk=CHUNK, stop_after_chunks=1)
    tree, counters = rd.load_checkpoint(_template(rd))
    counters.pop("carry")
    rd.save_checkpoint(tree, counters)
    with pytest.raises(ValueError, match="not written by the CartPole engine"):
        train_run(RunDir.open(rd.path), progress=False)


def test_a_run_keeps_the_supervisor_it_was_started_with(tmp_path):
    # run.json records the rule and the expert (path and SHA-256); a resume uses that expert or
    # refuses, so an upgrade that ships another expert cannot change a run's supervisor half-way
    import shutil
    from pathlib import Path

    from reil.supervisors.cartpole import (FIRST_EXPERT, PAPER_D_GOOD, expert_path, expert_record, make_d_good,
                                         run_supervisor)

    rd = new_run("cartpole", "reil", 0, tmp_path / "shipped", FAST, budget=100)
    assert rd.run["supervisor"] == {"d_good": "spec", "handback": 1.0, "expert": expert_record()}
    # and the machine it was started on: a seed's run is the same on one machine only
    m = rd.run["machine"]
    assert m["cpu"].strip() and m["cpus"] >= 1 and m["jax"] == jax.__version__ and m["backend"] == "cpu"
    other = tmp_path / "experts" / "first.msgpack"
    other.parent.mkdir()
    first = Path(__file__).parents[1] / "tests/fixtures/first-expert.msgpack"
    for suffix in (".msgpack", ".json"):
        shutil.copy(first.with_suffix(suffix), other.with_suffix(suffix))
    rd = new_run("cartpole", "reil", 0, tmp_path / "first", FAST, budget=400, supervisor={"d_good": "paper"},
                 expert=other)
    assert rd.run["supervisor"]["expert"]["sha256"] == FIRST_EXPERT["sha256"]
    sup = run_supervisor(rd.run["supervisor"])
    assert sup.d_good == PAPER_D_GOOD and sup.policy.params is not None
    train_run(rd, progress=False, chunk=CHUNK, stop_after_chunks=1)
    moved = tmp_path / "moved.msgpack"
    for suffix in (".msgpack", ".json"):
        other.with_suffix(suffix).rename(moved.with_suffix(suffix))
    with pytest.raises(ValueError, match="give its checkpoint with --expert PATH"):
        train_run(RunDir.open(rd.path), progress=False)  # not at its path, and the shipped one is another
    with pytest.raises(ValueError, match="is another"):
        train_run(RunDir.open(rd.path), progress=False, expert=expert_path())
    s = train_run(RunDir.open(rd.path), progress=False, expert=moved, chunk=CHUNK)
    assert s["finished"] and s["env_steps"] == 400
    # a run from before runs recorded their supervisor had SPEC 3's rule and the first expert
    assert run_supervisor(None, moved).d_good == make_d_good()
    with pytest.raises(ValueError, match="SHA-256 45947e112d18"):
        run_supervisor(None)
    with pytest.raises(ValueError, match="unknown D_good"):
        new_run("cartpole", "reil", 0, tmp_path / "bad", FAST, supervisor={"d_good": "loose"})
    assert not (tmp_path / "bad").exists()
    with pytest.raises(ValueError, match="only CartPole runs"):
        new_run("nav-oa", "reil", 0, tmp_path / "nav", expert=moved)


def test_a_seed_in_the_benchmark_batch_runs_as_it_does_alone():
    """`reil bench cartpole`'s seed groups of one: a table row is `reil train cartpole --seed S`,
    whatever the batch. (With the whole batch at once, `--seed-group 0`, seed 1 took another
    course within these 500 steps on the development machine: XLA rounded the batch of two
    otherwise than a batch of one. How often that happens depends on the CPU, so it is not asserted.)"""
    budget, seeds = 500, [0, 1]
    key = lambda r: (r["supervised_steps"], r["env_steps"], r["episodes"], r["episode_lengths"])  # noqa: E731
    alone = [key(bench.run_algo("reil", [s], budget)["runs"][0]) for s in seeds]
    assert [key(r) for r in bench.run_algo("reil", seeds, budget)["runs"]] == alone
