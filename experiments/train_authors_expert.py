"""Train CartPole experts with the authors' recipe (a diagnostic of the supervisor, not SPEC 3's
`reil expert train`), vectorised over seeds by the benchmark's own runner.

The authors' `train_expert.py` (`ruke1ire/iil-cartpole`, read on 2026-12-18) trains its expert
with its IIL learner switched to plain RL (`only_rl=True`): the paper's CartPole settings (actor
lr 1e-6 with weight decay 1e-4, critic lr 1e-4, batch 24, tau 0.005), but one update per
environment step, the actor's loss `-Q` every second update, and their noise forms and copied
twin critics; from the standard reset only, with a 1e6-row memory. It kept the actor once ten
episodes in a row lasted 3000 steps (checkpoint `12700.pth`). Here: `reil-only-rl` with those
settings (`AUTHORS_CODE`'s four fields), nobody ever taking over (an infinite `D_good`), and
a run ends at its first 3000-step episode (the protocol's success); each run's actor at that
point is saved as an expert checkpoint and put through `reil expert check`'s measurements.

    python experiments/train_authors_expert.py --seeds 0,1,2,3 --budget 3000000 --out DIR
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import jax
import numpy as np

AUTHORS_EXPERT = dict(updates_per_step=1, alpha=1.0, buffer_capacity=1_000_000)  # over PAPER_HPARAMS["cartpole"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="0,1,2,3", help="comma-separated seeds, run side by side")
    ap.add_argument("--budget", type=int, default=3_000_000, help="environment steps per run at most")
    ap.add_argument("--chunk", type=int, default=5000)
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)

    import reil  # noqa: F401
    from reil.algorithms.config import AUTHORS_CODE
    from reil.bench.cartpole import run_algo
    from reil.models.mlp import Actor
    from reil.models.policy import actor_meta, save_policy
    from reil.supervisors.cartpole import DGood
    from reil.experts.train_expert import expert_report

    seeds = [int(s) for s in args.seeds.split(",")]
    overrides = {**AUTHORS_EXPERT, **AUTHORS_CODE}
    nobody = DGood(math.inf, math.inf, math.inf, math.inf)  # the supervisor never takes over
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()

    def progress(algo, step, over, n):
        print(f"[{time.perf_counter() - t0:8.0f} s] step {step}/{args.budget}, {over}/{n} runs over",
              file=sys.stderr, flush=True)

    res = run_algo("reil-only-rl", seeds, args.budget, chunk=args.chunk, overrides=overrides, keep_state=True,
                   d_good=nobody, progress=progress)
    cfg = res["config"]
    net = Actor(act_dim=1, hidden=tuple(cfg["hidden"]), activation=cfg["activation"], squash=cfg["squash"])
    act_fn = net.apply
    rows = []
    for i, run in enumerate(res["runs"]):
        actor = jax.tree.map(lambda x: np.asarray(x)[i], res["state"].learner.actor)
        lengths = run["episode_lengths"]
        row = {"seed": run["seed"], "balanced_3000_episode": run["success"], "env_steps": run["env_steps"],
               "episodes": run["episodes"], "last_10_lengths": lengths[-10:], **expert_report(act_fn, actor)}
        path = out / f"authors-recipe-s{run['seed']}.msgpack"
        save_policy(path, actor, actor_meta(net, trained_with={
            "command": "python experiments/train_authors_expert.py " + " ".join(argv or sys.argv[1:]),
            "recipe": "the authors' train_expert.py: reil-only-rl, PAPER_HPARAMS['cartpole'] with "
                      + json.dumps(overrides, sort_keys=True), **row}))
        row["checkpoint"] = str(path)
        rows.append(row)
        print(json.dumps(row), flush=True)
    summary = {"seeds": seeds, "budget": args.budget, "overrides": overrides, "wall_time_s": round(time.perf_counter() - t0, 1),
               "compile_s": res["compile_s"], "run_s": res["run_s"], "experts": rows,
               "episode_lengths": {r["seed"]: r["episode_lengths"] for r in res["runs"]}}
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
