#!/usr/bin/env python3
"""How well does the critic predict take-overs on a navigation run? Reads the `predictor` field
the online protocol writes into every episode's row (`NavSettings.predictor`: the per-step
`min_i Q_i(s, pi(s))` before the episode's updates, who drove, whether it failed) and prints
JSON: per K in (5, 10, 20), precision and recall in the run's first, middle and last third of
its episodes, for the step threshold `steps_to_takeover(Q, gamma, r_task_min) <= K` and for the
calibrated one (the Q that maximises F1 on the first half of the episodes; `held_out` is the
second half). A run stopped early is read as far as its rows go. Reads the directory only.

    python experiments/nav_predictor.py runs/nav-oa-reil-s0-...
    python experiments/nav_predictor.py RUN_DIR --bins --out docs/results/nav/predictor/report.json
"""
import argparse
import json
import sys
from pathlib import Path

from reil.data.rundir import RunDir
from reil.metrics.takeover import KS
from reil.protocols.nav import predictor_report


def report(run_dir, bins: bool = False) -> dict:
    """The run's `predictor_report` (without the per-1000-step counts unless `bins`), with where
    it came from."""
    rd = RunDir.open(Path(run_dir))
    if "nav" not in rd.run:
        raise SystemExit(f"{run_dir} is not a navigation run (no `nav` block in run.json)")
    rows = [m["row"] for m in rd.read_metrics() if "row" in m]
    c = rd.run["config"]
    r = predictor_report(rows, float(c["gamma"]), float(c["r_task_min"]), KS)
    if r is None:
        raise SystemExit(f"{run_dir}: none of its {len(rows)} episodes has a `predictor` field "
                         "(a run made with --set predictor=false, or before the predictor existed)")
    if not bins:
        for k in r["K"].values():
            k["step"].pop("bins")
    return {"run_dir": str(run_dir), "task": rd.run["task"], "algo": rd.run["algo"], "seed": rd.run["seed"],
            "rows": len(rows), **r}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", help="a navigation run directory (reil train nav-oa|nav-th, reil bench nav)")
    ap.add_argument("--bins", action="store_true", help="also the step threshold's [tp, fp, fn, tn] per 1000 env steps")
    ap.add_argument("--out", help="also write the JSON to this file")
    args = ap.parse_args(argv)
    text = json.dumps(report(args.run_dir, args.bins), indent=1)
    if args.out:
        Path(args.out).write_text(text + "\n")
    sys.stdout.write(text + "\n")


if __name__ == "__main__":
    main()
