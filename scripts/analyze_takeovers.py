#!/usr/bin/env python3
"""Where do a ReIL CartPole run's supervised steps go? Runs `reil train cartpole --algo reil
--seed 0` semantics (same loop, learner, seeds) for up to 12,000 steps and prints, per take-over:
its length, whether the episode failed before the hand-back, and which D_good bound triggered it.

    python scripts/analyze_takeovers.py                      # SPEC 3's supervisor rule
    python scripts/analyze_takeovers.py --handback 0.5       # the diagnostics' other rules
    python scripts/analyze_takeovers.py --d-good paper
"""
import argparse
from collections import Counter

import gymnasium as gym
import numpy as np

import reil  # noqa: F401
from reil.algorithms.config import make_config
from reil.interaction.loop import run_episode
from reil.interaction.online import OnlineLearner
from reil.interaction.seeding import StepNoise, episode_seed
from reil.interaction.train import make_learner
from reil.supervisors.cartpole import D_GOOD_SETS, DGoodSupervisor, make_d_good

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--d-good", default="spec", choices=tuple(D_GOOD_SETS))
ap.add_argument("--handback", type=float, default=1.0)
ap.add_argument("--max-steps", type=int, default=12000)
args = ap.parse_args()
d = make_d_good(args.d_good, args.handback)
bounds = np.array([d.x, d.x_dot, d.theta, d.theta_dot])

env = gym.make("reil/ContinuousCartPole-v0")
c = make_config("reil")
on = OnlineLearner(make_learner(c, env), 0)
sup, noise = DGoodSupervisor(d_good=d), StepNoise(0, 1)
segs, g, ep, success = [], 0, 0, False
while g < args.max_steps and not success:
    e = run_episode(env, on.policy, sup, seed=episode_seed(0, ep), noise=noise, noise_std=c.exploration_noise,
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
            segs.append({"ep": ep, "len": j - i, "fail_in": bool(term and j == len(f)),
                         "fail_soon": bool(term and j < len(f) and len(f) - j <= 20), "why": why, "g": g + i})
            i = j
        else:
            i += 1
    g += len(e)
    ep += 1
    success = max(e.agent_segments, default=0) >= 3000
L = np.array([s["len"] for s in segs])
print("rule", d, "success", success)
print("episodes", ep, "steps", g, "takeovers", len(segs), "supervised", L.sum())
print("mean len", L.mean(), "median", np.median(L), "p90", np.percentile(L, 90), "max", L.max())
print("takeovers ending in failure during take-over", sum(s["fail_in"] for s in segs),
      "within 20 steps after hand-back", sum(s["fail_soon"] for s in segs))
print("supervised steps in take-overs ending in a fall", int(sum(s["len"] for s in segs if s["fail_in"])),
      "in recovered take-overs", int(sum(s["len"] for s in segs if not s["fail_in"])))
print("exit variable (0 x,1 xdot,2 theta,3 thetadot):", Counter(s["why"] for s in segs).most_common(6))
print("longest", sorted(segs, key=lambda s: -s["len"])[:5])
