"""The navigation protocol (SPEC 4), its one home: the sequence learner
(`reil.algorithms.sequence`, MimeticSNAIL actor and critics) on the simulated robot's tasks.

Every navigation command runs through here: `reil train nav-oa|nav-th` and `reil bench nav`
(`run_online`), `reil teleop nav` / `reil record nav` (`NavRun` driven by
`reil.teleop.nav.NavSession`), `reil train --offline` on a navigation dataset
(`train_offline_dataset`), `reil eval` (`evaluate_run`) and `reil run --tasks`
(`run_task_queue`). Every random number comes from `reil.interaction.seeding`'s named streams.

Online protocol, per episode:

1. `run_episode` (the one interaction loop) with a `SequenceAgent` and the supervisor;
2. the critic's take-over predictor is scored on the episode, before any update
   (`predictor_record`, `NavSettings.predictor`; `predictor_report` sums a run up); the episode
   is packed with the demonstration it was conditioned on into one sequence
   `[demo, episode, s_{T+1}]` and stored in the sequence memory;
3. `train_epochs` runs the between-episode schedule (`epochs_per_episode` passes over the
   stored sequences), keyed by `epochs_key(seed, episode)`;
4. the per-episode metrics of `reil.metrics.nav` are recorded, and the run directory is
   checkpointed.

Which demonstration conditions an episode (`NavSettings.demo`):

- "last-success" (default): none until the task has had a successful episode, then the most
  recent successful episode of that task, as executed (supervisor frames included, with their
  `f_demo`). SPEC 4: the agent receives no demonstration before RL begins; with a supervisor
  that prevents failures most episodes succeed, so this is usually the previous episode, the
  closest on-robot analogue of "show it what the task looks like" that needs no extra
  supervisor time.
- "expert": one whole-task supervisor demonstration per task, recorded before RL begins (its
  steps are not counted in the episodes' supervised steps). This departs from SPEC 4's
  single-task protocol; it is what multi-task mode needs, because there the demonstration is
  what tells the model which task it is doing. Only the simulated supervisor can give it.
- "none": never conditioned.

Offline protocol (`train_offline` + `evaluate`): a fresh learner trained for a number of epochs
over all stored sequences, then evaluated in the simulator with the supervisor still watching
(as the paper's offline rows report supervised steps), no learning during evaluation.

One run directory layout (`reil.data.rundir`) for every producer. `run.json` holds `task`
(`nav-oa`, or `nav-oa,nav-th` for a multi-task run), `algo`, `seed`, the resolved `config`,
and a `nav` block: `protocol` (who made it: "online", "teleop", "record", "offline"), `tasks`,
`settings` (`NavSettings`), `memory_capacity`, `episodes` (online: the run's length). After
every episode: one metrics row (`reil.interaction.train.end_episode`'s, with the protocol's
row under `row`), TensorBoard scalars, and an atomic checkpoint of
`((learner state, {task: padded demonstration}), sequence memory)`, whose counters add
`demo_len` (`{task: length}`, -1: none yet). An online run continues from its last finished
episode exactly as if it had not stopped; a finished one returns at once, memory included,
which is how `reil bench nav`'s offline mode reuses online data without acting again.
"""
from __future__ import annotations

import functools
import json
import math
import time
from pathlib import Path
from typing import Callable, NamedTuple, Sequence

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np

import reil
from reil.algorithms.config import make_config
from reil.algorithms.sequence import (
    SequenceLearner, SequenceMemory, SequencePolicy, model_inputs, pack_sequence, sequence_memory_add,
    sequence_memory_init, stack_sequences,
)
from reil.algorithms.takeover import value_threshold
from reil.data.rundir import RunDir, RunDirError
from reil.interaction.loop import Episode, Step, ZeroAgent, run_episode
from reil.interaction.seeding import (
    demo_episode_seed, episode_seed, epochs_key, eval_episode_seed, learner_key, offline_key, queue_episode_seed,
)
from reil.metrics.nav import episode_metrics
from reil.metrics.takeover import BIN_STEPS, KS, episode_counts, precision_recall, steps_to_event
from reil.supervisors.base import AlwaysInControl
from reil.protocols.nav_settings import (  # noqa: F401 - the settings and options are part of this protocol
    MAX_STEPS, MEMORY_CAPACITY, NAV_ENVS, OBS_SHAPE, PRESETS, PROTOCOLS, TEACHABLE_DEMOS, TF_THRESHOLD, NavSettings,
    add_nav_options, given_nav_options, nav_settings, parse_tasks, task_name,
)
from reil.supervisors.nav import takeovers

def make_learner(algo: str, settings: NavSettings) -> SequenceLearner:
    config = make_config(algo, "nav", **{**settings.config, "batch_size": settings.batch_size,
                                         "epochs_per_episode": settings.epochs_per_episode})
    if config.pretrain_demo_steps or config.pretrain_updates:
        raise ValueError(f"{algo}: BC pre-training is not implemented for the navigation protocol")
    return SequenceLearner(config, obs_shape=OBS_SHAPE, act_dim=2, latent=settings.latent,
                           tc_length=settings.tc_length, tc_filters=settings.tc_filters,
                           critic_hidden=settings.critic_hidden, prev_action=settings.prev_action,
                           chunk_blocks=settings.chunk_blocks, length_buckets=settings.length_buckets,
                           bc_form=settings.bc_form, critic_action=settings.critic_action,
                           schedule=settings.schedule, replay_decay=settings.replay_decay)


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


def make_supervisor():
    from reil.supervisors.nav import NavSupervisor

    return NavSupervisor()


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


