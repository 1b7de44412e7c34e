"""An in-memory robot: a differential-drive point in a plane with a one-pixel "camera".

It stands in for a real robot in tests and examples: what `RobotEnv` sends and reads is kept
in lists, and the clock is virtual so an episode runs instantly.
"""
from __future__ import annotations

import math

import gymnasium as gym
import numpy as np

from reil.robots.base import RobotEnv


class FakeRobot:
    """Pose (x, y, heading) integrated from the last (v, omega) command at each camera read."""

    def __init__(self, dt: float = 0.5):
        self.dt = dt
        self.pose = np.zeros(3)
        self.command = np.zeros(2, np.float32)
        self.sent: list[np.ndarray] = []
        self.stops = 0

    # CommandSink
    def send(self, action) -> None:
        self.command = np.asarray(action, np.float32).copy()
        self.sent.append(self.command)

    def stop(self) -> None:
        self.command = np.zeros(2, np.float32)
        self.stops += 1

    # ObservationSource
    def read(self) -> np.ndarray:
        v, w = float(self.command[0]), float(self.command[1])
        x, y, th = self.pose
        self.pose = np.array([x + v * self.dt * math.cos(th), y + v * self.dt * math.sin(th), th + w * self.dt])
        return self.pose.astype(np.float32)


class VirtualClock:
    def __init__(self):
        self.t = 0.0

    def __call__(self) -> float:
        return self.t

    def sleep(self, s: float) -> None:
        self.t += s


def fake_robot_env(robot: FakeRobot, hz: float = 2.0, max_steps: int = 10) -> RobotEnv:
    clock = VirtualClock()
    box = gym.spaces.Box(-np.inf, np.inf, (3,), np.float32)
    act = gym.spaces.Box(np.array([-0.1, -0.4], np.float32), np.array([0.1, 0.4], np.float32))
    return RobotEnv(robot, robot, box, act, hz=hz, max_steps=max_steps, clock=clock, sleep=clock.sleep)


# ---------------------------------------------------------------------- a transport without ROS
class ImageMsg:
    """The fields of `sensor_msgs/Image` that `reil.robots.ros2` reads."""

    def __init__(self, height: int, width: int, encoding: str, step: int, data: bytes):
        self.height, self.width, self.encoding, self.step, self.data = height, width, encoding, step, data


def encode_image(rgb: np.ndarray, encoding: str = "bgr8", *, scale: int = 1, pad: int = 0) -> ImageMsg:
    """An RGB frame as a camera driver would send it: each pixel repeated `scale` x `scale`, in
    `encoding` (rgb8, bgr8, mono8: the mean of the channels), each row padded by `pad` bytes."""
    img = np.repeat(np.repeat(np.asarray(rgb, np.uint8), scale, axis=0), scale, axis=1)
    if encoding == "bgr8":
        img = img[:, :, ::-1]
    elif encoding == "mono8":
        img = np.rint(img.mean(axis=2, keepdims=True)).astype(np.uint8)
    elif encoding != "rgb8":
        raise ValueError(f"encode_image: rgb8, bgr8 or mono8, got {encoding!r}")
    h, w, c = img.shape
    rows = np.zeros((h, w * c + pad), np.uint8)
    rows[:, :w * c] = img.reshape(h, w * c)
    return ImageMsg(h, w, encoding, w * c + pad, rows.tobytes())


