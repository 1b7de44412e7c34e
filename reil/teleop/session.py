"""A recording session: episodes of `run_episode` with an online learner, each episode appended
to a Minari dataset and checkpointed as soon as it ends. `reil teleop` (a person, a window) and
`reil record` (a simulated supervisor, no window) are both this class.

The run directory is the same as `reil train`'s (run.json, metrics.jsonl, tb/, checkpoint), with
the same counters, so `reil eval RUN_DIR` evaluates a teleop run and re-opening it resumes the
same learner. Two ways to train:
- "step": U/S updates after every step, inside the loop, exactly as `reil train`;
- "background": steps are only stored; a thread (`BackgroundTrainer`) runs the U/S budget of
  updates on a snapshot of the memory, and the acting policy is refreshed between episodes.
  For a person in real time: the window never waits for the learner.
Order at the end of an episode: dataset first, then checkpoint, which records the dataset's
episode count (`DatasetWriter.link`; a session's start checkpoints it too, before its first
episode). A kill between the two leaves the episode in the dataset but not in the learner; the
resume removes it from the dataset (`RunDir.reconcile`) and records it again, so the dataset
holds each of the run's episodes once. An episode cut by `max_steps` (or stopped by the person)
is stored as truncated at its last step.

The take-over prediction (`reil.algorithms.takeover`): with a critic (`config.critic`), the acting
policy reads `steps_to_takeover(Q(s, pi(s)))` at every observation it acts on, from the parameters
it acts with (one compiled call per step, compiled with the acting step in `preparation`): the
window's risk gauge and "take over?" prompt, and the dataset's `predicted_steps_to_takeover` info
(`PREDICTION_INFO`; NaN where none is computed: no critic, no learner, the navigation learner).
"""
from __future__ import annotations

import functools
import time
from dataclasses import dataclass
from typing import NamedTuple

import jax
import numpy as np

from reil.algorithms.config import ReILConfig
from reil.algorithms.takeover import steps_to_takeover
from reil.data.buffer import buffer_add
from reil.data.dataset import DatasetWriter
from reil.data.rundir import RunDir
from reil.interaction.loop import Step, ZeroAgent, run_episode
from reil.interaction.online import LearnerPolicy, OnlineLearner, step_to_row
from reil.interaction.seeding import StepNoise, episode_seed
from reil.teleop.trainer import BackgroundTrainer, copy_memory
from reil.teleop.window import TeleopQuit

TRAIN_MODES = ("step", "background", "none")
PREDICTION_INFO = "predicted_steps_to_takeover"
_store = jax.jit(buffer_add, donate_argnums=0)


class _Networks(NamedTuple):
    """What `Learner.value` reads of a `LearnerState`: the actor and the critics."""
    actor: dict
    critic: dict


@functools.partial(jax.jit, static_argnums=0)
def _steps_to_takeover(learner, actor, critic, obs):
    c = learner.config
    return steps_to_takeover(learner.value(_Networks(actor, critic), obs[None])[0], c.gamma, c.r_task_min)


def predict_takeover(learner, actor, critic, obs) -> float | None:
    """Agent steps to the next take-over predicted at one observation (`inf`: none predicted),
    from these actor and critic parameters; None for a learner without a critic, or whose task
    reward can be negative (the value is then no count of steps: reil.algorithms.takeover)."""
    if not learner.config.critic or learner.config.r_task_min <= 0:
        return None
    return float(_steps_to_takeover(learner, actor, critic, jax.numpy.asarray(obs, jax.numpy.float32)))


def _run_reporting(work, status: str = "") -> None:
    """Between-episode work without a window: run it, and say on stderr what took the time -
    a navigation learner's first compile and its epochs can take minutes on a CPU."""
    if not status:
        return work()
    import sys

    t0 = time.perf_counter()
    print(f"{status.rstrip('.')}...", file=sys.stderr, end="", flush=True)
    work()
    print(f" {time.perf_counter() - t0:.1f} s", file=sys.stderr, flush=True)


class ActorSnapshot:
    """The acting policy on fixed actor parameters, replaced only between episodes (`use`), with
    the critic's of the same learner state: the take-over prediction reads the networks it acts
    with. `prediction`: the one at the observation last acted on (None: none yet, or no critic)."""

    def __init__(self, learner, state):
        self.learner = learner
        self.prediction: float | None = None
        self.use(state)

    def use(self, state) -> None:
        """Act on `state`'s actor and predict with its critic (one read: the same update's)."""
        self.params, self.critic = state.actor, state.critic

    def reset(self) -> None:
        self.prediction = None

    def act(self, obs) -> np.ndarray:
        obs = jax.numpy.asarray(obs, jax.numpy.float32)
        action = np.asarray(self.learner.act(self.params, obs))
        self.prediction = predict_takeover(self.learner, self.params, self.critic, obs)
        return action


