"""The benchmark figures (reil.bench.figures) and the IQM with its bootstrap interval
(reil.bench.report): synthetic results, hand-made numbers."""
import json

import numpy as np
import pytest

from reil.bench import figures, report
from reil.bench import nav as bench_nav

PNG = b"\x89PNG\r\n\x1a\n"


def _run(algo, seed, lengths, supervised, success):
    return {"algo": algo, "seed": seed, "success": success, "supervised_steps": sum(supervised),
            "env_steps": sum(lengths), "episodes": len(lengths), "wall_time_s": 1.0,
            "episode_lengths": lengths, "episode_supervised_steps": supervised}


def _cartpole_runs():
    """Two algorithms, three seeds each; hg-dagger seed 2 fails (budget spent, never 3000 steps)."""
    return [_run("reil", 0, [12, 40, 3000], [5, 3, 0], True),
            _run("reil", 1, [10, 25, 300, 3000], [6, 4, 2, 0], True),
            _run("reil", 2, [15, 3000], [9, 0], True),
            _run("hg-dagger", 0, [20, 3000], [4, 0], True),
            _run("hg-dagger", 1, [18, 200, 3000], [3, 3, 0], True),
            _run("hg-dagger", 2, [9, 11, 8], [7, 7, 7], False)]


def test_iqm_is_the_mean_of_the_middle_half():
    assert report.iqm(np.arange(1, 9)) == 4.5  # 3, 4, 5, 6
    assert report.iqm(np.arange(1, 11)) == 5.5  # floor(10/4) = 2 cut at each end: 3..8
    assert report.iqm([1, 2, 3, 1000]) == 2.5  # one outlier does not move it
    assert report.iqm([7]) == 7.0 and report.iqm([]) is None


def test_iqm_ci_is_the_percentile_bootstrap_interval():
    # two values: the bootstrap IQM is 1 (p 1/4), 1.5 (1/2) or 2 (1/4): the 2.5% and 97.5% points are 1 and 2
    assert report.iqm_ci([1, 2]) == pytest.approx((1.0, 2.0))
    lo, hi = report.iqm_ci(np.arange(1, 9))
    assert 1 <= lo < report.iqm(np.arange(1, 9)) < hi <= 8
    assert report.iqm_ci([5, 5, 5]) == (5.0, 5.0)
    assert report.iqm_ci([5]) is None and report.iqm_ci([]) is None
    assert report.iqm_ci(np.arange(1, 9)) == report.iqm_ci(np.arange(1, 9))  # seeded: one file, one interval


def test_summary_adds_iqm_of_successful_runs_and_keeps_the_old_keys():
    s = report.summary(_cartpole_runs())
    old = {"success", "n", "supervised_mean", "supervised_std", "env_steps_mean", "episodes_mean", "env_steps_max",
           "supervised_in_full_episodes_mean"}
    assert old < set(s["reil"])
    assert s["reil"]["supervised_iqm"] == pytest.approx(29 / 3, abs=1e-3)  # floor(3/4) = 0 cut: the mean of 8, 12, 9
    assert s["hg-dagger"]["supervised_iqm"] == 5.0  # 4 and 6; the failed run's 21 is left out
    lo, hi = s["hg-dagger"]["supervised_iqm_ci95"]
    assert (lo, hi) == pytest.approx((4.0, 6.0))
    table = report.table_md(_cartpole_runs(), {"budget": 50000})
    # three values: all three resampled as 8 (or as 12) has probability 1/27 > 2.5%, so the interval is [8, 12]
    assert "| ReIL | 9.667 (2.082) | 9.7 [8.0, 12.0] | 3/3 |" in table
    assert "| HG-DAgger | 5 (1.414) | 5.0 [4.0, 6.0] | 2/3 |" in table


def test_a_finished_run_holds_its_last_episode_length():
    run = _run("reil", 0, [12, 40, 3000], [5, 3, 0], True)
    # episodes end at cumulative supervised steps 5, 8, 8: at 8 the last of them, the 3000-step success
    y = report.length_at(run, np.array([0, 4, 5, 7, 8, 100]))
    assert np.isnan(y[:2]).all() and y[2:].tolist() == [12, 12, 3000, 3000]
    q = report.quartile_curves(_cartpole_runs()[3:], np.array([3.0, 4.0, 100.0]))
    # at 3 only seed 1 has ended an episode (18); at 4 seed 0 has succeeded (3000, 18); at 100 the failed
    # run holds its last episode's 8 beside two successes
    assert q[1].tolist() == [18.0, 1509.0, 3000.0]
    assert q[0].tolist()[2] == pytest.approx(np.percentile([3000, 3000, 8], 25))


