"""The CartPole engine (`reil.protocols.cartpole`: `reil train cartpole` and `reil bench
cartpole`) agrees with the Python interaction loop step for step (SPEC 3 protocol).

The loop side is the real thing for Python supervisors (`new_run` + `reil.interaction.train.train`,
its metrics rows and checkpoint); the engine side is `reil.bench.cartpole.run_algo`, seeds
batched with `vmap`. Who acts and when episodes end agree exactly; states and parameters agree
within stated float32 tolerances (XLA's and NumPy's float32 differ by ulps).
"""
import argparse
import json
from pathlib import Path

import jax
import numpy as np
import pytest

from reil.bench import cartpole as bench
from reil.bench import report
from reil.interaction.online import OnlineLearner
from reil.interaction.train import make_learner, new_run, train
from reil.supervisors.cartpole import DGoodSupervisor, expert_path, expert_record, in_d_good, make_d_good


def single_run(tmp_path, seed, budget, overrides, stop_after_episodes=None, d_good=None, algo="reil"):
    """The Python loop for one seed: metrics rows and the checkpointed (state, memory)."""
    import gymnasium as gym

    from reil.algorithms.config import make_config

    rd = new_run("cartpole", algo, seed, tmp_path / f"s{seed}-{stop_after_episodes}", overrides, budget)
    supervisor = DGoodSupervisor(d_good=d_good) if d_good is not None else None
    train(rd, progress=False, stop_after_episodes=stop_after_episodes, supervisor=supervisor)
    learner = make_learner(make_config(algo, "cartpole", **overrides), gym.make("reil/ContinuousCartPole-v0"))
    fresh = OnlineLearner(learner, seed)
    (state, buffer), counters = rd.load_checkpoint((fresh.state, fresh.buffer))
    return rd.read_metrics(), state, buffer, counters


def seed_slice(tree, i):
    return jax.tree.map(lambda x: np.asarray(x)[i] if np.ndim(x) > 0 else np.asarray(x), tree)


def episode_f_demo(log, i):
    """Per-episode f_demo arrays of seed `i` from the vectorised per-step log."""
    a = np.asarray(log.active)[:, i]
    f, last = np.asarray(log.f_demo)[a, i], np.asarray(log.last)[a, i]
    return np.split(f, np.flatnonzero(last)[:-1] + 1)


def assert_same_rows(vec_buffer, loop_buffer, n):
    """The two replay memories hold the same transitions (the interaction trajectories).

    Who acted and when episodes ended must be identical; the states agree to float32 rounding
    at first and then drift: XLA's and NumPy's float32 differ by ulps (FMA contraction, sin/cos,
    matmul order) and the cart-pole amplifies them (about 1e-3 after 200 steps)."""
    for k in ("f_demo", "f_demo_next", "terminated", "r_task"):
        np.testing.assert_array_equal(vec_buffer.data._asdict()[k][:n], loop_buffer.data._asdict()[k][:n], err_msg=k)
    for k in ("obs", "action", "next_obs"):
        a, b = vec_buffer.data._asdict()[k][:n], loop_buffer.data._asdict()[k][:n]
        np.testing.assert_allclose(a[:50], b[:50], rtol=1e-4, atol=1e-5, err_msg=k)
        np.testing.assert_allclose(a, b, atol=2e-2, err_msg=k)
    assert int(vec_buffer.size) == int(loop_buffer.size) == n


@pytest.mark.parametrize("rule", [("spec", 1.0), ("paper", 0.5)], ids=["spec3", "paper-hysteresis"])
def test_vectorised_rollout_equals_single_run_without_learning(tmp_path, rule):
    """Also under a diagnostic supervisor rule (the paper's D_good, hand-back at half its box):
    the rule's one home serves the loop's supervisor and the vectorised step alike."""
    seeds, budget, overrides = [0, 1], 250, {"updates_per_step": 0}
    d = make_d_good(*rule)
    vec = bench.run_algo("reil", seeds, budget, chunk=128, overrides=overrides, keep_state=True, d_good=d)
    if d.handback < 1:  # the supervisor kept control in some states inside D_good: hysteresis acted
        b = jax.tree.map(np.asarray, vec["state"].buffer.data)  # (seed, row, ...)
        assert np.any((b.f_demo[:, :budget] == 1) & in_d_good(b.obs[:, :budget], d)), "setup changed"
    for i, seed in enumerate(seeds):
        rows, state, buffer, counters = single_run(tmp_path, seed, budget, overrides, d_good=d)
        run = vec["runs"][i]
        assert run["episode_lengths"] == [r["length"] for r in rows]
        assert run["episode_supervised_steps"] == [r["supervised_steps"] for r in rows]
        assert [report_segments(f) for f in episode_f_demo(vec["log"], i)] == [r["agent_segments"] for r in rows]
        assert (run["env_steps"], run["supervised_steps"], run["episodes"], run["success"]) == (
            counters["env_steps"], counters["supervised_steps"], counters["episodes"], counters["success"])
        assert_same_rows(seed_slice(vec["state"].buffer, i), buffer, budget)


