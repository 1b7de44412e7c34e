"""A person as the supervisor: teleop devices (keyboard, gamepad) behind `HumanSupervisor`.

Devices never read the event queue themselves: the window (or a test, or a robot adapter)
hands them pygame events through `handle_event`, so scripted events drive them exactly as a
person would. The take-over control is hold-to-drive: the person keeps control until they
release it (SPEC 1, human supervisors).

Keyboard: hold Space to take over, arrows steer, Enter signals task end (`f_s`), P pauses,
Esc quits. Gamepad: hold the right shoulder button to take over, the left stick steers, A
(button 0) signals task end, Start pauses, Back quits (`GamepadMapping` changes the numbers).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from reil.supervisors.base import Supervisor


@dataclass(frozen=True)
class Controls:
    """How device inputs become an action of one task.

    `keys(left, right, up, down)` maps the held arrows to an action; `stick(x, y)` maps the
    left stick (x right-positive, y down-positive, as SDL reports it) to an action.
    """

    name: str
    keys: Callable[[bool, bool, bool, bool], np.ndarray]
    stick: Callable[[float, float], np.ndarray]


def _cartpole_keys(left, right, up, down):
    return np.array([float(right) - float(left)], np.float32)


def _cartpole_stick(x, y):
    return np.array([x], np.float32)


NAV_V_MAX, NAV_OMEGA_MAX = 0.1, 0.4  # SPEC 4 action bounds


def _nav_keys(left, right, up, down):
    # omega > 0 turns left (counter-clockwise), as in the environment's kinematics
    return np.array([NAV_V_MAX * (float(up) - float(down)), NAV_OMEGA_MAX * (float(left) - float(right))], np.float32)


def _nav_stick(x, y):
    return np.array([-NAV_V_MAX * y, -NAV_OMEGA_MAX * x], np.float32)


CARTPOLE_CONTROLS = Controls("cartpole", _cartpole_keys, _cartpole_stick)
NAV_CONTROLS = Controls("nav", _nav_keys, _nav_stick)


class TeleopDevice:
    """One input device. The window calls `handle_event` for every pygame event."""

    def __init__(self, controls: Controls):
        self.controls = controls
        self.pause_requested = False  # edge flags, consumed by the window
        self.quit_requested = False
        self._f_s = False

    def handle_event(self, event) -> None:
        raise NotImplementedError

    @property
    def takeover(self) -> bool:
        raise NotImplementedError

    def action(self) -> np.ndarray:
        raise NotImplementedError

    def take_task_done(self) -> bool:
        """The task-end signal since the last call (consumed)."""
        f, self._f_s = self._f_s, False
        return f

    @property
    def task_done_pending(self) -> bool:
        return self._f_s

    def close(self) -> None:
        pass


class KeyboardTeleop(TeleopDevice):
    """Space held: take over; arrows: action; Enter: f_s; P: pause; Esc: quit."""

    def __init__(self, controls: Controls):
        super().__init__(controls)
        import pygame

        self._pg = pygame
        self._held: set[int] = set()

    def handle_event(self, event) -> None:
        pg = self._pg
        if event.type == pg.KEYDOWN:
            self._held.add(event.key)
            if event.key in (pg.K_RETURN, pg.K_KP_ENTER):
                self._f_s = True
            elif event.key == pg.K_p:
                self.pause_requested = True
            elif event.key == pg.K_ESCAPE:
                self.quit_requested = True
        elif event.type == pg.KEYUP:
            self._held.discard(event.key)
        elif event.type == pg.WINDOWFOCUSLOST:
            # a key released while the window is not focused sends no KEYUP: never keep
            # driving on a key nobody holds
            self._held.clear()

    @property
    def takeover(self) -> bool:
        return self._pg.K_SPACE in self._held

    def action(self) -> np.ndarray:
        pg, h = self._pg, self._held
        return self.controls.keys(pg.K_LEFT in h, pg.K_RIGHT in h, pg.K_UP in h, pg.K_DOWN in h)


@dataclass(frozen=True)
class GamepadMapping:
    """SDL button and axis numbers (the defaults fit Xbox-style pads under SDL2)."""

    takeover_button: int = 5  # right shoulder (RB / R1)
    task_done_button: int = 0  # A / cross
    pause_button: int = 7  # Start
    quit_button: int = 6  # Back / Select
    axis_x: int = 0  # left stick, right positive
    axis_y: int = 1  # left stick, down positive
    deadzone: float = 0.1


class GamepadTeleop(TeleopDevice):
    """A pygame joystick. Without `joystick` (tests) it accepts events of every instance id."""

    def __init__(self, controls: Controls, joystick=None, mapping: GamepadMapping = GamepadMapping()):
        super().__init__(controls)
        import pygame

        self._pg = pygame
        self.joystick = joystick
        self.mapping = mapping
        self._buttons: set[int] = set()
        self._axes: dict[int, float] = {}

    @classmethod
    def first_connected(cls, controls: Controls, mapping: GamepadMapping = GamepadMapping()) -> "GamepadTeleop | None":
        import pygame

        pygame.joystick.init()
        if pygame.joystick.get_count() == 0:
            return None
        js = pygame.joystick.Joystick(0)
        js.init()
        return cls(controls, js, mapping)

    def _mine(self, event) -> bool:
        if self.joystick is None:
            return True
        return getattr(event, "instance_id", getattr(event, "joy", None)) == self.joystick.get_instance_id()

    def handle_event(self, event) -> None:
        pg, m = self._pg, self.mapping
        if event.type in (pg.JOYBUTTONDOWN, pg.JOYBUTTONUP, pg.JOYAXISMOTION) and not self._mine(event):
            return
        if event.type == pg.JOYBUTTONDOWN:
            self._buttons.add(event.button)
            if event.button == m.task_done_button:
                self._f_s = True
            elif event.button == m.pause_button:
                self.pause_requested = True
            elif event.button == m.quit_button:
                self.quit_requested = True
        elif event.type == pg.JOYBUTTONUP:
            self._buttons.discard(event.button)
        elif event.type == pg.JOYAXISMOTION:
            self._axes[event.axis] = float(event.value)
        elif event.type == getattr(pg, "JOYDEVICEREMOVED", -1) and self._mine(event):
            # an unplugged pad must not leave the take-over held
            self._buttons.clear()
            self._axes.clear()

    def _axis(self, i: int) -> float:
        v = self._axes.get(i, 0.0)
        return 0.0 if abs(v) < self.mapping.deadzone else float(np.clip(v, -1.0, 1.0))

    @property
    def takeover(self) -> bool:
        return self.mapping.takeover_button in self._buttons

    def action(self) -> np.ndarray:
        return self.controls.stick(self._axis(self.mapping.axis_x), self._axis(self.mapping.axis_y))


class HumanSupervisor(Supervisor):
    """The person holding one of `devices`' take-over controls drives, with that device's action.

    The first device (in order) whose take-over is held wins. `label` is None: a person gives
    no desired action while they only watch.
    """

    def __init__(self, devices: Sequence[TeleopDevice]):
        if not devices:
            raise ValueError("a human supervisor needs at least one teleop device")
        self.devices = list(devices)
        self.takeovers = 0  # take-overs started this episode (HUD)
        self._was_driving = False

    def handle_event(self, event) -> None:
        for d in self.devices:
            d.handle_event(event)

    def _driver(self) -> TeleopDevice | None:
        return next((d for d in self.devices if d.takeover), None)

    def reset(self, obs, info=None) -> None:
        self.takeovers = 0
        self._was_driving = False
        for d in self.devices:
            d.take_task_done()  # an Enter pressed between episodes belongs to none of them

    def wants_control(self, obs, info=None) -> bool:
        driving = self._driver() is not None
        if driving and not self._was_driving:
            self.takeovers += 1
        self._was_driving = driving
        return driving

    def drive_asked(self, obs, info=None) -> bool:
        """False: a person cannot be made to drive; where the critic predicts a take-over the
        teleop window prompts them ("TAKE OVER?") and they decide with the take-over control."""
        return False

    def act(self, obs, info=None) -> np.ndarray:
        d = self._driver()
        if d is None:  # released between wants_control and act: hold still
            return np.zeros_like(self.devices[0].action())
        return d.action()

    def task_done(self, obs, info=None) -> bool:
        return any([d.take_task_done() for d in self.devices])

    @property
    def task_done_pending(self) -> bool:
        return any(d.task_done_pending for d in self.devices)

    def take_pause_request(self) -> bool:
        return _take_flag(self.devices, "pause_requested")

    def take_quit_request(self) -> bool:
        return _take_flag(self.devices, "quit_requested")

    def close(self) -> None:
        for d in self.devices:
            d.close()


def _take_flag(devices, name: str) -> bool:
    hit = False
    for d in devices:
        if getattr(d, name):
            setattr(d, name, False)
            hit = True
    return hit


__all__ = ["Controls", "CARTPOLE_CONTROLS", "NAV_CONTROLS", "TeleopDevice", "KeyboardTeleop", "GamepadMapping",
           "GamepadTeleop", "HumanSupervisor"]
