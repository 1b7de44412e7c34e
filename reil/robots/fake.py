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
