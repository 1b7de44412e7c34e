"""Evaluate a CartPole run directory's checkpointed learner (`reil eval RUN_DIR --episodes N`;
run directories of `reil train`, `reil teleop cartpole`, `reil record cartpole`,
`reil train --offline`): the agent runs without a supervisor; reported: episode lengths and
failures. Navigation run directories are evaluated by `reil.protocols.nav.evaluate_run`.
`log_eval` adds the results to the run's TensorBoard as `eval/*` curves."""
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


EVAL_PREFIX = "eval/"
NOT_CURVES = ("episodes", "trained_env_steps", "trained_episodes", "seed")  # the evaluation's settings, not results


def log_eval(rd: RunDir, result: dict) -> dict:
    """`reil eval`'s numbers as TensorBoard curves of the run, SB3's `eval/*` (`eval/mean_length`,
    `eval/failures`; navigation: the four metrics' means, `eval/successes`), at the step of
    the checkpoint evaluated (`trained_env_steps`), so evaluations between training sessions
    draw a curve beside `charts/*`. An evaluation repeated at the same step replaces the earlier
    one's points (`reil.data.events.drop_points`). Returns the scalars written."""
    from reil.data.events import ScalarWriter, drop_points

    step = int(result["trained_env_steps"])
    scalars = {f"{EVAL_PREFIX}{k}": float(v) for k, v in result.items()
               if k not in NOT_CURVES and isinstance(v, (int, float)) and not isinstance(v, bool) and v == v}
    logdir = rd.path / "tb"
    drop_points(logdir, EVAL_PREFIX, step)
    tb = ScalarWriter(logdir)  # a file of its own: a training process may be appending to the run's
    try:
        tb.add_scalars(scalars, step)
    finally:
        tb.close()
    return scalars


def _require_checkpoint(rd: RunDir) -> None:
    if not rd.checkpoint_path.exists():
        raise RunDirError(f"no checkpoint in {rd.path} (the run stopped before its first episode ended)")
