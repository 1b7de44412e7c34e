"""Short fixed-seed learning checks with the paper's settings (50 updates per step).

ReIL and HG-DAgger must cut the supervisor's effort within a few thousand environment steps:
the intervention rate (supervised steps per environment step) of the last 1000 steps of a
5000-step run must be well below that of the first 1000. (5000, not 3000: with the expert shipped
since 2026-12-15, ReIL seed 0's steps 2000-3000 are its first long episodes, still corrected at
the edge of D_good, 0.137 against 0.154; by step 5000 it balances uncorrected. The authors' runs
took about 8,400 steps to success.)
"""
import numpy as np
import pytest

from reil.interaction.train import new_run, train

BUDGET = 5000


def intervention_rates(rows, window=1000):
    """Mean intervention rate over the first and the last `window` steps (each step carries its
    episode's rate: metrics rows are per episode)."""
    per_step = np.concatenate([np.full(r["length"], r["supervised_steps"] / r["length"]) for r in rows])
    return per_step[:window].mean(), per_step[-window:].mean()


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["reil", "hg-dagger"])
def test_supervised_steps_per_episode_fall_within_5000_steps(tmp_path, algo):
    rd = new_run("cartpole", algo, 0, tmp_path / algo, budget=BUDGET)
    s = train(rd, progress=False)
    rows = rd.read_metrics()
    first, last = intervention_rates(rows)
    assert s["env_steps"] == BUDGET or s["success"]
    assert last < 0.6 * first, f"{algo}: intervention rate {first:.3f} -> {last:.3f}"
    # episodes get longer as the agent needs fewer corrections
    lengths = [r["length"] for r in rows]
    assert np.mean(lengths[-3:]) > 3 * np.mean(lengths[:3])
