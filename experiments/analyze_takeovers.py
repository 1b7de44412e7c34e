#!/usr/bin/env python3
"""Where do a ReIL CartPole run's supervised steps go? Runs `reil train cartpole --algo reil
--seed N` semantics (same loop, learner, seeds) for up to 12,000 steps and prints, per take-over:
its length, whether the episode failed before the hand-back, and which D_good bound triggered it.
With --oracle it also asks of every take-over state whether any controller could have saved it
(`reil.experts.recoverability.savable`): a fall from a savable state is the supervisor's,
a fall from a lost one is not.

    python experiments/analyze_takeovers.py                      # SPEC 3's supervisor rule
    python experiments/analyze_takeovers.py --handback 0.5       # the diagnostics' other rules
    python experiments/analyze_takeovers.py --d-good paper
    python experiments/analyze_takeovers.py --seed 3 --oracle --json takeovers-3.json
    python experiments/analyze_takeovers.py --summarize takeovers-*.json   # over seeds, from --oracle files
"""
import argparse
import json
from collections import Counter

import gymnasium as gym
import numpy as np

import reil  # noqa: F401
from reil.algorithms.config import make_config
from reil.interaction.loop import run_episode
from reil.interaction.online import OnlineLearner
from reil.interaction.seeding import StepNoise, episode_seed
from reil.interaction.train import make_learner
from reil.supervisors.cartpole import (D_GOOD_SETS, DGoodSupervisor, ExpertPolicy, expert_key, expert_record,
                                    make_d_good)

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--d-good", default="spec", choices=tuple(D_GOOD_SETS))
ap.add_argument("--handback", type=float, default=1.0)
ap.add_argument("--max-steps", type=int, default=12000)
ap.add_argument("--seed", type=int, default=0)
ap.add_argument("--expert", default=None, metavar="CHECKPOINT", help="the supervisor's expert (default: the shipped one)")
ap.add_argument("--oracle", action="store_true", help="could any controller have saved each take-over state?")
ap.add_argument("--json", help="write every take-over (and the oracle's answers) to this file")
ap.add_argument("--summarize", nargs="+", metavar="JSON", help="sum up --oracle --json files of several seeds; runs nothing")
args = ap.parse_args()


def summarize(paths):
    """Per seed and in all: where the supervised steps of the runs in `paths` went."""
    from reil.experts.recoverability import HORIZON, NEVER

    rows, experts = [], []
    for path in paths:
        with open(path) as fh:
            run = json.load(fh)
        experts.append(expert_key(run.get("expert")))
        t = run["takeovers"]
        if t and "fastest_back" not in t[0]:
            raise SystemExit(f"{path}: made without --oracle (or before it reported hand-backs)")
        fell = [s for s in t if s["fail_in"]]
        rec = [s for s in t if not s["fail_in"]]
        quick = [s for s in rec if s["fastest_back"] < NEVER and s["expert_back"] < NEVER]
        rows.append({"seed": run["seed"], "success": run["success"], "episodes": run["episodes"], "steps": run["steps"],
                     "takeovers": len(t), "supervised": sum(s["len"] for s in t),
                     "savable": sum(s["savable"] for s in t),
                     "savable_kept_up_by_expert": sum(s["savable"] and s["expert"] >= HORIZON for s in t),
                     "falls": len(fell),
                     "falls_savable": sum(s["savable"] for s in fell), "falls_pole_lost": sum(s["pole_lost"] for s in fell),
                     "supervised_in_lost_falls": sum(s["len"] for s in fell if not s["savable"]),
                     "supervised_in_savable_falls": sum(s["len"] for s in fell if s["savable"]),
                     "supervised_in_recoveries": sum(s["len"] for s in rec),
                     # the cart at the edge of the track (|x| >= 2 alone triggered it), pole kept up
                     "supervised_in_cart_edge_recoveries": sum(s["len"] for s in rec if list(s["why"]) == [0]),
                     "recoveries_compared": len(quick), "of_those_supervised": sum(s["len"] for s in quick),
                     "of_those_expert_back": sum(s["expert_back"] for s in quick),
                     "of_those_fastest_back": sum(s["fastest_back"] for s in quick)})
    keys = [k for k in rows[0] if k not in ("seed", "success")]
    total = {k: sum(r[k] for r in rows) for k in keys}
    mean = {k: round(total[k] / len(rows), 1) for k in keys}
    print(json.dumps({"seeds": [r["seed"] for r in rows], "successes": sum(r["success"] for r in rows),
                      "experts": sorted({k[:12] for k in experts}),
                      "total": total, "mean_per_seed": mean, "per_seed": rows}, indent=1))