def demo_len(demo: dict | None) -> int:
    return 0 if demo is None else len(demo["action"])


def nav_metrics(ep: Episode) -> dict:
    """`reil.metrics.nav.episode_metrics` of one loop episode (labels on agent steps)."""
    acts = np.stack([s.action for s in ep.steps])
    agent = np.stack([s.agent_action for s in ep.steps])
    labels = np.stack([np.full(2, np.nan) if s.label is None else s.label for s in ep.steps])
    return episode_metrics(acts, ep.f_demo, agent, labels)


def episode_takeovers(ep: Episode) -> list[dict]:
    """Where and why the supervisor took over (`reil.supervisors.nav.takeovers`): the rows keep
    it so that a table's supervised steps can be traced to the `D_good` bound behind them. A real
    robot (`reil.robots.ros2`) has no simulator state to judge by: there `why` is None."""
    infos, f = [st.info for st in ep.steps], [st.f_demo for st in ep.steps]
    if all("room" in i for i in infos):
        return takeovers(infos, f)
    return [{"start": j, "steps": next((k for k in range(j, len(f)) if not f[k]), len(f)) - j, "why": None}
            for j in range(len(f)) if f[j] and (j == 0 or not f[j - 1])]


def outcome(ep: Episode) -> dict:
    info = ep.steps[-1].info
    return {"success": bool(info.get("success", False)), "failure": info.get("failure") or None}


def episode_row(ep: Episode, index: int, task: str, agent=None) -> dict:
    """The protocol's row of one episode: the four metrics, outcome, take-overs, `P(f_tf)`."""
    p_tf = getattr(agent, "p_tf", None)
    return {"episode": index, "task": task, **nav_metrics(ep), **outcome(ep), "takeovers": episode_takeovers(ep),
            "p_tf_max": float(max(p_tf)) if p_tf else None, "episode_wall_s": ep.wall_time_s}


# ---------------------------------------------------------------------- the take-over predictor
def episode_values(learner: SequenceLearner, state, demo: dict | None, record: dict, seq_len: int) -> np.ndarray:
    """`min_i Q_i(s_t, pi(s_t))` on each step of one recorded episode (`episode_record`), in one
    full pass over `[demo, episode]` as the actor and critics see it in training (the pass the
    acting cache equals, `SequencePolicy`), packed into the memory's `seq_len` slots: one compile
    for every episode (padding sits after the episode, where the causal model never looks back
    from). `(T,)` float32."""
    batch = jax.tree.map(jnp.asarray, stack_sequences([pack_sequence(demo, record, seq_len)]))
    v = learner.value(state, model_inputs(batch, learner.prev_action))
    d = demo_len(demo)
    return np.asarray(v[0, d:d + len(record["action"])])


def predictor_record(learner: SequenceLearner, state, demo: dict | None, record: dict, fell: bool,
                     seq_len: int) -> dict:
    """One episode's take-over predictor, the row's `predictor` field: `q` (per step, rounded to 5
    decimals: what every later score reads), `f_demo` ("0"/"1" per step), `fell` (the episode
    ended by a failure: the drive then ends at an event, `steps_to_event`), and `counts`, per K
    `[tp, fp, fn, tn]` of "a take-over within K steps" predicted by the step threshold
    `steps_to_takeover(q, gamma, r_task_min) <= K`. Navigation's `R_task >= 1` per step with
    `r_int = 0` makes a drive of k steps worth at least `(1 - gamma^(k-1)) / (1 - gamma)`, less than
    the threshold's `(1 - gamma^K) / (1 - gamma)` at k = K: the threshold errs towards predicting."""
    c = learner.config
    q = np.round(episode_values(learner, state, demo, record, seq_len), 5)
    f = np.asarray(record["f_demo"]) > 0.5
    counts = episode_counts(q / c.r_task_min, f, fell, c.gamma, 0, bin_steps=len(q) + 1)
    return {"q": [float(x) for x in q], "f_demo": "".join("1" if x else "0" for x in f), "fell": bool(fell),
            "counts": {k: rows[0] if rows else [0, 0, 0, 0] for k, rows in counts.items()}}


def best_f1_threshold(q, truth) -> float | None:
    """The threshold `thr` on Q whose prediction `q <= thr` has the largest F1 against `truth`
    (the smallest such value on ties); None without a positive."""
    q, truth = np.asarray(q, np.float64), np.asarray(truth, bool)
    if not truth.any():
        return None
    order = np.argsort(q, kind="stable")
    qs, tp = q[order], np.cumsum(truth[order])
    distinct = np.r_[qs[1:] != qs[:-1], True]  # `q <= qs[i]` predicts every step up to the last tie
    f1 = np.where(distinct, 2.0 * tp / (np.arange(1, qs.size + 1) + truth.sum()), -1.0)
    return float(qs[int(np.argmax(f1))])


