"""The navigation learner of `reil teleop nav` and `reil record nav`: a `NavRun`
(`reil.protocols.nav`, the protocol's one home) trained between episodes as in its online
protocol.

Per episode: the `SequenceAgent` on the current actor acts (conditioned on the demonstration
that `NavSettings.demo` picks); when the episode ends it goes to the Minari dataset, then
`NavRun.learn` packs it with that demonstration into the sequence memory and runs
`epochs_per_episode` passes, then `NavRun.save` checkpoints the run directory and the next
episode acts on the new actor. With a window the learn / save part runs in a thread while the
window keeps drawing (`TeleopWindow.run_while`). The run directory is the protocol's one layout
(`reil.protocols.nav`); a resumed run keeps its own settings (command-line sizes are ignored).
"""
from __future__ import annotations

import threading
import time

import numpy as np

from reil.interaction.loop import Episode, Step
from reil.protocols.nav import NavRun, SequenceAgent, demo_len
from reil.teleop.session import Session


class NavSession(Session):
    """`Session` whose learner is the navigation sequence learner, trained between episodes.

    Without a run directory nothing learns (the agent is the zero agent, as `--no-learn`)."""

    nav: NavRun | None = None
    compile_in_background = False
    """True (`reil teleop nav`): `prepare` compiles only the acting step, and the training step
    compiles in a thread during the first episode (it is needed only when that episode ends), so
    the first episode starts about as soon as the agent can act. Tracing holds the Python lock
    in stretches, so the window draws fewer frames per second while it runs."""
    _compile_thread: threading.Thread | None = None
    _compile_t0 = 0.0
    _compile_error: BaseException | None = None

    def _load_learner(self) -> None:
        self.nav = NavRun(self.rd, dataset=self.dataset)
        self.config = self.nav.learner.config
        self.seed = self.nav.seed
        # one counters dict: the session's and the run's (what `NavRun.save` checkpoints)
        self.nav.counters = {**self.counters, **self.nav.counters}
        self.counters = self.nav.counters
        self.rates = [m["supervised_steps"] / max(m["length"], 1) for m in self.rd.read_metrics()]
        cap = self.nav.settings.max_steps  # the memory's sequences hold at most this many steps
        self.max_steps = cap if self.max_steps is None else min(self.max_steps, cap)
        self.keep_info = True  # the episode's outcome (`success`) picks the next demonstration
        self._warm = False
        self._episode_demo = None

    def _checkpoint(self) -> None:
        if self.nav is not None:
            self.nav.checkpoint()

    def _default_agent(self, act_dim: int):
        return self.nav.agent() if self.nav is not None else super()._default_agent(act_dim)

    def _before_episode(self) -> None:
        if self.nav is None:
            return
        if isinstance(self.agent, SequenceAgent):
            self.nav.refresh(self.agent)
            if not self._warm:
                self.between(lambda: self.nav.warm_up(self.agent), "compiling: the acting and training steps")
                self._warm = True
            if self.compile_in_background and self._compile_thread is None:
                self._start_background_compile()
        self._episode_demo = self.nav.demos[self.nav.task]

    def preparation(self) -> list[tuple[str, object]]:
        """Before the first episode: the acting step, then (unless `compile_in_background`) the
        training step (`NavRun.warm_up`), as (label, work) stages."""
        if self.nav is None or not isinstance(self.agent, SequenceAgent):
            return []
        self._warm = True

        def act() -> None:
            self.agent.reset()
            self.agent.act(np.zeros(self.env.observation_space.shape, np.uint8))
            self.agent.reset()

        stages = [("compiling the acting step", act)]
        if not self.compile_in_background:
            stages.append(("compiling the training step", lambda: self.nav.warm_up(self.nav.agent())))
        return stages

    def _start_background_compile(self) -> None:
        def run() -> None:
            try:
                self.nav.warm_up(self.nav.agent())  # its own agent: the episode's acts meanwhile
            except BaseException as e:  # noqa: BLE001 - re-raised when the episode ends
                self._compile_error = e

        self._compile_t0 = time.perf_counter()
        self._compile_thread = threading.Thread(target=run, name="reil-nav-compile", daemon=True)
        self._compile_thread.start()

    def _join_compile(self) -> None:
        if self._compile_thread is not None:
            self._compile_thread.join()
            if self._compile_error is not None:
                raise self._compile_error

    def _observe(self, step: Step) -> None:
        observe = getattr(self.agent, "observe", None)
        if observe is not None:
            observe(step)

    def _finish_episode(self, index: int, steps: list[Step], quit_: bool) -> None:
        if self.nav is None:
            return super()._finish_episode(index, steps, quit_)
        ep = Episode(steps, 0.0)
        self.rates.append(float(np.sum(ep.f_demo)) / len(steps))
        wall = time.perf_counter() - self._t_start
        demo = self._episode_demo

        def work() -> None:
            self._join_compile()
            # Stopped by the person: stored, not trained on (they are waiting to leave); the next
            # session's first between-episode epochs cover it.
            row = self.nav.learn(ep, index, self.nav.task, demo, agent=self.agent, train=not quit_)
            self.nav.save(ep, row, wall_s=wall, extra={"stopped_by_person": quit_})

        if self._compile_thread is not None and self._compile_thread.is_alive():
            self.between(self._join_compile, "compiling: the training step, started during the episode")
        epochs = self.nav.learner.config.epochs_per_episode
        self.between(work, "saving: the stopped episode" if quit_ else f"training: {epochs} epochs over the memory")

    def learner_status(self) -> str:
        """"<phase>: detail", as `Session.learner_status`; navigation trains between episodes."""
        if self.nav is None:
            return "off: this session does not learn"
        t = self._compile_thread
        if t is not None and t.is_alive():
            return f"compiling: the training step, in the background ({time.perf_counter() - self._compile_t0:.0f} s)"
        n = int(self.nav.memory.size)
        demo = self.nav.demos[self.nav.task]
        return (f"waiting: trains when this episode ends ({n} episode{'s' if n != 1 else ''} in memory; "
                f"demonstration: {demo_len(demo) or 'none'}{' steps' if demo_len(demo) else ''})")

    def close(self) -> None:
        try:
            if self._compile_thread is not None:
                self._compile_thread.join()
        finally:
            super().close()
