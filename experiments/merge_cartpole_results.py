#!/usr/bin/env python3
"""Merge several `reil bench cartpole --out DIR` folders (e.g. one per algorithm, run one after
the other) into one results.json / table.md / figure, as if they had been one invocation.

    python experiments/merge_cartpole_results.py OUT DIR1 DIR2 ...
"""
import json
import sys
from pathlib import Path

from reil.bench import report
from reil.bench.cartpole import setting_default
from reil.supervisors.cartpole import expert_key


def _asked_algos(meta: dict) -> list[str]:
    """The algorithms a part's command line asked for (`--algos`), else those it finished."""
    argv = meta.get("argv") or []
    if "--algos" in argv[:-1]:
        return [a for a in argv[argv.index("--algos") + 1].split(",") if a]
    return list(meta["algos"])


def main(argv: list[str]) -> int:
    if len(argv) < 3:
        print(__doc__.strip(), file=sys.stderr)
        return 2
    out, dirs = Path(argv[1]), [Path(d) for d in argv[2:]]
    runs, parts = [], []
    for d in dirs:
        r = json.loads((d / report.RESULTS_FILE).read_text())
        runs += r["runs"]
        parts.append(r["meta"])
    # one table, one protocol: parts made with another supervisor rule or expert do not mix
    for key, of in (("supervisor", lambda m: m or setting_default("supervisor")), ("expert", expert_key)):
        kinds = {json.dumps(of(p.get(key)), sort_keys=True) for p in parts}
        if len(kinds) > 1:
            print(f"merge_cartpole_results: the parts differ in {key} ({', '.join(sorted(kinds))}); not merged",
                  file=sys.stderr)
            return 2
    meta = {**parts[0], "command": " && ".join(p["command"] for p in parts),
            "algos": [a for p in parts for a in p["algos"]],
            # the parts' times added up: how they overlapped (by hand, on other cores) is not recorded
            "wall_time_s": round(sum(p["wall_time_s"] for p in parts), 3),
            "core_time_s": round(sum(p.get("core_time_s", p["wall_time_s"]) for p in parts), 3),
            # each part's seeds and budget go with its algorithms (parts may differ in seeds)
            "per_algo": {k: {"seeds": p["seeds"], "budget": p["budget"], "command": p["command"], **v}
                         for p in parts for k, v in p["per_algo"].items()},
            "seeds_per_algo": {a: len(p["seeds"]) for p in parts for a in p["algos"]},
            "merged_from": [str(d) for d in dirs]}
    meta.pop("jobs", None)  # the parts' own; the merged table was not one invocation
    # complete: every algorithm a part's command asked for has a run for each seed (a part stopped
    # before an algorithm that another part ran does not make the table incomplete)
    asked = {a for p in parts for a in _asked_algos(p)}
    meta["complete"] = all(sum(r["algo"] == a for r in runs) == meta["seeds_per_algo"].get(a, -1) for a in asked)
    out.mkdir(parents=True, exist_ok=True)
    for p in report.write_all(out, runs, meta):
        print(p)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
