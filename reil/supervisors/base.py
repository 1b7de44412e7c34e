"""The one interface every supervisor implements: simulated experts, a person at a keyboard or
gamepad, a real robot's own teleop device.

The interaction loop (`reil.interaction.loop`) asks, once per step and in this order:
`wants_control(obs)` (take over / keep control: sets `f_demo`), `act(obs)` when it drives,
`label(obs)` for the desired action on agent steps (may be None), and `task_done(obs)` for the
supervisor's task-end signal `f_s`. The swap of the agent's action for the supervisor's
happens in the loop, in one place (LeRobot's intervention step). With reil-ask the loop also
calls `drive_asked(obs)` where the agent asked for a take-over its rule would not make.

`Supervisor.from_functions(act, takes_over, hands_back=None, ...)` builds one from plain
functions of the observation, for scripted controllers.
"""
from __future__ import annotations

from typing import Any, Callable, Optional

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

    def drive_asked(self, obs: Any, info: dict | None = None) -> bool:
        """reil-ask: the agent asked the supervisor to drive at `obs`, where `wants_control(obs)`
        said no (the first step of an asked take-over and each one after it, `ask_steps` in all).
        True: it drives (the loop calls `act(obs)`); a rule that remembers whether it drove
        (hysteresis) must remember here that it did, as the CartPole engine's rule does. A
        simulated supervisor can always act, so the default is True; a person cannot be made to
        drive (`HumanSupervisor` says False: the teleop window's prompt asks them instead)."""
        return True

    def task_done(self, obs: Any, info: dict | None = None) -> bool:
        """The supervisor's task-termination signal `f_s`."""
        return False

    def close(self) -> None:
        """Release devices."""

    @staticmethod
    def from_functions(act: Callable[[Any], Any], takes_over: Callable[[Any], bool],
                       hands_back: Callable[[Any], bool] | None = None, label: Callable[[Any], Any] | None = None,
                       task_done: Callable[[Any], bool] | None = None) -> "FunctionSupervisor":
        """A supervisor from functions of the observation (see `FunctionSupervisor`)."""
        return FunctionSupervisor(act, takes_over, hands_back, label, task_done)


class FunctionSupervisor(Supervisor):
    """A supervisor made of functions of the observation.

    While the agent drives, the supervisor takes over at the first step where
    `takes_over(obs)` is true; it then drives (`act(obs)`) until `hands_back(obs)` is true, and
    the agent drives from that step on. Without `hands_back` it drives exactly while
    `takes_over(obs)` holds; give `hands_back` for hysteresis (take over at an outer boundary,
    hand back well inside it), or the agent is handed a state it is about to lose again. Each
    episode starts with the agent driving, unless `takes_over` holds at the reset state.
    `label(obs)`: the action the supervisor would take on agent steps (only for the
    action-error metric; default none). `task_done(obs)`: the supervisor's task-end signal.
    """

    def __init__(self, act, takes_over, hands_back=None, label=None, task_done=None):
        for name, fn in (("act", act), ("takes_over", takes_over), ("hands_back", hands_back),
                         ("label", label), ("task_done", task_done)):
            if fn is not None and not callable(fn):
                raise ValueError(f"Supervisor.from_functions: {name} must be a function of the observation, "
                                 f"got {type(fn).__name__}")
        if act is None or takes_over is None:
            raise ValueError("Supervisor.from_functions needs act(obs) and takes_over(obs)")
        self._act, self._takes_over, self._hands_back = act, takes_over, hands_back
        self._label, self._task_done = label, task_done
        self.in_control = False

    def reset(self, obs, info=None):
        self.in_control = False

    def drive_asked(self, obs, info=None):
        self.in_control = True  # `hands_back` decides the end, as after its own take-over
        return True

    def wants_control(self, obs, info=None):
        if not self.in_control:
            self.in_control = bool(self._takes_over(obs))
        elif self._hands_back is not None:
            self.in_control = not bool(self._hands_back(obs))
        else:
            self.in_control = bool(self._takes_over(obs))
        return self.in_control

    def act(self, obs, info=None):
        return np.asarray(self._act(obs), np.float32)

    def label(self, obs, info=None):
        return None if self._label is None else np.asarray(self._label(obs), np.float32)

    def task_done(self, obs, info=None):
        return False if self._task_done is None else bool(self._task_done(obs))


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


class NoSupervisor(Supervisor):
    """Nobody watches: the agent drives every step (expert training, evaluation)."""

    def wants_control(self, obs, info=None):
        return False

    def drive_asked(self, obs, info=None):
        return False  # nobody to drive