def predictor_report(rows: Sequence[dict], gamma: float, r_step: float, ks=KS, parts: int = 3) -> dict | None:
    """Precision and recall of the take-over predictor over a run's rows (those with `predictor`),
    per K: the step threshold `value_threshold(gamma, K, r_step)` over the whole run, per
    `parts` consecutive parts of its episodes and per `BIN_STEPS` environment steps (`bins`,
    `[tp, fp, fn, tn]`, `episode_counts`'s record), and the calibrated threshold, the Q that
    maximises F1 on the first half of the episodes, scored on the second half (held out) and per
    part (parts inside the first half are in-sample). None without a scored episode."""
    eps = [r["predictor"] for r in rows if r.get("predictor")]
    if not eps:
        return None
    qs = [np.asarray(e["q"], np.float64) for e in eps]
    fs = [np.array([ch == "1" for ch in e["f_demo"]], bool) for e in eps]
    k_true = [steps_to_event(f, e["fell"]) for f, e in zip(fs, eps)]
    half, split = len(eps) // 2, np.array_split(np.arange(len(eps)), parts)

    def scored(idx, k, thr):
        if thr is None:
            return None
        counts = np.zeros(4, np.int64)  # [tp, fp, fn, tn]
        for i in idx:
            agent = ~np.isnan(k_true[i])
            t, p = k_true[i][agent] <= k, qs[i][agent] <= thr
            counts += [np.sum(p & t), np.sum(p & ~t), np.sum(~p & t), np.sum(~p & ~t)]
        return {"episodes": [int(idx[0]), int(idx[-1]) + 1] if len(idx) else None, **precision_recall(counts)}

    out = {"episodes": len(eps), "agent_steps": int(sum(np.sum(~np.isnan(k)) for k in k_true)), "gamma": gamma,
           "r_step": r_step, "bin_steps": BIN_STEPS, "K": {}}
    bins: dict = {}
    first = 0
    for q, f, e in zip(qs, fs, eps):
        episode_counts(q / r_step, f, e["fell"], gamma, first, ks, BIN_STEPS, into=bins)
        first += q.size
    for k in ks:
        thr = value_threshold(gamma, k, r_step)
        agent = [~np.isnan(k_true[i]) for i in range(half)]
        fit = np.concatenate([qs[i][a] for i, a in enumerate(agent)] or [np.zeros(0)])
        truth = np.concatenate([k_true[i][a] <= k for i, a in enumerate(agent)] or [np.zeros(0, bool)])
        cal = best_f1_threshold(fit, truth)
        out["K"][str(k)] = {
            "step": {"threshold": thr, "all": scored(range(len(eps)), k, thr),
                     "parts": [scored(p, k, thr) for p in split], "bins": bins.get(str(k), [])},
            "calibrated": {"threshold": cal, "fit_episodes": [0, half],
                           "fit": scored(range(half), k, cal), "held_out": scored(range(half, len(eps)), k, cal),
                           "parts": [scored(p, k, cal) for p in split]},
        }
    return out


def supervisor_record(env, supervisor, seed: int, max_steps: int = MAX_STEPS) -> dict:
    """One whole-task supervisor episode (the supervisor drives every step) as a record."""
    ep = run_episode(env, ZeroAgent(2), AlwaysInControl(supervisor), seed=seed, max_steps=max_steps, keep_info=True)
    return episode_record(ep)


def expert_demo(env, supervisor, seed: int, max_steps: int = MAX_STEPS) -> dict:
    """One whole-task supervisor demonstration (at most `max_steps`: the sequences leave room for
    a demonstration of one episode's length)."""
    return as_demo(supervisor_record(env, supervisor, seed, max_steps))


def expert_memory(task: str, n: int, settings: NavSettings, seed: int = 0) -> SequenceMemory:
    """`n` whole-task supervisor episodes of `task` (resets `demo_episode_seed(seed, i)`) as a
    sequence memory (no demonstration part): offline behaviour-cloning data."""
    env, sup = make_env(task), make_supervisor()
    memory = sequence_memory_init(n, settings.seq_len, OBS_SHAPE, 2, obs_dtype=jnp.uint8)
    try:
        for i in range(n):
            rec = supervisor_record(env, sup, demo_episode_seed(seed, i), settings.max_steps)
            memory = sequence_memory_add(memory, pack_sequence(None, rec, settings.seq_len))
    finally:
        env.close()
    return memory


def next_demo(settings: NavSettings, demo: dict | None, record: dict, success: bool) -> dict | None:
    """The demonstration that conditions the task's next episode ("last-success": this episode,
    as executed, if it succeeded; otherwise unchanged)."""
    if settings.demo == "last-success" and success:
        return as_demo(record)
    return demo


@jax.jit
def _all_finite_jit(tree):
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves(tree)]))


def all_finite(tree) -> bool:
    return bool(_all_finite_jit(tree))


# ---------------------------------------------------------------------- the run directory
def run_spec(tasks: Sequence[str], algo: str, seed: int, settings: NavSettings, *, protocol: str,
             memory_capacity: int, episodes: int | None = None, **extra) -> dict:
    """`run.json` of a navigation run (validates algorithm and settings)."""
    tasks = parse_tasks(tasks)
    if protocol not in PROTOCOLS:
        raise ValueError(f"protocol must be one of {', '.join(PROTOCOLS)}, got {protocol!r}")
    if protocol != "online" and settings.demo not in TEACHABLE_DEMOS:
        raise ValueError(f"demo {settings.demo!r} is not available here; choose from {', '.join(TEACHABLE_DEMOS)}")
    if memory_capacity < 1:
        raise ValueError(f"memory capacity must be >= 1 sequence, got {memory_capacity}")
    check_sequence_memory(memory_capacity, settings)
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    config = make_learner(algo, settings).config.to_dict()
    return {"task": task_name(tasks), "algo": algo, "seed": int(seed), "budget": None, "config": config,
            "nav": {"protocol": protocol, "tasks": list(tasks), "episodes": None if episodes is None else int(episodes),
                    "settings": settings.to_dict(), "memory_capacity": int(memory_capacity), **extra}}


