"""The navigation learner of `reil teleop nav` and `reil record nav`: the sequence learner of
`reil.interaction.nav_online`, trained between episodes as in its online protocol.

Per episode: the `SequenceAgent` on the current actor acts (conditioned on the demonstration
that `NavSettings.demo` picks); when the episode ends it goes to the Minari dataset, then
`store_and_train` packs it with that demonstration into the sequence memory and runs
`epochs_per_episode` passes, then the run directory is checkpointed and the next episode acts
on the new actor. With a window the store / train / checkpoint part runs in a thread while the
window keeps drawing (`TeleopWindow.run_while`).

The run directory has `reil train`'s layout; `run.json` adds a `nav` block (the `NavSettings`
and the memory capacity), which a resumed run takes over (command-line sizes are then ignored).
The checkpoint holds `((learner state, padded demonstration), sequence memory)` at full
capacity (fixed shapes: `RunDir.load_checkpoint` needs the template before it reads anything),
and the counters add `demo_len` (-1: none yet).
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import reil
from reil.algorithms.sequence import SequenceMemory, pack_sequence, sequence_memory_add, sequence_memory_init
from reil.data.rundir import RunDir
from reil.interaction.loop import Episode, Step
from reil.interaction.nav_online import (
    OBS_SHAPE, NavSettings, SequenceAgent, episode_record, init_fn, make_learner, nav_metrics, next_demo,
    pad_demo, store_and_train, unpad_demo,
)
from reil.teleop.session import Session

# Sizes meant for a CPU (the paper's are NavSettings' defaults, which need a GPU: about 5 s a
# minibatch here). With these, the offline BC probe (docs/results/nav) learns the supervisor's
# speed in about 50 updates; between episodes the paper's 10 epochs are 10 minibatch updates
# while the memory holds up to 8 episodes. `chunk_blocks=1`: a chunk is rounded up to whole
# blocks, so larger chunks would train more than the schedule asks for.
CPU_SETTINGS = dict(latent=16, tc_length=8, tc_filters=8, critic_hidden=16, batch_size=8, chunk_blocks=1)
MEMORY_CAPACITY = 100  # sequences; a ring beyond (SPEC 4's online runs have 100 episodes)
TEACHABLE_DEMOS = ("last-success", "none")  # "expert" needs a simulated whole-task demonstration first


class _Saved(NamedTuple):
    """What `end_episode` checkpoints (`(online.state, online.buffer)`)."""

    state: tuple
    buffer: SequenceMemory


def new_nav_run(task: str, algo: str, seed: int, run_dir, settings: NavSettings,
                memory_capacity: int = MEMORY_CAPACITY) -> RunDir:
    if settings.demo not in TEACHABLE_DEMOS:
        raise ValueError(f"demo {settings.demo!r} is not available here; choose from {', '.join(TEACHABLE_DEMOS)}")
    if memory_capacity < 1:
        raise ValueError(f"memory capacity must be >= 1 sequence, got {memory_capacity}")
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    learner = make_learner(algo, settings)  # validates algo and sizes before anything is written
    return RunDir.create(Path(run_dir), {
        "task": task, "algo": algo, "seed": int(seed), "budget": None, "config": learner.config.to_dict(),
        "nav": {"settings": settings.to_dict(), "memory_capacity": int(memory_capacity)},
        "reil_version": reil.__version__})


def open_nav_run(task: str, algo: str, seed: int, run_dir, settings: NavSettings,
                 memory_capacity: int = MEMORY_CAPACITY) -> tuple[RunDir, bool]:
    """The navigation run directory to continue (same learner) or a new one; `(rd, resumed)`."""
    if (Path(run_dir) / "run.json").exists():
        rd = RunDir.open(run_dir)
        if rd.run.get("task") != task or "nav" not in rd.run:
            raise ValueError(f"run directory {run_dir} holds task {rd.run.get('task')!r}, not a {task!r} teleop run")
        return rd, True
    return new_nav_run(task, algo, seed, run_dir, settings, memory_capacity), False


class NavLearning:
    """The sequence learner, its memory and the current demonstration of one run directory."""

    def __init__(self, rd: RunDir, *, resume: bool = True):
        """`resume=False` only reads the run directory (`reil eval`): its metrics stay as they are."""
        run = rd.run
        self.rd = rd
        self.settings = NavSettings(**run["nav"]["settings"])
        self.capacity = int(run["nav"]["memory_capacity"])
        self.algo, self.seed = run["algo"], int(run["seed"])
        self.learner = make_learner(self.algo, self.settings)
        self.state = init_fn(self.learner)(jax.random.PRNGKey(self.seed))
        self.memory = sequence_memory_init(self.capacity, self.settings.seq_len, OBS_SHAPE, 2, obs_dtype=jnp.uint8)
        self.demo: dict | None = None
        self.metrics: dict = {}
        self.counters: dict = {}
        """The checkpoint's counters (empty for a new run)."""
        if rd.checkpoint_path.exists():
            template = ((self.state, self._pad_demo(None)), self.memory)  # end_episode saves a tuple
            tree, self.counters = rd.load_checkpoint(template)
            (state, demo), memory = tree
            self.state = jax.tree.map(jnp.asarray, state)
            self.memory = jax.tree.map(jnp.asarray, memory)
            self.demo = unpad_demo(demo, int(self.counters.get("demo_len", -1)))
            if resume:
                rd.truncate_metrics(self.counters["episodes"])

    # ----------------------------------------------------------------- acting
    def agent(self) -> SequenceAgent:
        return SequenceAgent(self.learner.policy(self.state, capacity=self.settings.seq_len), self.demo)

    def refresh(self, agent: SequenceAgent) -> None:
        """The agent acts on the current actor and demonstration from its next `reset`."""
        agent.policy = self.learner.policy(self.state, capacity=self.settings.seq_len)
        agent.demo = self.demo

    def warm_up(self, agent: SequenceAgent) -> None:
        """Compile the acting step and the training chunk before the first episode.

        Tracing and compiling hold the GIL for long stretches (measured: the window drops to
        ~20 fps on a loaded 2-core CPU while they run), whereas a compiled chunk releases it;
        compiling once at start-up keeps the between-episode training itself at full frame rate.
        The chunk's result is discarded: the learner is unchanged."""
        agent.reset()
        agent.act(np.zeros(OBS_SHAPE, np.uint8))
        agent.reset()
        # the rest of `learn` compiles too: storing a sequence, the finiteness check, key splits
        n = self.settings.max_steps
        dummy = dict(obs=np.zeros((n + 1,) + OBS_SHAPE, np.uint8), action=np.zeros((n, 2), np.float32),
                     r_task=np.zeros(n, np.float32), terminated=np.zeros(n, np.float32),
                     f_demo=np.zeros(n, np.float32), f_s=np.zeros(n, np.float32))
        memory = sequence_memory_add(self.memory, pack_sequence(self._pad_demo(None), dummy, self.settings.seq_len))
        jax.random.split(jax.random.fold_in(jax.random.PRNGKey(0), 0), 2)
        if self.learner.config.epochs_per_episode > 0:
            state, _ = self.learner.train_chunk(self.state, memory, jax.random.PRNGKey(0))
            _all_finite(state.actor)
        import tensorboardX  # noqa: F401  (end_episode's writer; a slow first import)

    # ----------------------------------------------------------------- between episodes
    def learn(self, steps: list[Step], index: int, demo: dict | None, *, train: bool = True) -> dict:
        """Store the episode (acted on `demo`) and train; returns the episode's nav metrics row."""
        from reil.interaction.train import TrainingDiverged

        ep = Episode(steps, 0.0)
        rec = episode_record(ep)
        key = jax.random.fold_in(jax.random.PRNGKey(self.seed + 1), index)
        state, memory, metrics = store_and_train(self.learner, self.state, self.memory, rec, demo, key,
                                                 self.settings.seq_len, train=train)
        if not _all_finite(state.actor):
            raise TrainingDiverged(f"a loss became NaN/inf after episode {index}; the last good checkpoint is kept")
        info = steps[-1].info
        success = bool(info.get("success", False))
        self.state, self.memory = state, memory
        self.demo = next_demo(self.settings, demo, rec, success)
        if metrics is not None:
            self.metrics = {k: float(v) for k, v in metrics.items()}
        return {"success": success, "failure": info.get("failure") or None, "demo_len": _len(demo),
                "memory_size": int(memory.size), **{f"nav/{k}": float(v) for k, v in nav_metrics(ep).items()}}

    def saved(self) -> _Saved:
        return _Saved((self.state, self._pad_demo(self.demo)), self.memory)

    def _pad_demo(self, demo: dict | None) -> dict:
        return pad_demo(demo, self.settings.max_steps)

    def demo_len(self) -> int:
        """-1 before the first demonstration (the counters' `demo_len`)."""
        return -1 if self.demo is None else _len(self.demo)

    def status(self) -> str:
        return f"learner: {int(self.memory.size)} sequences, demo {_len(self.demo) or 'none'}"


