"""A ROS 2 robot behind the navigation session: camera in, `/cmd_vel` out, `/joy` take-over,
a success signal and a reset, with the robot stopped whenever reil stops driving it.

Three layers, so that everything but the middleware runs (and is tested) without ROS:

- pure functions and classes: `image_to_rgb` (a `sensor_msgs/Image`'s `rgb8`, `bgr8`, `mono8`,
  `rgba8`, `bgra8` bytes, rows padded to `step`, as RGB), `to_observation` (cropped to the
  camera's aspect and area-averaged to the navigation env's 40x30 frame), `CmdVelWatchdog`
  (publishes zero velocity once no command came within two control periods; its clock is
  injected);
- `RobotNode`: the robot as the session sees it (`ObservationSource`, `CommandSink`, reward,
  termination, `info`, `reset_fn` and the person's `JoyTeleop`), over a `Transport`;
- transports: `Ros2Transport` (rclpy; imported only in here, when it connects) and
  `reil.robots.fake.FakeTransport` (in-process: the simulated robot behind the same messages).

Signals, all optional besides the camera:
- success / failure: `std_msgs/Bool` on `success_topic` (true: the task succeeded, false: it
  failed), or the joystick's success / failure buttons; the step that receives it ends the
  episode (`terminated`, `info["success"]`, the paper's success reward);
- reset: a `std_srvs/Trigger` service (`reset_service`: something that puts the robot back,
  called between episodes), else a person: drive the robot back holding the take-over button,
  then press the task-done button (A) or publish `std_msgs/Empty` on `ready_topic`.

Lifecycle: `connect()` (subscriptions, publisher, the watchdog's timer, a spinning thread),
`disconnect()` (zero velocity, then everything destroyed); `with RobotNode(...)` does both, and
stops the robot on Ctrl-C or any exception. A safety stop outside this process (the base's own
`cmd_vel` timeout, a hardware e-stop) is still needed: nothing here runs after a `kill -9`.
"""
from __future__ import annotations

import functools
import math
import sys
import threading
import time
from dataclasses import dataclass, field, fields, replace
from typing import Callable, Protocol

import gymnasium as gym
import numpy as np

from reil.errors import UserError
from reil.protocols.nav_settings import OBS_SHAPE
from reil.robots.base import JoyTeleop, RobotEnv
from reil.supervisors.human import NAV_CONTROLS, GamepadMapping
from reil.teleop.window import TeleopQuit

ROS_INSTALL = ("rclpy (ROS 2) is not importable: it does not come from PyPI; install ROS 2 Jazzy or Humble from "
               "its apt packages (apt install ros-jazzy-ros-base), `source /opt/ros/jazzy/setup.bash`, and run reil "
               "from a venv made with --system-site-packages by the Python ROS was built for (docs/robots.md)")


class RobotError(UserError):
    """The robot does not deliver what the session needs (no camera images, a failed reset)."""


class RobotQuit(TeleopQuit):
    """The person pressed the joystick's quit button (Back)."""


# ---------------------------------------------------------------------- camera images
ENCODINGS = {"rgb8": (3, (0, 1, 2)), "bgr8": (3, (2, 1, 0)), "rgba8": (4, (0, 1, 2)), "bgra8": (4, (2, 1, 0)),
             "mono8": (1, (0, 0, 0))}
"""8-bit encodings of `sensor_msgs/image_encodings`: channels per pixel, and which give R, G, B."""


