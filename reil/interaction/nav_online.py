"""Online and offline interactive imitation learning on the navigation tasks (SPEC 4) with the
sequence learner (`reil.algorithms.sequence`, MimeticSNAIL actor and critics).

Online protocol, per episode:

1. `run_episode` (the one interaction loop) with a `SequenceAgent` and `NavSupervisor`;
2. the episode is packed with the demonstration it was conditioned on into one sequence
   `[demo, episode, s_{T+1}]` and stored in the sequence memory;
3. `train_epochs` runs the between-episode schedule (`epochs_per_episode` passes over the
   stored sequences);
4. the per-episode metrics of `reil.metrics.nav` are recorded.

Which demonstration conditions an episode (`NavSettings.demo`):

- "last-success" (default): none until the task has had a successful episode, then the most
  recent successful episode of that task, as executed (supervisor frames included, with their
  `f_demo`). SPEC 4: the agent receives no demonstration before RL begins; with a supervisor
  that prevents failures most episodes succeed, so this is usually the previous episode, the
  closest on-robot analogue of "show it what the task looks like" that needs no extra
  supervisor time.
- "expert": one whole-task supervisor demonstration per task, recorded before RL begins (its
  steps are counted in `demo_steps`, not in the episodes' supervised steps). This departs from
  SPEC 4's single-task protocol; it is what multi-task mode needs, because there the
  demonstration is what tells the model which task it is doing.
- "none": never conditioned.

The stored sequence pairs an episode with the demonstration it was acted on, so training sees
exactly the context the policy saw.

Offline protocol (`train_offline` + `evaluate`): a fresh learner trained for a number of epochs
over all stored sequences, then evaluated in the simulator with the supervisor still watching
(as the paper's offline rows report supervised steps), no learning during evaluation.

An online run given a `run_dir` keeps it in `reil train`'s layout (`reil.data.rundir`): after
every episode one metrics row (its `row` is the protocol's row), TensorBoard scalars and an
atomic checkpoint of the learner state, the demonstrations, the PRNG key and the sequence memory.
Called again with the same directory, the run continues from the last finished episode exactly
as if it had not stopped; a finished run returns at once, memory included, which is how offline
mode reuses online data without acting again.
"""
from __future__ import annotations

import functools
import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, ClassVar, NamedTuple, Sequence

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np

import reil
from reil.algorithms.config import make_config
from reil.algorithms.sequence import (
    SequenceLearner, SequenceMemory, SequencePolicy, pack_sequence, sequence_memory_add, sequence_memory_init,
)
from reil.data.rundir import RunDir
from reil.interaction.loop import Episode, Step, ZeroAgent, run_episode
from reil.metrics.nav import episode_metrics
from reil.supervisors.base import AlwaysInControl
from reil.supervisors.nav import takeovers

NAV_ENVS = {"oa": "reil/NavObstacleAvoidance-v0", "th": "reil/NavTargetHitting-v0"}
OBS_SHAPE = (30, 40, 3)
MAX_STEPS = 75
TF_THRESHOLD = 0.5
DEMO_CHOICES = ("last-success", "expert", "none")


