"""The navigation metrics of SPEC 4 / the paper's Table "Mobile Robot Navigation Results":
the one home of these formulas.

Per episode (arrays over its T steps, t = 0..T-1):

- episode length `T`;
- average absolute angular acceleration `1/T sum_t |omega_t - omega_{t-1}|` over the executed
  commands (agent's or supervisor's, whichever drove). Convention at t = 0: `omega_{-1} = 0`,
  the robot starts at rest, so a hard first turn counts like any other change. (Per agent step,
  in rad/s per step, as in the paper; divide by 0.5 s for rad/s^2.)
- supervised steps: the number of steps with `f_demo = 1`;
- action error `sqrt(1/N sum ||(pi(s_t) - pi_s(s_t)) / (2 a_max)||^2)`, `a_max = (0.1, 0.4)`,
  over the N agent-driven steps (`f_demo = 0`) that carry a supervisor label; NaN when N = 0.
  Dividing by `2 a_max`, the width of the action box, puts both components on [0, 1].

Aggregation: `summarize` gives mean and sample std (ddof=1; NaN for a single value, NaN values
skipped) of each per-episode metric over a run's episodes; `summarize_runs` does the same over
the runs' per-run means. The t-test between two methods lives in `reil.metrics.stats`.
"""
from __future__ import annotations

from typing import Iterable, Mapping, Sequence

import numpy as np

A_MAX = np.array([0.1, 0.4])
METRICS = ("episode_length", "angular_acceleration", "supervised_steps", "action_error")


def angular_acceleration(omega: Sequence[float], omega_before: float = 0.0) -> float:
    """`1/T sum_t |omega_t - omega_{t-1}|` with `omega_{-1} = omega_before` (0: at rest)."""
    w = np.asarray(omega, dtype=np.float64).reshape(-1)
    if w.size == 0:
        return float("nan")
    return float(np.mean(np.abs(np.diff(w, prepend=omega_before))))


def supervised_steps(f_demo: Sequence[float]) -> int:
    return int(np.sum(np.asarray(f_demo) > 0.5))


def action_error(agent_actions: np.ndarray, labels: np.ndarray, f_demo: Sequence[float] | None = None,
                 a_max: np.ndarray = A_MAX) -> float:
    """RMS of the label error scaled by `2 a_max`, over agent steps with a label. Rows of
    `labels` that are NaN (no label given) and rows with `f_demo = 1` are left out."""
    a = np.asarray(agent_actions, dtype=np.float64).reshape(-1, 2)
    lab = np.asarray(labels, dtype=np.float64).reshape(-1, 2)
    if a.shape != lab.shape:
        raise ValueError(f"agent actions {a.shape} and labels {lab.shape} differ in shape")
    keep = ~np.isnan(lab).any(axis=1)
    if f_demo is not None:
        keep &= np.asarray(f_demo).reshape(-1) < 0.5
    if not keep.any():
        return float("nan")
    err = (a[keep] - lab[keep]) / (2.0 * np.asarray(a_max, dtype=np.float64))
    return float(np.sqrt(np.mean(np.sum(err * err, axis=1))))


def episode_metrics(actions: np.ndarray, f_demo: Sequence[float], agent_actions: np.ndarray | None = None,
                    labels: np.ndarray | None = None) -> dict[str, float]:
    """All four metrics of one episode. `actions`: executed (v, omega), shape (T, 2);
    `agent_actions`: the agent's own proposals (T, 2); `labels`: supervisor labels (T, 2), NaN
    rows where none was given."""
    acts = np.asarray(actions, dtype=np.float64).reshape(-1, 2)
    out = {
        "episode_length": float(len(acts)),
        "angular_acceleration": angular_acceleration(acts[:, 1]),
        "supervised_steps": float(supervised_steps(f_demo)),
        "action_error": float("nan"),
    }
    if agent_actions is not None and labels is not None:
        out["action_error"] = action_error(agent_actions, labels, f_demo)
    return out


def _mean_std(values: Iterable[float]) -> tuple[float, float]:
    v = np.asarray([x for x in values if not np.isnan(x)], dtype=np.float64)
    if v.size == 0:
        return float("nan"), float("nan")
    return float(v.mean()), (float(v.std(ddof=1)) if v.size > 1 else float("nan"))


def summarize(episodes: Sequence[Mapping[str, float]]) -> dict[str, dict[str, float]]:
    """Per-run aggregate: {metric: {"mean", "std", "n"}} over the episodes' metric dicts."""
    out = {}
    for k in METRICS:
        # None: a NaN (e.g. no agent step to score) read back from results.json, where it is null
        vals = [float("nan") if e[k] is None else float(e[k]) for e in episodes if k in e]
        mean, std = _mean_std(vals)
        out[k] = {"mean": mean, "std": std, "n": int(sum(not np.isnan(x) for x in vals))}
    return out


def summarize_runs(runs: Sequence[Sequence[Mapping[str, float]]]) -> dict[str, dict[str, float]]:
    """Across runs: mean and std of the per-run means (each run weighted equally)."""
    per_run = [{k: v["mean"] for k, v in summarize(r).items()} for r in runs]
    return summarize(per_run)
