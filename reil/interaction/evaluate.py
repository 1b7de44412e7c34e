"""Evaluate a run directory's checkpointed learner (`reil eval RUN_DIR --episodes N`).

- CartPole (`reil train`, `reil teleop cartpole`, `reil train --offline`): the agent runs
  without a supervisor; reported: episode lengths and failures.
- Navigation (run directories of `reil teleop nav`, `reil record nav` and `reil train --offline`
  on a navigation dataset, recognised by `run.json`'s `nav` block): the sequence learner of the
  checkpoint, conditioned on its checkpointed demonstration, runs `nav_online.evaluate` - the
  simulated supervisor still watches and takes over (SPEC 4's offline rows report supervised
  steps), nothing is learned; reported: the four navigation metrics (`reil.metrics.nav`)
  and the success / failure counts.
"""
from __future__ import annotations

import math

import gymnasium as gym
import numpy as np

from reil.data.rundir import RunDir, RunDirError
from reil.interaction.loop import run_episode
from reil.interaction.seeding import episode_seed
from reil.supervisors.train_expert import NoSupervisor
from reil.tasks import get_task

EVAL_EPISODE_OFFSET = 2_000_000  # evaluation resets never coincide with training resets


def load_online(rd: RunDir):
    """The run's task, a fresh environment, and the learner of its last checkpoint."""
    from reil.interaction.train import open_learner

    task = get_task(rd.run["task"])
    _require_checkpoint(rd)
    env = gym.make(task.env_id)
    online, counters = open_learner(rd, env, resume=False)
    return task, env, online, counters


def is_nav_run(rd: RunDir) -> bool:
    return "nav" in rd.run or get_task(rd.run["task"]).family == "nav"


def evaluate(rd: RunDir, episodes: int = 10, seed: int = 0) -> dict:
    if episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {episodes}")
    if is_nav_run(rd):
        return evaluate_nav(rd, episodes, seed)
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


def evaluate_nav(rd: RunDir, episodes: int, seed: int = 0) -> dict:
    """`nav_online.evaluate` of the checkpointed sequence learner (supervisor watching)."""
    from reil.interaction.nav_online import evaluate as nav_evaluate
    from reil.metrics.nav import METRICS, summarize
    from reil.teleop.nav import NavLearning

    task = rd.run["task"]
    if "nav" not in rd.run:
        raise RunDirError(f"{rd.path} holds navigation task {task!r} but no sequence learner (no `nav` block in run.json)")
    _require_checkpoint(rd)
    nav = NavLearning(rd, resume=False)
    short = task.removeprefix("nav-")
    rows = nav_evaluate(nav.learner, nav.state, [short], episodes, seed, nav.settings, demos={short: nav.demo})
    summary = summarize(rows)
    return {"run_dir": str(rd.path), "task": task, "algo": nav.algo, "episodes": episodes,
            "trained_episodes": int(nav.counters.get("episodes", 0)),
            "trained_env_steps": int(nav.counters.get("env_steps", 0)),
            **{k: _finite(summary[k]["mean"]) for k in METRICS},
            "std": {k: _finite(summary[k]["std"]) for k in METRICS},
            "successes": sum(r["success"] for r in rows), "failures": sum(r["failure"] is not None for r in rows),
            "episode_lengths": [int(r["episode_length"]) for r in rows]}


def _finite(x: float) -> float | None:
    """NaN (no labelled agent step, a single episode's std) as JSON null."""
    return None if math.isnan(x) else float(x)


def _require_checkpoint(rd: RunDir) -> None:
    if not rd.checkpoint_path.exists():
        raise RunDirError(f"no checkpoint in {rd.path} (the run stopped before its first episode ended)")
