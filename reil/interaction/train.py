"""Online IIL runs: `reil train TASK --algo ALGO --seed N` and `reil train --resume RUN_DIR`.

A run is a loop over episodes of `reil.interaction.loop.run_episode` with an `OnlineLearner`
storing every step and running U/S updates; after each episode one metrics row, TensorBoard
scalars and an atomic checkpoint. All randomness derives from `(seed, episode, step)`
(`reil.interaction.seeding`), so resuming from the checkpoint continues exactly.

The same functions serve a registered task (`new_run` + `train`) and an env object of the
Python API (`new_env_run` + `open_learner` + `run_online`, driven by `reil.api.ReIL`).
"""
from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Callable

import gymnasium as gym
import numpy as np

import reil  # noqa: F401  (registers environments)
from reil.algorithms.config import ReILConfig, make_config
from reil.algorithms.reil import Learner
from reil.data.atomic import atomic_write
from reil.data.buffer import ReplayBuffer
from reil.data.rundir import RunDir
from reil.errors import ALGO_KEY
from reil.interaction.loop import run_episode
from reil.interaction.online import OnlineLearner, TrainingDiverged, check_loop_config
from reil.interaction.progress import ProgressBar
from reil.interaction.seeding import DEMO_EPISODE_OFFSET, StepNoise, demo_episode_seed, episode_seed
from reil.metrics.episode import agent_segment_lengths, cartpole_success
from reil.supervisors.base import AlwaysInControl, Supervisor
from reil.tasks import TASKS, get_task



def default_run_dir(task: str, algo: str, seed: int, root: str | Path = "runs") -> Path:
    return Path(root) / f"{task}-{algo}-s{seed}-{time.strftime('%Y%m%d-%H%M%S')}"


def new_run(task_name: str, algo: str, seed: int, run_dir: str | Path | None = None,
            overrides: dict | None = None, budget: int | None = None, supervisor: dict | None = None,
            expert: str | Path | None = None, check: Callable[[dict], None] | None = None) -> RunDir:
    """Validate everything, then create the run directory (nothing is written on bad input):
    the task, the configuration (typed, `overrides` included), budget and seed, the supervisor
    and its expert checkpoint (loaded, not only found), the learner on the task's spaces (the
    replay memory's size limit included), and `check(run)`, what the engine that will run it
    refuses (`reil train cartpole` passes the CartPole engine's checks).

    CartPole runs record their simulated supervisor: the rule (`supervisor`, `make_d_good`'s
    arguments; default SPEC 3's) and the expert's checkpoint path and SHA-256 (default the
    shipped one), so that `train` and a resume use that supervisor and no other."""
    task = get_task(task_name)
    overrides = dict(overrides or {})
    if "algo" in overrides:
        raise ValueError(ALGO_KEY)
    config = make_config(algo, task.family, **task.config_kwargs(), **overrides)
    budget = task.budget if budget is None else _count("budget", budget, 1)
    seed = _count("seed", seed, 0)
    run = {"task": task_name, "algo": algo, "seed": seed, "budget": budget, "config": config.to_dict(),
           "reil_version": reil.__version__}
    if task.record_supervisor is not None:
        run["supervisor"] = task.record_supervisor(supervisor, expert)  # CartPole's loads and runs the expert
    elif supervisor is not None or expert is not None:
        raise ValueError(f"{task_name}: only CartPole runs take another supervisor rule or expert")
    if task.family != "nav":  # navigation runs are made by reil.protocols.nav
        env = task.make_env()
        try:
            check_env(env)
            make_learner(config, env)
        finally:
            env.close()
    if check is not None:
        check(run)
    else:  # the Python loop will run it
        check_loop_config(config)
    path = Path(run_dir) if run_dir is not None else default_run_dir(task_name, algo, seed)
    return RunDir.create(path, run)


