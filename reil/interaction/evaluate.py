"""Evaluate a CartPole run directory's checkpointed learner (`reil eval RUN_DIR --episodes N`;
run directories of `reil train`, `reil teleop cartpole`, `reil record cartpole`,
`reil train --offline`): the agent runs without a supervisor; reported: episode lengths and
failures. Navigation run directories are evaluated by `reil.protocols.nav.evaluate_run`."""
from __future__ import annotations

import gymnasium as gym
import numpy as np

from reil.data.rundir import RunDir, RunDirError
from reil.interaction.loop import run_episode
from reil.interaction.seeding import eval_episode_seed
from reil.supervisors.base import NoSupervisor
from reil.tasks import TASKS, get_task


def load_online(rd: RunDir):
    """The run's task name, a fresh environment, and the learner of its last checkpoint."""
    from reil.interaction.train import open_learner

    _require_checkpoint(rd)
    env = make_run_env(rd)
    online, counters = open_learner(rd, env, resume=False)
    return rd.run["task"], env, online, counters


def make_run_env(rd: RunDir):
    """A fresh env of the run: its registered task's, or for a `reil.ReIL` run on an env object,
    the Gymnasium id it recorded."""
    run = rd.run
    if run["task"] in TASKS:
        return get_task(run["task"]).make_env()
    env_id = (run.get("env") or {}).get("id")
    if env_id is not None and env_id in gym.registry:
        return gym.make(env_id)
    raise RunDirError(f"{rd.path}: its env ({env_id or run['task']!r}) is neither a reil task nor a registered "
                      "Gymnasium id; register it (reil.register_task) or evaluate with reil.load_policy in Python")


def evaluate(rd: RunDir, episodes: int = 10, seed: int = 0) -> dict:
    if episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {episodes}")
    task, env, online, counters = load_online(rd)
    lengths, failures = [], 0
    for i in range(episodes):
        ep = run_episode(env, online.policy, NoSupervisor(), seed=eval_episode_seed(seed, i))
        lengths.append(len(ep))
        failures += int(ep.steps[-1].terminated)
    env.close()
    return {"run_dir": str(rd.path), "task": task, "algo": rd.run["algo"], "episodes": episodes,
            "trained_env_steps": counters["env_steps"], "episode_lengths": lengths,
            "mean_length": float(np.mean(lengths)), "failures": failures}


def _require_checkpoint(rd: RunDir) -> None:
    if not rd.checkpoint_path.exists():
        raise RunDirError(f"no checkpoint in {rd.path} (the run stopped before its first episode ended)")