@jax.jit
def _all_finite_jit(tree):
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves(tree)]))


def _all_finite(tree) -> bool:
    return bool(_all_finite_jit(tree))


def _len(demo: dict | None) -> int:
    return 0 if demo is None else len(demo["action"])


class NavSession(Session):
    """`Session` whose learner is the navigation sequence learner, trained between episodes.

    Without a run directory nothing learns (the agent is the zero agent, as `--no-learn`)."""

    nav: NavLearning | None = None

    def _load_learner(self) -> None:
        self.nav = NavLearning(self.rd)
        self.config = self.nav.learner.config
        self.seed = self.nav.seed
        self.counters.update(self.nav.counters)
        self.rates = [m["supervised_steps"] / max(m["length"], 1) for m in self.rd.read_metrics()]
        cap = self.nav.settings.max_steps  # the memory's sequences hold at most this many steps
        self.max_steps = cap if self.max_steps is None else min(self.max_steps, cap)
        self.keep_info = True  # the episode's outcome (`success`) picks the next demonstration
        self._warm = False
        self._episode_demo = None

    def _default_agent(self, act_dim: int):
        return self.nav.agent() if self.nav is not None else super()._default_agent(act_dim)

    def _before_episode(self) -> None:
        if self.nav is None:
            return
        if isinstance(self.agent, SequenceAgent):
            self.nav.refresh(self.agent)
            if not self._warm:
                self.between(lambda: self.nav.warm_up(self.agent), "compiling...")
                self._warm = True
        self._episode_demo = self.nav.demo

    def _observe(self, step: Step) -> None:
        observe = getattr(self.agent, "observe", None)
        if observe is not None:
            observe(step)

    def _finish_episode(self, index: int, steps: list[Step], quit_: bool) -> None:
        if self.nav is None:
            return super()._finish_episode(index, steps, quit_)
        from reil.interaction.train import end_episode

        f_demo = np.array([s.f_demo for s in steps], np.int8)
        self.rates.append(float(f_demo.sum()) / len(steps))
        wall = time.perf_counter() - self._t_start
        demo = self._episode_demo

        def work() -> None:
            # Stopped by the person: stored, not trained on (they are waiting to leave); the next
            # session's first between-episode epochs cover it.
            row = self.nav.learn(steps, index, demo, train=not quit_)
            self.counters["demo_len"] = self.nav.demo_len()
            end_episode(self.rd, self.nav.saved(), self.counters, index=index, f_demo=f_demo,
                        terminated=bool(steps[-1].terminated), metrics=self.nav.metrics,
                        extra={"stopped_by_person": quit_, **row}, wall_time_s=wall)

        self.between(work, "saving..." if quit_ else "training...")

    def learner_status(self) -> str:
        return self.nav.status() if self.nav is not None else "learner: off"