def check_sequence_memory(capacity: int, settings: NavSettings) -> None:
    """The sequence memory (uint8 frames, float32 rest: `sequence_memory_init`) must fit the replay
    memory's limit, `reil.data.buffer.MEMORY_LIMIT_BYTES` (which says why)."""
    from reil.data.buffer import MEMORY_LIMIT_BYTES

    per = settings.seq_len * (int(np.prod(OBS_SHAPE)) + 4 * (2 + 4)) + 8
    if int(capacity) * per > MEMORY_LIMIT_BYTES:
        raise ValueError(f"a memory of {capacity} sequences of {per} bytes is {capacity * per / 2**30:.1f} GiB, over the "
                         f"limit of {MEMORY_LIMIT_BYTES / 2**30:.0f} GiB (reil.data.buffer.MEMORY_LIMIT_BYTES); "
                         f"at most {MEMORY_LIMIT_BYTES // per} sequences here")


def is_nav_run(rd: RunDir) -> bool:
    return "nav" in rd.run or str(rd.run.get("task", "")).startswith("nav-")


def create_run(path, spec: dict) -> RunDir:
    """The one writer of a new navigation run directory."""
    return RunDir.create(Path(path), {**spec, "reil_version": reil.__version__})


def _with_defaults(settings: dict) -> dict:
    """A run's settings with the fields added since it was made at their defaults (which keep
    what it did), so that an older run directory still continues."""
    try:
        return json.loads(json.dumps(NavSettings.from_dict(settings).to_dict()))
    except (TypeError, ValueError):
        return settings


def online_run_dir(path, spec: dict) -> RunDir:
    """The run directory of one online run: a new one, or `path` itself if it holds this same run
    (algorithm, tasks, seed, episode count, settings, config). Anything else is refused: continuing
    a different run would mix two protocols in one memory."""
    path = Path(path)
    if not (path / "run.json").exists():
        return create_run(path, spec)
    rd = RunDir.open(path)
    want, have = json.loads(json.dumps(spec)), json.loads(json.dumps(rd.run))  # as it reads back
    have.pop("reil_version", None)
    for run in (want, have):  # speed knobs change how fast a run goes, not which run it is
        if isinstance(run.get("nav"), dict) and isinstance(run["nav"].get("settings"), dict):
            run["nav"]["settings"] = NavSettings.protocol(_with_defaults(run["nav"]["settings"]))
    diff = [k for k in want if have.get(k) != want[k]]
    if diff:
        raise ValueError(f"{path} holds another run (it differs in {', '.join(diff)}); choose another directory")
    return rd


def open_session_run(task: str, algo: str, seed: int, run_dir, settings: NavSettings, protocol: str,
                     memory_capacity: int = MEMORY_CAPACITY) -> tuple[RunDir, bool]:
    """`reil teleop nav` / `reil record nav`: the run directory to continue (any navigation run of
    this one task keeps its own learner) or a new one; `(rd, resumed)`."""
    (short,) = parse_tasks(task)
    if (Path(run_dir) / "run.json").exists():
        rd = RunDir.open(run_dir)
        if "nav" not in rd.run or rd.run["nav"].get("tasks") != [short]:
            raise ValueError(f"run directory {run_dir} holds task {rd.run.get('task')!r}, not a navigation run "
                             f"of {task_name([short])!r}")
        return rd, True
    spec = run_spec([short], algo, seed, settings, protocol=protocol, memory_capacity=memory_capacity)
    return create_run(run_dir, spec), False


class _Saved(NamedTuple):
    """What `end_episode` checkpoints (`(online.state, online.buffer)`)."""

    state: tuple  # (learner state, {task: padded demonstration})
    buffer: SequenceMemory


