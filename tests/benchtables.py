"""Helpers of the tests that run tiny `reil bench cartpole` tables in process (test_ray.py,
test_bench_resume.py): each names its own table (`TABLE`, a command line without `--out`)."""
import argparse
import json

from reil.bench import cartpole as bench
from reil.bench import report


def table_args(table: list, out, *extra):
    """The parsed arguments of `reil bench cartpole TABLE --out OUT EXTRA...`."""
    p = argparse.ArgumentParser()
    bench.add_arguments(p)
    return p.parse_args([*table, "--out", str(out), *extra])


def table_runs(out) -> list:
    """The runs of `OUT/results.json` without their wall times (which no two runs share)."""
    return [{k: v for k, v in r.items() if k != "wall_time_s"}
            for r in json.loads((out / report.RESULTS_FILE).read_text())["runs"]]
