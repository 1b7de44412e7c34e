"""A simulated supervisor for the navigation tasks (SPEC 4), reading the privileged state that
`reil.envs.nav` puts in `info` (robot pose, obstacle / target, goal, room, radii).

Controller (`expert_action`, used for take-overs, labels and whole-task demonstrations): pure
pursuit of one waypoint at full speed with a proportional heading law,
`omega = clip(k_heading * e, +-0.4)`, `v = 0.1 * max(0, 1 - |e| / turn_in_place)`, where `e`
is the heading error to the waypoint; large errors turn the robot in place. The waypoint is the
target centre (TH); for OA it is a via point beside the obstacle (`pass_clearance` of free
space between the surfaces) until the robot is abreast of it, then the goal region. The side is
the one the robot is already on, or, while it is still near the obstacle's line, the side with
more room.

`D_good` (all must hold; OA and TH share the wall and heading rules):
- wall clearance (chassis surface to the nearest wall) at least `take_wall`;
- heading error to the expert's own waypoint at most `take_heading`;
- OA only: obstacle clearance at least `take_obstacle`, and not on a collision course - the
  straight line ahead, over `take_lookahead`, does not enter the obstacle grown by the robot's
  radius.
Hysteresis: the supervisor takes over when any bound is broken and hands back only once all
of the tighter `hand_*` bounds hold (more clearance, smaller heading error, a longer free
lookahead with a margin), so that it does not flicker on the boundary. The expert's own paths
stay inside the tight set, which is what makes demonstrations count as good states.

`task_done` (`f_s`): OA when the robot's centre is in the goal region, TH when the chassis
touches the target (centre distance within the two radii plus 5 mm).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from reil.supervisors.base import Supervisor


@dataclass(frozen=True)
class NavSupervisorConfig:
    """Gains and `D_good` bounds; distances in m, angles in rad."""

    v_max: float = 0.1
    omega_max: float = 0.4
    k_heading: float = 1.5
    """rad/s of omega per rad of heading error."""
    turn_in_place: float = math.radians(60)
    """Heading error at and beyond which the expert stops to turn."""
    pass_clearance: float = 0.12
    """Free space the expert leaves between robot and obstacle when passing (OA)."""
    goal_overshoot: float = 0.3
    """The OA goal waypoint lies this far inside the goal region, on the room's centre line."""
    take_wall: float = 0.04
    hand_wall: float = 0.08
    take_obstacle: float = 0.03
    hand_obstacle: float = 0.07
    take_heading: float = math.radians(70)
    hand_heading: float = math.radians(25)
    take_lookahead: float = 0.25
    hand_lookahead: float = 0.4
    hand_course_margin: float = 0.03
    touch_tolerance: float = 0.005


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _waypoint(info: dict[str, Any], c: NavSupervisorConfig) -> tuple[float, float]:
    x, y = info["x"], info["y"]
    if info["task"] == "th":
        gx, gy = info["goal"]
        return float(gx), float(gy)
    ox, oy = (float(v) for v in info["obstacle"])
    gx, gy = float(info["goal_x"]) + c.goal_overshoot, float(info["goal"][1])
    if x >= ox:
        return gx, gy
    y_min, y_max = float(info["room"][2]), float(info["room"][3])
    if abs(y - oy) > 0.05:
        side = 1.0 if y > oy else -1.0
    else:
        side = 1.0 if (y_max - oy) >= (oy - y_min) else -1.0
    offset = info["obstacle_radius"] + info["robot_radius"] + c.pass_clearance
    margin = info["robot_radius"] + c.hand_wall
    wy = min(max(oy + side * offset, y_min + margin), y_max - margin)
    return ox, wy


def expert_action(info: dict[str, Any], config: NavSupervisorConfig | None = None) -> np.ndarray:
    """The expert's `(v, omega)` from privileged state (float32, inside the action bounds)."""
    c = config or NavSupervisorConfig()
    wx, wy = _waypoint(info, c)
    e = _wrap(math.atan2(wy - info["y"], wx - info["x"]) - info["yaw"])
    omega = min(max(c.k_heading * e, -c.omega_max), c.omega_max)
    v = c.v_max * max(0.0, 1.0 - abs(e) / c.turn_in_place)
    return np.array([v, omega], dtype=np.float32)