class FakeTransport:
    """`reil.robots.ros2.Transport` in-process, on a virtual clock: `sleep` advances time,
    calling the node's `tick` at its period and letting the `world` (e.g. `SimulatedNavRobot`)
    publish what is due. Without a world, tests publish by calling `image`, `joy`, `outcome`
    and `ready`. `published` records every velocity command as `(t, v, omega)`."""

    def __init__(self, world=None):
        self.world = world
        self.t = 0.0
        self.node = None
        self.published: list[tuple[float, float, float]] = []
        self.connects = self.disconnects = 0
        self._next_tick = math.inf

    # Transport
    def connect(self, node) -> None:
        self.node = node
        self.connects += 1
        self._next_tick = self.t + node.config.tick_period
        if self.world is not None:
            self.world.attach(self)

    def publish_velocity(self, v: float, omega: float) -> None:
        self.published.append((self.t, float(v), float(omega)))
        if self.world is not None:
            self.world.command(float(v), float(omega))

    def request_reset(self, timeout: float) -> bool | None:
        return None if self.world is None else self.world.reset()

    def now(self) -> float:
        return self.t

    def sleep(self, seconds: float) -> None:
        end = self.t + max(0.0, float(seconds))
        while True:
            self.t = min(self._next_tick, end)
            if self.world is not None:
                self.world.advance_to(self.t)
            if self.node is not None and self._next_tick <= self.t:
                self.node.tick()
                self._next_tick += self.node.config.tick_period
            if self.t >= end:
                return

    def disconnect(self) -> None:
        self.node = None
        self._next_tick = math.inf
        self.disconnects += 1

    # messages, as the middleware would deliver them
    def image(self, msg) -> None:
        if self.node is not None:
            self.node.on_image(msg)

    def joy(self, axes, buttons) -> None:
        if self.node is not None:
            self.node.on_joy(axes, buttons)

    def outcome(self, success: bool) -> None:
        if self.node is not None:
            self.node.on_outcome(success)

    def ready(self) -> None:
        if self.node is not None:
            self.node.on_ready()


class SimulatedNavRobot:
    """The simulated navigation robot (`reil.envs.nav`) behind `FakeTransport`'s messages: every
    0.5 s of virtual time it drives the last velocity command for one env step and publishes the
    camera frame (`encoding`, upscaled by `scale`, rows padded by `pad` bytes, as a driver
    would); a success or failure is published as the outcome signal; `reset` (its reset
    service) starts a new scene with the next seed. With `expert_joystick` the navigation expert
    (`NavSupervisor`) is the person at the joystick: it holds the take-over button and steers
    while it wants control, so `reil robot ros2 --fake` runs without anyone there."""

    STEP_S = 0.5  # the env's step: 50 physics steps of 10 ms

    def __init__(self, task: str = "oa", *, seed: int = 0, encoding: str = "bgr8", scale: int = 4, pad: int = 8,
                 expert_joystick: bool = True, mapping=None):
        import gymnasium as gym

        import reil.envs  # noqa: F401  (registers the environments)
        from reil.protocols.nav_settings import NAV_ENVS
        from reil.supervisors.human import GamepadMapping

        self.env = gym.make(NAV_ENVS[task])
        self.seed, self.episodes = seed, 0
        self.encoding, self.scale, self.pad = encoding, scale, pad
        self.mapping = mapping or GamepadMapping()
        self.expert = None
        if expert_joystick:
            from reil.supervisors.nav import NavSupervisor

            self.expert = NavSupervisor()
        self.transport: FakeTransport | None = None
        self.cmd = (0.0, 0.0)
        self.done = True
        self._next = math.inf

    def attach(self, transport: FakeTransport) -> None:
        self.transport = transport

    def command(self, v: float, omega: float) -> None:
        self.cmd = (v, omega)

    def reset(self) -> bool:
        obs, info = self.env.reset(seed=self.seed + self.episodes)
        self.episodes += 1
        self.cmd, self.done = (0.0, 0.0), False
        self._next = self.transport.t + self.STEP_S
        if self.expert is not None:
            self.expert.reset(obs, info)
        self._publish(obs, info)
        return True

    def advance_to(self, t: float) -> None:
        while not self.done and self._next <= t + 1e-9:
            obs, _, terminated, _, info = self.env.step(np.asarray(self.cmd, np.float32))
            self._next += self.STEP_S
            self._publish(obs, info)
            if terminated:
                self.done = True
                self.transport.outcome(bool(info["success"]))

    def _publish(self, obs, info) -> None:
        self.transport.image(encode_image(obs, self.encoding, scale=self.scale, pad=self.pad))
        if self.expert is None:
            return
        from reil.supervisors.human import NAV_OMEGA_MAX, NAV_V_MAX

        m = self.mapping
        axes = [0.0] * (max(m.axis_x, m.axis_y) + 1)
        buttons = [0] * (max(m.takeover_button, m.task_done_button, m.quit_button) + 1)
        if not self.done and self.expert.wants_control(obs, info):
            v, w = np.asarray(self.expert.act(obs, info), np.float64)
            axes[m.axis_x], axes[m.axis_y] = w / NAV_OMEGA_MAX, v / NAV_V_MAX  # ROS Joy: left, up positive
            buttons[m.takeover_button] = 1
        self.transport.joy(axes, buttons)

    def close(self) -> None:
        self.env.close()