class NavRun:
    """One navigation run: its learner state, sequence memory, demonstrations, counters and rows,
    and the run directory they are kept in (`rd`; None: in memory only, from `spec`).

    `resume=False` only reads the run directory (`reil eval`): its metrics stay as they are;
    otherwise what lies beyond the checkpoint goes (`RunDir.reconcile`; `dataset`: the one a
    recording session appends to)."""

    def __init__(self, rd: RunDir | None, spec: dict | None = None, *, resume: bool = True, dataset=None):
        run = spec if spec is not None else rd.run
        nav = run["nav"]
        self.rd, self.run = rd, run
        self.algo, self.seed = run["algo"], int(run["seed"])
        self.protocol = nav["protocol"]
        self.tasks = tuple(nav["tasks"])
        self.settings = NavSettings.from_dict(nav["settings"])
        self.capacity = int(nav["memory_capacity"])
        self.n_episodes = nav.get("episodes")
        self.learner = make_learner(self.algo, self.settings)
        self.state = init_fn(self.learner)(learner_key(self.seed))
        self.memory = sequence_memory_init(self.capacity, self.settings.seq_len, OBS_SHAPE, 2, obs_dtype=jnp.uint8)
        self.demos: dict[str, dict | None] = {t: None for t in self.tasks}
        self.counters: dict = {"episodes": 0, "env_steps": 0, "supervised_steps": 0, "wall_time_s": 0.0}
        self.episodes: list[dict] = []
        """The protocol's rows, one per episode (`episode_row` plus training fields)."""
        self.metrics: dict = {}
        """The losses and Q of the latest training."""
        if rd is not None and rd.checkpoint_path.exists():
            tree, counters = rd.load_checkpoint(self._tree())
            (state, padded), memory = jax.tree.map(jnp.asarray, tree)
            self.state, self.memory = state, memory
            self.demos = {t: unpad_demo(padded[t], int(counters["demo_len"][t])) for t in self.tasks}
            self.counters = {**self.counters, **counters}
            if resume:
                rd.reconcile(self.counters, dataset, next_seed=episode_seed(self.seed, int(self.counters["episodes"])))
            self.episodes = [m["row"] for m in rd.read_metrics()[:self.counters["episodes"]]]
        elif rd is not None and resume:
            rd.reconcile(None, dataset, next_seed=episode_seed(self.seed, 0))
        self.restored = int(self.counters["episodes"])
        """Episodes loaded from the checkpoint rather than run by this process."""
        self.wall_s = float(self.counters["wall_time_s"])
        """Seconds, over every process that worked on the run."""

    @property
    def task(self) -> str:
        """The run's task where it has one (teleop, record, offline runs)."""
        if len(self.tasks) != 1:
            raise ValueError(f"{self.run['task']} is a multi-task run")
        return self.tasks[0]

    @property
    def scores_predictor(self) -> bool:
        """Whether episodes get the take-over predictor's scores: `NavSettings.predictor`, and a
        critic to read (HG-DAgger and reil-only-bc have none that learns)."""
        return bool(self.settings.predictor and self.learner.config.critic)

    def _tree(self):
        return (self.state, {t: pad_demo(d, self.settings.max_steps) for t, d in self.demos.items()}), self.memory

    # ----------------------------------------------------------------- acting
    def agent(self, task: str | None = None) -> SequenceAgent:
        return SequenceAgent(self.learner.policy(self.state, capacity=self.settings.seq_len),
                             self.demos[task or self.task])

    def refresh(self, agent: SequenceAgent, task: str | None = None) -> None:
        """The agent acts on the current actor and demonstration from its next `reset`."""
        agent.policy = self.learner.policy(self.state, capacity=self.settings.seq_len)
        agent.demo = self.demos[task or self.task]

    def record_expert_demos(self, envs: dict, supervisor) -> None:
        """"expert": one whole-task demonstration per task, before the first episode."""
        for i, t in enumerate(self.tasks):
            self.demos[t] = expert_demo(envs[t], supervisor, demo_episode_seed(self.seed, i), self.settings.max_steps)

    def warm_up(self, agent: SequenceAgent) -> None:
        """Compile the acting step and the training chunk before the first episode.

        Tracing and compiling hold the GIL for long stretches (measured: a teleop window drops to
        ~20 fps on a loaded 2-core CPU while they run), whereas a compiled chunk releases it;
        compiling once at start-up keeps the between-episode training itself at full frame rate.
        The chunk's result is discarded: the learner is unchanged."""
        agent.reset()
        agent.act(np.zeros(OBS_SHAPE, np.uint8))
        agent.reset()
        # the rest of `learn` compiles too: storing a sequence, the finiteness check, key derivation
        n = self.settings.max_steps
        dummy = dict(obs=np.zeros((n + 1,) + OBS_SHAPE, np.uint8), action=np.zeros((n, 2), np.float32),
                     r_task=np.zeros(n, np.float32), terminated=np.zeros(n, np.float32),
                     f_demo=np.zeros(n, np.float32), f_s=np.zeros(n, np.float32))
        memory = sequence_memory_add(self.memory, pack_sequence(pad_demo(None, n), dummy, self.settings.seq_len))
        epochs_key(self.seed, 0)
        if self.learner.config.epochs_per_episode > 0:
            all_finite(self.learner.warm_up(self.state, memory, epochs_key(self.seed, 0)).actor)
        if self.scores_predictor:
            predictor_record(self.learner, self.state, None, dummy, False, self.settings.seq_len)
        import tensorboardX.proto.event_pb2  # noqa: F401  (end_episode's scalar writer; a slow first import)

    # ----------------------------------------------------------------- between episodes
    def learn(self, ep: Episode, index: int, task: str, demo: dict | None, *, agent=None, train: bool = True) -> dict:
        """Steps 2 and 3 of the protocol: store `[demo, episode]` (the demonstration it was acted
        on), train the between-episode epochs, pick the task's next demonstration. Returns the
        episode's row (also appended to `episodes`)."""
        from reil.interaction.online import TrainingDiverged

        t0 = time.perf_counter()
        rec = episode_record(ep)
        out = outcome(ep)
        # The take-over predictor, scored before this episode's updates: navigation's learner
        # changes only here, between episodes (`run_online` builds each episode's agent from
        # `self.state`; a teleop session acts on the state of its last `refresh`, which follows
        # `learn`), so this pass reads the parameters the episode was driven with.
        pred = (predictor_record(self.learner, self.state, demo, rec, out["failure"] is not None, self.settings.seq_len)
                if self.scores_predictor else None)
        t_pred = time.perf_counter() - t0
        memory = sequence_memory_add(self.memory, pack_sequence(demo, rec, self.settings.seq_len))
        state, metrics = self.state, None
        if train:
            state, metrics = self.learner.train_epochs(state, memory, epochs_key(self.seed, index),
                                                       n_episodes=int(memory.size))
            if not all_finite(state.actor):
                raise TrainingDiverged(f"a loss became NaN/inf after episode {index}; the last good checkpoint is kept")
        self.state, self.memory = state, memory
        self.demos[task] = next_demo(self.settings, demo, rec, out["success"])
        if metrics is not None:
            self.metrics = {k: float(v) for k, v in metrics.items()}
        row = {**episode_row(ep, index, task, agent), "demo_len": demo_len(demo), "memory_size": int(memory.size),
               "train_wall_s": time.perf_counter() - t0}
        if pred is not None:
            row["predictor"], row["predictor_wall_s"] = pred, t_pred  # the wall time beside, as the row's others
        self.episodes.append(row)
        return row

    def save(self, ep: Episode, row: dict, *, wall_s: float, extra: dict | None = None) -> None:
        """The episode's bookkeeping in the run directory (`end_episode`: counters, metrics row,
        TensorBoard, checkpoint)."""
        from reil.interaction.train import end_episode

        self.wall_s = wall_s
        if self.rd is None:
            return
        self.counters["demo_len"] = {t: -1 if d is None else demo_len(d) for t, d in self.demos.items()}
        state, memory = self._tree()
        end_episode(self.rd, _Saved(state, memory), self.counters, index=row["episode"], f_demo=ep.f_demo,
                    terminated=bool(ep.steps[-1].terminated), metrics=self.metrics,
                    extra={**(extra or {}), "row": row}, wall_time_s=wall_s)

    def checkpoint(self) -> None:
        """The checkpoint alone (offline training: no episode to record)."""
        self.counters["demo_len"] = {t: -1 if d is None else demo_len(d) for t, d in self.demos.items()}
        self.rd.save_checkpoint(self._tree(), self.counters)

    def status(self) -> str:
        return f"learner: {int(self.memory.size)} sequences, demo " + (
            ", ".join(f"{t} {demo_len(d) or 'none'}" for t, d in self.demos.items()))

    def summary(self) -> dict:
        """summary.json of an online run: totals and the mean metrics over its episodes."""
        from reil.metrics.nav import METRICS, summarize

        s = summarize(self.episodes) if self.episodes else {}
        return {"task": self.run["task"], "algo": self.algo, "seed": self.seed, "protocol": self.protocol,
                "episodes": len(self.episodes), "successes": sum(bool(r["success"]) for r in self.episodes),
                "env_steps": int(self.counters["env_steps"]), "supervised_steps": int(self.counters["supervised_steps"]),
                "wall_time_s": round(self.wall_s, 3), "run_dir": None if self.rd is None else str(self.rd.path),
                **{k: _finite(s[k]["mean"]) for k in METRICS if k in s},
                "predictor": predictor_report(self.episodes, self.learner.config.gamma,
                                              self.learner.config.r_task_min)}


