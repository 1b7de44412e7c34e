"""What a real robot must provide so that `reil.interaction.loop.run_episode` drives it.

Three parts, each a small object the robot's integration code implements (ROS 2 or anything
else; this package imports no middleware):
- an `ObservationSource`: the latest observation (e.g. the camera image, resized to what the
  agent was built for), read once per control tick;
- a `CommandSink`: where actions go (e.g. a `cmd_vel` Twist); `stop()` must bring the robot to
  rest and is called at every episode start and end, whoever was driving;
- a teleop device: the person's joystick, as a `JoyTeleop` fed with joystick messages (axes and
  buttons lists, as in `sensor_msgs/Joy`), wrapped by `robot_supervisor` into the same
  `HumanSupervisor` the teleop window uses.

`RobotEnv` joins source and sink into a Gymnasium-like env paced at the control rate. The task
reward, termination, reset and the step's `info` are task facts the robot cannot sense by
itself, so they are functions the integration supplies (default: reward 1 per step, never
terminal, no reset, an empty info). `reil.robots.ros2.RobotNode` supplies all of them for a ROS 2
robot: `info["success"]` from a success signal, which the navigation session reads to pick its
next demonstration.
"""
from __future__ import annotations

import time
from typing import Callable, Protocol, Sequence

import gymnasium as gym
import numpy as np

from reil.supervisors.human import Controls, GamepadMapping, HumanSupervisor, TeleopDevice


class ObservationSource(Protocol):
    def read(self) -> np.ndarray:
        """The newest observation (blocks until one has arrived since the last call, or returns the latest)."""
        ...


class CommandSink(Protocol):
    def send(self, action: np.ndarray) -> None:
        """Execute `action` until the next command."""
        ...

    def stop(self) -> None:
        """Bring the robot to rest now."""
        ...


class RobotEnv(gym.Env):
    """A robot as a Gymnasium env: `step` sends the action, waits for the tick, reads the observation."""

    metadata = {"render_modes": []}

    def __init__(self, source: ObservationSource, sink: CommandSink, observation_space: gym.Space,
                 action_space: gym.spaces.Box, *, hz: float, max_steps: int | None = None,
                 reward_fn: Callable[[np.ndarray, dict], float] | None = None,
                 terminated_fn: Callable[[np.ndarray, dict], bool] | None = None,
                 reset_fn: Callable[[], None] | None = None, info_fn: Callable[[], dict] | None = None,
                 clock: Callable[[], float] = time.perf_counter, sleep: Callable[[float], None] = time.sleep):
        if hz <= 0:
            raise ValueError(f"control rate must be > 0 Hz, got {hz}")
        self.source, self.sink = source, sink
        self.observation_space, self.action_space = observation_space, action_space
        self.period = 1.0 / hz
        self.max_steps = max_steps
        self.reward_fn = reward_fn or (lambda obs, info: 1.0)
        self.terminated_fn = terminated_fn or (lambda obs, info: False)
        self.reset_fn = reset_fn
        self.info_fn = info_fn or dict
        """The step's info (e.g. `success`, `failure`), read after each observation; `t` is added."""
        self.clock, self.sleep = clock, sleep
        self._t = 0
        self._next = 0.0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.sink.stop()
        if self.reset_fn is not None:
            self.reset_fn()
        self._t = 0
        self._next = self.clock()
        obs = self.source.read()
        return obs, {**self.info_fn(), "t": 0}

    def step(self, action):
        a = np.clip(np.asarray(action, np.float32), self.action_space.low, self.action_space.high)
        self.sink.send(a)
        self._next += self.period
        wait = self._next - self.clock()
        if wait > 0:
            self.sleep(wait)
        else:  # a late tick: keep the rate from now on rather than bursting commands
            self._next = self.clock()
        obs = self.source.read()
        self._t += 1
        info = {**self.info_fn(), "t": self._t}
        terminated = bool(self.terminated_fn(obs, info))
        truncated = self.max_steps is not None and self._t >= self.max_steps
        if terminated or truncated:
            self.sink.stop()
        return obs, float(self.reward_fn(obs, info)), terminated, bool(truncated), info

    def close(self):
        self.sink.stop()


class JoyTeleop(TeleopDevice):
    """A joystick that arrives as messages (axes, buttons), e.g. ROS `sensor_msgs/Joy` on `/joy`.

    Call `on_joy(axes, buttons)` from the middleware callback; the button and axis numbers are
    the same `GamepadMapping` as the pygame gamepad. With `timeout` (seconds on `clock`) a
    joystick whose messages stop (unplugged, its driver died) reads as released after that long,
    as the pygame gamepad does when unplugged: a take-over is never held by a silent device
    (`joy_node` repeats its state at `autorepeat_rate`, 20 Hz by default).
    """

    def __init__(self, controls: Controls, mapping: GamepadMapping = GamepadMapping(), *,
                 clock: Callable[[], float] | None = None, timeout: float | None = None):
        super().__init__(controls)
        if timeout is not None and (clock is None or timeout <= 0):
            raise ValueError(f"a joystick timeout needs a clock and must be > 0 s, got {timeout}")
        self.mapping = mapping
        self.clock, self.timeout = clock, timeout
        self._axes: tuple[float, ...] = ()
        self._buttons: tuple[int, ...] = ()
        self._last = -float("inf")

    @property
    def stale(self) -> bool:
        return self.timeout is not None and self.clock() - self._last > self.timeout

    def on_joy(self, axes: Sequence[float], buttons: Sequence[int]) -> None:
        if self.clock is not None:
            self._last = self.clock()
        m = self.mapping
        pressed = lambda b, seq: b < len(seq) and bool(seq[b])  # noqa: E731
        for b, flag in ((m.task_done_button, "_f_s"), (m.pause_button, "pause_requested"), (m.quit_button, "quit_requested")):
            if pressed(b, buttons) and not pressed(b, self._buttons):  # rising edge: one press, one signal
                setattr(self, flag, True)
        self._axes, self._buttons = tuple(float(a) for a in axes), tuple(int(b) for b in buttons)

    def handle_event(self, event) -> None:
        pass  # no pygame events: messages arrive through on_joy

    def _axis(self, i: int) -> float:
        v = self._axes[i] if i < len(self._axes) and not self.stale else 0.0
        return 0.0 if abs(v) < self.mapping.deadzone else float(np.clip(v, -1.0, 1.0))

    @property
    def takeover(self) -> bool:
        b = self.mapping.takeover_button
        return b < len(self._buttons) and bool(self._buttons[b]) and not self.stale

    def action(self) -> np.ndarray:
        # ROS Joy axes are up/left positive; the shared stick mapping expects SDL's right/down positive
        return self.controls.stick(-self._axis(self.mapping.axis_x), -self._axis(self.mapping.axis_y))


def robot_supervisor(devices: Sequence[TeleopDevice]) -> HumanSupervisor:
    """The person at the robot's joystick as the loop's supervisor."""
    return HumanSupervisor(devices)
