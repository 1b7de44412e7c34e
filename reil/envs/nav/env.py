"""Simulated visual navigation (SPEC 4): a differential-drive robot in MuJoCo seen through its
40x30 front camera, the stand-in for the paper's ROS2 robot.

Both environments share one contract:

- action: `(v, omega)`, float32, |v| <= 0.1 m/s, |omega| <= 0.4 rad/s, held for 0.5 s (2 Hz);
  out-of-range actions are clipped. Underneath, the 100 Hz controller of
  `reil.envs.nav.control` runs 50 times per step, one 10 ms physics step each.
- observation: the front camera image, uint8 of shape (30, 40, 3).
- reward (the paper's universal reward, SPEC 4): 1 on every step, except `2 / (1 - gamma)`
  (40 at gamma 0.95) on the step that ends the episode successfully. A failing final step
  earns 1 like any other: failure is punished by losing the future, not by a negative reward.
- episode end: `terminated` on success or failure (below); `truncated` after
  `MAX_EPISODE_STEPS` = 75 steps.
- failure (both tasks): the chassis touches a wall (`info["failure"] == "wall"`) or, in
  obstacle avoidance, the obstacle (`"obstacle"`); or the robot leaves the room or tips over
  (`"left_room"`, a safety net - the walls are physical). Contacts are real MuJoCo contacts of
  the chassis' collision sphere (radius `ROBOT_RADIUS`); the step stops at the first one.

`NavObstacleAvoidanceEnv` (`reil/NavObstacleAvoidance-v0`): start near one end of a 2.5 x 1.2 m
room, drive past a blue post placed at random on the straight path, success when the robot's
centre crosses into the green goal region (`x >= OA_GOAL_X`). About 36-42 steps for a good
driver.

`NavTargetHittingEnv` (`reil/NavTargetHitting-v0`): a red post 0.95-1.15 m away within
+-25 degrees of the start heading; success when the chassis touches it. About 17-21 steps.

`info` (reset and every step) carries privileged state for simulated supervisors and metrics:
`task` ("oa" / "th"), `x`, `y`, `yaw` (rad), `v`, `omega` (measured body velocities),
`robot_radius`, `room` (x_min, x_max, y_min, y_max), `goal` (the point a driver heads for:
the goal region's entry on the centre line for OA, the target centre for TH), `goal_x` (OA),
`obstacle` and `obstacle_radius` (OA), `target` and `target_radius` (TH), `success` (bool),
`failure` ("" unless failed), `t` (steps taken).
"""
from __future__ import annotations

import math
import os
from typing import Any

# headless by default (servers, CI); must be set before mujoco is first imported to take effect
os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from reil.envs.nav import model as M  # noqa: E402
from reil.envs.nav.control import DriveParams, DriveState, drive_step  # noqa: E402

V_MAX = 0.1
OMEGA_MAX = 0.4
A_MAX = np.array([V_MAX, OMEGA_MAX], dtype=np.float32)
MAX_EPISODE_STEPS = 75
DEFAULT_GAMMA = 0.95
VIEW_SIZE = (640, 320)  # (width, height) of `render()`'s image: camera x8 and the room from above


def make_renderer(model: mujoco.MjModel, height: int, width: int) -> mujoco.Renderer:
    """An offscreen renderer with the costly effects off: shadows, reflections and skybox cost
    about 100x the 40x30 frame itself on a software (llvmpipe) GL (SPEC 6)."""
    r = mujoco.Renderer(model, height, width)
    for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION,
                 mujoco.mjtRndFlag.mjRND_SKYBOX, mujoco.mjtRndFlag.mjRND_FOG):
        r.scene.flags[flag] = 0
    return r


