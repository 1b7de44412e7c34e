"""The navigation protocol (reil.protocols.nav, reil bench nav, reil run): the sequence
agent adapter, online and offline runs, the task queue and the bench's files. Tiny models and
8-step episodes keep it fast; one learner configuration is shared so that it compiles once."""
import argparse
import json
import math

import gymnasium as gym
import jax
import numpy as np
import pytest

from reil.algorithms.sequence import model_inputs, pack_sequence, stack_sequences
from reil.interaction.loop import run_episode
from reil.protocols.nav import (
    NavSettings, SequenceAgent, episode_record, evaluate, init_fn, make_learner, run_online, run_task_queue,
    train_offline,
)
from reil.metrics.nav import METRICS
from reil.supervisors.base import Supervisor

TINY = NavSettings(latent=8, tc_length=4, tc_filters=4, critic_hidden=8, batch_size=2, epochs_per_episode=1,
                   chunk_blocks=1, max_steps=8)


class FakeNavEnv(gym.Env):
    """Random camera frames, the nav action box, `success` after `success_at` steps."""

    def __init__(self, success_at: int | None = None):
        self.observation_space = gym.spaces.Box(0, 255, (30, 40, 3), np.uint8)
        self.action_space = gym.spaces.Box(np.array([-0.1, -0.4], np.float32), np.array([0.1, 0.4], np.float32))
        self.success_at = success_at

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._obs(), {"success": False, "failure": None, "t": 0}

    def _obs(self):
        return self.np_random.integers(0, 256, (30, 40, 3), dtype=np.uint8)

    def step(self, action):
        self.t += 1
        ok = self.success_at is not None and self.t >= self.success_at
        return self._obs(), 1.0, ok, self.t >= 75, {"success": ok, "failure": None, "t": self.t}


class ScriptedSupervisor(Supervisor):
    """Drives at the steps in `control`; `f_s` from step `done_at` on (by `info['t']`)."""

    def __init__(self, control=(), done_at=None):
        self.control, self.done_at = set(control), done_at

    def reset(self, obs, info=None):
        pass

    def wants_control(self, obs, info=None):
        return info["t"] in self.control

    def act(self, obs, info=None):
        return np.array([0.05, -0.3], np.float32)

    def label(self, obs, info=None):
        return np.array([0.05, -0.3], np.float32)

    def task_done(self, obs, info=None):
        return self.done_at is not None and info["t"] >= self.done_at


@pytest.fixture(scope="module")
def online_run():
    rows = []
    run = run_online("reil", ["oa"], 2, seed=0, settings=TINY, progress=lambda r: rows.append(r.episodes[-1]))
    return run, rows


def test_adapter_feeds_previous_steps_controller_and_matches_the_full_pass():
    learner = make_learner("reil", NavSettings(**{**TINY.to_dict(), "prev_action": True}))
    state = init_fn(learner)(jax.random.PRNGKey(3))
    rng = np.random.default_rng(0)
    demo = dict(obs=rng.integers(0, 256, (3, 30, 40, 3), dtype=np.uint8),
                action=rng.uniform(-0.1, 0.1, (3, 2)).astype(np.float32), f_demo=np.array([1.0, 0.0, 1.0]))
    agent = SequenceAgent(learner.policy(state, capacity=TINY.seq_len), demo)
    ep = run_episode(FakeNavEnv(), agent, ScriptedSupervisor(control={2, 3, 5}), seed=1, max_steps=8,
                     on_step=agent.observe)
    f_demo = ep.f_demo.astype(float)
    np.testing.assert_array_equal(f_demo, [0, 0, 1, 1, 0, 1, 0, 0])
    np.testing.assert_array_equal(agent.fed, np.concatenate([[0.0], f_demo[:-1]]))

    seq = pack_sequence(demo, episode_record(ep), TINY.seq_len)
    batch = jax.tree.map(jax.numpy.asarray, stack_sequences([seq]))
    inp = model_inputs(batch, prev_action=True)
    a_full, _ = learner.pi(state.actor, inp)
    frames = slice(3, 3 + len(ep))
    np.testing.assert_allclose(np.asarray(inp.f_demo_prev[0, frames]), agent.fed)
    np.testing.assert_allclose(np.asarray(a_full[0, frames]), np.stack([s.agent_action for s in ep.steps]),
                               atol=1e-5)


