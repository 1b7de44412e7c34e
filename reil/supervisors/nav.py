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
  radius;
- progress (`NavSupervisor` only, it needs the last `progress_steps` poses): over the last
  `progress_steps` agent steps the robot came at least `take_progress` closer to the expert's
  current waypoint (the past and present poses both measured to the waypoint of the present
  state, so a waypoint switch is no jump). A person watching a robot that stands still, crawls
  or drives away from the goal takes over; without this rule an untrained policy, whose
  `(v, omega)` is close to 0, never leaves `D_good` and an intervention learner gets no data.
  The rule is not applied during an episode's first `progress_steps` steps, nor to an `info`
  without the step index `t`.
Hysteresis: the supervisor takes over when any bound is broken and hands back only once all
of the tighter `hand_*` bounds hold (more clearance, smaller heading error, a longer free
lookahead with a margin, `hand_progress` of progress), so that it does not flicker on the
boundary. The expert's own paths stay inside the tight set (its progress over 3 steps is at
least 0.10 m, against `hand_progress` 0.075 m), which is what makes demonstrations count as good
states.

The progress history is the one piece of state besides `in_control`: `reset` clears it and
`wants_control` records the pose of `info["t"]`, once per step (a second call on the same
step overwrites it, and `act`, `label` and `task_done` never touch it), which is how the
interaction loop calls it.

`task_done` (`f_s`): OA when the robot's centre is in the goal region, TH when the chassis
touches the target (centre distance within the two radii plus 5 mm).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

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
    progress_steps: int = 3
    """K of the progress rule: the window, in agent steps."""
    take_progress: float = 0.03
    """Take over when the robot came less than this much (m) closer to its waypoint over the
    last K steps: 1 cm per step on average, a fifth of full speed (0.1 m/s x 0.5 s)."""
    hand_progress: float = 0.075
    """Hand back only once the last K steps brought at least this much (2.5 cm per step)."""
    touch_tolerance: float = 0.005

    def __post_init__(self):
        if self.progress_steps < 1:
            raise ValueError(f"progress_steps must be >= 1, got {self.progress_steps}")
        if self.hand_progress < self.take_progress:
            raise ValueError("hand_progress must be >= take_progress (hysteresis)")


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


def waypoint_progress(info: dict[str, Any], past_xy: tuple[float, float],
                      config: NavSupervisorConfig | None = None) -> float:
    """How much closer (m) the robot is now than at `past_xy` to the expert's current waypoint
    (negative: it drove away)."""
    c = config or NavSupervisorConfig()
    wx, wy = _waypoint(info, c)
    return math.hypot(wx - past_xy[0], wy - past_xy[1]) - math.hypot(wx - info["x"], wy - info["y"])


def window_progress(info: dict[str, Any], poses: dict[int, tuple[float, float]],
                    config: NavSupervisorConfig | None = None) -> float | None:
    """The progress rule's measure: `waypoint_progress` since the pose `progress_steps` steps
    before `info["t"]` (`poses`: step index -> (x, y)), None when that pose is not known."""
    c = config or NavSupervisorConfig()
    past = poses.get(int(info["t"]) - c.progress_steps)
    return None if past is None else waypoint_progress(info, past, c)


def broken_bounds(info: dict[str, Any], config: NavSupervisorConfig | None = None, strict: bool = False,
                  progress: float | None = None) -> list[str]:
    """The `D_good` bounds the state breaks: a subset of `BOUNDS`, empty inside `D_good`.
    `strict=False`: the take-over bounds, `True`: the tighter hand-back bounds. `progress`:
    `waypoint_progress` over the last `progress_steps` steps, None where unknown (the rule is
    then not applied)."""
    c = config or NavSupervisorConfig()
    wall, heading = (c.hand_wall, c.hand_heading) if strict else (c.take_wall, c.take_heading)
    broken = []
    if wall_clearance(info) < wall:
        broken.append("wall")
    if heading_error(info, c) > heading:
        broken.append("heading")
    if progress is not None and progress < (c.hand_progress if strict else c.take_progress):
        broken.append("progress")
    if info["task"] == "oa":
        obstacle = c.hand_obstacle if strict else c.take_obstacle
        lookahead, margin = (c.hand_lookahead, c.hand_course_margin) if strict else (c.take_lookahead, 0.0)
        if obstacle_clearance(info) < obstacle:
            broken.append("obstacle")
        if on_collision_course(info, lookahead, margin):
            broken.append("collision_course")
    return broken


