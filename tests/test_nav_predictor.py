"""The critic's take-over predictor on the navigation learner (issue 28, item 5): scored on every
online episode before its updates (reil.protocols.nav.predictor_record), reported per part of a
run with the step threshold and a threshold calibrated on the run's first half
(predictor_report, experiments/nav_predictor.py). Tiny models and 8-step episodes, as in
test_nav_protocol; the same settings, so the learner compiles once."""
import dataclasses
import importlib.util
import json
from pathlib import Path

import jax
import numpy as np
import pytest

from reil.algorithms.sequence import model_inputs
from reil.algorithms.takeover import value_threshold
from reil.interaction.seeding import learner_key
from reil.metrics.takeover import episode_counts, precision_recall
from reil.protocols.nav import NavSettings, best_f1_threshold, init_fn, predictor_report, run_online

TINY = NavSettings(latent=8, tc_length=4, tc_filters=4, critic_hidden=8, batch_size=2, epochs_per_episode=1,
                   chunk_blocks=1, max_steps=8)
GAMMA = 0.95


def row(q, f_demo, fell):
    return {"predictor": {"q": list(q), "f_demo": f_demo, "fell": fell}}


# Two fitting episodes, two held out. K = 2: agent steps with a take-over or a fall within 2 steps.
ROWS = [row([5.0, 3.0, 1.0, 0.5, 9.0, 9.0], "000011", False),  # take-over at step 4
        row([6.0, 4.0, 1.5, 0.2], "0000", True),  # a fall after the last step
        row([2.0, 1.0, 0.9, 7.0], "0001", False),
        row([1.0, 5.0, 5.0], "000", False)]  # a time limit: no event


def test_best_f1_threshold_is_the_smallest_q_with_the_largest_f1():
    q, truth = [5.0, 3.0, 1.0, 0.5, 6.0, 4.0, 1.5, 0.2], [0, 0, 1, 1, 0, 0, 1, 1]
    assert best_f1_threshold(q, truth) == 1.5  # every positive, no false one
    assert best_f1_threshold([1.0, 1.0, 2.0], [1, 0, 0]) == 1.0  # ties are predicted together
    assert best_f1_threshold(q, np.zeros(8)) is None


def test_report_fits_on_the_first_half_scores_the_second_and_matches_the_step_counts():
    r = predictor_report(ROWS, GAMMA, 1.0, ks=(2,), parts=3)
    k2 = r["K"]["2"]
    cal = k2["calibrated"]
    assert cal["threshold"] == 1.5 and cal["fit_episodes"] == [0, 2]
    assert cal["fit"]["precision"] == 1.0 and cal["fit"]["recall"] == 1.0
    # held out: episode 2 predicts steps 1 and 2, both true; episode 3 predicts its step 0, false
    assert cal["held_out"] == {"episodes": [2, 4], "precision": 2 / 3, "recall": 1.0, "positives": 2, "steps": 6}
    assert [p["episodes"] for p in cal["parts"]] == [[0, 2], [2, 3], [3, 4]]
    assert cal["parts"][2]["precision"] == 0.0 and cal["parts"][2]["recall"] is None
    # the held-out half does not move the fitted threshold
    other = ROWS[:2] + [row([0.0] * 4, "0000", True), row([0.0] * 3, "000", False)]
    assert predictor_report(other, GAMMA, 1.0, ks=(2,))["K"]["2"]["calibrated"]["threshold"] == 1.5
    # the step threshold's scores are episode_counts' counts, summed
    step = k2["step"]
    assert step["threshold"] == pytest.approx(value_threshold(GAMMA, 2))
    counts = {}
    for e in (x["predictor"] for x in ROWS):
        episode_counts(e["q"], [c == "1" for c in e["f_demo"]], e["fell"], GAMMA, 0, ks=(2,), into=counts)
    assert step["all"] == {"episodes": [0, 4], **precision_recall(counts["2"])}
    assert step["all"]["steps"] == r["agent_steps"] == 14
    assert np.sum(step["bins"], axis=0).tolist() == np.sum(counts["2"], axis=0).tolist()
    # r_step scales the value threshold: Q / 2 against the r = 1 threshold
    half = [row(np.asarray(x["predictor"]["q"]) * 2, x["predictor"]["f_demo"], x["predictor"]["fell"]) for x in ROWS]
    assert predictor_report(half, GAMMA, 2.0, ks=(2,))["K"]["2"]["step"]["all"] == step["all"]
    assert predictor_report([{"episode": 0}], GAMMA, 1.0) is None


@pytest.fixture(scope="module")
def scored_run(tmp_path_factory):
    path = tmp_path_factory.mktemp("nav") / "run"
    return run_online("reil", ["oa"], 2, seed=0, settings=TINY, run_dir=path), path


def test_each_episode_is_scored_with_the_parameters_it_was_driven_with(scored_run):
    run, _ = scored_run
    learner = run.learner
    before = init_fn(learner)(learner_key(0))  # episode 0 was driven by the initial learner
    data = jax.tree.map(lambda a: a[:1], run.memory.data)  # its stored [demo, episode] sequence
    d, n = int(data.demo_len[0]), int(data.ep_len[0])
    inp = model_inputs(data, learner.prev_action)
    pred = run.episodes[0]["predictor"]
    assert len(pred["q"]) == n == run.episodes[0]["episode_length"]
    assert pred["f_demo"] == "".join(str(int(x)) for x in np.asarray(data.f_demo[0, d:d + n]))
    np.testing.assert_allclose(pred["q"], np.asarray(learner.value(before, inp))[0, d:d + n], rtol=1e-4, atol=1e-5)
    after = np.asarray(learner.value(run.state, inp))[0, d:d + n]
    assert not np.allclose(pred["q"], after, rtol=1e-4, atol=1e-5)  # not the trained learner's
    f = [c == "1" for c in pred["f_demo"]]
    want = episode_counts(np.asarray(pred["q"]), f, pred["fell"], GAMMA, 0)
    assert pred["counts"] == {k: v[0] for k, v in want.items()}


def test_the_run_summary_and_the_experiments_script_report_it_and_the_setting_turns_it_off(scored_run, capsys):
    run, path = scored_run
    summary = json.loads((path / "summary.json").read_text())
    steps = sum(sum(r["predictor"]["counts"]["5"]) for r in run.episodes)
    assert summary["predictor"]["K"]["5"]["step"]["all"]["steps"] == steps == summary["predictor"]["agent_steps"]
    script_path = Path(__file__).parents[1] / "experiments" / "nav_predictor.py"
    spec = importlib.util.spec_from_file_location("nav_predictor", script_path)
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    script.main([str(path)])
    out = json.loads(capsys.readouterr().out)
    assert out["episodes"] == 2 and set(out["K"]) == {"5", "10", "20"}
    assert len(out["K"]["10"]["step"]["parts"]) == 3 and "bins" not in out["K"]["10"]["step"]
    assert out["K"]["10"]["step"]["all"] == summary["predictor"]["K"]["10"]["step"]["all"]
    off = run_online("reil", ["oa"], 1, seed=0, settings=dataclasses.replace(TINY, predictor=False), train=False)
    assert "predictor" not in off.episodes[0] and off.summary()["predictor"] is None
