#!/usr/bin/env python3
"""Offline behaviour cloning on whole-task supervisor episodes of a navigation task, then
evaluation with the supervisor watching: how far a small MimeticSNAIL gets in a few hundred
updates on a CPU. Prints one JSON line per training length.

    python experiments/nav_offline_bc_probe.py --task oa --demos 16 --epochs 0,25,100

Each line: updates, training wall time, and over `--eval` episodes the SPEC 4 metrics
(episode length, supervised steps, action error), successes, and the mean agent-proposed
`(v, omega)` on agent steps beside the supervisor's labels on those steps (what was learned).
"""
import argparse
import json
import math
import sys
import time

import jax
import numpy as np

from reil.protocols.nav import NavSettings, expert_memory, train_offline
from reil.protocols.nav import evaluate as nav_evaluate

SMALL = dict(latent=16, tc_length=8, tc_filters=8, critic_hidden=16, batch_size=8, chunk_blocks=1, demo="none")


def evaluate(learner, state, task: str, n: int, settings: NavSettings) -> dict:
    """`reil.protocols.nav.evaluate` (supervisor watching, seeds unlike the data's), summarised, plus
    the agent-proposed actions and the supervisor's labels on agent steps."""
    agent_a, labels = [], []

    def keep(ep):
        for s in ep.steps:
            if s.f_demo < 0.5 and s.label is not None:
                agent_a.append(s.agent_action)
                labels.append(s.label)

    rows = nav_evaluate(learner, state, [task], n, seed=0, settings=settings, on_episode=keep)
    mean = lambda k: round(float(np.mean([r[k] for r in rows])), 3)  # noqa: E731
    return {"episode_length": mean("episode_length"), "supervised_steps": mean("supervised_steps"),
            "action_error": mean("action_error"), "success": sum(r["success"] for r in rows), "episodes": n,
            "agent_v_omega_mean": np.round(np.mean(agent_a, axis=0), 3).tolist() if agent_a else None,
            "label_v_omega_mean": np.round(np.mean(labels, axis=0), 3).tolist() if labels else None,
            "agent_omega_std": round(float(np.std(np.asarray(agent_a)[:, 1])), 3) if agent_a else None,
            "label_omega_std": round(float(np.std(np.asarray(labels)[:, 1])), 3) if labels else None}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", choices=("oa", "th"), default="oa")
    p.add_argument("--algo", default="hg-dagger")
    p.add_argument("--demos", type=int, default=16)
    p.add_argument("--epochs", default="0,25,100", help="comma-separated training lengths (passes over the demos)")
    p.add_argument("--eval", type=int, default=10)
    a = p.parse_args(argv)
    settings = NavSettings(**SMALL)
    t0 = time.perf_counter()
    mem = expert_memory(a.task, a.demos, settings)
    print(json.dumps({"task": a.task, "algo": a.algo, "demos": a.demos, "settings": settings.to_dict(),
                      "collect_s": round(time.perf_counter() - t0, 1), "jax": jax.__version__}), flush=True)
    for epochs in (int(e) for e in a.epochs.split(",")):
        learner, state, wall = train_offline(a.algo, mem, epochs, seed=0, settings=settings)
        print(json.dumps({"epochs": epochs, "updates": epochs * math.ceil(a.demos / settings.batch_size),
                          "train_s": round(wall, 1), **evaluate(learner, state, a.task, a.eval, settings)}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