def test_cartpole_figure_is_written_from_a_results_file(tmp_path):
    runs = _cartpole_runs()
    (tmp_path / report.RESULTS_FILE).write_text(json.dumps({"meta": {}, "runs": runs}))
    path = figures.cartpole_figure_for(tmp_path)
    assert path == tmp_path / report.FIGURE_FILE and path.read_bytes()[:8] == PNG
    assert not list(tmp_path.glob("*.tmp.png"))
    # write_all (what `reil bench cartpole` calls) writes it as well
    (tmp_path / "out").mkdir()
    report.write_all(tmp_path / "out", runs, {"budget": 50000})
    assert (tmp_path / "out" / report.FIGURE_FILE).read_bytes()[:8] == PNG
    res = json.loads((tmp_path / "out" / report.RESULTS_FILE).read_text())
    assert res["summary"]["hg-dagger"]["supervised_iqm_ci95"] == pytest.approx([4.0, 6.0])


def _with_events(run, forced, asked, falls, predictor=None):
    out = {**run, "episode_forced_takeovers": forced, "episode_asked_takeovers": asked, "episode_falls": falls,
           "forced_takeovers": sum(forced), "asked_takeovers": sum(asked), "falls": sum(falls)}
    return out if predictor is None else {**out, "predictor": predictor}


def test_take_over_counts_give_their_table_tests_predictor_scores_and_figure(tmp_path):
    runs = _cartpole_runs()
    runs = [_with_events(r, [1] * r["episodes"], [0] * r["episodes"], [0] * r["episodes"]) for r in runs]
    # reil seed 0 also scores the predictor: 3 bins of [tp, fp, fn, tn] (early, middle, late)
    runs[0] = _with_events(runs[0], [2, 1, 0], [1, 0, 0], [1, 0, 0],
                           predictor={"10": [[1, 1, 0, 8], [3, 1, 1, 5], [0, 0, 2, 8]]})
    # the cumulative count at environment steps: episodes end at 12, 52, 3052
    np.testing.assert_array_equal(report.cumulative_at(runs[0], "episode_forced_takeovers",
                                                       np.array([0, 12, 51, 52, 5000])), [0, 2, 2, 3, 3])
    report.write_all(tmp_path, runs, {"budget": 50000})
    res = json.loads((tmp_path / report.RESULTS_FILE).read_text())
    assert res["events"]["reil"]["forced_takeovers_mean"] == pytest.approx((3 + 4 + 2) / 3)
    assert res["events"]["hg-dagger"]["forced_takeovers_mean"] == pytest.approx(2.5)  # successful runs only
    pr = res["predictor"]["reil"]["10"]
    assert pr["early"] == {"precision": 0.5, "recall": 1.0, "positives": 1, "steps": 10}
    assert pr["late"]["precision"] is None and pr["late"]["recall"] == 0.0
    assert pr["all"]["precision"] == pytest.approx(4 / 6) and pr["all"]["recall"] == pytest.approx(4 / 7)
    assert "hg-dagger" not in res["predictor"] and res["welch_tests_forced"][0]["n_b"] == 2
    # falls and asks: reil's successful runs 1, 0, 0 against hg-dagger's constant 0: t = (1/3) / (sd / sqrt 3) = 1
    assert res["welch_tests_falls"][0]["t"] == pytest.approx(1.0) == res["welch_tests_asked"][0]["t"]
    assert (tmp_path / report.MISTAKES_FIGURE_FILE).read_bytes()[:8] == PNG
    table = (tmp_path / report.TABLE_FILE).read_text()
    assert "| ReIL | 10 | 0.50 / 1.00 |" in table and "Welch t-tests on falls" in table


def _nav_episode(i, length, supervised, success):
    return {"episode": i, "task": "th", "episode_length": float(length), "supervised_steps": float(supervised),
            "success": success, "failure": None if success else "timeout", "action_error": 0.3,
            "angular_acceleration": 0.1, "takeovers": []}


def _nav_result():
    online = [_nav_episode(i, 30 - i, 5, i > 0) for i in range(4)]
    offline = [_nav_episode(i, 18, 0, True) for i in range(3)] + [_nav_episode(3, 75, 2, False)]
    runs = [{"algo": a, "seed": 0, "mode": m, "task": "th", "episodes": eps, "complete": True}
            for a in ("reil", "hg-dagger") for m, eps in (("online", online), ("offline", offline))]
    return {"meta": {"task": "th", "mode": "offline", "paper_protocol": False, "settings": {"max_steps": 75}},
            "runs": runs}


def test_nav_figure_of_an_offline_table_plots_its_evaluation_episodes(tmp_path):
    result = _nav_result()
    rows = bench_nav.nav_runs(result)
    assert [(r["algo"], r["mode"], len(r["episodes"])) for r in rows] == [("reil", "offline", 4),
                                                                           ("hg-dagger", "offline", 4)]
    (tmp_path / report.RESULTS_FILE).write_text(json.dumps(result))
    assert figures.main(["nav", str(tmp_path)]) == 0
    assert (tmp_path / figures.NAV_FIGURE_FILE).read_bytes()[:8] == PNG
    online = {**result, "meta": {**result["meta"], "mode": "online"}}
    assert {r["mode"] for r in bench_nav.nav_runs(online)} == {"online"}
    assert bench_nav.nav_figure(online, tmp_path / "online.png").read_bytes()[:8] == PNG