def report_segments(f_demo):
    from reil.metrics.episode import agent_segment_lengths

    return agent_segment_lengths(f_demo)


@pytest.mark.parametrize("authors_code", [False, True], ids=["spec", "authors-code"])
def test_vectorised_learner_equals_single_run_learner_and_finished_runs_stay_frozen(tmp_path, authors_code):
    """Paper updates (50 per step) on; a short success length makes seed 1 finish after its first
    episode (masked, then taken out of the batch) while seed 0 learns on for 181 steps. Each seed
    must end where `reil train` stops after the same number of episodes: same trajectory, update
    count, and parameters equal within float32 tolerance. Also with the authors' code's readings
    (`PROFILES["authors"]`' learner switches: mixture noise in the loop's and the vectorised step,
    the learner's schedule and supervised rows); then seed 1 finishes after 173 steps, frozen in a
    batch that does not shrink, and seed 0 runs to the budget."""
    from reil.algorithms.config import ENGINE_FIELDS, PROFILES

    seeds, budget, success_len = [0, 1], 200, 30
    # the profile's learner switches: the Python loop does not run the protocol's (ENGINE_FIELDS);
    # nor this comparison the broadcast critic target, whose 24x24 mean the loop's and the engine's
    # compilations round otherwise: seed 1's trajectories part at step 153 (measured 2026-12-18)
    overrides = {k: v for k, v in PROFILES["authors"].items()
                 if k not in ENGINE_FIELDS and k != "critic_target_form"} if authors_code else {}
    vec = bench.run_algo("reil", seeds, budget, chunk=50, overrides=overrides,
                         success_len=success_len, keep_state=True)
    runs = vec["runs"]
    setup = [[181, 37], [2, 1]] if not authors_code else [[200, 173], [2]]
    assert [[r["env_steps"] for r in runs], vec["batch_sizes"]] == setup, "setup changed"
    for i, seed in enumerate(seeds):
        run = runs[i]
        rows, state, buffer, counters = single_run(tmp_path, seed, budget, overrides,
                                                   stop_after_episodes=run["episodes"])
        assert run["episode_lengths"] == [r["length"] for r in rows]
        assert run["episode_supervised_steps"] == [r["supervised_steps"] for r in rows]
        # success as `reil train` would judge it with this success length: only in the last episode
        hits = [max(r["agent_segments"], default=0) >= success_len for r in rows]
        assert run["success"] == any(hits) and (not any(hits) or hits.index(True) == len(rows) - 1)
        assert_same_rows(seed_slice(vec["state"].buffer, i), buffer, run["env_steps"])
        got = seed_slice(vec["state"].learner, i)
        assert int(got.step) == int(state.step)
        # float32 rounding of the batched and the single compilation drifts with the updates:
        # 10,000 here with the authors' code (seed 0 runs to the budget) against 9,050
        atol = 1e-3 if authors_code else 1e-4
        for name in ("actor", "critic", "actor_target", "critic_target"):
            jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-3, atol=atol, err_msg=name),
                         getattr(got, name), getattr(state, name))