def image_to_rgb(encoding: str, height: int, width: int, step: int, data) -> np.ndarray:
    """A `sensor_msgs/Image`'s pixels as RGB uint8 (height, width, 3). Each row holds `step`
    bytes, of which the first `width * channels` are pixels (drivers pad rows for alignment)."""
    if encoding not in ENCODINGS:
        raise RobotError(f"camera encoding {encoding!r} is not supported; use one of {', '.join(ENCODINGS)} "
                         "(e.g. republish through image_proc's debayer / a format converter)")
    channels, rgb = ENCODINGS[encoding]
    row = width * channels
    try:
        buf = np.frombuffer(data, np.uint8)
    except TypeError:  # a plain sequence of ints
        buf = np.asarray(data, np.uint8).reshape(-1)
    if height <= 0 or width <= 0 or step < row or buf.size < step * (height - 1) + row:
        raise RobotError(f"camera image {width}x{height} {encoding} with step {step} needs at least "
                         f"{step * (height - 1) + row} bytes, got {buf.size}")
    if buf.size < step * height:  # the last row's padding may be left out
        buf = np.concatenate([buf, np.zeros(step * height - buf.size, np.uint8)])
    rows = buf[:step * height].reshape(height, step)[:, :row].reshape(height, width, channels)
    return np.ascontiguousarray(rows[:, :, list(rgb)])


@functools.lru_cache(maxsize=16)
def _area_weights(n_in: int, n_out: int) -> np.ndarray:
    """(n_out, n_in): each output pixel the mean of the input pixels it covers (fractions at its edges)."""
    edges = np.arange(n_out + 1) * (n_in / n_out)
    j = np.arange(n_in)
    overlap = np.minimum(j + 1, edges[1:, None]) - np.maximum(j, edges[:-1, None])
    return (np.clip(overlap, 0.0, None) / (n_in / n_out)).astype(np.float32)