class PredictingPolicy(LearnerPolicy):
    """The learner's current policy ("step" mode: the state moves every step), which also
    predicts the take-over from the state it acted with (`ActorSnapshot.prediction`)."""

    prediction: float | None = None

    def reset(self) -> None:
        self.prediction = None

    def act(self, obs) -> np.ndarray:
        obs = jax.numpy.asarray(obs, jax.numpy.float32)
        state, learner = self.owner.state, self.owner.learner
        action = np.asarray(learner.act(state.actor, obs))
        self.prediction = predict_takeover(learner, state.actor, state.critic, obs)
        return action


@dataclass
class EpisodeResult:
    index: int
    steps: list[Step]
    quit: bool  # stopped by the person (the last step is stored as truncated)
    dataset_index: int | None


class Session:
    def __init__(self, env, supervisor, *, run_dir: RunDir | None = None, dataset: DatasetWriter | None = None,
                 train_mode: str = "step", agent=None, seed: int = 0, chunk: int = 100,
                 snapshot_every: int = 50, max_steps: int | None = None, between=None):
        if train_mode not in TRAIN_MODES:
            raise ValueError(f"train mode must be one of {', '.join(TRAIN_MODES)}, got {train_mode!r}")
        if run_dir is None and train_mode != "none":
            raise ValueError("a learning session needs a run directory")
        self.env, self.supervisor, self.rd, self.dataset = env, supervisor, run_dir, dataset
        self.train_mode = train_mode
        self.snapshot_every = snapshot_every
        """Background mode: steps between memory snapshots for the trainer (and the first as soon
        as the memory holds a minibatch), so that it trains during the first episode."""
        self._fed_at = -1  # env_steps of the latest snapshot
        self._prepared = False  # `prepare` compiled the update: the trainer's first chunk only runs
        self.max_steps = max_steps
        self.between = between if between is not None else _run_reporting
        """Runs between-episode work (`between(fn, status)`): directly, or a window's
        `run_while`, which keeps drawing and shows `status` meanwhile."""
        self.keep_info = False
        self.online: OnlineLearner | None = None
        self.trainer: BackgroundTrainer | None = None
        self.counters = {"episodes": 0, "env_steps": 0, "supervised_steps": 0, "wall_time_s": 0.0,
                         "success": False, "pretrain_steps": 0, "background_updates": 0}
        self.rates: list[float] = []
        self.seed = seed
        self.config: ReILConfig | None = None
        if run_dir is not None:
            self._load_learner()
            self._link_dataset()
        if dataset is not None and dataset.source is None:  # the provenance of the episodes it records
            dataset.begin_source(supervisor, algorithm=run_dir.run.get("algo") if run_dir is not None else None,
                                 seed=self.seed)
        act_dim = int(np.prod(env.action_space.shape))
        self.agent = agent if agent is not None else self._default_agent(act_dim)
        self.noise = StepNoise(self.seed, act_dim, start=self.counters["env_steps"])
        self.noise_std = self.config.exploration_noise if self.config is not None else 0.0
        self.noise_form = self.config.exploration_noise_form if self.config is not None else "additive"
        self._t_start = time.perf_counter() - self.counters["wall_time_s"]

    # ----------------------------------------------------------------- learner
    def _load_learner(self) -> None:
        from reil.interaction.train import open_learner

        run = self.rd.run
        self.config = ReILConfig.from_dict(run["config"])
        self.seed = int(run["seed"])
        self.online, counters = open_learner(self.rd, self.env, dataset=self.dataset)
        self.counters.update(counters)
        self.rates = [m["supervised_steps"] / max(m["length"], 1) for m in self.rd.read_metrics()]
        if self.train_mode == "background":
            self.trainer = BackgroundTrainer(self.online.learner, self.online.state, self.seed,
                                             updates_done=self.counters.get("background_updates", 0), chunk=self._chunk())
            self._updates_at_start = self.trainer.updates_done
            self._feed()

    def _link_dataset(self) -> None:
        """Checkpoint the dataset's episode count before the first episode into it, so that a
        kill after that episode's append but before its checkpoint is repaired on resume."""
        if self.dataset is None or self.counters.get("dataset") == self.dataset.link():
            return
        self.counters["dataset"] = self.dataset.link()
        self._checkpoint()

    def _checkpoint(self) -> None:
        self.rd.save_checkpoint((self.online.state, self.online.buffer), self.counters)

    def _default_agent(self, act_dim: int):
        return self._acting_policy() if self.online else ZeroAgent(act_dim)

    def _before_episode(self) -> None:
        if self.trainer is not None:
            self.agent.use(self.trainer.state)
        if hasattr(self.agent, "prediction"):  # the last episode's is not this one's
            self.agent.prediction = None

    @property
    def predicts(self) -> bool:
        """Whether the acting policy predicts take-overs (a learner with a critic)."""
        return (isinstance(self.agent, (ActorSnapshot, PredictingPolicy)) and bool(self.config.critic)
                and self.config.r_task_min > 0)

    @property
    def prediction_off(self) -> str | None:
        """Why nothing predicts take-overs (None: `predicts`), in the window's words."""
        if self.predicts:
            return None
        if self.config is None:
            return "no learner"
        if not self.config.critic:
            return "no critic"
        if self.config.r_task_min <= 0:
            return "not for a negative reward"
        return "not for this learner"  # navigation's: no per-step value

    @property
    def prediction(self) -> float | None:
        """Steps to the next take-over predicted at the observation the agent last acted on
        (`inf`: none predicted); None where nothing predicts (`predicts`) or before the first act."""
        return getattr(self.agent, "prediction", None)

    def _chunk(self) -> int:
        return max(1, min(100, self.config.updates_per_step * 2)) if self.config.updates_per_step else 1

    def _acting_policy(self):
        if self.train_mode == "background":
            return ActorSnapshot(self.online.learner, self.online.state)
        return PredictingPolicy(self.online)

    def _feed(self) -> None:
        rows = min(self.online.env_steps, self.config.buffer_capacity)
        self.trainer.feed(copy_memory(self.online.buffer), rows, self.online.env_steps)
        self._fed_at = self.online.env_steps

    def preparation(self) -> list[tuple[str, object]]:
        """What to compile before the first episode, as (label, work) stages, so that the
        learner trains from the first episode on rather than compiling during it: the acting
        step and the learner's update (a chunk run on a copy of the memory, its result
        discarded: the learner is unchanged). `reil teleop` runs them behind its "preparing
        the learner" screen; without them the first call of each compiles where it happens."""
        if self.online is None or self.train_mode == "none":
            return []
        obs_dim = self.online.learner.obs_dim

        def act() -> None:  # and the take-over prediction, computed with every act
            self.agent.act(np.zeros(obs_dim, np.float32))
            if hasattr(self.agent, "prediction"):
                self.agent.prediction = None

        def update() -> None:
            if self.train_mode == "background":
                t = self.trainer
                state, _ = self.online.learner.train(t.state, copy_memory(self.online.buffer),
                                                     jax.random.fold_in(t._key, 0), t.chunk)
            else:
                from reil.interaction.online import add_and_train

                from reil.interaction.seeding import train_key

                zero_a = np.zeros(self.online.learner.act_dim, np.float32)
                row = step_to_row(Step(obs=np.zeros(obs_dim, np.float32), action=zero_a, agent_action=zero_a, label=None,
                                       f_demo=0, f_demo_next=0, r_task=0.0, terminated=False, truncated=False,
                                       next_obs=np.zeros(obs_dim, np.float32), f_s=False))
                state, *_ = add_and_train(self.online.learner, self.online.state, copy_memory(self.online.buffer), row,
                                          train_key(self.seed, 0), self.config.updates_per_step)
            jax.block_until_ready(state)
            self._prepared = True

        return [("compiling the acting step", act), (f"compiling the learner's update ({self._update_size()})", update)]

    def _update_size(self) -> str:
        if self.train_mode == "background":
            return f"chunks of {self.trainer.chunk} updates"
        return f"{self.config.updates_per_step} updates per step"

    def prepare(self, run=None) -> list[float]:
        """Run `preparation()`: through `run(stages)` (a window's `prepare`), or here."""
        stages = self.preparation()
        if run is not None:
            return run(stages)
        out = []
        for _, fn in stages:
            t0 = time.perf_counter()
            fn()
            out.append(time.perf_counter() - t0)
        return out

    def _observe(self, step: Step) -> None:
        if self.online is None or self.train_mode == "none":
            return
        if self.train_mode == "step":
            self.online.observe(step)
            return
        self.online.buffer = _store(self.online.buffer, step_to_row(step, self.config.ask_cut))
        self.online.env_steps += 1
        n, batch = self.online.env_steps, self.config.batch_size
        if n - self._fed_at >= self.snapshot_every or (self._fed_at < batch <= n):
            self._feed()

    # ----------------------------------------------------------------- episodes
    def run_one(self, on_step=None) -> EpisodeResult:
        """One episode (or the part of it before the person quit); raises nothing on quit."""
        index = self.counters["episodes"]
        seed = episode_seed(self.seed, index)
        self._before_episode()
        steps: list[Step] = []
        predictions: list[float] = []

        def _on_step(s: Step) -> None:
            steps.append(s)
            p = self.prediction  # the agent acted at `s.obs` just before this step
            predictions.append(np.nan if p is None else p)
            self._observe(s)
            if on_step is not None:
                on_step(s)

        quit_, ep = False, None
        try:
            ep = run_episode(self.env, self.agent, self.supervisor, seed=seed, noise=self.noise,
                        noise_std=self.noise_std, noise_form=self.noise_form, max_steps=self.max_steps, on_step=_on_step,
                        keep_info=self.keep_info, asking=self.online.asking if self.online is not None else None)
        except TeleopQuit:
            quit_ = True
        ds_index = None
        if steps:
            if self.dataset is not None:
                cut = quit_ or (ep is not None and ep.cut)
                # infos[t] belongs to observations[t]: none at the last observation (no act there)
                pred = np.array(predictions + [np.nan], np.float32)
                ds_index = self.dataset.append_episode(steps, seed, truncate_last=cut, infos={PREDICTION_INFO: pred})
                if self.rd is not None:
                    self.counters["dataset"] = self.dataset.link()
            self._finish_episode(index, steps, quit_)
        return EpisodeResult(index, steps, quit_, ds_index)

    def _finish_episode(self, index: int, steps: list[Step], quit_: bool) -> None:
        f_demo = np.array([s.f_demo for s in steps], np.int8)
        self.rates.append(float(f_demo.sum()) / len(steps))
        wall = time.perf_counter() - self._t_start
        if self.rd is None:
            c = self.counters
            c["episodes"] += 1
            c["env_steps"] += len(steps)
            c["supervised_steps"] += int(f_demo.sum())
            c["wall_time_s"] = wall
            return
        from reil.interaction.train import TrainingDiverged, end_episode
        from reil.tasks import TASKS

        if self.trainer is not None:
            self._feed()
            self.online.state = self.trainer.state
            self.counters["background_updates"] = self.trainer.updates_done
        if not self.online.all_finite():
            raise TrainingDiverged(f"a loss became NaN/inf during episode {index}; the last good checkpoint is kept")
        task = TASKS.get(self.rd.run.get("task"))
        end_episode(self.rd, self.online, self.counters, index=index, f_demo=f_demo,
                    terminated=bool(steps[-1].terminated), metrics=self._metrics(),
                    extra={"stopped_by_person": quit_}, wall_time_s=wall,
                    success_len=task.success_len if task is not None else None)

    def _metrics(self) -> dict:
        if self.trainer is not None:
            return {k: float(v) for k, v in self.trainer.metrics.items()}
        return self.online.scalar_metrics() if self.online is not None else {}

    def learner_status(self) -> str:
        """What the learner is doing now, as "<phase>: detail" (phases: compiling, waiting,
        training, behind, idle, off); every number in it moves while the session runs."""
        if self.online is None or self.train_mode == "none":
            return "off: this session does not learn"
        n, batch = self.online.env_steps, self.config.batch_size
        rows = min(n, self.config.buffer_capacity)
        if rows < batch:
            return f"waiting: first update after {batch} stored steps ({rows} so far)"
        if self.trainer is None:  # "step": the updates run inside each step
            done = (n - batch + 1) * self.config.updates_per_step
            return f"training: {self.config.updates_per_step} updates per step, {done} updates"
        t = self.trainer
        done, owed = t.updates_done, max(t.ratio * n - t.updates_done, 0)
        if t.training and not self._prepared and done == self._updates_at_start:
            return f"compiling: the first update ({owed} updates owed)"
        if t.training:
            return f"training: {done} updates, {owed} behind"
        if owed >= t.chunk:
            return f"behind: {done} updates, {owed} owed (next snapshot in {self._fed_at + self.snapshot_every - n} steps)"
        return f"idle: {done} updates, up to date"

    def close(self) -> None:
        try:
            if self.trainer is not None:
                self.trainer.stop()
        finally:
            if self.rd is not None:
                self.rd.close()
            self.supervisor.close()
            self.env.close()


def open_run(task: str, algo: str, seed: int, run_dir, overrides: dict | None = None) -> tuple[RunDir, bool]:
    """The run directory to continue (it exists: same learner) or a new one; returns (rd, resumed)."""
    from pathlib import Path

    from reil.interaction.train import new_run

    if run_dir is not None and (Path(run_dir) / "run.json").exists():
        rd = RunDir.open(run_dir)
        if rd.run.get("task") != task:
            raise ValueError(f"run directory {run_dir} holds task {rd.run.get('task')!r}, not {task!r}")
        return rd, True
    return new_run(task, algo, seed, run_dir, overrides), False