def test_bench_writes_results_table_and_figure(tmp_path):
    p = argparse.ArgumentParser()
    bench.add_arguments(p)
    out = tmp_path / "out"
    args = p.parse_args(["--seeds", "2", "--algos", "reil,hg-dagger", "--budget", "120", "--chunk", "50",
                         "--set", "updates_per_step=0", "--out", str(out), "--no-progress"])
    summary = bench.run(args)
    json.dumps(summary)  # the CLI prints it
    assert set(summary["algos"]) == {"reil", "hg-dagger"}
    res = json.loads((out / report.RESULTS_FILE).read_text())
    assert {"command", "machine", "wall_time_s"} <= set(res["meta"]) and res["meta"]["machine"]["cpu"].strip()
    assert res["meta"]["supervisor"] == {"d_good": "spec", "handback": 1.0}  # SPEC 3's rule by default
    assert "Not the SPEC 3 protocol" not in (out / report.TABLE_FILE).read_text()
    assert res["meta"]["expert"] == expert_record()  # the shipped expert, by path and hash
    assert "Not the shipped expert" not in (out / report.TABLE_FILE).read_text()
    assert len(res["runs"]) == 4
    for r in res["runs"]:
        assert {"algo", "seed", "success", "supervised_steps", "env_steps", "episodes", "wall_time_s"} <= set(r)
        assert r["env_steps"] == 120 and sum(r["episode_lengths"]) == 120
        assert sum(r["episode_supervised_steps"]) == r["supervised_steps"]
    assert [(t["a"], t["b"]) for t in res["welch_tests"]] == [("reil", "hg-dagger")]
    table = (out / report.TABLE_FILE).read_text()
    assert "270.7 (53.21)" in table and "251.6 (45.144)" in table and "0/2" in table
    assert (out / report.FIGURE_FILE).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_welch_tests_and_summary_use_successful_runs_only():
    runs = ([{"algo": "a", "seed": i, "success": True, "supervised_steps": s, "env_steps": 10, "episodes": 1}
             for i, s in enumerate([10, 12, 14])]
            + [{"algo": "a", "seed": 9, "success": False, "supervised_steps": 999, "env_steps": 10, "episodes": 1}]
            + [{"algo": "b", "seed": i, "success": True, "supervised_steps": s, "env_steps": 10, "episodes": 1}
               for i, s in enumerate([20, 25, 30])])
    from scipy import stats

    s = report.summary(runs)
    assert (s["a"]["success"], s["a"]["n"], s["a"]["supervised_mean"]) == (3, 4, 12.0)
    (t,) = report.welch_tests(runs)
    ref = stats.ttest_ind([10, 12, 14], [20, 25, 30], equal_var=False)
    assert t["t"] == pytest.approx(ref.statistic) and t["p"] == pytest.approx(ref.pvalue)


def test_supervised_steps_in_full_length_episodes():
    # a short episode that falls (3 supervised), a 3000-step episode with take-overs (40), the success
    ok = {"algo": "a", "seed": 0, "success": True, "supervised_steps": 43, "env_steps": 6012, "episodes": 3,
          "episode_lengths": [12, 3000, 3000], "episode_supervised_steps": [3, 40, 0]}
    assert report.supervised_in_full_episodes(ok) == 40
    assert report.supervised_in_full_episodes({**ok, "episode_lengths": [12, 2999, 3000]}) == 0
    two = [ok, {**ok, "seed": 1, "episode_supervised_steps": [3, 20, 0], "supervised_steps": 23}]
    assert report.summary(two)["a"]["supervised_in_full_episodes_mean"] == 30.0
    # runs without per-episode lists (older files) give no figure rather than a wrong one
    assert report.summary([{k: v for k, v in ok.items() if not k.startswith("episode_")}])["a"][
        "supervised_in_full_episodes_mean"] is None


def test_performance_curve_is_trailing_moving_average_over_episodes():
    run = {"episode_lengths": [10, 20, 30] + [40] * 10, "episode_supervised_steps": [5, 5, 0] + [1] * 10}
    x, y = report.performance_curve(run, n=10)
    assert x[:3].tolist() == [5, 10, 10]
    assert y[:3].tolist() == [10, 15, 20]
    assert y[-1] == 40 and y[10] == pytest.approx((20 + 30 + 8 * 40) / 10)


def _bench_args(out, *extra):
    p = argparse.ArgumentParser()
    bench.add_arguments(p)
    return p.parse_args(["--seeds", "2", "--budget", "60", "--chunk", "30", "--set", "updates_per_step=0",
                         "--out", str(out), "--no-progress", *extra])