@dataclass(frozen=True)
class NavSettings:
    """Sizes of one run. Defaults are the paper's (SPEC 4, 5); smaller values are for CPU runs
    and are recorded with every result."""

    latent: int = 100
    tc_length: int = 75
    tc_filters: int = 30
    critic_hidden: int = 100
    prev_action: bool = False
    batch_size: int | None = None
    """None: the paper's nav batch (32)."""
    epochs_per_episode: int | None = None
    """None: the paper's 10."""
    chunk_blocks: int = 4
    length_buckets: int = 1
    """Updates compute over their minibatch cut after its longest sequence, rounded up to one of
    this many lengths (`SequenceLearner.length_buckets`; 1: the whole 151-frame slots). The same
    maths on fewer frames, but each cut length compiles once, and a minibatch is cut only as far
    as its longest sequence. On a finished 100-episode TH memory 8 lengths take 0.69 of the time
    per block, after 108 s of compiling; on OA every draw needs all 151 frames. It stays opt-in:
    the cuts change rounding, so the default keeps committed results reproducible (docs/snail.md)."""
    demo: str = "last-success"
    max_steps: int = MAX_STEPS

    SPEED_ONLY: ClassVar[tuple[str, ...]] = ("length_buckets",)
    """Settings that change how fast updates run, not the protocol, so a run may be continued with
    other values (`online_run_dir`) and merged into one table (`reil bench nav --merge`).
    length_buckets only skips padding. Not chunk_blocks: the number of chunks sets how the PRNG
    key is split, so it changes which minibatches are drawn."""

    @classmethod
    def protocol(cls, settings: dict) -> dict:
        """A settings dict (`to_dict`) without the `SPEED_ONLY` ones: what decides which run it is."""
        return {k: v for k, v in settings.items() if k not in cls.SPEED_ONLY}

    def __post_init__(self):
        if self.demo not in DEMO_CHOICES:
            raise ValueError(f"demo must be one of {', '.join(DEMO_CHOICES)}, got {self.demo!r}")
        if self.length_buckets < 1:
            raise ValueError(f"length_buckets must be >= 1, got {self.length_buckets}")

    @property
    def seq_len(self) -> int:
        # a demonstration is itself at most one episode long
        demo = 0 if self.demo == "none" else self.max_steps
        return demo + self.max_steps + 1

    def to_dict(self) -> dict:
        return asdict(self)


def make_learner(algo: str, settings: NavSettings) -> SequenceLearner:
    over = {}
    if settings.batch_size is not None:
        over["batch_size"] = settings.batch_size
    if settings.epochs_per_episode is not None:
        over["epochs_per_episode"] = settings.epochs_per_episode
    config = make_config(algo, "nav", **over)
    if config.pretrain_demo_steps or config.pretrain_updates:
        raise ValueError(f"{algo}: BC pre-training is not implemented for the navigation protocol")
    return SequenceLearner(config, obs_shape=OBS_SHAPE, act_dim=2, latent=settings.latent,
                           tc_length=settings.tc_length, tc_filters=settings.tc_filters,
                           critic_hidden=settings.critic_hidden, prev_action=settings.prev_action,
                           chunk_blocks=settings.chunk_blocks, length_buckets=settings.length_buckets)


@functools.lru_cache(maxsize=None)
def init_fn(learner: SequenceLearner):
    """`jit(learner.init)`, one per learner description: runs and evaluations of one
    configuration compile it once."""
    return jax.jit(learner.init)


def make_env(task: str):
    if task not in NAV_ENVS:
        raise ValueError(f"unknown navigation task {task!r}; choose from {', '.join(NAV_ENVS)}")
    import reil.envs  # noqa: F401  (registers the environments)

    return gym.make(NAV_ENVS[task], render_mode="rgb_array")


# ---------------------------------------------------------------------- the agent adapter
class SequenceAgent:
    """`SequencePolicy` behind the loop's `Agent` interface (`reset()`, `act(obs)`).

    The loop does not pass `f_demo_{t-1}`, so the adapter learns who drove each step from the
    loop itself: pass `agent.observe` as `run_episode(..., on_step=agent.observe)` (or call it
    from your own `on_step`). `observe(step)` stores `step.f_demo` and the executed `step.action`,
    which the next `act` feeds as `f_demo_prev` / `prev_action`. Without `observe` every step
    would look agent-driven. `last_p_tf` is the policy's `P(f_tf)` of the latest `act`.
    """

    def __init__(self, policy: SequencePolicy, demo: dict | None = None):
        self.policy, self.demo = policy, demo
        self.reset()

    def reset(self) -> None:
        self.policy.reset(self.demo)
        self.f_demo_prev, self.prev_action = 0.0, None
        self.last_p_tf = 0.0
        self.fed: list[float] = []  # f_demo_prev actually fed per step (for checks)
        self.p_tf: list[float] = []

    def act(self, obs) -> np.ndarray:
        a, p = self.policy.act(obs, self.f_demo_prev, self.prev_action)
        self.fed.append(self.f_demo_prev if len(self.fed) else 0.0)
        self.last_p_tf = p
        self.p_tf.append(p)
        return a

    def observe(self, step: Step) -> None:
        self.f_demo_prev = float(step.f_demo)
        self.prev_action = np.asarray(step.action, np.float32)


