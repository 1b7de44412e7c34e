"""The ROS 2 robot without ROS: camera conversion, the cmd_vel watchdog, the joystick, the success
and reset signals and the node's lifecycle run on `reil.robots.fake.FakeTransport` (in-process, a
virtual clock), and `reil robot ros2 --fake` runs the navigation session on the simulated robot
through the same node."""
from __future__ import annotations

import importlib.util
import json
import math

import numpy as np
import pytest

from reil.interaction.loop import ZeroAgent, run_episode
from reil.robots import robot_supervisor
from reil.robots.fake import FakeTransport, encode_image
from reil.robots.ros2 import (
    CmdVelWatchdog, RobotConfig, RobotError, RobotNode, RobotQuit, image_msg_to_observation, image_to_rgb,
    parse_joy_map, to_observation,
)

HAS_RCLPY = importlib.util.find_spec("rclpy") is not None


def _frame(h=30, w=40, seed=0):
    return np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)


# ---------------------------------------------------------------------- camera
@pytest.mark.parametrize("encoding", ["rgb8", "bgr8", "mono8"])
def test_padded_rows_of_each_encoding_give_the_rgb_pixels(encoding):
    rgb = _frame(5, 7)
    msg = encode_image(rgb, encoding, pad=5)  # 5 bytes of padding after each row
    assert msg.step == 7 * (1 if encoding == "mono8" else 3) + 5
    out = image_to_rgb(msg.encoding, msg.height, msg.width, msg.step, msg.data)
    want = rgb if encoding != "mono8" else np.repeat(np.rint(rgb.mean(axis=2, keepdims=True)), 3, axis=2)
    np.testing.assert_array_equal(out, want.astype(np.uint8))
    # a driver may leave out the last row's padding
    short = image_to_rgb(msg.encoding, msg.height, msg.width, msg.step, msg.data[:-5])
    np.testing.assert_array_equal(short, out)


def test_a_bgr8_frame_is_not_read_with_its_channels_swapped():
    red = np.zeros((2, 2, 3), np.uint8)
    red[..., 0] = 255
    msg = encode_image(red, "bgr8")
    assert msg.data[:3] == bytes([0, 0, 255])  # blue, green, red on the wire
    np.testing.assert_array_equal(image_to_rgb("bgr8", 2, 2, msg.step, msg.data)[0, 0], [255, 0, 0])


def test_an_unknown_encoding_or_a_short_buffer_is_one_clear_error():
    with pytest.raises(RobotError, match="encoding 'yuv422' is not supported"):
        image_to_rgb("yuv422", 2, 2, 4, bytes(8))
    with pytest.raises(RobotError, match="needs at least"):
        image_to_rgb("rgb8", 4, 4, 12, bytes(20))
    with pytest.raises(RobotError, match="needs at least"):
        image_to_rgb("rgb8", 4, 4, 8, bytes(64))  # a step shorter than a row of pixels


def test_the_camera_frame_becomes_the_nav_observation_by_area_means():
    big = np.random.default_rng(1).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    obs = to_observation(big)
    assert obs.shape == (30, 40, 3) and obs.dtype == np.uint8
    means = big.reshape(30, 16, 40, 16, 3).astype(np.float64).mean(axis=(1, 3))
    np.testing.assert_array_equal(obs, np.rint(means).astype(np.uint8))
    # another size goes through the fractional-area weights: the same means where the blocks are whole
    odd = to_observation(np.repeat(np.repeat(big[::16, ::16], 5, axis=0), 5, axis=1)[:, :, :])  # 150x200
    np.testing.assert_array_equal(odd, big[::16, ::16])
    # a 16:9 frame is cropped to the camera's 4:3 around its centre
    wide = np.zeros((360, 640, 3), np.uint8)
    wide[:, 80:560] = (10, 200, 30)
    assert (to_observation(wide) == (10, 200, 30)).all()


