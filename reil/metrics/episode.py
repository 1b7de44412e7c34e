"""Per-episode intervention metrics shared by every environment (CartPole success, segments)."""
from __future__ import annotations

import numpy as np


def agent_segment_lengths(f_demo) -> list[int]:
    """Lengths of the maximal runs of agent-controlled steps (`f_demo == 0`), in order."""
    out, run = [], 0
    for f in np.asarray(f_demo).astype(int).tolist():
        if f == 0:
            run += 1
        elif run:
            out.append(run)
            run = 0
    if run:
        out.append(run)
    return out


def cartpole_success(f_demo, success_len: int, rule: str = "consecutive") -> bool:
    """Whether an episode (its `f_demo` per step) is a success.

    'consecutive' (SPEC 3): `success_len` consecutive agent-controlled steps. 'mean_segment' (the
    authors' code, `ReILConfig.success_rule`): agent steps per segment, `agent steps / (take-overs
    + 1)`, at least `mean_segment_threshold(success_len)`."""
    f = np.asarray(f_demo).astype(int)
    if rule == "mean_segment":
        takeovers = int(np.sum((f[:-1] == 0) & (f[1:] == 1)))
        return int(np.sum(f == 0)) >= mean_segment_threshold(success_len) * (takeovers + 1)
    if rule != "consecutive":
        raise ValueError(f"unknown success rule {rule!r} (expected 'consecutive' or 'mean_segment')")
    return max(agent_segment_lengths(f), default=0) >= success_len


def mean_segment_threshold(success_len: int) -> int:
    """The 'mean_segment' bar: the authors' `avg_agn >= 2900` of 3000-step episodes
    (iil-cartpole train_agent_SLRL.py:75), 29/30 of `success_len`."""
    return success_len - success_len // 30