# ---------------------------------------------------------------------- episode records
def episode_record(ep: Episode) -> dict:
    """The NumPy dict `pack_sequence` takes (obs has T + 1 frames: the last is `s_{T+1}`)."""
    s = ep.steps
    return dict(
        obs=np.stack([x.obs for x in s] + [s[-1].next_obs]),
        action=np.stack([x.action for x in s]).astype(np.float32),
        r_task=np.array([x.r_task for x in s], np.float32),
        terminated=np.array([x.terminated for x in s], np.float32),
        f_demo=np.array([x.f_demo for x in s], np.float32),
        f_s=np.array([x.f_s for x in s], np.float32),
    )


def as_demo(record: dict) -> dict:
    """A stored episode as a demonstration: its T frames (not the bootstrap frame)."""
    return dict(obs=record["obs"][:-1], action=record["action"], f_demo=record["f_demo"], f_s=record["f_s"])


def pad_demo(demo: dict | None, max_steps: int) -> dict:
    """A demonstration (or none) in fixed shapes, `max_steps` frames: checkpoints need a template of
    known shapes before they read anything."""
    out = dict(obs=np.zeros((max_steps,) + OBS_SHAPE, np.uint8), action=np.zeros((max_steps, 2), np.float32),
               f_demo=np.zeros(max_steps, np.float32), f_s=np.zeros(max_steps, np.float32))
    if demo is not None:
        for k in out:
            out[k][:len(demo["action"])] = demo[k]
    return out


def unpad_demo(padded: dict, demo_len: int) -> dict | None:
    """`pad_demo` undone; `demo_len` -1 means there was none."""
    if demo_len < 0:
        return None
    return {k: np.asarray(v)[:demo_len] for k, v in padded.items()}


def nav_metrics(ep: Episode) -> dict:
    """`reil.metrics.nav.episode_metrics` of one loop episode (labels on agent steps)."""
    acts = np.stack([s.action for s in ep.steps])
    agent = np.stack([s.agent_action for s in ep.steps])
    labels = np.stack([np.full(2, np.nan) if s.label is None else s.label for s in ep.steps])
    return episode_metrics(acts, ep.f_demo, agent, labels)


def episode_takeovers(ep: Episode) -> list[dict]:
    """Where and why the supervisor took over (`reil.supervisors.nav.takeovers`): the rows keep
    it so that a table's supervised steps can be traced to the `D_good` bound behind them."""
    return takeovers([st.info for st in ep.steps], [st.f_demo for st in ep.steps])


def _outcome(ep: Episode) -> dict:
    info = ep.steps[-1].info
    return {"success": bool(info.get("success", False)), "failure": info.get("failure") or None}


def supervisor_record(env, supervisor, seed: int, max_steps: int = MAX_STEPS) -> dict:
    """One whole-task supervisor episode (the supervisor drives every step) as a record."""
    ep = run_episode(env, ZeroAgent(2), AlwaysInControl(supervisor), seed=seed, max_steps=max_steps, keep_info=True)
    return episode_record(ep)


def expert_demo(task: str, env, supervisor, seed: int, max_steps: int = MAX_STEPS) -> dict:
    """One whole-task supervisor demonstration (at most `max_steps`: the sequences leave room for
    a demonstration of one episode's length)."""
    return as_demo(supervisor_record(env, supervisor, seed, max_steps))