def test_a_crash_keeps_the_finished_algorithms_and_resume_runs_only_the_rest(tmp_path, monkeypatch, capsys):
    out = tmp_path / "out"
    real = bench.run_algo

    def crash_on_iarl(algo, *a, **k):
        if algo == "iarl":
            raise KeyboardInterrupt  # Ctrl-C, or a crash, during the second algorithm
        return real(algo, *a, **k)

    monkeypatch.setattr(bench, "run_algo", crash_on_iarl)
    with pytest.raises(KeyboardInterrupt):
        bench.run(_bench_args(out, "--algos", "reil,iarl"))
    res = json.loads((out / report.RESULTS_FILE).read_text())
    assert res["meta"]["complete"] is False and [r["algo"] for r in res["runs"]] == ["reil", "reil"]

    ran = []
    monkeypatch.setattr(bench, "run_algo", lambda algo, *a, **k: ran.append(algo) or real(algo, *a, **k))
    bench.run(_bench_args(out, "--algos", "reil,iarl", "--resume"))
    assert ran == ["iarl"]
    res2 = json.loads((out / report.RESULTS_FILE).read_text())
    assert res2["meta"]["complete"] is True and res2["meta"]["reused"] == ["reil"]
    assert res2["runs"][:2] == res["runs"] and [r["algo"] for r in res2["runs"][2:]] == ["iarl", "iarl"]
    assert res2["meta"]["wall_time_s"] > res2["meta"]["this_invocation_wall_time_s"]
    assert "--resume keeps reil (2 runs)" in capsys.readouterr().err

    # another config for reil: it runs again; hg-dagger was not asked for and iarl is kept
    ran.clear()
    bench.run(_bench_args(out, "--algos", "reil", "--resume", "--set", "beta=0.2"))
    assert ran == ["reil"] and "runs reil again: config differ" in capsys.readouterr().err
    res3 = json.loads((out / report.RESULTS_FILE).read_text())
    assert [r["algo"] for r in res3["runs"]] == ["reil", "reil", "iarl", "iarl"]
    assert res3["meta"]["kept_from_previous"] == ["iarl"] and res3["meta"]["per_algo"]["reil"]["config"]["beta"] == 0.2

    # another supervisor rule: iarl runs again, and the table says it is not the SPEC 3 protocol
    ran.clear()
    bench.run(_bench_args(out, "--algos", "iarl", "--resume", "--handback", "0.5"))
    assert ran == ["iarl"] and "runs iarl again: supervisor differ" in capsys.readouterr().err
    res4 = json.loads((out / report.RESULTS_FILE).read_text())
    assert res4["meta"]["per_algo"]["iarl"]["supervisor"] == {"d_good": "spec", "handback": 0.5}
    assert "Not the SPEC 3 protocol" in (out / report.TABLE_FILE).read_text()
    # seed groups round differently: another --seed-group runs the algorithm again
    ran.clear()
    bench.run(_bench_args(out, "--algos", "iarl", "--resume", "--handback", "0.5", "--seed-group", "2"))
    assert ran == ["iarl"] and "runs iarl again: seed_group differ" in capsys.readouterr().err
    res4 = json.loads((out / report.RESULTS_FILE).read_text())
    # a results file from before the settings existed (the committed diagnostics of earlier days)
    # was made with SPEC 3's rule and the whole batch at once: resume keeps it for --seed-group 0
    for k in (res4["meta"], *res4["meta"]["per_algo"].values()):
        k.pop("supervisor")
        k.pop("seed_group", None)
    (out / report.RESULTS_FILE).write_text(json.dumps(res4))
    ran.clear()
    bench.run(_bench_args(out, "--algos", "reil", "--resume", "--set", "beta=0.2", "--seed-group", "0"))
    assert ran == [] and "--resume keeps reil" in capsys.readouterr().err


