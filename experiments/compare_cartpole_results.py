#!/usr/bin/env python3
"""Compare two `reil bench cartpole` results folders algorithm by algorithm - e.g. the table
and a diagnostic made with another supervisor rule or expert, which do not merge into one table.

    python experiments/compare_cartpole_results.py docs/results/cartpole docs/results/cartpole/archive/reil-expert-s2

Prints JSON: for every algorithm in both (on the seeds both ran), success counts, supervised
steps mean (std) and median over successful runs, mean episodes, Welch's t-test B against A, and
`identical_runs`: the seeds whose runs are the same episode for episode (a rerun's check).
"""
import json
import sys
from pathlib import Path

import numpy as np

from reil.bench import report
from reil.bench.cartpole import setting_default
from reil.metrics.stats import welch_t_test


RECORD = ("success", "supervised_steps", "env_steps", "episodes", "episode_lengths", "episode_supervised_steps")


def _record(res: dict, algo: str, seed: int) -> list:
    """What a run did, episode by episode (its wall time aside)."""
    run = next(r for r in res["runs"] if r["algo"] == algo and r["seed"] == seed)
    return [run.get(k) for k in RECORD]


def main(argv: list[str]) -> int:
    if len(argv) != 3:
        print(__doc__.strip(), file=sys.stderr)
        return 2
    a, b = (report.read_results(Path(d)) for d in argv[1:])
    if a is None or b is None:
        print(f"compare_cartpole_results: no {report.RESULTS_FILE} in {argv[1] if a is None else argv[2]}", file=sys.stderr)
        return 2
    out = {}
    for algo in dict.fromkeys(r["algo"] for r in b["runs"]):
        seeds = {r["seed"] for r in a["runs"] if r["algo"] == algo} & {r["seed"] for r in b["runs"] if r["algo"] == algo}
        if not seeds:
            continue
        sides = {}
        for name, res in (("a", a), ("b", b)):
            runs = [r for r in res["runs"] if r["algo"] == algo and r["seed"] in seeds]
            sides[name] = [r for r in runs if r["success"]]
            s = report.summary(runs)[algo]
            out.setdefault(algo, {"seeds": sorted(seeds)})[name] = {
                "dir": argv[1 if name == "a" else 2], "success": s["success"], "n": s["n"],
                "supervised_mean": s["supervised_mean"], "supervised_std": s["supervised_std"],
                # a few long runs can hold up the mean (the median says what a typical run needed)
                "supervised_median": (float(np.median([r["supervised_steps"] for r in sides[name]]))
                                      if sides[name] else None),
                "episodes_mean": s["episodes_mean"],
                # files from before a setting was recorded were made with its default
                **{k: res["meta"].get(k) or setting_default(k) for k in ("supervisor", "expert")}}
        same = [sd for sd in sorted(seeds) if _record(a, algo, sd) == _record(b, algo, sd)]
        out[algo]["identical_runs"] = {"n": len(same), "of": len(seeds), "seeds": same}
        out[algo]["welch_b_vs_a"] = welch_t_test([r["supervised_steps"] for r in sides["b"]],
                                                 [r["supervised_steps"] for r in sides["a"]])
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