def expert_memory(task: str, n: int, settings: NavSettings, seed: int = 77_000) -> SequenceMemory:
    """`n` whole-task supervisor episodes of `task` as a sequence memory (no demonstration part):
    offline behaviour-cloning data."""
    env, sup = make_env(task), _supervisor()
    memory = sequence_memory_init(n, settings.seq_len, OBS_SHAPE, 2, obs_dtype=jnp.uint8)
    try:
        for i in range(n):
            rec = supervisor_record(env, sup, seed + i, settings.max_steps)
            memory = sequence_memory_add(memory, pack_sequence(None, rec, settings.seq_len))
    finally:
        env.close()
    return memory


# ---------------------------------------------------------------------- between episodes
def store_and_train(learner: SequenceLearner, state, memory: SequenceMemory, record: dict, demo: dict | None, key,
                    seq_len: int, *, train: bool = True):
    """Steps 2 and 3 of the online protocol, shared by `run_online` and the teleop / record
    sessions: store `[demo, episode]` as one sequence, then the between-episode epochs over
    every stored sequence. Returns `(state, memory, metrics)` (`metrics` None without updates)."""
    memory = sequence_memory_add(memory, pack_sequence(demo, record, seq_len))
    metrics = None
    if train:
        state, metrics = learner.train_epochs(state, memory, key, n_episodes=int(memory.size))
        jax.block_until_ready(state.actor)
    return state, memory, metrics


def next_demo(settings: NavSettings, demo: dict | None, record: dict, success: bool) -> dict | None:
    """The demonstration that conditions the task's next episode ("last-success": this episode,
    as executed, if it succeeded; otherwise unchanged)."""
    if settings.demo == "last-success" and success:
        return as_demo(record)
    return demo


# ---------------------------------------------------------------------- online
@dataclass
class NavRun:
    """What an online (or evaluation) run leaves: per-episode rows, the learner and its memory."""

    algo: str
    tasks: tuple[str, ...]
    seed: int
    settings: NavSettings
    episodes: list[dict] = field(default_factory=list)
    state: object = None
    memory: SequenceMemory | None = None
    learner: SequenceLearner | None = None
    demos: dict = field(default_factory=dict)
    wall_s: float = 0.0
    """Seconds, over every process that worked on the run (`run_dir`)."""
    restored: int = 0
    """Episodes loaded from `run_dir`'s checkpoint rather than run by this call."""


def _supervisor():
    from reil.supervisors.nav import NavSupervisor

    return NavSupervisor()


class _Saved(NamedTuple):
    """An online run's checkpoint, as `end_episode` takes it (`state`, `buffer`)."""

    state: tuple  # (learner state, {task: padded demonstration}, PRNG key)
    buffer: SequenceMemory


def online_run_dir(path, algo: str, tasks: Sequence[str], seed: int, n_episodes: int,
                   settings: NavSettings) -> RunDir:
    """The run directory of one online run: a new one, or `path` itself if it holds this same run
    (algorithm, tasks, seed, episode count, sizes, config). Anything else is refused: continuing a
    different run would mix two protocols in one memory."""
    spec = {"task": ",".join(tasks), "algo": algo, "seed": int(seed), "budget": None,
            "config": make_learner(algo, settings).config.to_dict(),
            "nav": {"protocol": "online", "episodes": int(n_episodes), "settings": settings.to_dict(),
                    "memory_capacity": max(int(n_episodes), 1)}}
    path = Path(path)
    if not (path / "run.json").exists():
        return RunDir.create(path, {**spec, "reil_version": reil.__version__})
    rd = RunDir.open(path)
    want, have = json.loads(json.dumps(spec)), json.loads(json.dumps(rd.run))  # as it reads back
    for run in (want, have):  # speed knobs change how fast a run goes, not which run it is
        run["nav"]["settings"] = NavSettings.protocol(run["nav"]["settings"])
    diff = [k for k in want if have.get(k) != want[k]]
    if diff:
        raise ValueError(f"{path} holds another run (it differs in {', '.join(diff)}); "
                         "choose another directory")
    return rd


