"""The MJCF of the simulated robot and its two rooms: the one home of the geometry.

The robot is a small differential-drive base (about TurtleBot-Burger size): a 1 kg chassis on two
driven wheels with hinge joints and torque motors, and two frictionless ball casters front and
back. The wheels are spheres as far as contacts go (one analytic contact each, no cylinder-plane
multi-contacts; the flat cylinder drawn around them has no collision), and the chassis collides
with walls, obstacle and target through one invisible sphere of `ROBOT_RADIUS` - which is also
the radius the supervisor plans with.

Collision bits: wheels and casters (contype 1) touch only the floor (conaffinity 1); the
chassis sphere (contype 2) touches only walls, obstacle and target (conaffinity 2). Nothing else
generates contact pairs, which keeps the physics cheap at 50 steps per agent step.
"""
from __future__ import annotations

from dataclasses import dataclass

PHYSICS_DT = 0.01
"""s: one physics step per low-level control tick (100 Hz, SPEC 4)."""
AGENT_DT = 0.5
"""s: the agent acts at 2 Hz."""
SUBSTEPS = round(AGENT_DT / PHYSICS_DT)

WHEEL_RADIUS = 0.033
TRACK = 0.13
ROBOT_RADIUS = 0.10
CHASSIS_MASS = 1.0
MOTOR_TORQUE_MAX = 0.05
"""N m at the wheel."""
CAMERA_HEIGHT, CAMERA_WIDTH = 30, 40
CAMERA_FOVY = 55.0
"""degrees; horizontal field of view about 70 degrees at 4:3."""


@dataclass(frozen=True)
class Room:
    """Axis-aligned room interior, metres; walls lie just outside."""

    x_min: float
    x_max: float
    y_min: float
    y_max: float


# Obstacle avoidance: start near the back wall facing +x, goal region beyond GOAL_X (painted
# green on the floor and the far wall). 1.8 m straight, about 1.9-2.0 m around the obstacle:
# 36-42 agent steps at 0.1 m/s, the paper's 35-46.
OA_ROOM = Room(-1.2, 1.3, -0.6, 0.6)
OA_START = (-0.9, 0.0)
OA_GOAL_X = 0.9
OA_OBSTACLE_RADIUS = 0.08
# |y| <= 0.15 with ROBOT_RADIUS + OA_OBSTACLE_RADIUS = 0.18: driving straight always hits it.
OA_OBSTACLE_X = (-0.15, 0.35)
OA_OBSTACLE_Y = (-0.15, 0.15)

# Target hitting: a red post 0.95-1.15 m away within +-25 degrees of the start heading (inside
# the camera's view): 15-20 steps of driving plus a few of turning, the paper's 17-23.
TH_ROOM = Room(-0.9, 0.9, -0.8, 0.8)
TH_START = (-0.6, 0.0)
TH_TARGET_RADIUS = 0.05
TH_TARGET_DIST = (0.95, 1.15)
TH_TARGET_BEARING = (-0.436, 0.436)

START_YAW_JITTER = 0.1
START_Y_JITTER = 0.02

WALL_THICK = 0.05
WALL_HEIGHT = 0.3


def _walls(room: Room, far_rgba: str) -> str:
    cx, cy = 0.5 * (room.x_min + room.x_max), 0.5 * (room.y_min + room.y_max)
    hx, hy, t, h = 0.5 * (room.x_max - room.x_min), 0.5 * (room.y_max - room.y_min), WALL_THICK, WALL_HEIGHT / 2
    wall = 'contype="0" conaffinity="2" type="box"'
    return f"""
    <geom name="wall_xmax" {wall} pos="{room.x_max + t} {cy} {h}" size="{t} {hy + 2 * t} {h}" rgba="{far_rgba}"/>
    <geom name="wall_xmin" {wall} pos="{room.x_min - t} {cy} {h}" size="{t} {hy + 2 * t} {h}" rgba=".55 .55 .6 1"/>
    <geom name="wall_ymax" {wall} pos="{cx} {room.y_max + t} {h}" size="{hx} {t} {h}" rgba=".7 .68 .6 1"/>
    <geom name="wall_ymin" {wall} pos="{cx} {room.y_min - t} {h}" size="{hx} {t} {h}" rgba=".6 .62 .7 1"/>"""


def _wheel(side: str, y: float) -> str:
    """One driven wheel: a sphere for contact (hidden), a cylinder to be seen."""
    r = WHEEL_RADIUS
    return f"""      <body name="wheel_{side}" pos="0 {y} 0">
        <joint name="wheel_{side}" type="hinge" axis="0 1 0" damping="0.002" armature="0.0002"/>
        <geom name="wheel_{side}" type="sphere" size="{r}" mass="0.05" contype="1" conaffinity="0"
              friction="1.0 0.005 0.0001" rgba="0 0 0 0" group="3"/>
        <geom type="cylinder" size="{r} 0.008" euler="90 0 0" contype="0" conaffinity="0" mass="0"
              rgba=".05 .05 .05 1"/>
      </body>"""