def heading_error(info: dict[str, Any], config: NavSupervisorConfig | None = None) -> float:
    """|heading error| (rad) between the robot and the expert's current waypoint."""
    c = config or NavSupervisorConfig()
    wx, wy = _waypoint(info, c)
    return abs(_wrap(math.atan2(wy - info["y"], wx - info["x"]) - info["yaw"]))


def wall_clearance(info: dict[str, Any]) -> float:
    x_min, x_max, y_min, y_max = (float(v) for v in info["room"])
    x, y = info["x"], info["y"]
    return min(x - x_min, x_max - x, y - y_min, y_max - y) - info["robot_radius"]


def obstacle_clearance(info: dict[str, Any]) -> float:
    ox, oy = info["obstacle"]
    return math.hypot(ox - info["x"], oy - info["y"]) - info["obstacle_radius"] - info["robot_radius"]


def on_collision_course(info: dict[str, Any], lookahead: float, margin: float = 0.0) -> bool:
    """Whether driving straight on for `lookahead` metres enters the obstacle grown by the robot
    radius plus `margin`."""
    ox, oy = info["obstacle"]
    px, py = ox - info["x"], oy - info["y"]
    dx, dy = math.cos(info["yaw"]), math.sin(info["yaw"])
    along = px * dx + py * dy
    perp = abs(px * dy - py * dx)
    r = info["obstacle_radius"] + info["robot_radius"] + margin
    if perp >= r or along <= 0.0:
        return False
    return along - math.sqrt(r * r - perp * perp) < lookahead


def in_d_good(info: dict[str, Any], config: NavSupervisorConfig | None = None, strict: bool = False) -> bool:
    """`D_good` with the take-over bounds (`strict=False`) or the tighter hand-back bounds."""
    c = config or NavSupervisorConfig()
    wall, heading = (c.hand_wall, c.hand_heading) if strict else (c.take_wall, c.take_heading)
    if wall_clearance(info) < wall or heading_error(info, c) > heading:
        return False
    if info["task"] == "oa":
        obstacle = c.hand_obstacle if strict else c.take_obstacle
        lookahead, margin = (c.hand_lookahead, c.hand_course_margin) if strict else (c.take_lookahead, 0.0)
        if obstacle_clearance(info) < obstacle or on_collision_course(info, lookahead, margin):
            return False
    return True


def task_achieved(info: dict[str, Any], config: NavSupervisorConfig | None = None) -> bool:
    c = config or NavSupervisorConfig()
    if info["task"] == "oa":
        return info["x"] >= info["goal_x"]
    tx, ty = info["target"]
    reach = info["target_radius"] + info["robot_radius"] + c.touch_tolerance
    return math.hypot(tx - info["x"], ty - info["y"]) <= reach


class NavSupervisor(Supervisor):
    """Simulated expert for `reil/NavObstacleAvoidance-v0` and `reil/NavTargetHitting-v0`; the
    task is read from `info["task"]`. Needs `info` on every call (privileged state)."""

    def __init__(self, config: NavSupervisorConfig | None = None):
        self.config = config or NavSupervisorConfig()
        self.in_control = False

    def reset(self, obs: Any, info: dict | None = None) -> None:
        self.in_control = False

    def wants_control(self, obs: Any, info: dict | None = None) -> bool:
        info = self._need(info)
        if self.in_control:
            self.in_control = not in_d_good(info, self.config, strict=True)
        else:
            self.in_control = not in_d_good(info, self.config, strict=False)
        return self.in_control

    def act(self, obs: Any, info: dict | None = None) -> np.ndarray:
        return expert_action(self._need(info), self.config)

    def label(self, obs: Any, info: dict | None = None) -> np.ndarray:
        return expert_action(self._need(info), self.config)

    def task_done(self, obs: Any, info: dict | None = None) -> bool:
        return task_achieved(self._need(info), self.config)

    @staticmethod
    def _need(info: dict | None) -> dict:
        if info is None or "task" not in info:
            raise ValueError("NavSupervisor needs the environment's info dict (privileged state)")
        return info