def run_online(algo: str, tasks: Sequence[str], n_episodes: int, seed: int = 0, settings: NavSettings | None = None,
               *, progress: Callable[[NavRun], None] | None = None, train: bool = True, run_dir=None) -> NavRun:
    """Online IIL: `n_episodes` episodes, tasks alternating in the order given (multi-task when
    there are several), training between episodes. Returns a `NavRun` (rows: the four metrics
    plus task, success, failure, p_tf_max, times, memory size). `progress(run)` is called after
    every episode (`run.episodes[-1]` is its row). With `run_dir` the run is checkpointed after
    every episode and continued from there when called again (module docstring)."""
    from reil.interaction.train import end_episode

    settings = settings or NavSettings()
    tasks = tuple(tasks)
    learner = make_learner(algo, settings)
    state = init_fn(learner)(jax.random.PRNGKey(seed))
    memory = sequence_memory_init(max(n_episodes, 1), settings.seq_len, OBS_SHAPE, 2, obs_dtype=jnp.uint8)
    rd = None if run_dir is None else online_run_dir(run_dir, algo, tasks, seed, n_episodes, settings)
    envs = {t: make_env(t) for t in dict.fromkeys(tasks)}
    sup = _supervisor()
    demos: dict[str, dict | None] = {t: None for t in envs}
    key = jax.random.PRNGKey(seed + 1)
    counters = {"episodes": 0, "env_steps": 0, "supervised_steps": 0, "wall_time_s": 0.0}
    rows: list[dict] = []
    if rd is not None and rd.checkpoint_path.exists():
        # end_episode saves the tuple `(saved.state, saved.buffer)`
        template = ((state, {t: pad_demo(None, settings.max_steps) for t in envs}, key), memory)
        tree, counters = rd.load_checkpoint(template)
        (state, padded, key), memory = jax.tree.map(jnp.asarray, tree)
        demos = {t: unpad_demo(padded[t], counters["demo_len"][t]) for t in envs}
        rd.truncate_metrics(counters["episodes"])
        rows = [m["row"] for m in rd.read_metrics()]
    elif settings.demo == "expert":
        for i, t in enumerate(envs):
            demos[t] = expert_demo(t, envs[t], sup, seed=10_000 * (seed + 1) + i, max_steps=settings.max_steps)
    run = NavRun(algo, tasks, seed, settings, episodes=rows, learner=learner, demos=demos,
                 wall_s=counters["wall_time_s"], restored=len(rows))
    n_before, wall_before, t_run = run.restored, counters["wall_time_s"], time.perf_counter()
    try:
        for i in range(n_before, n_episodes):
            task = tasks[i % len(tasks)]
            demo = demos[task]
            agent = SequenceAgent(learner.policy(state, capacity=settings.seq_len), demo)
            ep = run_episode(envs[task], agent, sup, seed=1000 * seed + i, max_steps=settings.max_steps,
                             on_step=agent.observe, keep_info=True)
            rec = episode_record(ep)
            out = _outcome(ep)
            t0 = time.perf_counter()
            key, k = jax.random.split(key)
            state, memory, metrics = store_and_train(learner, state, memory, rec, demo, k, settings.seq_len,
                                                     train=train)
            demos[task] = next_demo(settings, demo, rec, out["success"])
            row = {"episode": i, "task": task, **nav_metrics(ep), **out,
                   "takeovers": episode_takeovers(ep),
                   "demo_len": 0 if demo is None else len(demo["action"]), "p_tf_max": float(max(agent.p_tf)),
                   "memory_size": int(memory.size), "episode_wall_s": ep.wall_time_s,
                   "train_wall_s": time.perf_counter() - t0}
            run.episodes.append(row)
            run.wall_s = wall_before + time.perf_counter() - t_run
            if rd is not None:
                counters["demo_len"] = {t: -1 if d is None else len(d["action"]) for t, d in demos.items()}
                saved = _Saved((state, {t: pad_demo(d, settings.max_steps) for t, d in demos.items()}, key), memory)
                end_episode(rd, saved, counters, index=i, f_demo=ep.f_demo, terminated=bool(ep.steps[-1].terminated),
                            metrics={name: float(v) for name, v in (metrics or {}).items()},
                            extra={"row": row}, wall_time_s=run.wall_s)
            if progress is not None:
                progress(run)
    finally:
        for e in envs.values():
            e.close()
        if rd is not None:
            rd.close()
    run.state, run.memory = state, memory
    if len(run.episodes) > n_before:  # a finished run that was only loaded keeps its recorded time
        run.wall_s = wall_before + time.perf_counter() - t_run
    return run


