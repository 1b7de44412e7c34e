"""Figures of the benchmark tables, made to be looked at rather than read.

- `cartpole_figure`: `reil bench cartpole`'s `supervised_vs_performance.png`. Left, episode
  length against cumulative supervised steps (median over seeds, interquartile band, a marker
  where each run succeeds, the paper's mean supervised steps as a dashed line); right, every
  run's supervised steps to success beside our IQM with its bootstrap interval and the paper's
  mean and std.
- `nav_figure`: a navigation table's `episodes.png`. Per algorithm, supervised steps and
  episode length of every episode (success marked) beside the paper's values; an offline table
  shows its evaluation episodes, not the online episodes they were trained on.

Both are also a command, for files already written:

    python -m reil.bench.figures cartpole docs/results/cartpole
    python -m reil.bench.figures nav docs/results/nav/th-online-100 docs/results/nav/oa-offline-100
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

from reil.bench import report
from reil.bench.nav import nav_figure
from reil.bench.report import NAV_FIGURE_FILE, cartpole_figure

def nav_figure_for(dir_: Path) -> Path:
    """`nav_figure` of the `results.json` in `dir_`, written beside it."""
    dir_ = Path(dir_)
    return nav_figure(json.loads((dir_ / report.RESULTS_FILE).read_text()), dir_ / NAV_FIGURE_FILE)


def cartpole_figure_for(dir_: Path) -> Path:
    """`cartpole_figure` of the `results.json` in `dir_`, written beside it (only the PNG: the
    table and summary stay as they are)."""
    dir_ = Path(dir_)
    res = json.loads((dir_ / report.RESULTS_FILE).read_text())
    cartpole_figure(dir_ / report.FIGURE_FILE, res["runs"])
    return dir_ / report.FIGURE_FILE


def main(argv: list[str] | None = None) -> int:
    import argparse

    p = argparse.ArgumentParser(prog="python -m reil.bench.figures", description=__doc__.split("\n\n")[0])
    p.add_argument("kind", choices=("cartpole", "nav"))
    p.add_argument("dirs", nargs="+", metavar="DIR", help="directories holding a results.json")
    args = p.parse_args(argv)
    make = cartpole_figure_for if args.kind == "cartpole" else nav_figure_for
    for d in args.dirs:
        print(make(Path(d)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
