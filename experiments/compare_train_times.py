#!/usr/bin/env python3
"""Training time of two kept online nav runs, episode by episode: for example the same protocol
with `--length-buckets 1` and `--length-buckets 8`, run side by side on the two cores so that
both see the same machine load. Reads each run directory's `metrics.jsonl` (`row.train_wall_s`:
the between-episode updates, compiles included) and prints one JSON object: totals over the
episodes both runs have finished, and per block of `--block` episodes.

    python experiments/compare_train_times.py /work/nav-runs/th-reil/runs/reil-s0 \\
        /work/nav-runs/th-reil-lb8/runs/reil-s0

A run still in progress is compared over the episodes it has finished.
"""
import argparse
import json
from pathlib import Path

from reil.data.rundir import RunDir, RunDirError


def rows(run_dir: Path) -> list[dict]:
    try:
        return [m["row"] for m in RunDir.open(run_dir).read_metrics()]
    except (RunDirError, KeyError) as e:
        raise SystemExit(f"{run_dir}: not a run directory kept by reil bench nav ({e})") from None


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("a", type=Path)
    p.add_argument("b", type=Path)
    p.add_argument("--block", type=int, default=10, help="episodes per block in the breakdown")
    args = p.parse_args()
    a, b = rows(args.a), rows(args.b)
    n = min(len(a), len(b))
    if n == 0:
        raise SystemExit("no episode finished in both runs")

    def settings(d):
        return RunDir.open(d).run["nav"]["settings"]

    def total(rs, lo, hi):  # only episodes both runs finished: never past n
        return round(sum(r["train_wall_s"] for r in rs[lo:min(hi, n)]), 1)
    blocks = [{"episodes": [lo, min(lo + args.block, n) - 1], "a_train_s": total(a, lo, lo + args.block),
               "b_train_s": total(b, lo, lo + args.block)} for lo in range(0, n, args.block)]
    print(json.dumps({"a": str(args.a), "b": str(args.b), "a_settings": settings(args.a),
                      "b_settings": settings(args.b), "episodes_compared": n,
                      "a_train_s": total(a, 0, n), "b_train_s": total(b, 0, n),
                      "b_over_a": round(total(b, 0, n) / max(total(a, 0, n), 1e-9), 3), "blocks": blocks}))


if __name__ == "__main__":
    main()