# ---------------------------------------------------------------------- offline
def merge_memories(memories: Sequence[SequenceMemory]) -> SequenceMemory:
    """One memory holding the stored sequences of all `memories` (all of one `seq_len`)."""
    parts = [jax.tree.map(lambda a, n=int(m.size): a[:n], m.data) for m in memories]
    data = jax.tree.map(lambda *xs: jnp.concatenate(xs), *parts)
    n = int(data.ep_len.shape[0])
    return SequenceMemory(data, jnp.asarray(n, jnp.int32), jnp.asarray(0, jnp.int32))


def offline_updates(learner: SequenceLearner, n_episodes: int, epochs: int) -> int:
    """Updates `train_offline` runs: `epochs` passes of `ceil(n_episodes / batch)` minibatches,
    rounded up to whole compiled chunks."""
    return learner.n_chunks(epochs * math.ceil(n_episodes / learner.config.batch_size)) * learner.updates_per_chunk


def train_offline(algo: str, memory: SequenceMemory, epochs: int, seed: int = 0,
                  settings: NavSettings | None = None,
                  progress: Callable[[int, int, dict], None] | None = None):
    """A fresh learner trained for `epochs` passes over `memory` (one pass: `ceil(N / batch)`
    minibatches, the online schedule's epoch). Returns `(learner, state, wall_s)`.
    `progress(done, total, metrics)` is called after every compiled chunk: updates done and in
    all (whole chunks: the requested count rounded up), and the losses and Q of the chunk's
    last block as floats."""
    settings = settings or NavSettings()
    learner = make_learner(algo, settings)
    state = init_fn(learner)(jax.random.PRNGKey(10_000 + seed))
    n_chunks = learner.n_chunks(offline_updates(learner, int(memory.size), epochs))
    per_chunk = learner.updates_per_chunk
    t0 = time.perf_counter()
    key = jax.random.PRNGKey(20_000 + seed)
    for i, k in enumerate(jax.random.split(key, n_chunks) if n_chunks else ()):
        state, metrics = learner.train_chunk(state, memory, k)
        if progress is not None:  # floats: reports finished work, not queued work
            progress((i + 1) * per_chunk, n_chunks * per_chunk, {m: float(v) for m, v in metrics.items()})
    jax.block_until_ready(state.actor)
    return learner, state, time.perf_counter() - t0