def test_the_fake_cameras_frames_round_trip_to_the_simulated_observation():
    frame = _frame()
    for encoding in ("rgb8", "bgr8"):
        np.testing.assert_array_equal(image_msg_to_observation(encode_image(frame, encoding, scale=4, pad=8)), frame)


# ---------------------------------------------------------------------- the watchdog
class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def test_the_watchdog_publishes_zero_once_no_command_came_within_two_periods():
    clock, sent = Clock(), []
    dog = CmdVelWatchdog(lambda v, w: sent.append((v, w)), clock, timeout=2 * 0.5)
    dog.command(0.1, 0.2)
    for clock.t in (0.25, 0.5, 0.75, 1.0):  # within two periods: nothing more
        assert dog.tick() is None
    clock.t = 1.05
    assert dog.tick() == (0.0, 0.0)
    clock.t = 3.0
    assert dog.tick() is None  # once: the topic stays free for another publisher
    assert sent == [(0.1, 0.2), (0.0, 0.0)] and dog.timeouts == 1
    dog.command(-0.05, 0.0)
    clock.t = 3.9
    assert dog.tick() is None
    dog.stop()
    assert sent[-2:] == [(-0.05, 0.0), (0.0, 0.0)] and dog.stopped


def test_a_keepalive_watchdog_repeats_a_fresh_command_then_stops():
    clock, sent = Clock(), []
    dog = CmdVelWatchdog(lambda v, w: sent.append((v, w)), clock, timeout=1.0, keepalive=True)
    dog.command(0.1, 0.0)
    clock.t = 0.5
    assert dog.tick() == (0.1, 0.0)
    clock.t = 1.5
    assert dog.tick() == (0.0, 0.0)
    assert sent == [(0.1, 0.0), (0.1, 0.0), (0.0, 0.0)]


def test_a_node_that_gets_no_action_stops_the_robot_on_the_transports_timer():
    tr = FakeTransport()
    node = RobotNode(tr, RobotConfig(hz=2.0)).connect()
    node.send([0.1, 0.3])
    tr.sleep(0.99)  # ticks every 0.05 s
    assert tr.published == [(0.0, 0.1, 0.3)]
    tr.sleep(0.1)
    assert tr.published[-1][1:] == (0.0, 0.0) and 1.0 < tr.published[-1][0] <= 1.05


# ---------------------------------------------------------------------- joystick, signals, lifecycle
def test_joy_map_sets_the_buttons_and_refuses_unknown_names():
    c = parse_joy_map("takeover_button=4,axis_y=3,success_button=2,deadzone=0.2", RobotConfig())
    assert (c.joy.takeover_button, c.joy.axis_y, c.buttons.success_button, c.joy.deadzone) == (4, 3, 2, 0.2)
    assert c.joy.axis_x == 0 and c.buttons.failure_button == 1
    with pytest.raises(ValueError, match="expected NAME=NUMBER"):
        parse_joy_map("turbo=1", RobotConfig())
    with pytest.raises(ValueError, match="an integer"):
        parse_joy_map("axis_x=1.5", RobotConfig())


def test_the_joystick_takes_over_with_ros_axes_and_a_silent_one_reads_released():
    tr = FakeTransport()
    node = RobotNode(tr, parse_joy_map("takeover_button=4", RobotConfig(joy_timeout=1.0))).connect()
    held = [0] * 8
    held[4] = 1
    node.on_joy([0.5, 1.0], held)  # ROS Joy: stick half left, fully up
    assert node.joy.takeover
    np.testing.assert_allclose(node.joy.action(), [0.1, 0.2])  # forward at full speed, turning left
    tr.sleep(1.2)  # no /joy message for longer than the timeout
    assert not node.joy.takeover and not node.joy.action().any()