BOUNDS = ("wall", "heading", "progress", "obstacle", "collision_course")


def in_d_good(info: dict[str, Any], config: NavSupervisorConfig | None = None, strict: bool = False,
              progress: float | None = None) -> bool:
    """`D_good` with the take-over bounds (`strict=False`) or the tighter hand-back bounds."""
    return not broken_bounds(info, config, strict, progress)


def takeovers(infos: Sequence[dict[str, Any]], f_demo: Sequence[int], config: NavSupervisorConfig | None = None) -> list[dict[str, Any]]:
    """Each take-over of a recorded episode: `start` (the first supervised step), `steps` (how
    long the supervisor drove) and `why` (the take-over bounds the triggering state broke,
    `broken_bounds`). `infos[j]` is the info after step j, on which the supervisor decided
    `f_demo[j + 1]` (`reil.interaction.loop`); the progress rule looks `progress_steps` back by
    `info["t"]`, as `NavSupervisor` does. `why` is None for a take-over from the reset state
    (its info is not recorded)."""
    c = config or NavSupervisorConfig()
    poses = {int(i["t"]): (float(i["x"]), float(i["y"])) for i in infos}
    out = []
    for j in range(len(f_demo)):
        if not f_demo[j] or (j > 0 and f_demo[j - 1]):
            continue
        n = next((k for k in range(j, len(f_demo)) if not f_demo[k]), len(f_demo)) - j
        why = None
        if j > 0:
            info = infos[j - 1]
            why = broken_bounds(info, c, progress=window_progress(info, poses, c))
            if not why:  # something broke (it took over): only the unmeasurable rule is left
                why = ["progress"]
        out.append({"start": j, "steps": n, "why": why})
    return out


def task_achieved(info: dict[str, Any], config: NavSupervisorConfig | None = None) -> bool:
    c = config or NavSupervisorConfig()
    if info["task"] == "oa":
        return info["x"] >= info["goal_x"]
    tx, ty = info["target"]
    reach = info["target_radius"] + info["robot_radius"] + c.touch_tolerance
    return math.hypot(tx - info["x"], ty - info["y"]) <= reach


class NavSupervisor(Supervisor):
    """Simulated expert for `reil/NavObstacleAvoidance-v0` and `reil/NavTargetHitting-v0`; the
    task is read from `info["task"]`. Needs `info` on every call (privileged state).

    State: `in_control` (the hysteresis) and the recent poses by step index (the progress
    rule), both cleared by `reset` and advanced only by `wants_control`."""

    def __init__(self, config: NavSupervisorConfig | None = None):
        self.config = config or NavSupervisorConfig()
        self.in_control = False
        self._poses: dict[int, tuple[float, float]] = {}

    def reset(self, obs: Any, info: dict | None = None) -> None:
        self.in_control = False
        self._poses = {}

    def _progress(self, info: dict) -> float | None:
        """Record this step's pose (keyed by `info["t"]`, so one entry per step however often it
        is called) and return the progress over the last `progress_steps` steps, or None."""
        t = info.get("t")
        if t is None:
            return None
        t, k = int(t), self.config.progress_steps
        if self._poses and max(self._poses) > t:  # time went back: a new episode without reset
            self._poses = {}
        self._poses[t] = (float(info["x"]), float(info["y"]))
        self._poses = {s: p for s, p in self._poses.items() if s >= t - k}
        return window_progress(info, self._poses, self.config)

    def wants_control(self, obs: Any, info: dict | None = None) -> bool:
        info = self._need(info)
        progress = self._progress(info)
        self.in_control = not in_d_good(info, self.config, strict=self.in_control, progress=progress)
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
