"""The one interface every supervisor implements: simulated experts, a person at a keyboard or
gamepad, a real robot's own teleop device.

The interaction loop (`reil.interaction.loop`) asks, once per step and in this order:
`wants_control(obs)` (take over / keep control: sets `f_demo`), `act(obs)` when it drives,
`label(obs)` for the desired action on agent steps (may be None), and `task_done(obs)` for the
supervisor's task-end signal `f_s`. The swap of the agent's action for the supervisor's
happens in the loop, in one place (LeRobot's intervention step).
"""
from __future__ import annotations

from typing import Any, Optional

import numpy as np


class Supervisor:
    """Base class; subclasses override what they can do."""

    def reset(self, obs: Any, info: dict | None = None) -> None:
        """Called at each episode start."""

    def wants_control(self, obs: Any, info: dict | None = None) -> bool:
        """True while the supervisor drives (takes over, or keeps control)."""
        raise NotImplementedError

    def act(self, obs: Any, info: dict | None = None) -> np.ndarray:
        """The supervisor's action while it drives."""
        raise NotImplementedError

    def label(self, obs: Any, info: dict | None = None) -> Optional[np.ndarray]:
        """The action the supervisor would take now (for the action-error metric); None if unknown."""
        return None

    def task_done(self, obs: Any, info: dict | None = None) -> bool:
        """The supervisor's task-termination signal `f_s`."""
        return False

    def close(self) -> None:
        """Release devices."""


class AlwaysInControl(Supervisor):
    """`inner` demonstrating the whole task: it drives every step (BC pre-training data,
    demonstrations prepended to sequence-model inputs)."""

    def __init__(self, inner: Supervisor):
        self.inner = inner

    def reset(self, obs, info=None):
        self.inner.reset(obs, info)

    def wants_control(self, obs, info=None):
        return True

    def act(self, obs, info=None):
        return self.inner.act(obs, info)

    def label(self, obs, info=None):
        return self.inner.label(obs, info)

    def task_done(self, obs, info=None):
        return self.inner.task_done(obs, info)