class Stage:
    """A scripted robot for `FakeTransport`: a camera image every 0.1 s, and joystick / outcome
    messages at given times. `reset` returns None (no reset service: a person repositions)."""

    def __init__(self, events):
        self.events = sorted(events, key=lambda e: e[0])
        self.transport, self.frames, self.commands = None, 0, []
        self._next_frame = 0.0

    def attach(self, transport):
        self.transport = transport

    def command(self, v, w):
        self.commands.append((self.transport.t, v, w))

    def reset(self):
        return None

    def advance_to(self, t):
        while self._next_frame <= t + 1e-9:
            self.frames += 1
            self.transport.image(encode_image(np.full((30, 40, 3), self.frames % 256, np.uint8)))
            self._next_frame += 0.1
        while self.events and self.events[0][0] <= t + 1e-9:
            _, kind, *payload = self.events.pop(0)
            getattr(self.transport, kind)(*payload)

    def close(self):
        pass


def _buttons(*pressed):
    b = [0] * 8
    for i in pressed:
        b[i] = 1
    return b


def test_a_person_resets_then_takes_over_and_the_success_signal_ends_the_episode():
    events = [(0.3, "joy", [0.0, 0.0], _buttons(0)),  # A: the robot is back at its start
              (0.35, "joy", [0.0, 0.0], _buttons()),
              (1.45, "joy", [0.0, 1.0], _buttons(5)),  # RB held, stick up: drive forward
              (2.45, "joy", [0.0, 0.0], _buttons()),
              (3.2, "outcome", True)]
    tr = FakeTransport(Stage(events))
    logged = []
    node = RobotNode(tr, RobotConfig(hz=2.0), success_reward=40.0, log=logged.append)
    with node:
        ep = run_episode(node.env(max_steps=20), ZeroAgent(2), robot_supervisor([node.joy]), keep_info=True)
    assert "press the task-done button" in logged[0]
    first = min(t for t, _, _ in tr.published if t > 0)  # the first step's command
    assert 0.3 <= first <= 0.35  # the reset waited for the A press (polled every 0.02 s)
    # ticks at first + 0.5 k: the take-over held from 1.45 to 2.45 decides the steps at ~1.8 and ~2.3
    assert ep.f_demo.tolist() == [0, 0, 0, 1, 1, 0]
    np.testing.assert_allclose([s.action for s in ep.steps][3:5], [[0.1, 0.0], [0.1, 0.0]])
    last = ep.steps[-1]
    assert last.terminated and last.info["success"] and last.r_task == 40.0
    assert all(s.r_task == 1.0 and not s.info["success"] for s in ep.steps[:-1])
    assert [s.info["t"] for s in ep.steps] == list(range(1, 7))
    assert tr.published[-1][1:] == (0.0, 0.0)  # stopped at the episode's end and at disconnect
    assert tr.disconnects == 1 and node.watchdog.timeouts == 0


def test_the_joysticks_failure_button_ends_the_episode_as_a_failure():
    events = [(0.0, "ready"), (1.2, "joy", [0.0, 0.0], _buttons(1))]
    tr = FakeTransport(Stage(events))
    with RobotNode(tr, RobotConfig(), log=lambda s: None) as node:
        ep = run_episode(node.env(max_steps=20), ZeroAgent(2), robot_supervisor([node.joy]), keep_info=True)
    assert len(ep) == 3 and ep.steps[-1].terminated
    assert ep.steps[-1].info["failure"] == "signalled" and not ep.steps[-1].info["success"]


def test_the_quit_button_and_an_exception_stop_the_robot():
    events = [(0.0, "ready"), (1.2, "joy", [0.0, 0.0], _buttons(6))]  # Back: quit
    tr = FakeTransport(Stage(events))
    node = RobotNode(tr, RobotConfig(), log=lambda s: None)
    with pytest.raises(RobotQuit):
        with node:
            run_episode(node.env(), ZeroAgent(2), robot_supervisor([node.joy]))
    assert tr.published[-1][1:] == (0.0, 0.0) and tr.disconnects == 1

    tr = FakeTransport(Stage([(0.0, "ready")]))
    with pytest.raises(ZeroDivisionError):
        with RobotNode(tr, RobotConfig(), log=lambda s: None) as node:
            env = node.env()
            env.reset()
            env.step(np.array([0.1, 0.4], np.float32))
            1 / 0
    np.testing.assert_allclose(tr.published[-2][1:], (0.1, 0.4), rtol=1e-6)  # float32 actions
    assert tr.published[-1][1:] == (0.0, 0.0)


