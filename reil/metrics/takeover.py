"""How well the critic predicts take-overs (`reil.algorithms.takeover`), scored on recorded
episodes: the truth is what happened next in the same episode.

At an agent step `t` the agent's drive ends at the first later step `u` the supervisor drives (a
take-over), or after the episode's last step if the episode ended by a fall (the bootstrap is cut
at both, so both are what `Q` counts down to); a drive that outlives its episode (time limit,
budget, success) ends at no event. "A take-over within K steps" is true where `u - t <= K`, i.e.
the agent drives at most K steps, this one included (at the step before a take-over `u - t = 1`,
where the critic's target is `r_int` alone and the predictor reads `k = 1`).
"""
from __future__ import annotations

import numpy as np

from reil.algorithms.takeover import takeover_near

KS = (5, 10, 20)  # the horizons the precision and recall are reported for (issue #28)
BIN_STEPS = 1000  # environment steps per bin of the run ("as the learner trains")


def steps_to_event(f_demo, fell: bool) -> np.ndarray:
    """Per step of one episode: steps the current drive lasts from here (this step included)
    until a take-over or a fall; `inf` where it ends at no event. Supervisor steps get `nan`."""
    f = np.asarray(f_demo, np.int64)
    n = f.size
    out = np.full(n, np.nan)
    nxt = float(n) if fell else np.inf  # the index at which the drive ends, scanning backwards
    for t in range(n - 1, -1, -1):
        if f[t]:
            nxt = float(t)
        else:
            out[t] = nxt - t
    return out


def episode_counts(values, f_demo, fell: bool, gamma: float, first_step: int, ks=KS, bin_steps: int = BIN_STEPS,
                   into: dict | None = None, r_step: float = 1.0) -> dict:
    """Add one episode's confusion counts to `into` (`{str(K): [[tp, fp, fn, tn], ...]}`, one
    row per `bin_steps` environment steps of the run, the episode's first step being the run's
    step `first_step`) and return it. Only agent steps count: the supervisor's are not predicted."""
    into = {} if into is None else into
    v = np.asarray(values, np.float64)
    k_true = steps_to_event(f_demo, fell)
    agent = ~np.isnan(k_true)
    bins = (first_step + np.arange(v.size)) // bin_steps
    for k in ks:
        rows = into.setdefault(str(k), [])
        truth, pred = k_true <= k, takeover_near(v, gamma, k, r_step)
        for b in np.unique(bins[agent]):
            m = agent & (bins == b)
            while len(rows) <= b:
                rows.append([0, 0, 0, 0])
            t, p = truth[m], pred[m]
            for i, c in enumerate((p & t, p & ~t, ~p & t, ~p & ~t)):
                rows[b][i] += int(c.sum())
    return into


def precision_recall(counts) -> dict:
    """`{precision, recall, positives, steps}` of summed `[tp, fp, fn, tn]` rows (None where undefined)."""
    tp, fp, fn, tn = (int(x) for x in np.sum(np.asarray(counts, np.int64).reshape(-1, 4), axis=0))
    return {"precision": tp / (tp + fp) if tp + fp else None, "recall": tp / (tp + fn) if tp + fn else None,
            "positives": tp + fn, "steps": tp + fp + fn + tn}
