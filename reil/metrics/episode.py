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


def cartpole_success(f_demo, success_len: int) -> bool:
    """SPEC 3: `success_len` consecutive agent-controlled steps in one episode."""
    return max(agent_segment_lengths(f_demo), default=0) >= success_len
