"""Evaluate a trained agent without a supervisor (`reil eval RUN_DIR --episodes N`)."""
from __future__ import annotations

import gymnasium as gym
import jax
import numpy as np

from reil.algorithms.config import ReILConfig
from reil.data.rundir import RunDir
from reil.interaction.loop import run_episode
from reil.interaction.online import OnlineLearner
from reil.interaction.seeding import episode_seed
from reil.supervisors.train_expert import NoSupervisor
from reil.tasks import get_task

EVAL_EPISODE_OFFSET = 2_000_000  # evaluation resets never coincide with training resets


def load_online(rd: RunDir):
    """The run's learner and its last checkpointed state."""
    from reil.data.buffer import ReplayBuffer
    from reil.interaction.train import make_learner

    run = rd.run
    task = get_task(run["task"])
    env = gym.make(task.env_id)
    learner = make_learner(ReILConfig.from_dict(run["config"]), env)
    fresh = OnlineLearner(learner, int(run["seed"]))
    (state, buffer), counters = rd.load_checkpoint((fresh.state, fresh.buffer))
    to_dev = lambda t: jax.tree.map(jax.numpy.asarray, t)  # noqa: E731
    return task, env, OnlineLearner(learner, int(run["seed"]), to_dev(state), ReplayBuffer(*to_dev(buffer))), counters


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