def test_another_expert_is_used_recorded_flagged_and_not_resumed_as_the_shipped_one(tmp_path, capsys):
    from reil.models.policy import load_policy, save_policy

    params, meta, act = load_policy(expert_path())
    other = tmp_path / "other.msgpack"
    # a mirrored expert: the output layer negated, so it pushes the other way wherever the shipped one pushes
    mirrored = jax.tree.map(lambda w: w, params)
    mirrored["params"]["MLP_0"]["TorchDense_2"] = jax.tree.map(lambda w: -w, params["params"]["MLP_0"]["TorchDense_2"])
    save_policy(other, mirrored, dict(meta))
    copy = tmp_path / "copy.msgpack"
    copy.write_bytes(expert_path().read_bytes())
    copy.with_suffix(".json").write_bytes(expert_path().with_suffix(".json").read_bytes())
    out = tmp_path / "out"
    bench.run(_bench_args(out, "--algos", "hg-dagger"))
    shipped = json.loads((out / report.RESULTS_FILE).read_text())
    bench.run(_bench_args(out, "--algos", "hg-dagger", "--resume", "--expert", str(copy)))
    assert "--resume keeps hg-dagger" in capsys.readouterr().err  # the same bytes are the same expert
    bench.run(_bench_args(out, "--algos", "hg-dagger", "--resume", "--expert", str(other)))
    assert "runs hg-dagger again: expert differ" in capsys.readouterr().err
    res = json.loads((out / report.RESULTS_FILE).read_text())
    assert res["meta"]["expert"]["sha256"] == expert_record(other)["sha256"] != expert_record()["sha256"]
    assert "Not the shipped expert" in (out / report.TABLE_FILE).read_text()
    assert shipped["meta"]["expert"]["sha256"] == expert_record()["sha256"]
    # the supervisor really drives with it: the same first take-over state, another action
    kw = dict(chunk=30, overrides={"updates_per_step": 0}, keep_state=True)
    a = seed_slice(bench.run_algo("hg-dagger", [0], 60, **kw)["state"].buffer.data, 0)
    b = seed_slice(bench.run_algo("hg-dagger", [0], 60, expert=str(other), **kw)["state"].buffer.data, 0)
    first = int(np.flatnonzero(np.asarray(a.f_demo) == 1)[0])
    assert np.asarray(b.f_demo)[first] == 1 and np.array_equal(a.obs[first], b.obs[first])
    assert np.abs(b.action[first] - a.action[first]).max() > 0.1
    with pytest.raises(ValueError, match="no expert checkpoint"):
        bench.run(_bench_args(tmp_path / "x", "--expert", str(tmp_path / "missing.msgpack")))


def test_a_results_file_from_before_experts_were_recorded_had_the_first_expert(tmp_path, capsys):
    # such files were all made with the first shipped expert (seed 0), so --resume keeps them
    # with that one only, and their table says it is not the shipped expert
    from reil.supervisors.cartpole import FIRST_EXPERT

    first = Path(__file__).parents[1] / "tests/fixtures/first-expert.msgpack"
    assert expert_record(first)["sha256"] == FIRST_EXPERT["sha256"] != expert_record()["sha256"]
    out = tmp_path / "out"
    bench.run(_bench_args(out, "--algos", "hg-dagger", "--expert", str(first)))
    res = json.loads((out / report.RESULTS_FILE).read_text())
    del res["meta"]["expert"]
    for pa in res["meta"]["per_algo"].values():
        del pa["expert"]
    (out / report.RESULTS_FILE).write_text(json.dumps(res))
    assert "Not the shipped expert" in "\n".join(report._protocol_note(res["meta"]))
    capsys.readouterr()
    bench.run(_bench_args(out, "--algos", "hg-dagger", "--resume", "--expert", str(first)))
    assert "--resume keeps hg-dagger" in capsys.readouterr().err
    bench.run(_bench_args(out, "--algos", "hg-dagger", "--resume"))
    assert "runs hg-dagger again: expert differ" in capsys.readouterr().err


def test_resume_refuses_a_file_that_is_not_a_results_file(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / report.RESULTS_FILE).write_text("{not json")
    with pytest.raises(ValueError, match="is not a results file"):
        bench.run(_bench_args(out, "--algos", "reil", "--resume"))


def test_merge_refuses_parts_with_another_expert_and_compare_tests_them(tmp_path):
    import subprocess
    import sys

    from reil.models.policy import load_policy, save_policy

    params, meta, _ = load_policy(expert_path())
    other = tmp_path / "other.msgpack"
    save_policy(other, jax.tree.map(lambda w: 0.5 * w, params), dict(meta))
    bench.run(_bench_args(tmp_path / "a", "--algos", "hg-dagger"))
    bench.run(_bench_args(tmp_path / "b", "--algos", "hg-dagger", "--expert", str(other)))
    scripts = Path(__file__).resolve().parents[1] / "experiments"
    script = lambda name, *a: subprocess.run([sys.executable, str(scripts / name), *map(str, a)],  # noqa: E731
                                             capture_output=True, text=True, timeout=120)
    r = script("merge_cartpole_results.py", tmp_path / "m", tmp_path / "a", tmp_path / "b")
    assert r.returncode == 2 and "differ in expert" in r.stderr and not (tmp_path / "m").exists()
    r = script("compare_cartpole_results.py", tmp_path / "a", tmp_path / "b")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)["hg-dagger"]
    assert out["seeds"] == [0, 1] and out["a"]["n"] == out["b"]["n"] == 2
    assert out["a"]["expert"]["sha256"] == expert_record()["sha256"] != out["b"]["expert"]["sha256"]
    assert set(out["welch_b_vs_a"]) == {"t", "p"}
    for side in ("a", "b"):  # the median over successful runs (None without one)
        won = [r["supervised_steps"] for r in json.loads((tmp_path / side / "results.json").read_text())["runs"]
               if r["success"]]
        assert out[side]["supervised_median"] == (float(np.median(won)) if won else None)
    r = script("compare_cartpole_results.py", tmp_path / "a", tmp_path / "a")  # a rerun's check: itself
    assert json.loads(r.stdout)["hg-dagger"]["identical_runs"] == {"n": 2, "of": 2, "seeds": [0, 1]}


