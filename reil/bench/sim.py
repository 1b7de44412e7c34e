"""Navigation simulator throughput: agent steps per second (50 physics + control ticks and one
40x30 render each), plus physics ms/step and render ms/frame measured separately."""
from __future__ import annotations

import os
import time

from reil.data import machine


def add_arguments(parser) -> None:
    parser.add_argument("--task", choices=("oa", "th", "both"), default="both")
    parser.add_argument("--steps", type=int, default=400, help="timed agent steps per task")
    parser.add_argument("--warmup", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)


def _bench_env(env_cls, steps: int, warmup: int, seed: int) -> dict:
    import numpy as np

    env = env_cls()
    rng = np.random.default_rng(seed)
    env.action_space.seed(seed)
    env.reset(seed=seed)

    def random_action():
        return rng.uniform(-1.0, 1.0, 2).astype(np.float32) * env.action_space.high

    for _ in range(warmup):
        _, _, term, trunc, _ = env.step(random_action())
        if term or trunc:
            env.reset()

    # whole loop as a user sees it: step (physics + render + info) and resets on episode end
    episodes = 0
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(random_action())
        if term or trunc:
            env.reset()
            episodes += 1
    total, cpu = time.perf_counter() - t0, time.process_time() - c0

    # the two costs apart, on the same env
    env.reset(seed=seed + 1)
    t0 = time.perf_counter()
    n = 0
    for _ in range(steps):
        a = random_action()
        env._simulate(float(a[0]), float(a[1]))
        n += 1
        x, y, _ = env.pose()
        if env._left_room(x, y) or env._chassis_contact():
            env.reset()
    physics = (time.perf_counter() - t0) / n
    t0 = time.perf_counter()
    for _ in range(steps):
        env._observe()
    render = (time.perf_counter() - t0) / steps
    env.close()
    return {
        "agent_steps_per_s": steps / total,
        "agent_steps_per_cpu_s": steps / cpu,
        "wall_s": total,
        "cpu_s": cpu,
        "physics_ms_per_step": 1e3 * physics,
        "render_ms_per_frame": 1e3 * render,
        "episodes": episodes,
    }


def run(args) -> dict:
    os.environ.setdefault("MUJOCO_GL", "egl")
    from reil.envs.nav.env import NavObstacleAvoidanceEnv, NavTargetHittingEnv
    from reil.envs.nav.model import SUBSTEPS

    tasks = {"oa": NavObstacleAvoidanceEnv, "th": NavTargetHittingEnv}
    chosen = list(tasks) if args.task == "both" else [args.task]
    per_task = {t: _bench_env(tasks[t], args.steps, args.warmup, args.seed) for t in chosen}
    n = args.steps * len(per_task)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    return {
        "bench": "sim", "machine": machine.describe(),
        "agent_steps_per_s": round(n / sum(r["wall_s"] for r in per_task.values()), 1),
        # CPU time of this process (llvmpipe's render threads included): what the simulator costs
        # when other jobs share the cores and wall-clock throughput says more about them
        "agent_steps_per_cpu_s": round(n / sum(r["cpu_s"] for r in per_task.values()), 1),
        "load_average_1min": round(load, 2) if load is not None else None,
        "physics_ms_per_step": round(max(r["physics_ms_per_step"] for r in per_task.values()), 3),
        "render_ms_per_frame": round(max(r["render_ms_per_frame"] for r in per_task.values()), 3),
        "substeps_per_agent_step": SUBSTEPS,
        "steps_timed_per_task": args.steps,
        "mujoco_gl": os.environ.get("MUJOCO_GL"),
        "per_task": {t: {k: round(v, 3) if isinstance(v, float) else v for k, v in r.items()}
                     for t, r in per_task.items()},
        "target_agent_steps_per_s": 500,
    }
