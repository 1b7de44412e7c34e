#!/usr/bin/env python3
"""Compare a `reil bench cartpole` results folder with the authors' own per-run CartPole logs.

The authors' repository (github.com/ruke1ire/iil-cartpole, d687a53) keeps one pickle per run in
`data/logs/<folder>/<run>.p`: a list with one tuple per training round, `(avg_len, avg_sup,
avg_agn, steps, supervised_steps)`, the last two cumulative; a run succeeded when its last
round's `avg_agn` (mean agent steps per segment) reached 2900 (`train_agent_*.py`: `if avg_agn
>= 2900`). Which folder is which algorithm (the paper's table reads back from these exactly for
ReIL, IARL and Only RL):

    slrl_training_noisy  ReIL              sl_training_noisy  HG-DAgger
    iarl_training_noisy  IARL              rl_training_noisy  ReIL (Only RL)

Only the pickles' plain tuples of numbers are read (a restricted unpickler), nothing is executed.

    git clone https://github.com/ruke1ire/iil-cartpole && git -C iil-cartpole checkout d687a53
    python experiments/authors_logs.py iil-cartpole/data/logs docs/results/cartpole/authors-profile

Prints JSON: per algorithm, the authors' runs (success count, supervised steps of successful runs:
mean, std ddof=1), ours from the results folder, and Welch's t-test ours against theirs and
against the paper's table row (`reil.bench.report.PAPER`).
"""
from __future__ import annotations

import json
import pickle
import sys
from pathlib import Path

import numpy as np

from reil.bench import report
from reil.metrics.stats import welch_t_test

FOLDERS = {"reil": "slrl_training_noisy", "hg-dagger": "sl_training_noisy", "iarl": "iarl_training_noisy",
           "reil-only-rl": "rl_training_noisy"}
SUCCESS_AGN = 2900


class _Plain(pickle.Unpickler):
    def find_class(self, module, name):  # lists, tuples and floats need no class at all
        raise pickle.UnpicklingError(f"{module}.{name}: not a log of plain numbers")


def authors_runs(logs: Path, folder: str) -> list[dict]:
    """One dict per run file in `logs/folder`: success and cumulative supervised steps."""
    out = []
    for f in sorted((logs / folder).glob("*.p"), key=lambda p: int(p.stem)):
        rounds = _Plain(f.open("rb")).load()
        last = rounds[-1]
        out.append({"run": int(f.stem), "success": bool(last[2] >= SUCCESS_AGN), "supervised_steps": int(last[4]),
                    "env_steps": int(last[3])})
    return out


def _stats(runs: list[dict]) -> dict:
    sup = np.asarray([r["supervised_steps"] for r in runs if r["success"]], float)
    return {"success": int(sup.size), "n": len(runs), "supervised_mean": round(float(sup.mean()), 2) if sup.size else None,
            "supervised_std": round(float(sup.std(ddof=1)), 3) if sup.size > 1 else None}


def _vs_paper(ours: list[int], algo: str) -> dict:
    """Welch's test against the paper's table row (mean, std, successes: `report.PAPER`)."""
    from scipy.stats import ttest_ind_from_stats

    m, sd, n, _ = report.PAPER[algo]
    if len(ours) < 2:
        return {"t": None, "p": None}
    t = ttest_ind_from_stats(np.mean(ours), np.std(ours, ddof=1), len(ours), m, sd, n, equal_var=False)
    return {"t": float(t.statistic), "p": float(t.pvalue)}


def compare(logs: Path, results: Path) -> dict:
    res = report.read_results(results)
    if res is None:
        raise SystemExit(f"{results}: no {report.RESULTS_FILE}")
    out = {}
    for algo, folder in FOLDERS.items():
        ours = [r for r in res["runs"] if r["algo"] == algo]
        if not ours or not (logs / folder).is_dir():
            continue
        theirs = authors_runs(logs, folder)
        sup = lambda rs: [r["supervised_steps"] for r in rs if r["success"]]  # noqa: E731
        out[algo] = {"authors_folder": folder, "authors": _stats(theirs), "ours": _stats(ours),
                     "welch_ours_vs_authors": welch_t_test(sup(ours), sup(theirs)),
                     "welch_ours_vs_paper": _vs_paper(sup(ours), algo)}
    return out


if __name__ == "__main__":
    if len(sys.argv) != 3:
        raise SystemExit(__doc__.split("\n\n")[-2].strip())
    print(json.dumps(compare(Path(sys.argv[1]), Path(sys.argv[2])), indent=1))