def evaluate(learner: SequenceLearner, state, tasks: Sequence[str], n_episodes: int, seed: int = 0,
             settings: NavSettings | None = None, demos: dict | None = None,
             on_episode: Callable[[Episode], None] | None = None) -> list[dict]:
    """Episodes of a fixed policy with the supervisor watching (it still takes over; labels on
    agent steps give the action error). Seeds differ from the online run's. Conditioned on
    `demos[task]` where given, then on its own latest successful episode ("last-success").
    `on_episode` sees each finished `Episode` (its steps), for figures beyond the rows."""
    settings = settings or NavSettings()
    tasks = tuple(tasks)
    envs = {t: make_env(t) for t in dict.fromkeys(tasks)}
    demos = dict(demos or {})
    sup = _supervisor()
    policy = learner.policy(state, capacity=settings.seq_len)
    rows = []
    try:
        for i in range(n_episodes):
            task = tasks[i % len(tasks)]
            demo = None if settings.demo == "none" else demos.get(task)
            agent = SequenceAgent(policy, demo)
            ep = run_episode(envs[task], agent, sup, seed=500_000 + 1000 * seed + i, max_steps=settings.max_steps,
                             on_step=agent.observe, keep_info=True)
            if on_episode is not None:
                on_episode(ep)
            out = _outcome(ep)
            if settings.demo == "last-success" and out["success"]:
                demos[task] = as_demo(episode_record(ep))
            rows.append({"episode": i, "task": task, **nav_metrics(ep), **out, "takeovers": episode_takeovers(ep),
                         "p_tf_max": float(max(agent.p_tf)), "episode_wall_s": ep.wall_time_s})
    finally:
        for e in envs.values():
            e.close()
    return rows


# ---------------------------------------------------------------------- task queue
class _SwitchWhenDone(gym.Wrapper):
    """Ends the episode (truncated) once the agent's `P(f_tf)` for the executed step exceeds the
    threshold or the supervisor signals `f_s`, and says which fired."""

    def __init__(self, env, agent, supervisor, threshold: float):
        super().__init__(env)
        self.agent, self.sup, self.threshold = agent, supervisor, threshold
        self.fired: str | None = None

    def reset(self, **kw):
        self.fired = None
        return self.env.reset(**kw)

    def step(self, action):
        obs, r, term, trunc, info = self.env.step(action)
        if getattr(self.agent, "last_p_tf", 0.0) > self.threshold:
            self.fired = "f_tf"
        elif self.sup.task_done(obs, info):
            self.fired = "f_s"
        return obs, r, term, trunc or self.fired is not None, info


def run_task_queue(queue: Sequence[tuple[str, object, dict | None]], agent, supervisor, *, seed: int = 0,
                   max_steps: int = MAX_STEPS, threshold: float = TF_THRESHOLD,
                   on_step: Callable[[Step], None] | None = None) -> list[dict]:
    """Run the tasks of `queue` (`(name, env, demo)` each) in order with one agent: each task's
    demonstration is given to the agent (`agent.demo`, read by `SequenceAgent.reset`), and the
    next task starts as soon as the agent raises `f_tf` (`P > threshold`) or the supervisor
    signals `f_s`. A task that ends otherwise (failure, time limit) is reported with
    `switched_by=None`, and the queue still moves on. `agent.observe` is called per step when
    the agent has one."""
    out = []
    for i, (name, env, demo) in enumerate(queue):
        if hasattr(agent, "demo"):
            agent.demo = demo
        wrapped = _SwitchWhenDone(env, agent, supervisor, threshold)

        def step_hook(step, _a=agent):
            if hasattr(_a, "observe"):
                _a.observe(step)
            if on_step is not None:
                on_step(step)

        ep = run_episode(wrapped, agent, supervisor, seed=seed + i, max_steps=max_steps, on_step=step_hook,
                         keep_info=True)
        last = ep.steps[-1]
        out.append({"index": i, "task": name, "steps": len(ep), "switched_by": wrapped.fired,
                    "success": bool(last.info.get("success", False)), "failure": last.info.get("failure") or None,
                    "supervised_steps": ep.supervised_steps})
    return out


__all__ = ["NAV_ENVS", "NavSettings", "NavRun", "SequenceAgent", "make_learner", "make_env",
           "episode_record", "as_demo", "store_and_train", "next_demo", "nav_metrics", "expert_demo", "supervisor_record",
           "expert_memory", "pad_demo", "unpad_demo", "online_run_dir", "run_online", "merge_memories",
           "train_offline", "evaluate", "run_task_queue", "TF_THRESHOLD"]