def _count(name: str, value, least: int) -> int:
    """An integer option of at least `least` (2.5, "3" and True are refused, not truncated)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    if value < least:
        raise ValueError(f"{name} must be >= {least}{' environment step' if name == 'budget' else ''}, got {value}")
    return int(value)


def check_env(env) -> None:
    """The learner's envs: a Box action space with finite bounds (the actor squashes into them)
    and a flat Box observation space. Anything else is one ValueError line."""
    act, obs = env.action_space, env.observation_space
    if not isinstance(act, gym.spaces.Box):
        raise ValueError(f"ReIL needs a continuous (Box) action space, got {act}")
    if not (np.all(np.isfinite(act.low)) and np.all(np.isfinite(act.high))):
        raise ValueError(f"ReIL needs finite action bounds (the actor is squashed into them), got {act}")
    if not isinstance(obs, gym.spaces.Box) or len(obs.shape) != 1:
        raise ValueError(f"ReIL needs a flat Box observation space, got {obs} "
                         "(gymnasium.wrappers.FlattenObservation flattens one)")


def env_record(env) -> dict:
    """What run.json keeps of an env object: its id and spaces, so a resume can check that it
    is given the same env and `reil.load_policy` can rebuild the actor without one."""
    spec = getattr(env, "spec", None)
    space = env.action_space
    return {"id": getattr(spec, "id", None), "obs_dim": int(np.prod(env.observation_space.shape)),
            "action_shape": [int(n) for n in space.shape],
            "low": [float(x) for x in np.ravel(space.low)], "high": [float(x) for x in np.ravel(space.high)]}


def new_env_run(env, config: ReILConfig, *, name: str, seed: int, run_dir: str | Path | None = None,
                success_len: int | None = None) -> RunDir:
    """`new_run` for an env object (`reil.ReIL`): validate, then create the run directory. Its
    run.json has no budget until the first `learn`; `env` records the spaces instead of a task."""
    check_env(env)
    seed = _count("seed", seed, 0)
    make_learner(config, env)  # the replay memory's size limit, before anything is written
    if success_len is not None and int(success_len) < 1:
        raise ValueError(f"success_len must be >= 1 step, got {success_len}")
    run = {"task": name, "algo": config.algo, "seed": int(seed), "budget": 0, "config": config.to_dict(),
           "reil_version": reil.__version__, "env": env_record(env), "success_len": success_len}
    path = Path(run_dir) if run_dir is not None else default_run_dir(name.replace("/", "-"), config.algo, seed)
    return RunDir.create(path, run)


def set_budget(rd: RunDir, budget: int) -> None:
    """Record a new environment-step budget in run.json (a `learn` that goes further)."""
    run = rd.run
    run["budget"] = int(budget)
    atomic_write(rd.path / "run.json", json.dumps(run, indent=2, sort_keys=True).encode())


def make_learner(config: ReILConfig, env) -> Learner:
    space = env.action_space
    return Learner(config, int(np.prod(env.observation_space.shape)), int(np.prod(space.shape)),
                   tuple(float(x) for x in np.ravel(space.low)), tuple(float(x) for x in np.ravel(space.high)))


def fresh_counters() -> dict:
    return {"episodes": 0, "env_steps": 0, "supervised_steps": 0, "wall_time_s": 0.0,
            "success": False, "pretrain_steps": 0}


def open_learner(rd: RunDir, env, *, resume: bool = True, dataset=None) -> tuple[OnlineLearner, dict]:
    """The run's online learner and counters: fresh, or from its checkpoint. To `resume`, what
    lies beyond the checkpoint (written just before a crash: metrics rows, TensorBoard scalars,
    the episode a recording session appended to `dataset`) is dropped (`RunDir.reconcile`);
    read-only users (evaluation) pass `resume=False` and leave the directory untouched."""
    run = rd.run
    learner = make_learner(ReILConfig.from_dict(run["config"]), env)
    seed = int(run["seed"])
    online = OnlineLearner(learner, seed)
    if not rd.checkpoint_path.exists():
        if resume:
            rd.reconcile(None, dataset, next_seed=episode_seed(seed, 0))
        return online, fresh_counters()
    (state, buffer), counters = rd.load_checkpoint((online.state, online.buffer))
    online = OnlineLearner(learner, seed, state=_to_device(state), buffer=ReplayBuffer(*_to_device(buffer)),
                           env_steps=counters["env_steps"])
    if resume:
        rd.reconcile(counters, dataset, next_seed=episode_seed(seed, int(counters["episodes"])))
    return online, {**fresh_counters(), **counters}


def end_episode(rd: RunDir, online: OnlineLearner, counters: dict, *, index: int, f_demo, terminated: bool,
                cut: bool = False, metrics: dict | None = None, extra: dict | None = None,
                success_len: int | None = None, wall_time_s: float | None = None) -> dict:
    """An episode's bookkeeping, the same for `reil train`, `reil teleop` and `reil record`:
    counters, one metrics row, TensorBoard scalars (flushed), then the atomic checkpoint: a kill
    anywhere leaves the files covering at least what the checkpoint does (`RunDir.reconcile`)."""
    f_demo = np.asarray(f_demo, np.int64)
    length, sup = int(f_demo.size), int(f_demo.sum())
    counters["episodes"] += 1
    counters["env_steps"] += length
    counters["supervised_steps"] += sup
    if wall_time_s is not None:
        counters["wall_time_s"] = wall_time_s
    if success_len is not None and cartpole_success(f_demo, success_len):
        counters["success"] = True
    metrics = online.scalar_metrics() if metrics is None else metrics
    row = episode_row(counters, f_demo, index=index, terminated=terminated, cut=cut,
                      wall_time_s=counters["wall_time_s"], metrics=metrics, extra=extra)
    log_episode(rd, row, metrics, counters)
    rd.flush()
    rd.save_checkpoint((online.state, online.buffer), counters)
    return row


def episode_row(counters: dict, f_demo, *, index: int, terminated: bool, cut: bool, wall_time_s: float,
                metrics: dict, extra: dict | None = None) -> dict:
    """One metrics.jsonl row, after `counters` counted the episode: the Python loop's and the
    CartPole engine's (`reil.protocols.cartpole`), so both run directories read alike."""
    f_demo = np.asarray(f_demo, np.int64)
    return {"episode": index, "length": int(f_demo.size), "supervised_steps": int(f_demo.sum()),
            "agent_segments": agent_segment_lengths(f_demo), "env_steps_total": counters["env_steps"],
            "supervised_steps_total": counters["supervised_steps"], "wall_time_s": wall_time_s,
            "terminated": bool(terminated), "cut_by_budget": bool(cut), **(extra or {}), **metrics}


