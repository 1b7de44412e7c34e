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

import time

import numpy as np

from reil.interaction.loop import Episode, Step
from reil.protocols.nav import NavRun, SequenceAgent
from reil.teleop.session import Session


class NavSession(Session):
    """`Session` whose learner is the navigation sequence learner, trained between episodes.

    Without a run directory nothing learns (the agent is the zero agent, as `--no-learn`)."""

    nav: NavRun | None = None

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
                self.between(lambda: self.nav.warm_up(self.agent), "compiling...")
                self._warm = True
        self._episode_demo = self.nav.demos[self.nav.task]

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
            # Stopped by the person: stored, not trained on (they are waiting to leave); the next
            # session's first between-episode epochs cover it.
            row = self.nav.learn(ep, index, self.nav.task, demo, agent=self.agent, train=not quit_)
            self.nav.save(ep, row, wall_s=wall, extra={"stopped_by_person": quit_})

        self.between(work, "saving..." if quit_ else "training...")

    def learner_status(self) -> str:
        return self.nav.status() if self.nav is not None else "learner: off"