class NavEnv(gym.Env):
    """Shared simulation, control and bookkeeping; subclasses place the scene and judge it."""

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 2}
    task: str = ""

    def __init__(self, render_mode: str | None = None, gamma: float = DEFAULT_GAMMA,
                 max_episode_steps: int = MAX_EPISODE_STEPS, drive: DriveParams | None = None):
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode {render_mode!r} not supported; use 'rgb_array', 'human' or None")
        if not 0.0 <= gamma < 1.0:
            raise ValueError(f"gamma must lie in [0, 1), got {gamma}")
        self.render_mode = render_mode
        self.gamma = gamma
        self.success_reward = 2.0 / (1.0 - gamma)
        self.max_episode_steps = max_episode_steps
        self.drive = drive or DriveParams(wheel_radius=M.WHEEL_RADIUS, track=M.TRACK,
                                          dt=M.PHYSICS_DT, u_max=M.MOTOR_TORQUE_MAX)
        self.model = mujoco.MjModel.from_xml_string(M.build_mjcf(self.task))
        self.data = mujoco.MjData(self.model)
        self.action_space = gym.spaces.Box(-A_MAX, A_MAX, dtype=np.float32)
        self.observation_space = gym.spaces.Box(0, 255, (M.CAMERA_HEIGHT, M.CAMERA_WIDTH, 3), dtype=np.uint8)

        m = self.model
        self._qadr_root = m.jnt_qposadr[m.joint("root").id]
        self._dadr_root = m.jnt_dofadr[m.joint("root").id]
        self._dadr_l = int(m.jnt_dofadr[m.joint("wheel_left").id])
        self._dadr_r = int(m.jnt_dofadr[m.joint("wheel_right").id])
        self._chassis = m.geom("chassis").id
        self._robot_body = m.body("robot").id
        self._geom_kind = {m.geom(n).id: "wall" for n in ("wall_xmin", "wall_xmax", "wall_ymin", "wall_ymax")}
        self._floor_contacts = 4  # two wheels, two casters
        self._camera = m.camera("front").id
        self._renderer = make_renderer(m, M.CAMERA_HEIGHT, M.CAMERA_WIDTH)
        self._map_renderer: mujoco.Renderer | None = None
        self._human = None  # the pygame window of render_mode="human", opened on first draw
        self._drive_state = DriveState()
        self._t = 0
        self._last_contact = ""

    # ---- scene placement and judgement, per task ------------------------------------------
    def _place(self, rng: np.random.Generator) -> None:
        raise NotImplementedError

    def _judge(self, contact: str) -> tuple[bool, str]:
        """(success, failure reason) after a step that ended with `contact` ("" if none)."""
        raise NotImplementedError

    def _task_info(self) -> dict[str, Any]:
        raise NotImplementedError

    # ---- gymnasium API --------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        mujoco.mj_resetData(self.model, self.data)
        start = self._start
        rng = self.np_random
        y0 = start[1] + rng.uniform(-M.START_Y_JITTER, M.START_Y_JITTER)
        yaw0 = rng.uniform(-M.START_YAW_JITTER, M.START_YAW_JITTER)
        q = self._qadr_root
        self.data.qpos[q:q + 3] = (start[0], y0, M.WHEEL_RADIUS + 0.001)
        self.data.qpos[q + 3:q + 7] = (math.cos(yaw0 / 2), 0.0, 0.0, math.sin(yaw0 / 2))
        self._place(rng)
        mujoco.mj_forward(self.model, self.data)
        self._drive_state = DriveState()
        self._t = 0
        self._last_contact = ""
        obs = self._observe()
        if self.render_mode == "human":
            self._human_show(obs)
        return obs, self._info(False, "")

    def step(self, action):
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(2), -A_MAX, A_MAX)
        contact = self._simulate(float(a[0]), float(a[1]))
        self._t += 1
        success, failure = self._judge(contact)
        terminated = success or bool(failure)
        truncated = (not terminated) and self._t >= self.max_episode_steps
        reward = self.success_reward if success else 1.0
        obs = self._observe()
        if self.render_mode == "human":
            self._human_show(obs)
        return obs, reward, terminated, truncated, self._info(success, failure)

    def render(self):
        """`rgb_array`: `view()`, the camera frame enlarged beside the top-down map (640x320,
        large enough to watch or record; the observation stays the 40x30 frame); `human`: the
        same image in a pygame window (returns None)."""
        if self.render_mode == "rgb_array":
            return self.view()
        if self.render_mode == "human":
            self._human_show(None)
        return None

    def view(self, camera: np.ndarray | None = None) -> np.ndarray:
        """RGB uint8 (VIEW_SIZE[1], VIEW_SIZE[0], 3): left, `camera` (default: the current camera
        frame) enlarged 8x by nearest neighbour, so each of the agent's pixels stays visible;
        right, `top_down_map`. The teleop window and both render modes show this image."""
        w, h = VIEW_SIZE
        half = w // 2
        cam = np.asarray(self._observe() if camera is None else camera, np.uint8)[..., :3]
        k = max(1, min(half // cam.shape[1], h // cam.shape[0]))
        big = cam.repeat(k, axis=0).repeat(k, axis=1)[:h, :half]
        out = np.full((h, w, 3), 30, np.uint8)
        top = (h - big.shape[0]) // 2
        out[top:top + big.shape[0], :big.shape[1]] = big
        room = np.asarray(self.top_down_map(half), np.uint8)[:h, :half, :3]
        out[:room.shape[0], half:half + room.shape[1]] = room
        return out

    def _human_show(self, camera) -> None:
        if self._human is None:
            from reil.envs.human_render import HumanWindow

            self._human = HumanWindow(f"reil {type(self).__name__}", self.metadata["render_fps"])
        self._human.show(self.view(camera))

    def close(self):
        for r in (self._renderer, self._map_renderer):
            if r is not None:
                r.close()
        self._renderer = self._map_renderer = None
        if self._human is not None:
            self._human.close()
            self._human = None

    # ---- helpers --------------------------------------------------------------------------
    def _simulate(self, v: float, omega: float) -> str:
        """Run the 50 control ticks of one agent step; returns the kind of the first chassis
        contact ("" if none), stopping the step there."""
        m, d, p = self.model, self.data, self.drive
        s = self._drive_state
        qvel, ctrl = d.qvel, d.ctrl
        il, ir = self._dadr_l, self._dadr_r
        contact = ""
        for _ in range(M.SUBSTEPS):
            s, ul, ur = drive_step(p, s, v, omega, qvel[il], qvel[ir])
            ctrl[0] = ul
            ctrl[1] = ur
            mujoco.mj_step(m, d)
            # floor contacts are always 4; scanning only on a different count keeps the loop cheap
            if d.ncon != self._floor_contacts:
                contact = self._chassis_contact()
                if contact:
                    break
        else:
            contact = self._chassis_contact()
        self._drive_state = s
        return contact

    def _chassis_contact(self) -> str:
        d = self.data
        if d.ncon == 0:
            return ""
        g = d.contact.geom[:d.ncon]
        for g1, g2 in g:
            if g1 == self._chassis:
                return self._geom_kind.get(int(g2), "other")
            if g2 == self._chassis:
                return self._geom_kind.get(int(g1), "other")
        return ""

    def _observe(self) -> np.ndarray:
        self._renderer.update_scene(self.data, camera=self._camera)
        return self._renderer.render()

    def pose(self) -> tuple[float, float, float]:
        """Robot (x, y, yaw) in the room frame."""
        q = self._qadr_root
        x, y = float(self.data.qpos[q]), float(self.data.qpos[q + 1])
        w, qx, qy, qz = self.data.qpos[q + 3:q + 7]
        return x, y, math.atan2(2.0 * (w * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))

    def _left_room(self, x: float, y: float) -> bool:
        r = self._room
        z = float(self.data.qpos[self._qadr_root + 2])
        upright = float(self.data.xmat[self._robot_body][8]) > 0.5
        return (not (r.x_min <= x <= r.x_max and r.y_min <= y <= r.y_max)) or z > 0.1 or not upright

    def _info(self, success: bool, failure: str) -> dict[str, Any]:
        x, y, yaw = self.pose()
        dv = self.data.qvel[self._dadr_root:self._dadr_root + 6]
        r = self._room
        info = {
            "task": self.task, "t": self._t, "x": x, "y": y, "yaw": yaw,
            "v": float(dv[0] * math.cos(yaw) + dv[1] * math.sin(yaw)), "omega": float(dv[5]),
            "robot_radius": M.ROBOT_RADIUS,
            "room": np.array([r.x_min, r.x_max, r.y_min, r.y_max]),
            "success": bool(success), "failure": failure,
        }
        info.update(self._task_info())
        return info

    def top_down_map(self, width: int = 320) -> np.ndarray:
        """An overhead RGB image of the whole room (for a teleop window or figures), uint8
        (H, W, 3) with +x to the right and +y up. The white mark on the robot points forward."""
        if self._map_renderer is None:
            self._map_renderer = make_renderer(self.model, min(width, 320), min(width, 320))
        self._map_renderer.update_scene(self.data, camera="top")
        return self._map_renderer.render()


class NavObstacleAvoidanceEnv(NavEnv):
    """Drive past an obstacle placed at random each episode into the goal region; see the
    module docstring for the full contract."""

    task = "oa"
    _start = M.OA_START
    _room = M.OA_ROOM

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self._obstacle_mocap = self.model.body("obstacle").mocapid[0]
        self._geom_kind[self.model.geom("obstacle").id] = "obstacle"

    def _place(self, rng):
        ox = rng.uniform(*M.OA_OBSTACLE_X)
        oy = rng.uniform(*M.OA_OBSTACLE_Y)
        self.data.mocap_pos[self._obstacle_mocap, :2] = (ox, oy)

    def _judge(self, contact):
        x, y, _ = self.pose()
        if contact:
            return False, contact
        if self._left_room(x, y):
            return False, "left_room"
        return x >= M.OA_GOAL_X, ""

    def _task_info(self):
        return {
            "goal": np.array([M.OA_GOAL_X, 0.0]), "goal_x": M.OA_GOAL_X,
            "obstacle": self.data.mocap_pos[self._obstacle_mocap, :2].copy(),
            "obstacle_radius": M.OA_OBSTACLE_RADIUS,
        }


class NavTargetHittingEnv(NavEnv):
    """Drive into a red target placed at random each episode; see the module docstring."""

    task = "th"
    _start = M.TH_START
    _room = M.TH_ROOM

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self._target_mocap = self.model.body("target").mocapid[0]
        self._geom_kind[self.model.geom("target").id] = "target"

    def _place(self, rng):
        dist = rng.uniform(*M.TH_TARGET_DIST)
        bearing = rng.uniform(*M.TH_TARGET_BEARING)
        sx, sy = M.TH_START
        self.data.mocap_pos[self._target_mocap, :2] = (sx + dist * math.cos(bearing), sy + dist * math.sin(bearing))

    def _judge(self, contact):
        x, y, _ = self.pose()
        if contact == "target":
            return True, ""
        if contact:
            return False, "wall"
        if self._left_room(x, y):
            return False, "left_room"
        return False, ""

    def _task_info(self):
        target = self.data.mocap_pos[self._target_mocap, :2].copy()
        return {"goal": target.copy(), "target": target, "target_radius": M.TH_TARGET_RADIUS}
