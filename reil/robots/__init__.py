"""Real robots behind the same interaction loop: `reil.robots.base` (what a robot provides),
`reil.robots.ros2` (a ROS 2 robot: `reil robot ros2`), `reil.robots.fake` (in-memory stand-ins
and the in-process transport); docs/robots.md. `rclpy` is imported only by `reil.robots.ros2`,
when it connects."""
from reil.robots.base import CommandSink, JoyTeleop, ObservationSource, RobotEnv, robot_supervisor

__all__ = ["CommandSink", "JoyTeleop", "ObservationSource", "RobotEnv", "robot_supervisor"]