def test_no_camera_image_is_a_one_line_error_and_the_robot_is_stopped():
    tr = FakeTransport()
    node = RobotNode(tr, RobotConfig(image_timeout=0.5)).connect()
    with pytest.raises(RobotError, match=r"no camera image on /camera/image_raw for 0.5 s"):
        node.read()
    assert tr.published[-1][1:] == (0.0, 0.0) and math.isclose(tr.t, 0.5, rel_tol=0.05)


# ---------------------------------------------------------------------- the command
@pytest.mark.skipif(HAS_RCLPY, reason="rclpy is installed here")
def test_reil_robot_ros2_without_rclpy_says_in_one_line_how_to_install_ros2(tmp_path, monkeypatch, capsys):
    from reil.cli.main import main

    monkeypatch.chdir(tmp_path)
    assert main(["robot", "ros2", "--task", "oa"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "ROS 2" in err and "setup.bash" in err and "--system-site-packages" in err
    assert list(tmp_path.iterdir()) == []  # nothing written


TINY = ["--latent", "8", "--tc-length", "4", "--tc-filters", "4", "--critic-hidden", "8", "--batch-size", "2",
        "--memory", "2"]


@pytest.mark.slow
def test_the_robot_session_runs_on_the_fake_transport_records_provenance_and_resumes(tmp_path, capsys):
    """`reil robot ros2 --fake`: NavSession (its between-episode training is test_teleop_nav's; 0
    epochs here keep the test short) on the node, the expert at the joystick, the simulated robot
    behind the messages."""
    import minari

    import reil
    from reil.cli.main import main
    from reil.data.rundir import RunDir
    from reil.protocols.nav import NavRun

    ds, run = tmp_path / "ds", tmp_path / "run"
    argv = ["robot", "ros2", "--fake", "--task", "oa", "--episodes", "2", "--max-steps", "8", "--dataset", str(ds),
            "--run-dir", str(run), "--set", "epochs_per_episode=0", "--author", "Ada", *TINY]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert out.count("episode ") >= 2 and "2 episodes" in out

    nav = NavRun(RunDir.open(run), resume=False)
    assert nav.run["nav"]["protocol"] == "teleop" and nav.counters["episodes"] == 2 and int(nav.memory.size) == 2
    rows = RunDir.open(run).read_metrics()
    assert len(rows) == 2 and all(r["row"]["takeovers"] is not None for r in rows)

    d = minari.MinariDataset(ds / "data")
    assert d.spec.dataset_id == "ds-v0" and d.total_episodes == 2
    (source,) = d.storage.metadata["reil"]["sources"]
    assert source["author"] == "Ada" and source["supervisor_kind"] == "python"
    assert source["supervisor_id"] == "reil.supervisors.nav.NavSupervisor" and source["algorithm"] == "reil"
    assert source["reil_version"] == reil.__version__ and "--fake" in source["description"]
    supervised = 0
    for e in d.iterate_episodes():
        assert e.observations.shape[1:] == (30, 40, 3) and bool(e.terminations[-1] or e.truncations[-1])
        supervised += int(e.infos["f_demo"][:-1].sum())
    assert supervised > 0  # the expert at the joystick took over
    # run again: the same learner resumes and the dataset is appended to
    assert argv[5:7] == ["--episodes", "2"]
    assert main([*argv[:6], "1", *argv[7:]]) == 0
    assert minari.MinariDataset(ds / "data").total_episodes == 3
    assert json.loads((run / "run.json").read_text())["nav"]["protocol"] == "teleop"
