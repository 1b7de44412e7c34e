"""Choose reil-ask's defaults (`ask_within`, `ask_steps`, `ask_cut`) on seeds that are not the
table's (100-104; the table uses 0-19), against ReIL on the same seeds.

Each setting runs its seeds side by side on the CartPole engine (`reil.bench.cartpole.run_algo`)
to success or `--budget`; per run: supervised steps, environment steps, forced take-overs (the
agent's mistakes), asked take-overs, falls. Results go to `--out` (JSON) after every setting, and
a rerun skips the settings already there, so the study resumes where it stopped.

    python experiments/ask_defaults.py --out docs/results/cartpole-ask/defaults.json
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from reil.bench.cartpole import run_algo

SEEDS = [100, 101, 102, 103, 104]
# (name, algo, overrides): the paper's ReIL, then reil-ask over its three fields
SETTINGS = [
    ("reil", "reil", {}),
    # an asked take-over costs `ask_steps` supervised steps; a forced one about 7 (seeds 100/101)
    ("ask10-steps3-nocut", "reil-ask", dict(ask_within=10, ask_steps=3, ask_cut=False)),
    ("ask10-steps1-nocut", "reil-ask", dict(ask_within=10, ask_steps=1, ask_cut=False)),
    # the rule: the cut stays at every take-over, asked ones included
    ("ask10-steps3-cut", "reil-ask", dict(ask_within=10, ask_steps=3, ask_cut=True)),
    ("ask20-steps1-nocut", "reil-ask", dict(ask_within=20, ask_steps=1, ask_cut=False)),
    ("ask5-steps1-nocut", "reil-ask", dict(ask_within=5, ask_steps=1, ask_cut=False)),
    ("ask10-steps1-cut", "reil-ask", dict(ask_within=10, ask_steps=1, ask_cut=True)),
    ("ask10-steps10-nocut", "reil-ask", dict(ask_within=10, ask_steps=10, ask_cut=False)),
]
KEYS = ("success", "supervised_steps", "env_steps", "forced_takeovers", "asked_takeovers", "falls")


def summary(runs: list[dict]) -> dict:
    out = {"succeeded": sum(r["success"] for r in runs), "n": len(runs)}
    for k in KEYS[1:]:
        v = np.asarray([r[k] for r in runs], float)
        out[k] = {"mean": round(float(v.mean()), 1), "std": round(float(v.std(ddof=1)), 1)}
    return out


def markdown(done: dict) -> str:
    """The study as a table: mean (std) over the seeds of each setting."""
    rows = ["| setting | ask_within / ask_steps / ask_cut | success | supervised steps | forced take-overs "
            "| asked take-overs | falls | env steps |", "|---|---|---|---|---|---|---|---|"]
    for name, v in done["settings"].items():
        o, s = v["overrides"], v["summary"]
        fields = f"{o['ask_within']} / {o['ask_steps']} / {o['ask_cut']}" if o else "- (ReIL)"
        cells = " | ".join(f"{s[k]['mean']:g} ({s[k]['std']:g})"
                           for k in ("supervised_steps", "forced_takeovers", "asked_takeovers", "falls"))
        rows.append(f"| {name} | {fields} | {s['succeeded']}/{s['n']} | {cells} "
                    f"| {s['env_steps']['mean']:g} ({s['env_steps']['std']:g}) |")
    return "\n".join(rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--budget", type=int, default=15_000)
    ap.add_argument("--only", default="", help="comma-separated setting names (default: all)")
    ap.add_argument("--markdown", action="store_true", help="print the table of the settings in --out and stop")
    args = ap.parse_args()
    if args.markdown:
        return print(markdown(json.loads(args.out.read_text())))
    done = json.loads(args.out.read_text()) if args.out.exists() else {"seeds": SEEDS, "budget": args.budget,
                                                                       "settings": {}}
    if done["seeds"] != SEEDS or done["budget"] != args.budget:
        raise SystemExit(f"{args.out} holds another study (seeds {done['seeds']}, budget {done['budget']})")
    only = set(filter(None, args.only.split(",")))
    for name, algo, overrides in SETTINGS:
        if name in done["settings"] or (only and name not in only):
            continue
        t0 = time.perf_counter()
        res = run_algo(algo, SEEDS, args.budget, overrides=overrides)
        runs = [{k: r[k] for k in KEYS} | {"seed": r["seed"]} for r in res["runs"]]
        done["settings"][name] = {"algo": algo, "overrides": overrides, "summary": summary(runs), "runs": runs,
                                  "wall_s": round(time.perf_counter() - t0, 1)}
        args.out.parent.mkdir(parents=True, exist_ok=True)
        tmp = args.out.with_suffix(".tmp")
        tmp.write_text(json.dumps(done, indent=1) + "\n")
        tmp.replace(args.out)
        print(name, json.dumps(done["settings"][name]["summary"]), f"{done['settings'][name]['wall_s']} s", flush=True)


if __name__ == "__main__":
    main()
