"""Evaluate a trained agent without a supervisor (`reil eval RUN_DIR --episodes N`)."""
from __future__ import annotations

import gymnasium as gym
import numpy as np

from reil.data.rundir import RunDir
from reil.interaction.loop import run_episode
from reil.interaction.seeding import episode_seed
from reil.supervisors.train_expert import NoSupervisor
from reil.tasks import get_task

EVAL_EPISODE_OFFSET = 2_000_000  # evaluation resets never coincide with training resets


def load_online(rd: RunDir):
    """The run's task, a fresh environment, and the learner of its last checkpoint."""
    from reil.data.rundir import RunDirError
    from reil.interaction.train import open_learner

    task = get_task(rd.run["task"])
    if not rd.checkpoint_path.exists():
        raise RunDirError(f"no checkpoint in {rd.path} (the run stopped before its first episode ended)")
    env = gym.make(task.env_id)
    online, counters = open_learner(rd, env, resume=False)
    return task, env, online, counters


def evaluate(rd: RunDir, episodes: int = 10, seed: int = 0) -> dict:
    if episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {episodes}")
    task, env, online, counters = load_online(rd)
    lengths, failures = [], 0
    for i in range(episodes):
        ep = run_episode(env, online.policy, NoSupervisor(), seed=episode_seed(seed, EVAL_EPISODE_OFFSET + i))
        lengths.append(len(ep))
        failures += int(ep.steps[-1].terminated)
    env.close()
    return {"run_dir": str(rd.path), "task": task.name, "algo": rd.run["algo"], "episodes": episodes,
            "trained_env_steps": counters["env_steps"], "episode_lengths": lengths,
            "mean_length": float(np.mean(lengths)), "failures": failures}