CONFIG_TEXT_TAG = "hyperparameters"  # CleanRL's tag for the run's configuration table


def log_episode(rd: RunDir, row: dict, metrics: dict, counters: dict) -> None:
    """The row into metrics.jsonl and the episode's TensorBoard scalars (`charts/*` and the losses).

    `charts/SPS`: environment steps per second of wall time over the run so far, learning
    included (CleanRL's `global_step / elapsed`; a resumed run counts the time of every process
    that worked on it). The run's configuration goes in as a text table (CleanRL's
    "hyperparameters") with the first episode logged, at step 0: once per run directory (the
    directory is asked, so a resume does not write it twice, and a resume that drops everything,
    before any checkpoint, writes it again)."""
    length, sup = row["length"], row["supervised_steps"]
    rd.append_metrics(row)
    tb = rd.tensorboard()
    if not tb.has_text(CONFIG_TEXT_TAG):
        from reil.data.events import markdown_table

        run = rd.run
        tb.add_text(CONFIG_TEXT_TAG, markdown_table({k: v for k, v in run.items() if k != "config"}
                                                    | {"config": run["config"]}), 0)
    wall = float(row.get("wall_time_s") or 0.0)
    sps = {"charts/SPS": counters["env_steps"] / wall} if wall > 0 else {}
    rd.log_scalars({"charts/episode_length": length, "charts/supervised_steps": sup,
                    "charts/intervention_rate": sup / max(length, 1),
                    "charts/supervised_steps_total": counters["supervised_steps"], **sps, **metrics},
                   counters["env_steps"])


def train(rd: RunDir, *, progress: bool = True, stop_after_episodes: int | None = None,
          supervisor: Supervisor | None = None, expert: str | Path | None = None) -> dict:
    """Run (or continue) the run in `rd` until success, the budget, or `stop_after_episodes`.

    The supervisor is `supervisor` if given, else the task's; a CartPole run's is the one its
    run.json records (`expert`: where that expert's checkpoint lies, if not at its recorded path).

    Returns the summary dict (also written to `summary.json` when the run is over).
    """
    run = rd.run
    if "env" in run and run["task"] not in TASKS:
        raise ValueError(f"{rd.path} was made by reil.ReIL with an env object and no registered task; "
                         "continue it with reil.ReIL.resume(run_dir, env, supervisor)")
    task = get_task(run["task"])
    env = task.make_env()
    try:
        if task.family != "nav":  # navigation envs (images) reach the sequence learner, not this one
            check_env(env)
        if supervisor is None:
            supervisor = (task.supervisor_from_record(run.get("supervisor"), expert)
                          if task.supervisor_from_record is not None else task.make_supervisor())
        online, counters = open_learner(rd, env)
        return run_online(rd, env, supervisor, online, counters, budget=int(run["budget"]),
                          success_len=task.success_len, max_episodes=task.max_episodes, progress=progress,
                          stop_after_episodes=stop_after_episodes)
    finally:
        env.close()