def to_observation(rgb: np.ndarray, shape: tuple[int, int, int] = OBS_SHAPE) -> np.ndarray:
    """An RGB frame as the navigation env's observation (uint8, `shape`, 30x40x3): the largest
    centred crop of the env camera's aspect (4:3), averaged over the area each output pixel
    covers (what a small sensor integrates; no aliasing of fine texture)."""
    h_out, w_out = shape[:2]
    h, w = rgb.shape[:2]
    if h * w_out > w * h_out:  # too tall: crop rows
        ch, cw = max(1, round(w * h_out / w_out)), w
    else:
        ch, cw = h, max(1, round(h * w_out / h_out))
    top, left = (h - ch) // 2, (w - cw) // 2
    crop = rgb[top:top + ch, left:left + cw].astype(np.float32)
    if ch % h_out == 0 and cw % w_out == 0:  # whole blocks (640x480 -> 40x30): their means, the same numbers
        out = crop.reshape(h_out, ch // h_out, w_out, cw // w_out, -1).mean(axis=(1, 3))
        return np.clip(np.rint(out), 0, 255).astype(np.uint8)
    rows = (_area_weights(ch, h_out) @ crop.reshape(ch, -1)).reshape(h_out, cw, -1)  # (h_out, cw, C)
    out = np.swapaxes(np.swapaxes(rows, 1, 2) @ _area_weights(cw, w_out).T, 1, 2)  # (h_out, w_out, C)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def image_msg_to_observation(msg, shape: tuple[int, int, int] = OBS_SHAPE) -> np.ndarray:
    """A `sensor_msgs/Image` (anything with its fields) as the agent's observation."""
    return to_observation(image_to_rgb(msg.encoding, int(msg.height), int(msg.width), int(msg.step), msg.data), shape)


# ---------------------------------------------------------------------- the velocity watchdog
class CmdVelWatchdog:
    """The one publisher of velocity commands. `command(v, omega)` publishes at once; `tick()`,
    called often (a timer), publishes zero velocity once when no command came within `timeout`
    seconds of `clock` (two control periods: one missed tick is tolerated, a stalled learner or
    a hung process is not). `stop()` publishes zero now. With `keepalive` a fresh command is
    also re-published on every tick, for bases that stop when `cmd_vel` pauses. Thread-safe: the
    timer and the control loop may run on different threads."""

    def __init__(self, publish: Callable[[float, float], None], clock: Callable[[], float], timeout: float, *,
                 keepalive: bool = False):
        if not timeout > 0:
            raise ValueError(f"watchdog timeout must be > 0 s, got {timeout}")
        self.publish, self.clock, self.timeout, self.keepalive = publish, clock, float(timeout), keepalive
        self._lock = threading.Lock()
        self._last = (0.0, 0.0)
        self._t = -math.inf
        self.stopped = True
        self.timeouts = 0
        """How often the watchdog had to stop the robot."""

    def command(self, v: float, omega: float) -> None:
        with self._lock:
            self._last, self._t, self.stopped = (float(v), float(omega)), self.clock(), False
            self.publish(*self._last)

    def stop(self) -> None:
        with self._lock:
            self._last, self.stopped = (0.0, 0.0), True
            self.publish(0.0, 0.0)

    def tick(self) -> tuple[float, float] | None:
        """What it published now, if anything."""
        with self._lock:
            if self.stopped:
                return None
            if self.clock() - self._t > self.timeout:
                self._last, self.stopped = (0.0, 0.0), True
                self.timeouts += 1
                self.publish(0.0, 0.0)
                return self._last
            if self.keepalive:
                self.publish(*self._last)
                return self._last
            return None


# ---------------------------------------------------------------------- configuration
@dataclass(frozen=True)
class JoyButtons:
    """The robot's joystick buttons beyond `GamepadMapping`'s (take-over, task done = ready, quit)."""

    success_button: int = 3  # Y / triangle: the task succeeded
    failure_button: int = 1  # B / circle: the task failed


@dataclass(frozen=True)
class RobotConfig:
    """Topics, rates and timeouts of a robot (`reil robot ros2` options)."""

    image_topic: str = "/camera/image_raw"
    cmd_vel_topic: str = "/cmd_vel"
    joy_topic: str = "/joy"
    success_topic: str = "/reil/success"
    ready_topic: str = "/reil/ready"
    reset_service: str = ""
    """A `std_srvs/Trigger` service that puts the robot back between episodes ("": a person does)."""
    stamped: bool = False
    """Publish `geometry_msgs/TwistStamped` (ros2_control's diff_drive_controller on Jazzy) instead of `Twist`."""
    frame_id: str = "base_link"
    hz: float = 2.0
    """The control rate (the navigation env's: 2 Hz)."""
    watchdog_periods: float = 2.0
    keepalive: bool = False
    image_timeout: float = 2.0
    joy_timeout: float = 1.0
    reset_timeout: float = 60.0
    joy: GamepadMapping = field(default_factory=GamepadMapping)
    buttons: JoyButtons = field(default_factory=JoyButtons)

    def __post_init__(self):
        for name in ("hz", "watchdog_periods", "image_timeout", "joy_timeout", "reset_timeout"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")

    @property
    def tick_period(self) -> float:
        """How often the watchdog looks: ten times per control period."""
        return 0.1 / self.hz


def parse_joy_map(text: str | None, config: RobotConfig) -> RobotConfig:
    """`--joy-map takeover_button=4,axis_x=3,success_button=2`: any `GamepadMapping` or
    `JoyButtons` field, as integers (`deadzone` a number)."""
    if not text:
        return config
    joy, buttons = {}, {}
    joy_names = {f.name for f in fields(GamepadMapping)}
    button_names = {f.name for f in fields(JoyButtons)}
    for item in text.split(","):
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or key not in joy_names | button_names:
            raise ValueError(f"--joy-map: expected NAME=NUMBER with NAME one of "
                             f"{', '.join(sorted(joy_names | button_names))}, got {item!r}")
        try:
            v = float(value) if key == "deadzone" else int(value)
        except ValueError:
            raise ValueError(f"--joy-map {key}: expected {'a number' if key == 'deadzone' else 'an integer'}, "
                             f"got {value!r}") from None
        if key != "deadzone" and v < 0:
            raise ValueError(f"--joy-map {key}: button and axis numbers are >= 0, got {v}")
        (joy if key in joy_names else buttons)[key] = v
    return replace(config, joy=replace(config.joy, **joy), buttons=replace(config.buttons, **buttons))


# ---------------------------------------------------------------------- transports
class Transport(Protocol):
    """How a `RobotNode` talks to its robot. After `connect(node)` the transport delivers, from any
    thread, `node.on_image(msg)` (a `sensor_msgs/Image`), `node.on_joy(axes, buttons)`,
    `node.on_outcome(success)` and `node.on_ready()`, and calls `node.tick()` every
    `node.config.tick_period` seconds until `disconnect()`."""

    def connect(self, node: "RobotNode") -> None: ...

    def publish_velocity(self, v: float, omega: float) -> None: ...

    def request_reset(self, timeout: float) -> bool | None:
        """Call the reset service: its success; None where there is none."""
        ...

    def now(self) -> float: ...

    def sleep(self, seconds: float) -> None: ...

    def disconnect(self) -> None: ...


def _log(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


class RobotNode:
    """The robot as the navigation session sees it, over any `Transport`."""

    def __init__(self, transport: Transport, config: RobotConfig = RobotConfig(), *, task: str = "oa",
                 success_reward: float = 40.0, log: Callable[[str], None] = _log):
        self.transport, self.config, self.task = transport, config, task
        self.success_reward = float(success_reward)
        self.log = log
        self.joy = JoyTeleop(NAV_CONTROLS, config.joy, clock=transport.now, timeout=config.joy_timeout)
        self.watchdog = CmdVelWatchdog(transport.publish_velocity, transport.now, config.watchdog_periods / config.hz,
                                       keepalive=config.keepalive)
        self._lock = threading.Lock()
        self._image = None
        self._image_t = -math.inf
        self._last_read = None  # the message the previous read converted
        self._fresh_from = -math.inf  # images from before this time (the last reset) are stale
        self._outcome: str | None = None  # "success" | "failure", until the next reset
        self._ready = False
        self._buttons: tuple[int, ...] = ()
        self.connected = False

    # ----------------------------------------------------------------- lifecycle
    def connect(self) -> "RobotNode":
        self.transport.connect(self)
        self.connected = True
        return self

    def disconnect(self) -> None:
        """Zero velocity first, then the transport goes (also after a failed `connect`)."""
        try:
            if self.connected:
                self.watchdog.stop()
        finally:
            self.connected = False
            self.transport.disconnect()

    def __enter__(self) -> "RobotNode":
        return self.connect()

    def __exit__(self, *exc) -> None:
        self.disconnect()

    # ----------------------------------------------------------------- transport callbacks (any thread)
    def on_image(self, msg) -> None:
        with self._lock:
            self._image, self._image_t = msg, self.transport.now()

    def on_joy(self, axes, buttons) -> None:
        buttons = tuple(int(b) for b in buttons)
        b = self.config.buttons
        pressed = lambda i, seq: i < len(seq) and bool(seq[i])  # noqa: E731
        with self._lock:
            self.joy.on_joy(axes, buttons)
            for i, success in ((b.success_button, True), (b.failure_button, False)):
                if pressed(i, buttons) and not pressed(i, self._buttons):
                    self._set_outcome(success)
            self._buttons = buttons

    def on_outcome(self, success: bool) -> None:
        with self._lock:
            self._set_outcome(bool(success))

    def _set_outcome(self, success: bool) -> None:
        if self._outcome is None:  # the first signal of an episode decides it
            self._outcome = "success" if success else "failure"

    def on_ready(self) -> None:
        with self._lock:
            self._ready = True

    def tick(self) -> None:
        self.watchdog.tick()

    # ----------------------------------------------------------------- ObservationSource / CommandSink
    def read(self) -> np.ndarray:
        """The newest camera image, as the observation: one that the previous read did not
        return and that came after the last reset; waits up to `image_timeout` for one."""
        deadline = self.transport.now() + self.config.image_timeout
        while True:
            with self._lock:
                msg, t = self._image, self._image_t
            if msg is not None and msg is not self._last_read and t >= self._fresh_from:
                break
            if self.transport.now() >= deadline:
                self.stop()
                raise RobotError(f"no camera image on {self.config.image_topic} for {self.config.image_timeout:g} s "
                                 "(is the camera driver running, on this topic?)")
            self.transport.sleep(0.005)
        self._last_read = msg
        return image_msg_to_observation(msg)

    def send(self, action) -> None:
        self._check_quit()
        a = np.asarray(action, np.float64).reshape(-1)
        self.watchdog.command(float(a[0]), float(a[1]))

    def stop(self) -> None:
        self.watchdog.stop()

    def _check_quit(self) -> None:
        if self.joy.quit_requested:
            self.joy.quit_requested = False
            self.stop()
            raise RobotQuit()

    # ----------------------------------------------------------------- the task
    def info(self) -> dict:
        with self._lock:
            outcome = self._outcome
        return {"task": self.task, "success": outcome == "success", "failure": "signalled" if outcome == "failure" else ""}

    def terminated(self, obs, info: dict) -> bool:
        return bool(info["success"] or info["failure"])

    def reward(self, obs, info: dict) -> float:
        """The paper's universal navigation reward: 1 a step, `success_reward` on success."""
        return self.success_reward if info["success"] else 1.0

    def reset(self) -> None:
        """Between episodes: the reset service, else the person drives the robot back (holding
        the take-over button) and presses the task-done button or publishes `ready_topic`."""
        self.stop()
        with self._lock:
            self._ready = False
        self.joy.take_task_done()  # a press before this point belongs to the last episode
        done = self.transport.request_reset(self.config.reset_timeout)
        if done is None:
            self.log(f"put the robot at its start (hold the take-over button to drive it), then press the task-done "
                     f"button or publish {self.config.ready_topic}")
            while True:
                self._check_quit()
                with self._lock:
                    ready = self._ready
                if ready or self.joy.take_task_done():
                    break
                if self.joy.takeover:
                    v, w = self.joy.action()
                    self.watchdog.command(float(v), float(w))
                elif not self.watchdog.stopped:
                    self.stop()
                self.transport.sleep(0.02)
            self.stop()
        elif not done:
            raise RobotError(f"the reset service {self.config.reset_service} reported failure")
        with self._lock:
            self._outcome, self._ready = None, False
            self._fresh_from = self.transport.now()  # the episode starts on an image from after the reset

    # ----------------------------------------------------------------- the env
    def observation_space(self) -> gym.spaces.Box:
        return gym.spaces.Box(0, 255, OBS_SHAPE, np.uint8)

    def action_space(self) -> gym.spaces.Box:
        from reil.supervisors.human import NAV_OMEGA_MAX, NAV_V_MAX

        high = np.array([NAV_V_MAX, NAV_OMEGA_MAX], np.float32)
        return gym.spaces.Box(-high, high, dtype=np.float32)

    def env(self, max_steps: int | None = None) -> RobotEnv:
        """The robot as a Gymnasium env at the control rate, on the transport's clock."""
        return RobotEnv(self, self, self.observation_space(), self.action_space(), hz=self.config.hz,
                        max_steps=max_steps, reward_fn=self.reward, terminated_fn=self.terminated,
                        reset_fn=self.reset, info_fn=self.info, clock=self.transport.now,
                        sleep=self.transport.sleep)


# ---------------------------------------------------------------------- ROS 2
def import_rclpy():
    """rclpy, or a `UserError` saying how to install ROS 2 (or which message package is missing)."""
    try:
        import rclpy
    except ImportError:
        raise UserError(ROS_INSTALL) from None
    import importlib

    for module in ("sensor_msgs.msg", "geometry_msgs.msg", "std_msgs.msg", "std_srvs.srv"):
        try:
            importlib.import_module(module)
        except ImportError:
            package = module.split(".")[0].replace("_", "-")
            raise UserError(f"rclpy is here but not the ROS 2 message package {module.split('.')[0]}: "
                            f"apt install ros-$ROS_DISTRO-{package}, then source its setup.bash") from None
    return rclpy


class Ros2Transport:
    """The robot over ROS 2 (rclpy): its own context (so reil's Ctrl-C handling, not rclpy's,
    decides when the robot is stopped), a node with the subscriptions, the `cmd_vel` publisher,
    the reset client and the watchdog's timer, spun by one executor thread."""

    def __init__(self, config: RobotConfig, node_name: str = "reil_robot"):
        self.rclpy = import_rclpy()
        self.config, self.node_name = config, node_name
        self.node = None
        self._context = self._executor = self._thread = self._pub = self._reset = None
        self._running = False

    def connect(self, robot: RobotNode) -> None:
        rclpy = self.rclpy
        from geometry_msgs.msg import Twist, TwistStamped
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
        from rclpy.signals import SignalHandlerOptions
        from sensor_msgs.msg import Image, Joy
        from std_msgs.msg import Bool, Empty

        c = self.config
        self._Twist, self._TwistStamped = Twist, TwistStamped
        self._context = Context()
        rclpy.init(context=self._context, signal_handler_options=SignalHandlerOptions.NO)
        node = self.node = Node(self.node_name, context=self._context)
        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
        self._pub = node.create_publisher(TwistStamped if c.stamped else Twist, c.cmd_vel_topic, reliable)
        # best effort accepts both best-effort and reliable camera publishers; only the newest frame matters
        node.create_subscription(Image, c.image_topic, robot.on_image, qos_profile_sensor_data)
        node.create_subscription(Joy, c.joy_topic, lambda m: robot.on_joy(m.axes, m.buttons), reliable)
        node.create_subscription(Bool, c.success_topic, lambda m: robot.on_outcome(bool(m.data)), reliable)
        node.create_subscription(Empty, c.ready_topic, lambda m: robot.on_ready(), reliable)
        if c.reset_service:
            from std_srvs.srv import Trigger

            self._Trigger = Trigger
            self._reset = node.create_client(Trigger, c.reset_service)
        node.create_timer(c.tick_period, robot.tick)
        self._executor = SingleThreadedExecutor(context=self._context)
        self._executor.add_node(node)
        self._running = True
        self._thread = threading.Thread(target=self._spin, name="reil-ros2-spin", daemon=True)
        self._thread.start()
        node.get_logger().info(f"reil: camera {c.image_topic}, commands {c.cmd_vel_topic}, joystick {c.joy_topic}")

    def _spin(self) -> None:
        while self._running and self._context.ok():
            self._executor.spin_once(timeout_sec=0.05)

    def publish_velocity(self, v: float, omega: float) -> None:
        if self._pub is None:
            return
        twist = self._Twist()
        twist.linear.x, twist.angular.z = float(v), float(omega)
        if self.config.stamped:
            msg = self._TwistStamped()
            msg.header.stamp = self.node.get_clock().now().to_msg()
            msg.header.frame_id = self.config.frame_id
            msg.twist = twist
            twist = msg
        self._pub.publish(twist)

    def request_reset(self, timeout: float) -> bool | None:
        if self._reset is None:
            return None
        if not self._reset.wait_for_service(timeout_sec=timeout):
            raise RobotError(f"the reset service {self.config.reset_service} is not available")
        future = self._reset.call_async(self._Trigger.Request())
        deadline = time.monotonic() + timeout
        while not future.done():  # the executor thread completes it
            if time.monotonic() > deadline:
                raise RobotError(f"the reset service {self.config.reset_service} did not answer within {timeout:g} s")
            time.sleep(0.01)
        response = future.result()
        if not response.success and response.message:
            _log(f"reset service: {response.message}")
        return bool(response.success)

    def now(self) -> float:
        return time.monotonic()

    def sleep(self, seconds: float) -> None:
        time.sleep(seconds)

    def disconnect(self) -> None:
        if self._pub is not None:
            time.sleep(0.2)  # let the last (zero) command leave before the publisher goes
        self._running = False
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        try:
            if self._executor is not None:
                self._executor.shutdown()
            if self.node is not None:
                self.node.destroy_node()
        finally:
            if self._context is not None:
                self.rclpy.try_shutdown(context=self._context)
            self.node = self._pub = self._reset = self._executor = self._thread = None