def test_an_algorithm_that_fails_does_not_cost_the_others_their_runs(tmp_path, capsys):
    # r_int = -1e38 (allowed: below min(R_task) / (1 - gamma)) overflows the critics' squared
    # error at the first take-over: ReIL stops with a NaN error, HG-DAgger (no critic) runs on
    # (on Ray: tests/test_ray.py)
    out = tmp_path / "out"
    with pytest.raises(RuntimeError, match="reil failed .*NaN"):
        bench.run(_bench_args(out, "--algos", "reil,hg-dagger", "--set", "updates_per_step=50",
                              "--set", "r_int=-1e38"))
    assert "reil-s0-1 failed: RuntimeError" in capsys.readouterr().err
    res = json.loads((out / report.RESULTS_FILE).read_text())
    assert res["meta"]["complete"] is False and [r["algo"] for r in res["runs"]] == ["hg-dagger"] * 2


def test_bad_parallel_options_are_refused_before_anything_runs(tmp_path):
    with pytest.raises(ValueError, match="--jobs must be >= 1"):
        bench.run(_bench_args(tmp_path / "x", "--jobs", "0"))
    with pytest.raises(ValueError, match="--seeds-per-task must be >= 1"):
        bench.run(_bench_args(tmp_path / "x", "--seeds-per-task", "0"))
    with pytest.raises(ValueError, match="a cluster .* has the size it was started with"):
        bench.run(_bench_args(tmp_path / "x", "--ray", "10.0.0.1:6379", "--jobs", "4"))
    with pytest.raises(ValueError, match="seed_group must be >= 0"):  # before any algorithm runs
        bench.run(_bench_args(tmp_path / "x", "--seed-group", "-1"))
    assert not (tmp_path / "x" / report.RESULTS_FILE).exists()


@pytest.mark.slow
def test_the_profile_sets_its_fields_under_set_is_recorded_and_compared_by_resume(tmp_path, capsys):
    from reil.algorithms.config import DEFAULT_PROFILE, PROFILES, make_config

    out = tmp_path / "out"
    authors = PROFILES["authors"]
    bench.run(_bench_args(out, "--seeds", "1", "--algos", "hg-dagger", "--profile", "authors", "--set", "beta=0.3"))
    meta = json.loads((out / report.RESULTS_FILE).read_text())["meta"]
    config = meta["per_algo"]["hg-dagger"]["config"]
    assert meta["profile"] == meta["per_algo"]["hg-dagger"]["profile"] == "authors"
    assert {k: config[k] for k in authors} == json.loads(json.dumps(authors)) and config["beta"] == 0.3
    assert meta["overrides"] == {**json.loads(json.dumps(authors)), "updates_per_step": 0, "beta": 0.3}
    # --set wins over the profile: the paper's values of every field give the paper's config,
    # yet another profile name, so --resume runs it again
    paper = make_config("hg-dagger", "cartpole", **PROFILES[DEFAULT_PROFILE])
    back = [a for k in authors for a in ("--set", f"{k}={getattr(paper, k)}")]
    bench.run(_bench_args(out, "--seeds", "1", "--algos", "hg-dagger", "--profile", "authors", "--resume", *back))
    assert "runs hg-dagger again: config differ" in capsys.readouterr().err
    bench.run(_bench_args(out, "--seeds", "1", "--algos", "hg-dagger", "--resume", *back))
    assert "runs hg-dagger again: profile differ" in capsys.readouterr().err
    assert json.loads((out / report.RESULTS_FILE).read_text())["meta"]["per_algo"]["hg-dagger"]["profile"] == "paper"