def test_adapter_without_observe_would_see_every_step_as_agent_driven():
    learner = make_learner("reil", TINY)
    state = init_fn(learner)(jax.random.PRNGKey(0))
    agent = SequenceAgent(learner.policy(state, capacity=TINY.seq_len))
    run_episode(FakeNavEnv(), agent, ScriptedSupervisor(control={1, 2}), seed=0, max_steps=5)
    assert agent.fed == [0.0] * 5


def test_online_run_records_the_nav_metrics_per_episode_and_the_memory_grows(online_run):
    run, rows = online_run
    assert len(run.episodes) == 2 and rows == run.episodes
    for r in rows:
        assert set(METRICS) <= set(r)
        assert {"task", "success", "failure", "p_tf_max", "memory_size", "train_wall_s"} <= set(r)
        assert 1 <= r["episode_length"] <= TINY.max_steps
        assert 0 <= r["supervised_steps"] <= r["episode_length"]
    assert [r["memory_size"] for r in rows] == [1, 2]
    assert int(run.memory.size) == 2


def test_offline_training_on_recorded_online_episodes_then_evaluation_gives_the_four_metrics(online_run):
    run, _ = online_run
    seen = []
    learner, state, wall = train_offline("reil", run.memory, epochs=3, seed=0, settings=TINY,
                                         progress=lambda done, total, m: seen.append((done, total, m)))
    # one report per compiled chunk, in updates: 3 epochs of ceil(2 / batch) updates, in whole chunks
    per_chunk = learner.chunk_blocks * learner.updates_per_block
    total = learner.n_chunks(3 * math.ceil(2 / learner.config.batch_size)) * per_chunk
    assert [(d, t) for d, t, _ in seen] == [(per_chunk * (i + 1), total) for i in range(total // per_chunk)]
    assert all(isinstance(m["values/q"], float) and np.isfinite(m["losses/critic"]) for *_, m in seen)
    assert wall >= 0.0 and not jax.tree.all(jax.tree.map(lambda a, b: bool(np.all(a == b)), state.actor,
                                                        init_fn(learner)(jax.random.PRNGKey(0)).actor))
    rows = evaluate(learner, state, ["oa"], 1, seed=0, settings=TINY)
    assert len(rows) == 1 and set(METRICS) <= set(rows[0])


class _Stop(Exception):
    pass


def _without_times(rows):
    return [{k: v for k, v in r.items() if not k.endswith("wall_s")} for r in rows]


def _same_tree(a, b) -> bool:
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    return len(la) == len(lb) and all(np.array_equal(x, y) for x, y in zip(la, lb))


def test_an_online_run_stopped_after_an_episode_continues_from_its_run_directory_exactly(tmp_path):
    # "expert" demonstrations: the checkpoint must carry a real demonstration through
    settings = NavSettings(**{**TINY.to_dict(), "demo": "expert"})
    whole = run_online("reil", ["oa"], 3, seed=0, settings=settings)

    def stop_after_two(run):
        if len(run.episodes) == 2:
            raise _Stop  # as a crash or Ctrl-C would, between two episodes
    with pytest.raises(_Stop):
        run_online("reil", ["oa"], 3, seed=0, settings=settings, run_dir=tmp_path / "r", progress=stop_after_two)
    assert len((tmp_path / "r" / "metrics.jsonl").read_text().splitlines()) == 2
    seen = []
    resumed = run_online("reil", ["oa"], 3, seed=0, settings=settings, run_dir=tmp_path / "r",
                         progress=lambda r: seen.append(r.episodes[-1]["episode"]))
    assert seen == [2] and resumed.restored == 2 and whole.restored == 0  # only the missing episode was acted
    assert _without_times(resumed.episodes) == _without_times(whole.episodes)
    assert _same_tree(resumed.state, whole.state) and _same_tree(resumed.memory, whole.memory)
    assert _same_tree(resumed.demos, whole.demos) and len(resumed.demos["oa"]["action"]) == TINY.max_steps
    # a finished run comes back at once, memory included (offline mode reuses it this way)
    again = run_online("reil", ["oa"], 3, seed=0, settings=settings, run_dir=tmp_path / "r", progress=seen.append)
    assert len(seen) == 1 and again.restored == 3 and _same_tree(again.memory, whole.memory)
    assert again.wall_s == pytest.approx(resumed.wall_s, abs=0.5)
    with pytest.raises(ValueError, match="differs in seed"):
        run_online("reil", ["oa"], 3, seed=1, settings=settings, run_dir=tmp_path / "r")
    # a speed knob is not part of the run's identity (NavSettings.SPEED_ONLY); the protocol is
    faster = run_online("reil", ["oa"], 3, seed=0, run_dir=tmp_path / "r",
                        settings=NavSettings(**{**settings.to_dict(), "length_buckets": 2}))
    assert faster.restored == 3 and _same_tree(faster.state, whole.state)
    with pytest.raises(ValueError, match="differs in nav"):
        run_online("reil", ["oa"], 3, seed=0, run_dir=tmp_path / "r",
                   settings=NavSettings(**{**settings.to_dict(), "tc_filters": settings.tc_filters + 1}))


class ScriptedTfAgent:
    """Raises f_tf (P = 0.9) from its `tf_at`-th act of an episode on; remembers its demo."""

    def __init__(self, tf_at):
        self.tf_at, self.demo, self.demos_seen = tf_at, None, []

    def reset(self):
        self.n, self.last_p_tf = 0, 0.0
        self.demos_seen.append(self.demo)

    def act(self, obs):
        self.n += 1
        self.last_p_tf = 0.9 if self.n >= self.tf_at else 0.1
        return np.zeros(2, np.float32)


def test_task_queue_moves_to_the_next_task_when_f_tf_or_f_s_fires():
    agent = ScriptedTfAgent(tf_at=3)
    queue = [("oa", FakeNavEnv(), {"name": "demo-oa"}), ("th", FakeNavEnv(), {"name": "demo-th"})]
    rows = run_task_queue(queue, agent, ScriptedSupervisor(done_at=99))
    assert [(r["task"], r["steps"], r["switched_by"]) for r in rows] == [("oa", 3, "f_tf"), ("th", 3, "f_tf")]
    assert [d["name"] for d in agent.demos_seen] == ["demo-oa", "demo-th"]

    rows = run_task_queue(queue, ScriptedTfAgent(tf_at=99), ScriptedSupervisor(done_at=2))
    assert [(r["steps"], r["switched_by"]) for r in rows] == [(2, "f_s"), (2, "f_s")]

    rows = run_task_queue(queue[:1], ScriptedTfAgent(tf_at=99), ScriptedSupervisor(), max_steps=4)
    assert rows[0]["switched_by"] is None and rows[0]["steps"] == 4


def test_bench_nav_online_run_writes_results_json_and_table_with_the_papers_rows(tmp_path, monkeypatch):
    from reil.bench import nav

    # what a reader (or a crash) would find on disk after each rewrite: the real writer, observed
    snapshots = []
    real_write = nav.write_results

    def observed(runs, meta, out, figures=True):
        res = real_write(runs, meta, out, figures)
        snapshots.append((json.loads((out / nav.RESULTS_FILE).read_text()), (out / nav.TABLE_FILE).read_text()))
        return res
    monkeypatch.setattr(nav, "write_results", observed)
    p = argparse.ArgumentParser()
    nav.add_arguments(p)
    args = p.parse_args(["--task", "oa", "--mode", "online", "--algos", "reil", "--episodes", "2",
                         "--latent", "8", "--tc-length", "4", "--tc-filters", "4", "--critic-hidden", "8",
                         "--batch-size", "2", "--epochs-per-episode", "1", "--chunk-blocks", "1", "--max-steps", "8",
                         "--out", str(tmp_path), "--no-progress"])
    out = nav.run(args)
    res = json.loads((tmp_path / nav.RESULTS_FILE).read_text())
    assert set(res) == {"meta", "summary", "tests", "runs"}
    assert res["meta"]["paper_protocol"] is False and res["meta"]["settings"]["tc_length"] == 4
    assert set(res["meta"]["configs"]["reil"]) >= {"epochs_per_episode", "batch_size", "alpha"}
    assert set(METRICS) <= set(res["summary"]["online"]["reil"])
    assert [len(r["episodes"]) for r in res["runs"]] == [2]
    assert all(set(METRICS) <= set(e) for r in res["runs"] for e in r["episodes"])
    # where and why the supervisor took over is kept per episode, one event per run of supervised steps
    eps = res["runs"][0]["episodes"]
    assert all(sum(t["steps"] for t in e["takeovers"]) == e["supervised_steps"] for e in eps)
    table = (tmp_path / nav.TABLE_FILE).read_text()
    assert "Reduced protocol" in table and "| OA | online | ReIL | paper | 0.290 (0.061)" in table
    assert "| OA | online | ReIL | ours |" in table
    assert (tmp_path / nav.FIGURE_FILE).stat().st_size > 0
    assert out["summary"]["online"]["reil"]["episode_length"] is not None
    # one checkpoint per episode, then the final write: the run in progress is on disk, flagged
    assert len(snapshots) == 3
    first, first_table = snapshots[0]
    assert first["meta"]["complete"] is False and first["runs"][0]["complete"] is False
    assert len(first["runs"][0]["episodes"]) == 1
    assert "**Incomplete:** ReIL seed 0 (online) has 1 of 2 episodes" in first_table
    assert first["runs"][0]["episodes"][0] == res["runs"][0]["episodes"][0]
    assert res["meta"]["complete"] is True and res["runs"][0]["complete"] is True and "Incomplete" not in table


def _tiny_bench_args(*extra):
    """`reil bench nav` arguments for two episodes of a tiny ReIL run on OA (TINY's sizes)."""
    from reil.bench import nav

    p = argparse.ArgumentParser()
    nav.add_arguments(p)
    return p.parse_args(["--task", "oa", "--algos", "reil", "--episodes", "2", "--latent", "8",
                         "--tc-length", "4", "--tc-filters", "4", "--critic-hidden", "8", "--batch-size", "2",
                         "--epochs-per-episode", "1", "--chunk-blocks", "1", "--max-steps", "8",
                         "--no-progress", "--no-figures", *extra])


@pytest.fixture(scope="module")
def one_process_benches(tmp_path_factory):
    """`reil bench nav` of ReIL, then of HG-DAgger, in this process (`{algo: out folder}`): read by
    the side-by-side test, copied by the test that resumes and corrupts them (each pair of runs
    costs the suite most of a minute)."""
    from reil.bench import nav

    base = tmp_path_factory.mktemp("bench-nav")
    for algo in ("reil", "hg-dagger"):
        nav.run(_tiny_bench_args("--algos", algo, "--out", str(base / algo)))
    return {algo: base / algo for algo in ("reil", "hg-dagger")}


def test_bench_nav_keeps_each_online_run_resumes_it_and_trains_offline_on_it_without_acting_again(
        one_process_benches, tmp_path):
    import shutil

    from reil.bench import nav
    from reil.cli.main import UserError

    args = _tiny_bench_args
    online, other = tmp_path / "online", tmp_path / "other"
    shutil.copytree(one_process_benches["reil"], online)
    shutil.copytree(one_process_benches["hg-dagger"], other)
    first = json.loads((online / nav.RESULTS_FILE).read_text())
    kept = online / nav.RUNS_DIR / "reil-s0"
    assert len((kept / "metrics.jsonl").read_text().splitlines()) == 2 and (kept / "checkpoint.msgpack").exists()
    with pytest.raises(UserError, match="--resume"):
        nav.run(args("--out", str(online)))  # would silently mix an earlier run into a new table
    nav.run(args("--out", str(online), "--resume"))  # finished: nothing is acted again
    again = json.loads((online / nav.RESULTS_FILE).read_text())
    assert again["runs"][0]["episodes"] == first["runs"][0]["episodes"]
    assert again["meta"]["wall_s"] >= first["meta"]["wall_s"]
    assert len((kept / "metrics.jsonl").read_text().splitlines()) == 2

    # offline on all online data: ReIL trained on its own run and HG-DAgger's, made in another process
    offline = tmp_path / "offline"
    nav.run(args("--mode", "offline", "--pool-algos", "reil,hg-dagger", "--offline-epochs", "1",
                 "--eval-episodes", "1", "--out", str(offline), "--online-from", str(online), str(other)))
    res = json.loads((offline / nav.RESULTS_FILE).read_text())
    by_mode = {r["mode"]: r for r in res["runs"]}
    assert len(res["runs"]) == 2 and by_mode["online"]["episodes"] == first["runs"][0]["episodes"]
    assert by_mode["offline"]["pool_episodes"] == 4 and by_mode["offline"]["pool_algos"] == ["reil", "hg-dagger"]
    assert len(by_mode["offline"]["episodes"]) == 1 and res["meta"]["pool_algos"] == ["reil", "hg-dagger"]
    curve = by_mode["offline"]["train_curve"]  # losses and Q over the offline updates, up to the last:
    assert curve[-1]["updates"] == 2 and {"values/q", "losses/critic"} <= set(curve[-1])  # ceil(4 / 2) x 1 pass
    assert not (offline / nav.RUNS_DIR).exists()
    with pytest.raises(UserError, match="no online run reil-only-bc-s0"):
        nav.run(args("--mode", "offline", "--algos", "reil,reil-only-bc", "--out", str(tmp_path / "x"),
                     "--online-from", str(online)))
    with pytest.raises(UserError, match="not finished"):
        nav.run(args("--mode", "offline", "--episodes", "3", "--out", str(tmp_path / "x"),
                     "--online-from", str(online)))
    with pytest.raises(UserError, match="need --mode offline"):
        nav.run(args("--out", str(tmp_path / "x"), "--online-from", str(online)))
    (kept / "checkpoint.msgpack").write_bytes(b"not a checkpoint")
    with pytest.raises(UserError, match="corrupt checkpoint"):
        nav.run(args("--out", str(online), "--resume"))


def test_bench_nav_jobs_runs_side_by_side_with_the_rows_of_one_process(one_process_benches, tmp_path):
    from reil.bench import nav
    from reil.cli.main import UserError

    def args(*extra):
        return _tiny_bench_args("--algos", "reil,hg-dagger", *extra)  # the last --algos counts

    def untimed(res):  # the rows without their wall-clock fields
        return [(r["algo"], r["seed"], r["complete"], [{k: v for k, v in e.items() if not k.endswith("wall_s")}
                                                       for e in r["episodes"]]) for r in res["runs"]]
    nav.run(args("--out", str(tmp_path / "two"), "--jobs", "2"))
    two = json.loads((tmp_path / "two" / nav.RESULTS_FILE).read_text())
    one = {"runs": [r for a in ("reil", "hg-dagger")
                    for r in json.loads((one_process_benches[a] / nav.RESULTS_FILE).read_text())["runs"]]}
    assert [r[:2] for r in untimed(two)] == [("reil", 0), ("hg-dagger", 0)]
    assert untimed(two) == untimed(one) and two["meta"]["complete"] is True
    for name in ("reil-s0", "hg-dagger-s0"):  # each run kept in its directory, as in one process
        assert len((tmp_path / "two" / nav.RUNS_DIR / name / "metrics.jsonl").read_text().splitlines()) == 2
    nav.run(args("--out", str(tmp_path / "two"), "--jobs", "2", "--resume"))  # finished: nothing acted again
    assert untimed(json.loads((tmp_path / "two" / nav.RESULTS_FILE).read_text())) == untimed(one)
    with pytest.raises(UserError, match="--jobs must be >= 1"):
        nav.run(args("--out", str(tmp_path / "x"), "--jobs", "0"))
    with pytest.raises(UserError, match="online runs side by side"):
        nav.run(args("--out", str(tmp_path / "x"), "--jobs", "2", "--mode", "offline"))


def _rows(rng, n, length):
    return [{"episode": i, "task": "th", "episode_length": float(length + rng.integers(0, 3)),
             "angular_acceleration": float(rng.uniform(0, 0.1)), "supervised_steps": float(rng.integers(0, 4)),
             "action_error": float("nan") if i == 0 else float(rng.uniform(0.2, 0.4)), "success": True}
            for i in range(n)]


def test_results_files_carry_offline_rows_and_welch_tests_between_algorithm_pairs(tmp_path):
    from reil.bench import nav

    rng = np.random.default_rng(0)
    runs = [{"algo": a, "seed": 0, "mode": m, "task": "th", "episodes": _rows(rng, 5, 18 if a == "reil" else 21)}
            for m in ("online", "offline") for a in ("reil", "hg-dagger")]
    for r in runs:
        r["summary"] = __import__("reil.metrics.nav", fromlist=["summarize"]).summarize(r["episodes"])
    meta = {"task": "th", "episodes": 5, "seeds": [0], "paper_protocol": False, "wall_s": 1.0,
            "settings": TINY.to_dict()}
    res = nav.write_results(runs, meta, tmp_path, figures=False)
    on_disk = json.loads((tmp_path / nav.RESULTS_FILE).read_text())  # valid JSON: NaN written as null
    assert on_disk["runs"][0]["episodes"][0]["action_error"] is None
    tests = res["tests"]
    assert len(tests) == 2 * len(nav.METRIC_COLUMNS)
    assert {"mode", "a", "b", "metric", "n_a", "n_b", "t", "p"} == set(tests[0])
    length = next(t for t in tests if t["mode"] == "online" and t["metric"] == "episode_length")
    assert 0 < length["p"] < 0.05 and length["n_a"] == 5
    # a tiny p keeps its magnitude (significant digits, not decimals)
    far = [{**r, "episodes": _rows(rng, 30, 18 if r["algo"] == "reil" else 40)} for r in runs[:2]]
    tiny = next(t for t in nav.t_tests(far) if t["metric"] == "episode_length")["p"]
    assert 0 < tiny < 1e-12
    assert next(t for t in tests if t["metric"] == "action_error")["n_a"] == 4
    table = (tmp_path / nav.TABLE_FILE).read_text()
    assert "| TH | offline | HG-DAgger | paper | 0.277 (0.039) | 0.00 | 17.73 (0.64) | 0.128 (0.027) | - |" in table
    assert "| TH | offline | HG-DAgger | ours |" in table and "## Welch t-tests" in table


def test_merge_combines_side_by_side_runs_and_refuses_other_protocols_or_duplicates(tmp_path):
    from reil.bench import nav
    from reil.metrics.nav import summarize

    rng = np.random.default_rng(1)
    meta = {"task": "th", "mode": "online", "episodes": 5, "seeds": [0], "paper_protocol": False,
            "settings": TINY.to_dict(), "offline_epochs": None, "eval_episodes": None, "complete": True}
    for algo, length, wall in (("reil", 18, 100.0), ("hg-dagger", 21, 40.0)):
        rows = _rows(rng, 5, length)
        run = {"algo": algo, "seed": 0, "mode": "online", "task": "th", "episodes": rows,
               "summary": summarize(rows), "complete": True}
        nav.write_results([run], {**meta, "algos": [algo], "configs": {algo: {"algo": algo}}, "wall_s": wall},
                          tmp_path / algo, figures=False)
    res = nav.merge([tmp_path / "reil", tmp_path / "hg-dagger"], tmp_path / "both", figures=False)
    assert [r["algo"] for r in res["runs"]] == ["reil", "hg-dagger"]
    assert res["meta"]["algos"] == ["reil", "hg-dagger"] and set(res["meta"]["configs"]) == {"reil", "hg-dagger"}
    assert res["meta"]["wall_s"] == 140.0 and [m["wall_s"] for m in res["meta"]["merged_from"]] == [100.0, 40.0]
    assert res["meta"]["complete"] is True
    length = next(t for t in res["tests"] if t["metric"] == "episode_length")
    assert (length["a"], length["b"], length["n_a"]) == ("reil", "hg-dagger", 5) and length["p"] < 0.05
    table = (tmp_path / "both" / nav.TABLE_FILE).read_text()
    assert "the sum of 2 merged runs made side by side (100 s, 40 s)" in table
    assert "| TH | online | HG-DAgger | ours |" in table and "| TH | online | ReIL | paper |" in table
    p = argparse.ArgumentParser()  # the same through the CLI's arguments: runs nothing, prints the summary
    nav.add_arguments(p)
    printed = nav.run(p.parse_args(["--merge", str(tmp_path / "reil"), str(tmp_path / "hg-dagger"),
                                    "--out", str(tmp_path / "cli"), "--no-figures"]))
    assert printed["wall_s"] == 140.0 and set(printed["summary"]["online"]) == {"reil", "hg-dagger"}
    assert json.loads((tmp_path / "cli" / nav.RESULTS_FILE).read_text())["runs"] == res["runs"]

    with pytest.raises(ValueError, match="appears twice"):
        nav.merge([tmp_path / "reil", tmp_path / "both"], tmp_path / "x", figures=False)
    faster = json.loads((tmp_path / "hg-dagger" / nav.RESULTS_FILE).read_text())
    faster["meta"]["settings"]["length_buckets"] = 8  # a speed knob only: still one protocol
    (tmp_path / "faster").mkdir()
    (tmp_path / "faster" / nav.RESULTS_FILE).write_text(json.dumps(faster))
    mixed = nav.merge([tmp_path / "reil", tmp_path / "faster"], tmp_path / "mixed", figures=False)
    assert [m["speed_settings"] for m in mixed["meta"]["merged_from"]] == [{"length_buckets": 1, "predictor": True},
                                                                          {"length_buckets": 8, "predictor": True}]
    assert mixed["runs"] == res["runs"]
    other = json.loads((tmp_path / "reil" / nav.RESULTS_FILE).read_text())
    other["meta"]["settings"]["latent"] = 99
    other["runs"][0]["algo"] = "reil-only-bc"
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / nav.RESULTS_FILE).write_text(json.dumps(other))
    with pytest.raises(ValueError, match="differs .* in settings"):
        nav.merge([tmp_path / "reil", tmp_path / "other"], tmp_path / "x", figures=False)
    with pytest.raises(FileNotFoundError, match="no results.json"):
        nav.merge([tmp_path / "reil", tmp_path / "missing"], tmp_path / "x", figures=False)


def test_table_shows_each_online_run_in_blocks_of_ten_with_the_take_over_causes():
    from reil.bench import nav

    rows = _rows(np.random.default_rng(2), 12, 20)
    for i, e in enumerate(rows):
        e["supervised_steps"] = 7.0 if i % 2 else 0.0
        e["takeovers"] = [{"start": 16, "steps": 7, "why": ["heading"]}] if i % 2 else []
    rows[0]["supervised_steps"], rows[0]["takeovers"] = 2.0, [{"start": 3, "steps": 2, "why": ["progress"]}]
    lines = nav._blocks_md([{"algo": "reil", "seed": 0, "mode": "online", "episodes": rows}])
    body = [ln for ln in lines if ln.startswith("| ReIL")]
    assert len(body) == 2  # episodes 0-9 and 10-11
    assert "| run | episodes | steps/ep | angular acc. | supervised/ep | success | why |" in lines
    assert body[0].startswith("| ReIL seed 0 | 0-9 |") and body[0].endswith("| 3.7 | 10/10 | heading 35, progress 2 |")
    assert body[1].startswith("| ReIL seed 0 | 10-11 |") and body[1].endswith("| 3.5 | 2/2 | heading 7 |")
    assert nav._blocks_md([{"algo": "reil", "seed": 0, "mode": "online", "episodes": rows[:10]}]) == []


def test_bench_nav_jobs_workers_send_each_episode_once_and_the_kept_ones_first(tmp_path):
    # a worker's messages carry only the episodes the parent has not had (the kept ones of a
    # resumed run with the first): together they are the run's rows, and none grows with the run
    from reil.bench import nav

    item = ("reil", 0, ("oa",), 2, nav._settings(_tiny_bench_args()), str(tmp_path / "reil-s0"))
    sent = []
    res = nav._online_worker(item, lambda *msg: sent.append(msg))
    assert [len(m[2]) for m in sent] == [1, 1]
    assert [row for m in sent for row in m[2]] == res["episodes"] and len(res["episodes"]) == 2

    class Stop(Exception):
        pass

    def stop_after_first(*msg):  # the worker is stopped after its first episode (Ctrl-C, a crash)
        raise Stop

    other = item[:5] + (str(tmp_path / "stopped"),)
    with pytest.raises(Stop):
        nav._online_worker(other, stop_after_first)
    sent.clear()
    res = nav._online_worker(other, lambda *msg: sent.append(msg))  # resumed: episode 0 kept, 1 new
    assert res["restored"] == 1 and [len(m[2]) for m in sent] == [2]
    assert sent[0][2] == res["episodes"] and [e["episode"] for e in res["episodes"]] == [0, 1]


AUTHORS = dict(bc_form="euclidean", critic_action="raw", schedule="authors")


def test_the_authors_options_reach_the_learner_and_bad_values_are_refused():
    learner = make_learner("reil", NavSettings.from_preset("cpu", batch_size=1, **AUTHORS))
    assert (learner.bc_form, learner.critic_action, learner.schedule, learner.replay_decay) == (
        "euclidean", "raw", "authors", 0.005)
    assert learner.critic_net.critic_action == "raw" and learner.config.batch_size == 1
    default = make_learner("reil", NavSettings.from_preset("cpu"))
    assert (default.bc_form, default.critic_action, default.schedule) == ("squared", "scaled", "td3")
    for bad in (dict(bc_form="l1"), dict(critic_action="unit"), dict(schedule="authors", length_buckets=2),
                dict(replay_decay=-1.0)):
        with pytest.raises(ValueError) as e:
            NavSettings.from_preset("cpu", **bad)
        assert "\n" not in str(e.value)


def test_an_older_run_directory_without_the_newer_settings_still_continues_and_another_run_is_refused(tmp_path):
    from reil.protocols.nav import create_run, online_run_dir, run_spec

    spec = run_spec(["oa"], "reil", 0, TINY, protocol="online", memory_capacity=2, episodes=2)
    old = json.loads(json.dumps(spec))
    for name in ("bc_form", "critic_action", "schedule", "replay_decay"):
        del old["nav"]["settings"][name]  # a run.json written before these fields existed
    create_run(tmp_path / "run", old).close()
    online_run_dir(tmp_path / "run", spec).close()
    other = run_spec(["oa"], "reil", 0, NavSettings(**{**TINY.to_dict(), "bc_form": "euclidean"}), protocol="online",
                     memory_capacity=2, episodes=2)
    with pytest.raises(ValueError, match="another run"):
        online_run_dir(tmp_path / "run", other)


@pytest.mark.slow
def test_an_online_run_with_the_authors_learner_logs_both_gradient_norms_and_the_probes_fields(tmp_path):
    settings = NavSettings(**{**TINY.to_dict(), "batch_size": 1, **AUTHORS})
    run = run_online("reil", ["oa"], 2, seed=0, settings=settings, run_dir=tmp_path / "run",
                     extra=lambda r: {"probe/episodes": len(r.episodes)})
    rows = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert [r["probe/episodes"] for r in rows] == [1, 2]
    assert all(r["grads/bc_action"] > 0 and math.isfinite(r["grads/q_action"]) for r in rows)
    assert rows[-1]["grads/q_action"] > 0  # after episode 2 the epoch's second visit (of 2) takes alpha Q
    assert len(run.episodes) == 2