def _finite(x: float) -> float | None:
    """NaN (no labelled agent step, a single episode's std) as JSON null."""
    return None if x is None or math.isnan(x) else float(x)


# ---------------------------------------------------------------------- online
def run_online(algo: str, tasks: Sequence[str], n_episodes: int, seed: int = 0, settings: NavSettings | None = None,
               *, progress: Callable[[NavRun], None] | None = None, train: bool = True, run_dir=None,
               extra: Callable[[NavRun], dict] | None = None) -> NavRun:
    """Online IIL with the simulated supervisor: `n_episodes` episodes, tasks alternating in the
    order given (multi-task when there are several), training between episodes. Returns the
    `NavRun` (`episodes`: the rows). `progress(run)` is called after every episode
    (`run.episodes[-1]` is its row). With `run_dir` the run is checkpointed after every episode,
    continued from there when called again (module docstring), and `summary.json` is written when
    it has all its episodes. `extra(run)`, called after each episode's training, adds its fields
    to the episode's metrics row (saved with the checkpoint: a probe's measurements resume too)."""
    settings = settings or NavSettings()
    spec = run_spec(tasks, algo, seed, settings, protocol="online", memory_capacity=max(int(n_episodes), 1),
                    episodes=n_episodes)
    rd = None if run_dir is None else online_run_dir(run_dir, spec)
    run = NavRun(rd, spec)
    envs = {t: make_env(t) for t in run.tasks}
    sup = make_supervisor()
    if run.restored == 0 and settings.demo == "expert":
        run.record_expert_demos(envs, sup)
    wall_before, t_run = run.wall_s, time.perf_counter()
    try:
        for i in range(run.restored, n_episodes):
            task = run.tasks[i % len(run.tasks)]
            demo = run.demos[task]
            agent = run.agent(task)
            ep = run_episode(envs[task], agent, sup, seed=episode_seed(seed, i), max_steps=settings.max_steps,
                             on_step=agent.observe, keep_info=True)
            row = run.learn(ep, i, task, demo, agent=agent, train=train)
            run.save(ep, row, wall_s=wall_before + time.perf_counter() - t_run,
                     extra=None if extra is None else extra(run))
            if progress is not None:
                progress(run)
        if rd is not None and len(run.episodes) >= n_episodes:
            rd.write_summary(run.summary())
    finally:
        for e in envs.values():
            e.close()
        if rd is not None:
            rd.close()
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
    """A fresh learner (`learner_key(seed)`) trained for `epochs` passes over `memory` (one pass:
    `ceil(N / batch)` minibatches, the online schedule's epoch; keys from `offline_key(seed)`).
    Returns `(learner, state, wall_s)`. `progress(done, total, metrics)` is called after every
    compiled chunk: updates done and in all (whole chunks: the requested count rounded up), and
    the losses and Q of the chunk's last block as floats."""
    settings = settings or NavSettings()
    learner = make_learner(algo, settings)
    state = init_fn(learner)(learner_key(seed))
    n_chunks = learner.n_chunks(offline_updates(learner, int(memory.size), epochs))
    per_chunk = learner.updates_per_chunk
    t0 = time.perf_counter()
    for i, k in enumerate(jax.random.split(offline_key(seed), n_chunks) if n_chunks else ()):
        state, metrics = learner.train_chunk(state, memory, k)
        if progress is not None:  # floats: reports finished work, not queued work
            progress((i + 1) * per_chunk, n_chunks * per_chunk, {m: float(v) for m, v in metrics.items()})
    jax.block_until_ready(state.actor)
    return learner, state, time.perf_counter() - t0