def test_progress_in_a_log_file_has_a_line_per_task(capsys):
    # on Ray several tasks report in the same 30 s: none may silence another
    tasks = [bench.Task("reil", (0, 1)), bench.Task("iarl", (0, 1))]
    with bench._progress(True, 100, tasks, {}) as progress:
        progress.chunk("reil-s0-1", {"steps": 10, "over": 0, "succeeded": 0, "n": 2})
        progress.chunk("iarl-s0-1", {"steps": 10, "over": 1, "succeeded": 1, "n": 2})
        progress.chunk("reil-s0-1", {"steps": 20, "over": 0, "succeeded": 0, "n": 2})  # within LOG_EVERY_S: not printed
        progress.task_over(tasks[0], ok=True, status={"steps": 30, "over": 2, "succeeded": 1, "n": 2})  # but its end is
        progress.chunk("reil-s0-1", {"steps": 30, "over": 2, "succeeded": 1, "n": 2})  # a message after the result
    lines = capsys.readouterr().err.splitlines()
    assert [ln.split("] ")[1] for ln in lines] == [
        "reil-s0-1: step 10/100 of the budget, 0/2 runs over, 0 succeeded",
        "iarl-s0-1: step 10/100 of the budget, 1/2 runs over, 1 succeeded",
        "reil-s0-1: step 30/100 of the budget, 2/2 runs over, 1 succeeded, task done"]


def test_seed_groups_change_the_schedule_not_the_runs():
    """`seed_group`: the batch computed in groups one after the other. Here (4 seeds, groups of
    2) every run, state and counter equals the whole-batch computation bit for bit, also once a
    group's runs are all over (it skips its updates) while the other group's go on: the groups
    get the right slices of state, noise, resets and keys, and the counter comes back right.
    (At 20 seeds XLA rounds some kernels differently: see `Protocol.seed_group`.)"""
    from reil.protocols.cartpole import group_size

    assert [group_size(n, 2) for n in (1, 2, 3, 4, 20)] == [1, 2, 3, 2, 2]
    assert [group_size(n, 4) for n in (4, 5, 6, 8, 20)] == [4, 5, 3, 4, 4]
    assert group_size(20, 0) == 20
    # seeds 1 and 2 (the first group) succeed within 70 steps, seeds 0 and 3 run to the budget;
    # no compaction, so the finished group stays in the batch
    kw = dict(chunk=40, success_len=30, keep_state=True, compact=False)
    whole = bench.run_algo("reil", [1, 2, 0, 3], 120, seed_group=0, **kw)
    grouped = bench.run_algo("reil", [1, 2, 0, 3], 120, seed_group=2, **kw)
    strip = lambda runs: [{k: v for k, v in r.items() if k != "wall_time_s"} for r in runs]  # noqa: E731
    assert strip(grouped["runs"]) == strip(whole["runs"])
    ends = [r["env_steps"] for r in whole["runs"]]
    assert max(ends[:2]) <= 80 and min(ends[2:]) == 120, f"setup changed: {ends}"
    for a, b in zip(jax.tree.leaves(grouped["state"]), jax.tree.leaves(whole["state"])):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(jax.tree.leaves(grouped["log"]), jax.tree.leaves(whole["log"])):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="seed_group must be >= 0"):
        bench.run_algo("reil", [0, 1], 10, seed_group=-1)


def test_pretrained_demonstrations_and_bc_agree_with_the_loop(tmp_path):
    """The `-pretrained` start: whole-task demonstrations (their own resets and noise), BC on
    them, then the online phase counted from the demonstration steps on."""
    overrides = {"updates_per_step": 2, "pretrain_demo_steps": 120, "pretrain_updates": 30}
    budget, seed = 260, 4
    vec = bench.run_algo("reil-pretrained", [seed], budget, overrides=overrides, keep_state=True)
    run = vec["runs"][0]
    rows, state, buffer, counters = single_run(tmp_path, seed, budget, overrides, algo="reil-pretrained")
    assert run["episode_lengths"] == [r["length"] for r in rows]
    assert run["episode_supervised_steps"] == [r["supervised_steps"] for r in rows]
    assert (run["env_steps"], run["supervised_steps"]) == (counters["env_steps"], counters["supervised_steps"])
    assert_same_rows(seed_slice(vec["state"].buffer, 0), buffer, budget)
    got = seed_slice(vec["state"].learner, 0)
    for name in ("actor", "critic"):
        jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-3, atol=1e-4, err_msg=name),
                     getattr(got, name), getattr(state, name))
