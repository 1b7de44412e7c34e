"""Does a seed's run inside the 20-seed CartPole table differ from its one-seed run?

`reil train cartpole --seed S` is `reil bench cartpole --seeds 1 --first-seed S` exactly; the
table `vmap`s 20 seeds, and XLA may compile a batch of 20 into kernels that round some float32
results otherwise than a batch of one, so a run can take another course. This runs each seed of
ALGO alone (resumable: one results file per seed under --out) and compares it with the table's
row of the same seed: how many runs are identical, and by how much the others differ.

    python experiments/batch_size_effect.py --table docs/results/cartpole/results.json --algo reil \
        --seeds 0-19 --out runs/batch-size-effect
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--table", default="docs/results/cartpole/results.json")
    p.add_argument("--algo", default="reil")
    p.add_argument("--seeds", default="0-19", help="A-B or a comma list")
    p.add_argument("--out", default="runs/batch-size-effect")
    p.add_argument("--compare-only", action="store_true", help="only compare the seeds already run")
    a = p.parse_args()
    seeds = (list(range(int(a.seeds.split("-")[0]), int(a.seeds.split("-")[1]) + 1)) if "-" in a.seeds
             else [int(s) for s in a.seeds.split(",")])
    table = json.loads(Path(a.table).read_text())
    meta = table["meta"]
    rows = {r["seed"]: r for r in table["runs"] if r["algo"] == a.algo}
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    for s in seeds:
        f = out / f"{a.algo}-s{s}.json"
        if f.exists() or a.compare_only:
            continue
        from reil.bench.cartpole import run_algo

        res = run_algo(a.algo, [s], int(meta["budget"]), chunk=int(meta["chunk"]),
                       overrides=meta.get("overrides") or {}, seed_group=int(meta.get("seed_group", 0)))
        f.write_text(json.dumps(res["runs"][0]))
        print(f"seed {s}: {res['runs'][0]['supervised_steps']} supervised (table: {rows[s]['supervised_steps']})",
              flush=True)
    single = {s: json.loads((out / f"{a.algo}-s{s}.json").read_text()) for s in seeds
              if (out / f"{a.algo}-s{s}.json").exists()}
    keys = ("success", "supervised_steps", "env_steps", "episodes")
    same = [s for s in single if all(single[s][k] == rows[s][k] for k in keys)]
    d = np.array([single[s]["supervised_steps"] - rows[s]["supervised_steps"] for s in single])
    first_diff = {s: next((i for i, (x, y) in enumerate(zip(single[s]["episode_lengths"], rows[s]["episode_lengths"]))
                           if x != y), None) for s in single if s not in same}
    print(json.dumps({"algo": a.algo, "seeds_compared": len(single), "identical": len(same),
                      "identical_seeds": same, "supervised_diff": d.tolist(),
                      "mean_abs_supervised_diff": float(np.abs(d).mean()) if len(d) else None,
                      "single_mean": float(np.mean([single[s]["supervised_steps"] for s in single])) if single else None,
                      "table_mean": float(np.mean([rows[s]["supervised_steps"] for s in single])) if single else None,
                      "first_differing_episode": first_diff}, indent=1))


if __name__ == "__main__":
    main()