def _robot(x: float, y: float) -> str:
    r, half = WHEEL_RADIUS, TRACK / 2
    caster_r = 0.015
    return f"""
    <body name="robot" pos="{x} {y} {r + 0.001}">
      <freejoint name="root"/>
      <inertial pos="0 0 0.03" mass="{CHASSIS_MASS}" diaginertia="0.004 0.004 0.005"/>
      <geom name="chassis_visual" type="cylinder" size="0.09 0.03" pos="0 0 0.035" rgba=".2 .2 .22 1"
            contype="0" conaffinity="0" mass="0"/>
      <geom name="heading_mark" type="box" size="0.03 0.012 0.002" pos="0.045 0 0.066" rgba=".95 .95 .95 1"
            contype="0" conaffinity="0" mass="0"/>
      <geom name="chassis" type="sphere" size="{ROBOT_RADIUS}" pos="0 0 0.04" contype="2" conaffinity="0"
            group="3" rgba="0 0 0 0" mass="0"/>
      <geom name="caster_front" type="sphere" size="{caster_r}" pos="0.07 0 {caster_r - r}" mass="0"
            contype="1" conaffinity="0" condim="1" priority="1" friction="0 0 0" rgba=".4 .4 .4 1"/>
      <geom name="caster_back" type="sphere" size="{caster_r}" pos="-0.07 0 {caster_r - r}" mass="0"
            contype="1" conaffinity="0" condim="1" priority="1" friction="0 0 0" rgba=".4 .4 .4 1"/>
      <camera name="front" pos="0.085 0 0.09" xyaxes="0 -1 0 0.26 0 1" fovy="{CAMERA_FOVY}"/>
{_wheel("left", half)}
{_wheel("right", -half)}
    </body>"""


def build_mjcf(task: str) -> str:
    """The whole scene for `task` in {"oa", "th"} as an MJCF string. The obstacle / target is a
    mocap body: the environment moves it at each reset without recompiling."""
    if task == "oa":
        room, start = OA_ROOM, OA_START
        goal_len = room.x_max - OA_GOAL_X
        hy = 0.5 * (room.y_max - room.y_min)
        extra = f"""
    <geom name="goal_patch" type="box" contype="0" conaffinity="0" pos="{OA_GOAL_X + goal_len / 2} 0 0.0005"
          size="{goal_len / 2} {hy} 0.0005" rgba=".2 .75 .3 1"/>
    <body name="obstacle" mocap="true" pos="0.1 0 0.125">
      <geom name="obstacle" type="cylinder" size="{OA_OBSTACLE_RADIUS} 0.125" contype="0" conaffinity="2"
            rgba=".15 .3 .85 1"/>
    </body>"""
        far = ".2 .75 .3 1"
    elif task == "th":
        room, start = TH_ROOM, TH_START
        extra = f"""
    <body name="target" mocap="true" pos="0.4 0 0.1">
      <geom name="target" type="cylinder" size="{TH_TARGET_RADIUS} 0.1" contype="0" conaffinity="2"
            rgba=".9 .1 .1 1"/>
    </body>"""
        far = ".55 .55 .6 1"
    else:
        raise ValueError(f"unknown nav task {task!r}; expected 'oa' or 'th'")
    cx, cy = 0.5 * (room.x_min + room.x_max), 0.5 * (room.y_min + room.y_max)
    span = max(room.x_max - room.x_min, room.y_max - room.y_min)
    return f"""<mujoco model="reil_nav_{task}">
  <option timestep="{PHYSICS_DT}" integrator="implicitfast">
    <flag energy="disable"/>
  </option>
  <visual>
    <quality shadowsize="0" offsamples="0"/>
    <headlight ambient=".45 .45 .45" diffuse=".5 .5 .5" specular="0 0 0"/>
    <global offwidth="320" offheight="320"/>
  </visual>
  <worldbody>
    <light directional="true" pos="0 0 3" dir="0 0 -1" diffuse=".4 .4 .4" castshadow="false"/>
    <geom name="floor" type="plane" size="{span} {span} 0.1" pos="{cx} {cy} 0" contype="0" conaffinity="1"
          friction="1.0 0.005 0.0001" rgba=".82 .8 .76 1"/>
    <camera name="top" pos="{cx} {cy} {1.15 * span}" xyaxes="1 0 0 0 1 0" fovy="50"/>
    {_walls(room, far)}
    {extra}
    {_robot(*start)}
  </worldbody>
  <actuator>
    <motor name="wheel_left" joint="wheel_left" ctrlrange="{-MOTOR_TORQUE_MAX} {MOTOR_TORQUE_MAX}" ctrllimited="true"/>
    <motor name="wheel_right" joint="wheel_right" ctrlrange="{-MOTOR_TORQUE_MAX} {MOTOR_TORQUE_MAX}" ctrllimited="true"/>
  </actuator>
</mujoco>
"""
