#!/usr/bin/env python3
"""Where do a ReIL CartPole run's supervised steps go? Runs `reil train cartpole --algo reil
--seed 0` semantics (same loop, learner, seeds) for up to 12,000 steps and prints, per take-over:
its length, whether the episode failed before the hand-back, and which D_good bound triggered it.

    python scripts/analyze_takeovers.py
"""
import numpy as np, gymnasium as gym, reil  # noqa: F401
from reil.algorithms.config import make_config
from reil.interaction.loop import run_episode
from reil.interaction.online import OnlineLearner
from reil.interaction.seeding import StepNoise, episode_seed
from reil.interaction.train import make_learner
from reil.supervisors.cartpole import DGoodSupervisor
env = gym.make('reil/ContinuousCartPole-v0'); c = make_config('reil')
on = OnlineLearner(make_learner(c, env), 0); sup = DGoodSupervisor(); noise = StepNoise(0, 1)
segs = []; g = 0; ep = 0
while g < 12000:
    e = run_episode(env, on.policy, sup, seed=episode_seed(0, ep), noise=noise, noise_std=0.2, max_steps=12000 - g, on_step=on.observe)
    f = e.f_demo; term = e.steps[-1].terminated
    i = 0
    while i < len(f):
        if f[i]:
            j = i
            while j < len(f) and f[j]: j += 1
            exit_var = [k for k, (v, b) in enumerate(zip(np.abs(e.steps[i].obs), [2.0, 3.0, 0.2094, 4.0])) if v >= b]
            segs.append({"ep": ep, "len": j - i, "fail_in": bool(term and j == len(f)), "fail_soon": bool(term and j < len(f) and len(f) - j <= 20), "why": exit_var, "g": g + i})
            i = j
        else:
            i += 1
    g += len(e); ep += 1
    if max([0] + [len(x) for x in [[1]*k for k in e.agent_segments]]) >= 3000: break
L = np.array([s["len"] for s in segs])
print("episodes", ep, "steps", g, "takeovers", len(segs), "supervised", L.sum())
print("mean len", L.mean(), "median", np.median(L), "p90", np.percentile(L, 90), "max", L.max())
print("takeovers ending in failure during take-over", sum(s["fail_in"] for s in segs), "within 20 steps after hand-back", sum(s["fail_soon"] for s in segs))
from collections import Counter
print("exit variable (0 x,1 xdot,2 theta,3 thetadot):", Counter(tuple(s["why"]) for s in segs).most_common(6))
big = sorted(segs, key=lambda s: -s["len"])[:5]; print("longest", big)