def run_online(rd: RunDir, env, supervisor: Supervisor, online: OnlineLearner, counters: dict, *, budget: int,
               success_len: int | None = None, max_episodes: int | None = None, progress: bool = True,
               stop_after_episodes: int | None = None) -> dict:
    """The episodes of a run, from `counters` on, until success (`success_len` consecutive agent
    steps), `budget` environment steps in all, `max_episodes`, or `stop_after_episodes`.
    `online` and `counters` (from `open_learner`) are updated in place, so a caller that keeps
    them continues without reloading the checkpoint. The env is the caller's to close.

    Returns the summary dict (also written to `summary.json` when the run is over).
    """
    run = rd.run
    config = online.learner.config
    seed = int(run["seed"])
    t_start = time.perf_counter() - counters["wall_time_s"]

    if counters["env_steps"] == 0 and config.pretrain_demo_steps > 0:
        _pretrain(env, online, supervisor, config, seed, counters)
        counters["wall_time_s"] = time.perf_counter() - t_start
        rd.save_checkpoint((online.state, online.buffer), counters)

    bar = _Progress(budget, enabled=progress, initial=counters["env_steps"])
    noise = StepNoise(seed, online.learner.act_dim, start=counters["env_steps"])
    try:
        while not _finished(counters, budget, max_episodes):
            if stop_after_episodes is not None and counters["episodes"] >= stop_after_episodes:
                break
            ep_index = counters["episodes"]
            try:
                ep = run_episode(env, online.policy, supervisor, seed=episode_seed(seed, ep_index),
                                 noise=noise, noise_std=config.exploration_noise,
                                 noise_form=config.exploration_noise_form,
                                 max_steps=budget - counters["env_steps"], asking=online.asking,
                                 on_step=lambda s: (online.observe(s), bar.advance(s.f_demo)))
            except TrainingDiverged as e:
                raise TrainingDiverged(
                    f"{e} (episode {ep_index}); training stopped, the last good checkpoint "
                    f"(after {counters['episodes']} episodes) is kept in {rd.checkpoint_path}") from None
            # reil-ask: the episode's asked take-overs (its other take-overs are the supervisor's own)
            asked = {"asked_takeovers": ep.asked_takeovers} if online.asking is not None else None
            end_episode(rd, online, counters, index=ep_index, f_demo=ep.f_demo,
                        terminated=bool(ep.steps and ep.steps[-1].terminated), cut=ep.cut,
                        success_len=success_len, wall_time_s=time.perf_counter() - t_start, extra=asked)
            bar.episode_done(counters)
    finally:
        bar.close()
        rd.close()
    summary = {"task": run["task"], "algo": run["algo"], "seed": seed, "success": counters["success"],
               "supervised_steps": counters["supervised_steps"], "env_steps": counters["env_steps"],
               "episodes": counters["episodes"], "wall_time_s": round(counters["wall_time_s"], 3),
               "finished": _finished(counters, budget, max_episodes)}
    if summary["finished"]:
        rd.write_summary(summary)
    return summary


def _finished(counters: dict, budget: int, max_episodes: int | None = None) -> bool:
    if counters["success"] or counters["env_steps"] >= budget:
        return True
    return max_episodes is not None and counters["episodes"] >= max_episodes


def _pretrain(env, online: OnlineLearner, supervisor: Supervisor, config: ReILConfig, seed: int, counters: dict):
    """Whole-task supervisor demonstrations into the memory, then BC on them alone."""
    demo = AlwaysInControl(supervisor)
    noise = StepNoise(seed + DEMO_EPISODE_OFFSET, online.learner.act_dim)
    k = 0
    while counters["pretrain_steps"] < config.pretrain_demo_steps:
        ep = run_episode(env, online.policy, demo, seed=demo_episode_seed(seed, k),
                         noise=noise, noise_std=config.exploration_noise,
                         noise_form=config.exploration_noise_form,
                         max_steps=config.pretrain_demo_steps - counters["pretrain_steps"],
                         on_step=lambda s: online.observe(s, n_updates=0))
        counters["pretrain_steps"] += len(ep)
        k += 1
    # demonstration steps are supervisor effort and environment steps: they count in both
    counters["supervised_steps"] += counters["pretrain_steps"]
    counters["env_steps"] += counters["pretrain_steps"]
    online.env_steps = counters["env_steps"]
    if config.pretrain_updates:
        online.pretrain(config.pretrain_updates)


def _to_device(tree):
    import jax

    return jax.tree.map(lambda x: jax.numpy.asarray(x), tree)


class _Progress:
    """The run's bar over the environment-step budget, moved every 100 steps and at episode ends."""

    def __init__(self, total: int, enabled: bool, initial: int = 0):
        self.bar = ProgressBar(total, "env steps", enabled=enabled, completed=initial, description="episode 0")
        self.done = initial
        self._pending = 0

    def advance(self, f_demo: int) -> None:
        self._pending += 1
        if self._pending >= 100:
            self._flush()

    def _flush(self, description: str | None = None) -> None:
        self.done += self._pending
        self._pending = 0
        self.bar.update(self.done, description)

    def episode_done(self, c: dict) -> None:
        self._flush(f"episode {c['episodes']} | supervised {c['supervised_steps']}")

    def close(self) -> None:
        self.bar.close()