def dataset_episodes(dataset, tr) -> list[tuple[dict, bool]]:
    """A navigation dataset's episodes as `episode_record` dicts, with their success (read from
    the rewards: a successful episode ends `terminated` with the success reward `2 / (1 - gamma)`
    > 1; every other step earns 1)."""
    import minari

    from reil.data.dataset import DatasetError, locate

    if tuple(tr.obs.shape[1:]) != OBS_SHAPE or tr.obs.dtype != np.uint8 or tuple(tr.action.shape[1:]) != (2,):
        raise DatasetError(f"dataset {dataset!r} does not hold navigation frames {OBS_SHAPE} uint8 and (v, omega) "
                           f"actions: observations {tr.obs.shape[1:]} {tr.obs.dtype}, actions {tr.action.shape[1:]}")
    if not (np.all(np.isfinite(tr.action)) and np.all(np.isin(tr.f_demo, (0, 1)))):
        raise DatasetError(f"dataset {dataset!r} holds non-finite actions or f_demo outside {{0, 1}}")
    ds = minari.MinariDataset(locate(dataset).data_path)
    lengths = [int(m["total_steps"]) for m in ds.storage.get_episode_metadata(ds.episode_indices)]
    if sum(lengths) != len(tr) or len(lengths) != tr.episodes:
        raise DatasetError(f"dataset {dataset!r}: episode lengths {sum(lengths)} do not add up to {len(tr)} rows")
    out, start = [], 0
    for n in lengths:
        e = slice(start, start + n)
        rec = dict(obs=np.concatenate([tr.obs[e], tr.next_obs[start + n - 1:start + n]]),
                   action=tr.action[e].astype(np.float32), r_task=tr.r_task[e].astype(np.float32),
                   terminated=tr.terminated[e].astype(np.float32), f_demo=tr.f_demo[e].astype(np.float32),
                   f_s=tr.f_s[e].astype(np.float32))
        out.append((rec, bool(tr.terminated[start + n - 1] and tr.r_task[start + n - 1] > 1.0)))
        start += n
    return out


def train_offline_dataset(dataset, tr, algo: str, seed: int, run_dir, settings: NavSettings, epochs: int,
                          memory_capacity: int = MEMORY_CAPACITY,
                          progress: Callable[[int, int, dict], None] | None = None) -> dict:
    """`reil train --offline` on a navigation dataset (`reil record nav`, `reil teleop nav`): each
    episode, in order, is packed into one sequence with the demonstration the `next_demo` rule
    gives it (`last-success`: the latest earlier successful episode, as executed - what the
    recording agent was conditioned on), `train_offline` trains a fresh learner `epochs` passes
    over the memory, and a navigation run directory is written (protocol "offline"), which
    `reil eval` evaluates and `reil teleop nav` / `reil record nav --run-dir` continue."""
    from reil.data.dataset import DatasetError

    (task,) = parse_tasks(str(tr.meta["reil"].get("task")))
    if epochs < 0:
        raise ValueError(f"--epochs must be >= 0, got {epochs}")
    episodes = dataset_episodes(dataset, tr)
    longest = max(len(rec["action"]) for rec, _ in episodes)
    if longest > settings.max_steps:
        raise DatasetError(f"dataset {dataset!r} has an episode of {longest} steps; sequences hold {settings.max_steps}")
    spec = run_spec([task], algo, seed, settings, protocol="offline",
                    memory_capacity=max(memory_capacity, len(episodes)), dataset=str(dataset), epochs=int(epochs))
    run = NavRun(create_run(run_dir, spec))
    memory, demo = run.memory, None
    for rec, success in episodes:
        memory = sequence_memory_add(memory, pack_sequence(demo, rec, settings.seq_len))
        demo = next_demo(settings, demo, rec, success)
    learner, state, wall_s = train_offline(algo, memory, epochs, seed, settings, progress=progress)
    if not all_finite(state.actor):
        run.rd.close()
        raise ValueError(f"a loss became NaN/inf during {epochs} offline epochs; no checkpoint written")
    run.state, run.memory, run.demos[task] = state, memory, demo
    updates = offline_updates(learner, len(episodes), epochs)
    run.counters.update({"episodes": len(episodes), "env_steps": len(tr), "supervised_steps": int(tr.f_demo.sum()),
                         "wall_time_s": wall_s, "offline_epochs": int(epochs), "offline_updates": int(updates)})
    run.checkpoint()
    summary = {"task": run.run["task"], "algo": algo, "seed": int(seed), "protocol": "offline", "dataset": str(dataset),
               "episodes": len(episodes), "successes": sum(s for _, s in episodes), "rows": len(tr),
               "supervised_steps": int(tr.f_demo.sum()), "epochs": int(epochs), "updates": int(updates),
               "demo_len": demo_len(demo) if demo is not None else -1, "wall_time_s": round(wall_s, 3),
               "run_dir": str(run.rd.path)}
    run.rd.write_summary(summary)
    run.rd.close()
    return summary


