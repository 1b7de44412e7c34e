"""Real robots behind the same interaction loop: see `reil.robots.base` and docs/robots.md."""
from reil.robots.base import CommandSink, JoyTeleop, ObservationSource, RobotEnv, robot_supervisor

__all__ = ["CommandSink", "JoyTeleop", "ObservationSource", "RobotEnv", "robot_supervisor"]