if args.summarize:
    summarize(args.summarize)
    raise SystemExit(0)
d = make_d_good(args.d_good, args.handback)
bounds = np.array([d.x, d.x_dot, d.theta, d.theta_dot])

env = gym.make("reil/ContinuousCartPole-v0")
c = make_config("reil")
on = OnlineLearner(make_learner(c, env), args.seed)
sup, noise = DGoodSupervisor(ExpertPolicy(args.expert), d_good=d), StepNoise(args.seed, 1)
segs, g, ep, success = [], 0, 0, False
while g < args.max_steps and not success:
    e = run_episode(env, on.policy, sup, seed=episode_seed(args.seed, ep), noise=noise, noise_std=c.exploration_noise,
                    noise_form=c.exploration_noise_form,
                    max_steps=args.max_steps - g, on_step=on.observe)
    f, term = e.f_demo, e.steps[-1].terminated
    i = 0
    while i < len(f):
        if f[i]:
            j = i
            while j < len(f) and f[j]:
                j += 1
            # the take-over was decided on the state of step i: which bound did it break?
            why = tuple(int(k) for k in np.flatnonzero(np.abs(e.steps[i].obs) >= bounds))
            segs.append({"ep": ep, "len": j - i, "obs": [float(v) for v in e.steps[i].obs], "fail_in": bool(term and j == len(f)),
                         "fail_soon": bool(term and j < len(f) and len(f) - j <= 20), "why": why, "g": g + i})
            i = j
        else:
            i += 1
    g += len(e)
    ep += 1
    success = max(e.agent_segments, default=0) >= 3000
L = np.array([s["len"] for s in segs])
print("rule", d, "seed", args.seed, "success", success)
print("episodes", ep, "steps", g, "takeovers", len(segs), "supervised", L.sum())
print("mean len", L.mean(), "median", np.median(L), "p90", np.percentile(L, 90), "max", L.max())
print("takeovers ending in failure during take-over", sum(s["fail_in"] for s in segs),
      "within 20 steps after hand-back", sum(s["fail_soon"] for s in segs))
print("supervised steps in take-overs ending in a fall", int(sum(s["len"] for s in segs if s["fail_in"])),
      "in recovered take-overs", int(sum(s["len"] for s in segs if not s["fail_in"])))
print("exit variable (0 x,1 xdot,2 theta,3 thetadot):", Counter(s["why"] for s in segs).most_common(6))
print("longest", sorted(segs, key=lambda s: -s["len"])[:5])

if args.oracle:
    from reil.experts.recoverability import HORIZON, NEVER, SURVIVAL_KEYS, savable

    r = savable(np.array([s["obs"] for s in segs]), sup.policy._act, sup.policy.params, d=d)
    for i, s in enumerate(segs):
        s.update({k: (bool(v[i]) if v.dtype == bool else int(v[i])) for k, v in r.items()})
    fell = [s for s in segs if s["fail_in"]]
    print(f"oracle (some controller keeps it up {HORIZON} steps): savable take-over states {int(r['savable'].sum())}"
          f" of {len(segs)}; of the {len(fell)} ending in a fall: savable {sum(s['savable'] for s in fell)},"
          f" pole already lost {sum(s['pole_lost'] for s in fell)}")
    print("saved by (steps >= horizon):", {k: int((r[k] >= HORIZON).sum()) for k in SURVIVAL_KEYS})
    print("falls by exit variable and savable:", Counter((s["why"], s["savable"]) for s in fell).most_common())
    print("supervised steps in falls from savable states", sum(s["len"] for s in fell if s["savable"]),
          "from lost states", sum(s["len"] for s in fell if not s["savable"]))
    rec = [s for s in segs if not s["fail_in"] and s["fastest_back"] < NEVER and s["expert_back"] < NEVER]
    print(f"recovered take-overs with a safe hand-back found ({len(rec)} of {len(segs) - len(fell)}):"
          f" supervised steps in the run {sum(s['len'] for s in rec)}, deterministic expert"
          f" {sum(s['expert_back'] for s in rec)}, fastest safe hand-back found {sum(s['fastest_back'] for s in rec)}")
if args.json:
    with open(args.json, "w") as fh:
        json.dump({"seed": args.seed, "rule": d._asdict(), "expert": expert_record(args.expert),
                   "success": bool(success), "episodes": ep, "steps": g,
                   "takeovers": segs}, fh, indent=1)