# ---------------------------------------------------------------------- evaluation
def evaluate(learner: SequenceLearner, state, tasks: Sequence[str], n_episodes: int, seed: int = 0,
             settings: NavSettings | None = None, demos: dict | None = None,
             on_episode: Callable[[Episode], None] | None = None) -> list[dict]:
    """Episodes of a fixed policy with the supervisor watching (it still takes over; labels on
    agent steps give the action error), resets `eval_episode_seed(seed, i)`. Conditioned on
    `demos[task]` where given, then on its own latest successful episode ("last-success").
    `on_episode` sees each finished `Episode` (its steps), for figures beyond the rows."""
    settings = settings or NavSettings()
    tasks = tuple(tasks)
    envs = {t: make_env(t) for t in dict.fromkeys(tasks)}
    demos = dict(demos or {})
    sup = make_supervisor()
    policy = learner.policy(state, capacity=settings.seq_len)
    rows = []
    try:
        for i in range(n_episodes):
            task = tasks[i % len(tasks)]
            demo = None if settings.demo == "none" else demos.get(task)
            agent = SequenceAgent(policy, demo)
            ep = run_episode(envs[task], agent, sup, seed=eval_episode_seed(seed, i), max_steps=settings.max_steps,
                             on_step=agent.observe, keep_info=True)
            if on_episode is not None:
                on_episode(ep)
            row = episode_row(ep, i, task, agent)
            if settings.demo == "last-success" and row["success"]:
                demos[task] = as_demo(episode_record(ep))
            rows.append(row)
    finally:
        for e in envs.values():
            e.close()
    return rows


def evaluate_run(rd: RunDir, episodes: int = 10, seed: int = 0) -> dict:
    """`reil eval` of a navigation run directory (any producer): `evaluate` of its checkpointed
    learner, conditioned on its checkpointed demonstrations, the run's tasks alternating.
    Reads the directory only."""
    from reil.metrics.nav import METRICS, summarize

    if episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {episodes}")
    if "nav" not in rd.run:
        raise RunDirError(f"{rd.path} holds navigation task {rd.run.get('task')!r} but no sequence learner "
                          "(no `nav` block in run.json)")
    if not rd.checkpoint_path.exists():
        raise RunDirError(f"no checkpoint in {rd.path} (the run stopped before its first episode ended)")
    run = NavRun(rd, resume=False)
    rows = evaluate(run.learner, run.state, run.tasks, episodes, seed, run.settings, demos=run.demos)
    summary = summarize(rows)
    return {"run_dir": str(rd.path), "task": run.run["task"], "algo": run.algo, "protocol": run.protocol,
            "episodes": episodes, "trained_episodes": int(run.counters.get("episodes", 0)),
            "trained_env_steps": int(run.counters.get("env_steps", 0)),
            **{k: _finite(summary[k]["mean"]) for k in METRICS},
            "std": {k: _finite(summary[k]["std"]) for k in METRICS},
            "successes": sum(r["success"] for r in rows), "failures": sum(r["failure"] is not None for r in rows),
            "episode_lengths": [int(r["episode_length"]) for r in rows]}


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
                   max_steps: int = MAX_STEPS, threshold: float = TF_THRESHOLD) -> list[dict]:
    """Run the tasks of `queue` (`(name, env, demo)` each) in order with one agent (resets
    `queue_episode_seed(seed, i)`): each task's demonstration is given to the agent
    (`agent.demo`, read by `SequenceAgent.reset`), and the next task starts as soon as the agent
    raises `f_tf` (`P > threshold`) or the supervisor signals `f_s`. A task that ends otherwise
    (failure, time limit) is reported with `switched_by=None`, and the queue still moves on.
    `agent.observe` is called per step when the agent has one."""
    out = []
    for i, (name, env, demo) in enumerate(queue):
        if hasattr(agent, "demo"):
            agent.demo = demo
        wrapped = _SwitchWhenDone(env, agent, supervisor, threshold)

        ep = run_episode(wrapped, agent, supervisor, seed=queue_episode_seed(seed, i), max_steps=max_steps,
                         on_step=getattr(agent, "observe", None), keep_info=True)
        last = ep.steps[-1]
        out.append({"index": i, "task": name, "steps": len(ep), "switched_by": wrapped.fired,
                    "success": bool(last.info.get("success", False)), "failure": last.info.get("failure") or None,
                    "supervised_steps": ep.supervised_steps})
    return out


def queue_run(run: NavRun, queue: Sequence[str], *, seed: int = 0, threshold: float = TF_THRESHOLD) -> list[dict]:
    """`reil run --tasks`: the run's agent on the queue, each task with the run's demonstration of
    it (none for a task the run never did)."""
    envs = {t: make_env(t) for t in dict.fromkeys(queue)}
    agent = SequenceAgent(run.learner.policy(run.state, capacity=run.settings.seq_len))
    try:
        return run_task_queue([(t, envs[t], run.demos.get(t)) for t in queue], agent, make_supervisor(),
                              seed=seed, max_steps=run.settings.max_steps, threshold=threshold)
    finally:
        for e in envs.values():
            e.close()


# ---------------------------------------------------------------------- command-line options
__all__ = ["NAV_ENVS", "PRESETS", "NavSettings", "NavRun", "SequenceAgent", "make_learner", "make_env",
           "make_supervisor", "parse_tasks", "task_name", "episode_record", "as_demo", "next_demo", "nav_metrics",
           "episode_row", "expert_demo", "supervisor_record", "expert_memory", "pad_demo", "unpad_demo", "run_spec",
           "create_run", "online_run_dir", "open_session_run", "is_nav_run", "run_online", "merge_memories",
           "train_offline", "train_offline_dataset", "evaluate", "evaluate_run", "run_task_queue", "queue_run",
           "TF_THRESHOLD", "TEACHABLE_DEMOS", "MEMORY_CAPACITY", "add_nav_options", "nav_settings",
           "given_nav_options", "episode_values", "predictor_record", "predictor_report", "best_f1_threshold"]
