"""Learner updates in a background thread, on a snapshot of the replay memory.

The window thread must keep drawing at >= 30 frames per second while the learner trains, and
XLA releases the GIL while a compiled update runs, so updates live in their own thread. The
thread trains on a *copy* of the memory (the interaction side donates its memory to every
insert, which would delete arrays the thread still reads) and never touches the acting
policy: the session swaps the new actor parameters in between episodes.

The update budget keeps the paper's ratio U/S: after `n` stored steps the thread has run (or
is running towards) `updates_per_step * n` updates, in compiled chunks of `chunk` updates.
"""
from __future__ import annotations

import threading

import jax

from reil.algorithms.reil import Learner, LearnerState
from reil.data.buffer import ReplayBuffer
from reil.interaction.seeding import learner_key

BACKGROUND_KEY = 0x0BAC  # the thread's keys never coincide with the per-step keys of `reil train`


def copy_memory(buffer: ReplayBuffer) -> ReplayBuffer:
    return jax.tree.map(lambda x: jax.numpy.array(x, copy=True), buffer)


class BackgroundTrainer:
    def __init__(self, learner: Learner, state: LearnerState, seed: int, *, updates_done: int = 0,
                 chunk: int = 100, updates_per_step: int | None = None):
        self.learner = learner
        self.chunk = int(chunk)
        self.ratio = learner.config.updates_per_step if updates_per_step is None else int(updates_per_step)
        self.updates_done = int(updates_done)
        self.metrics: dict = {}
        self._key = jax.random.fold_in(learner_key(seed), BACKGROUND_KEY)
        self._state = state
        self._memory: ReplayBuffer | None = None
        self._rows = 0
        self._target = self.updates_done
        self._error: BaseException | None = None
        self._stop = False
        self._busy = False
        self._cond = threading.Condition()
        self._thread = threading.Thread(target=self._run, name="reil-learner", daemon=True)
        self._thread.start()

    # ----------------------------------------------------------------- interaction side
    def feed(self, memory: ReplayBuffer, rows: int, env_steps: int) -> None:
        """A fresh snapshot (already copied) holding `rows` rows after `env_steps` stored steps."""
        self._raise()
        with self._cond:
            self._memory, self._rows = memory, int(rows)
            self._target = max(self._target, self.ratio * int(env_steps))
            self._cond.notify_all()

    @property
    def state(self) -> LearnerState:
        self._raise()
        with self._cond:
            return self._state

    @property
    def pending(self) -> int:
        """Updates still owed to the U/S budget."""
        with self._cond:
            return max(self._target - self.updates_done, 0)

    @property
    def training(self) -> bool:
        with self._cond:
            return self._busy

    def wait_idle(self, timeout: float | None = None) -> bool:
        """Block until the budget is met (True) or `timeout` passes (False)."""
        with self._cond:
            ok = self._cond.wait_for(lambda: self._error is not None or not self._ready(), timeout)
        self._raise()
        return ok

    def stop(self) -> None:
        with self._cond:
            self._stop = True
            self._cond.notify_all()
        self._thread.join()
        self._raise()

    # ----------------------------------------------------------------- the thread
    def _ready(self) -> bool:
        return (self._memory is not None and self._rows >= self.learner.config.batch_size
                and self.updates_done < self._target)

    def _run(self) -> None:
        try:
            while True:
                with self._cond:
                    self._busy = False
                    self._cond.notify_all()
                    self._cond.wait_for(lambda: self._stop or self._ready())
                    if self._stop:
                        return
                    self._busy = True
                    state, memory, done = self._state, self._memory, self.updates_done
                key = jax.random.fold_in(self._key, done)
                state, metrics = self.learner.train(state, memory, key, self.chunk)
                state = jax.block_until_ready(state)
                with self._cond:
                    self._state, self.metrics = state, metrics
                    self.updates_done = done + self.chunk
        except BaseException as e:  # noqa: BLE001 - re-raised in the interaction thread
            with self._cond:
                self._error = e
                self._busy = False
                self._cond.notify_all()

    def _raise(self) -> None:
        if self._error is not None:
            raise RuntimeError(f"the background learner failed: {type(self._error).__name__}: {self._error}") from self._error
