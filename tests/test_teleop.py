"""The human in the loop: scripted keyboard / gamepad events drive the recorded f_demo, and the
window keeps drawing while the learner trains."""
from __future__ import annotations

import time

import gymnasium as gym
import numpy as np
import pygame
import pytest

import reil  # noqa: F401
from reil.data.dataset import DatasetWriter, load_transitions
from reil.supervisors.human import (CARTPOLE_CONTROLS, NAV_CONTROLS, GamepadTeleop, HumanSupervisor,
                                    KeyboardTeleop)
from reil.teleop.session import Session
from reil.teleop.window import DEFAULT_SIZE, SMALL_SIZE, PacedEnv, TeleopWindow, WatchedSupervisor, cartpole_scene

FAST = 40.0  # x real time: 2000 Hz, the test runs in a blink but still goes through the window


def key(kind, k):
    return pygame.event.Event(kind, key=k, mod=0, unicode="", scancode=0)


def joy(kind, **kw):
    return pygame.event.Event(kind, joy=0, instance_id=0, **kw)


def make_session(tmp_path, devices, script, max_steps):
    """A paced CartPole session whose `script[t]` events are posted once step t is final."""
    human = HumanSupervisor(devices)
    window = TeleopWindow(human, cartpole_scene, DEFAULT_SIZE)
    pygame.event.clear()
    inner = gym.make("reil/ContinuousCartPole-v0")
    ds = DatasetWriter.open(tmp_path / "ds", inner, "cartpole")
    env = PacedEnv(inner, window, 50.0, FAST)
    session = Session(env, human, dataset=ds, train_mode="none", max_steps=max_steps)

    def on_step(s):
        for e in script.get(len(steps), []):
            pygame.event.post(e)
        steps.append(s)

    steps: list = []
    return session, window, ds, on_step


def test_keyboard_takeover_steer_and_release_give_exactly_those_f_demo_steps(tmp_path):
    # events posted after step t are read while step t+1 waits for its tick, so they decide
    # step t+2: Space down after step 2 and up after step 6 -> steps 4..7 supervised, and the
    # left arrow held after step 3 and released after step 4 -> full force left on step 5 only
    script = {2: [key(pygame.KEYDOWN, pygame.K_SPACE)], 3: [key(pygame.KEYDOWN, pygame.K_LEFT)],
              4: [key(pygame.KEYUP, pygame.K_LEFT)], 6: [key(pygame.KEYUP, pygame.K_SPACE)]}
    session, window, ds, on_step = make_session(tmp_path, [KeyboardTeleop(CARTPOLE_CONTROLS)], script, 10)
    r = session.run_one(on_step)
    window.close()
    assert len(r.steps) == 10
    expected = np.zeros(10, np.int8)
    expected[4:8] = 1
    tr = load_transitions(tmp_path / "ds")
    np.testing.assert_array_equal(tr.f_demo, expected)
    np.testing.assert_array_equal(tr.action[:, 0], [0, 0, 0, 0, 0, -1, 0, 0, 0, 0])
    np.testing.assert_array_equal(tr.agent_action[:, 0], 0.0)  # proposed on every step, also supervised ones
    assert np.isnan(tr.label[expected == 0]).all()  # a person gives no label while only watching
    np.testing.assert_array_equal(tr.label[expected == 1], tr.action[expected == 1])
    assert session.counters["supervised_steps"] == 4


def test_gamepad_takeover_stick_and_task_done_button(tmp_path):
    script = {1: [joy(pygame.JOYBUTTONDOWN, button=5), joy(pygame.JOYAXISMOTION, axis=0, value=0.5)],
              4: [joy(pygame.JOYBUTTONUP, button=5)],
              6: [joy(pygame.JOYBUTTONDOWN, button=0)]}
    session, window, ds, on_step = make_session(tmp_path, [GamepadTeleop(CARTPOLE_CONTROLS)], script, 30)
    r = session.run_one(on_step)
    window.close()
    tr = load_transitions(tmp_path / "ds")
    np.testing.assert_array_equal(tr.f_demo, [0, 0, 0, 1, 1, 1, 0, 0])
    np.testing.assert_allclose(tr.action[3:6, 0], 0.5)
    # the task-end button, read while step 7 waits, ends the episode there with f_s set
    assert len(r.steps) == 8 and tr.f_s.tolist() == [0] * 7 + [1]
    assert tr.truncated[-1] and not tr.terminated[-1]


def test_stick_inside_deadzone_is_zero_and_nav_mapping_turns_left_for_left_stick():
    pad = GamepadTeleop(NAV_CONTROLS)
    pad.handle_event(joy(pygame.JOYAXISMOTION, axis=0, value=0.05))
    pad.handle_event(joy(pygame.JOYAXISMOTION, axis=1, value=-1.0))  # stick pushed forward
    np.testing.assert_allclose(pad.action(), [0.1, 0.0])
    pad.handle_event(joy(pygame.JOYAXISMOTION, axis=0, value=-1.0))
    np.testing.assert_allclose(pad.action(), [0.1, 0.4])
    kb = KeyboardTeleop(NAV_CONTROLS)
    kb.handle_event(key(pygame.KEYDOWN, pygame.K_UP))
    kb.handle_event(key(pygame.KEYDOWN, pygame.K_RIGHT))
    np.testing.assert_allclose(kb.action(), [0.1, -0.4])


def test_focus_loss_releases_the_takeover():
    kb = KeyboardTeleop(CARTPOLE_CONTROLS)
    human = HumanSupervisor([kb])
    human.handle_event(key(pygame.KEYDOWN, pygame.K_SPACE))
    assert human.wants_control(None)
    human.handle_event(pygame.event.Event(pygame.WINDOWFOCUSLOST))
    assert not human.wants_control(None)


def test_escape_mid_episode_keeps_the_steps_so_far_as_a_truncated_episode(tmp_path):
    script = {5: [key(pygame.KEYDOWN, pygame.K_ESCAPE)]}
    session, window, ds, on_step = make_session(tmp_path, [KeyboardTeleop(CARTPOLE_CONTROLS)], script, 50)
    r = session.run_one(on_step)
    window.close()
    assert r.quit and len(r.steps) == 6
    tr = load_transitions(tmp_path / "ds")
    assert len(tr) == 6 and tr.truncated[-1]


def test_pause_holds_the_episode_while_the_window_keeps_drawing(tmp_path):
    kb = KeyboardTeleop(CARTPOLE_CONTROLS)
    human = HumanSupervisor([kb])
    window = TeleopWindow(human, cartpole_scene, DEFAULT_SIZE)
    pygame.event.clear()
    env = PacedEnv(gym.make("reil/ContinuousCartPole-v0"), window, 50.0, FAST)
    env.reset(seed=0)
    pygame.event.post(key(pygame.KEYDOWN, pygame.K_p))
    window.pump()
    assert window.paused
    frames = len(window.frame_times)
    t0 = time.perf_counter()
    with pytest.raises(TimeoutError):
        _step_with_timeout(env, window, 0.3)
    assert time.perf_counter() - t0 >= 0.3 and len(window.frame_times) - frames >= 10
    window.close()


def _step_with_timeout(env, window, seconds):
    deadline = time.perf_counter() + seconds
    real_pump = window.pump

    def pump():
        real_pump()
        if time.perf_counter() > deadline:
            raise TimeoutError
    window.pump = pump
    env.step(np.zeros(1, np.float32))


def test_window_keeps_30_fps_while_the_background_learner_trains(tmp_path):
    from reil.interaction.train import new_run

    rd = new_run("cartpole", "reil", 0, tmp_path / "run", {"updates_per_step": 50, "buffer_capacity": 2000})
    human = HumanSupervisor([KeyboardTeleop(CARTPOLE_CONTROLS)])
    window = TeleopWindow(human, cartpole_scene, DEFAULT_SIZE)
    env = PacedEnv(gym.make("reil/ContinuousCartPole-v0"), window, 50.0, FAST)
    session = Session(env, human, run_dir=rd, train_mode="background")
    try:
        while session.counters["env_steps"] < 48:  # two minibatches' worth, fed at each episode's end
            session.run_one()
        trainer = session.trainer
        trainer.feed(trainer._memory, trainer._rows, 10**6)  # an update budget that outlasts the test
        t_wait = time.perf_counter()
        while trainer.updates_done == 0 and time.perf_counter() - t_wait < 30:
            window.idle(0.05)  # the first chunk compiles
        before = trainer.updates_done
        env.reset(seed=1)
        window.idle(1.5)
        fps = window.fps(1.5)
        assert trainer.updates_done > before, "the learner did not train during the measurement"
        print(f"\nfps while training: {fps:.1f} ({trainer.updates_done - before} updates in 1.5 s)")
        assert fps >= 30.0
    finally:
        session.close()
        window.close()


def test_fake_robot_runs_in_the_same_loop_with_its_joystick_taking_over():
    from reil.interaction.loop import run_episode
    from reil.robots import JoyTeleop, robot_supervisor
    from reil.robots.fake import FakeRobot, fake_robot_env
    from reil.interaction.loop import ZeroAgent

    robot = FakeRobot()
    env = fake_robot_env(robot, max_steps=8)
    joy_dev = JoyTeleop(NAV_CONTROLS)
    sup = robot_supervisor([joy_dev])
    buttons = [0] * 8
    held = [0] * 8
    held[5] = 1
    # /joy messages as a ROS callback would deliver them, after step t is final: they decide
    # f_demo of step t+2 (step t+1's controller was asked before on_step) -> steps 3..5
    script = {1: ([0.0, 1.0], held), 4: ([0.0, 0.0], buttons)}
    t = {"i": 0}

    def on_step(s):
        if t["i"] in script:
            joy_dev.on_joy(*script[t["i"]])
        t["i"] += 1

    ep = run_episode(env, ZeroAgent(2), sup, on_step=on_step)
    assert ep.f_demo.tolist() == [0, 0, 0, 1, 1, 1, 0, 0]
    np.testing.assert_allclose(np.stack(robot.sent), np.stack([s.action for s in ep.steps]))
    np.testing.assert_allclose(robot.sent[3], [0.1, 0.0])  # the person's forward stick reached the base
    assert robot.stops >= 2  # brought to rest at reset and at the episode's end


# --------------------------------------------------------------------------- learning from the first second
def test_the_learner_first_updates_within_the_first_episode_and_its_status_always_moves(tmp_path):
    from reil.interaction.train import new_run

    rd = new_run("cartpole", "reil", 0, tmp_path / "run", {"buffer_capacity": 2000})
    # a PD controller drives throughout and keeps the pole up: the episode lasts its 100 steps, 2 s
    pd = reil.Supervisor.from_functions(lambda o: np.clip([2.0 * o[2] + 0.5 * o[3] + 0.05 * o[0] + 0.1 * o[1]], -1, 1),
                                        takes_over=lambda o: True)
    human = WatchedSupervisor(pd, KeyboardTeleop(CARTPOLE_CONTROLS))
    window = TeleopWindow(human, cartpole_scene, SMALL_SIZE)
    env = PacedEnv(gym.make("reil/ContinuousCartPole-v0"), window, 50.0)
    session = Session(env, human, run_dir=rd, train_mode="background", max_steps=100)
    statuses, updates, predictions = [], [], []

    def on_step(s):
        statuses.append(session.learner_status())
        updates.append(session.trainer.updates_done)
        predictions.append(session.prediction)

    try:
        seconds = session.prepare()
        assert len(seconds) == 2  # the acting step (and the take-over prediction) and the update, compiled before
        start = session.trainer.state  # what the episode acts with: the learner before any update
        r = session.run_one(on_step)
    finally:
        session.close()
        window.close()
    assert len(r.steps) == 100
    first = next((i for i, u in enumerate(updates) if u > 0), None)
    print(f"\ncompile {[round(s, 1) for s in seconds]} s; first update done at step {first}; "
          f"{updates[-1]} updates by step 100")
    assert first is not None and first < len(r.steps) - 1, "no update during the first episode"
    batch = session.config.batch_size
    waiting = statuses[:batch - 1]  # before a minibatch is stored: a count that moves every step
    assert all(s.startswith("waiting:") for s in waiting)
    assert [int(s.split("(")[1].split()[0]) for s in waiting] == list(range(1, batch))
    assert not any(s.startswith("compiling") for s in statuses)  # compiled before the episode
    assert statuses[-1].split(":")[0] in ("training", "behind", "idle")
    # the prediction reads the snapshot's critic, taken with its actor, while the learner trains on
    np.testing.assert_allclose(predictions, _recompute(session.online.learner, [start] * len(r.steps),
                                                       [s.obs for s in r.steps]), rtol=1e-4)


@pytest.mark.parametrize("size", [DEFAULT_SIZE, SMALL_SIZE])
def test_hud_text_stays_inside_its_panel_at_two_window_sizes(tmp_path, size):
    human = HumanSupervisor([KeyboardTeleop(CARTPOLE_CONTROLS)])
    window = TeleopWindow(human, cartpole_scene, size, record_video=tmp_path / "v.mp4")
    env = gym.make("reil/ContinuousCartPole-v0")
    window.show(np.array([0.3, 0.0, 0.1, 0.0], np.float32), env)
    long_status = "behind: 1234567 updates, 123456 owed (next snapshot in 49 steps)"
    window.hud.update(episode=12345, steps=2999, supervised=2999, supervised_total=9876543, hz=50.0,
                      rates=list(np.linspace(0, 1, 60)))
    window.learner_status = lambda: long_status
    window._notice = ("screenshot saved: " + "/very/long/path/" * 6 + "reil-screenshot.png", float("inf"))
    try:
        for driving, paused in ((True, False), (False, True)):
            window.paused = paused
            (human.devices[0]._held.add if driving else human.devices[0]._held.discard)(pygame.K_SPACE)
            window.frame()
            assert window.text_rects, "nothing drawn"
            for rect, text, bounds in window.text_rects:
                assert bounds.contains(rect), f"{text!r} at {rect} leaves {bounds} ({size})"
            hud = [t for r, t, b in window.text_rects if b == window.panel]
            assert ("YOU DRIVE" if driving else "AGENT DRIVES") in hud
            assert any("learner:" in t for t in hud) and any("screenshot" in t for t in hud)
            assert "100%" in hud and "0%" in hud  # the intervention-rate plot's axis
            # the take-over is also a coloured frame round the scene
            assert tuple(window.grab()[2, 2]) == ((255, 150, 40) if driving else (255, 255, 255))
    finally:
        window.close()


@pytest.mark.filterwarnings("ignore:os.fork")  # reading the video back starts ffmpeg
def test_record_video_writes_one_frame_per_window_frame_mp4_and_gif(tmp_path):
    import imageio.v2 as imageio
    import imageio.v3 as iio

    for name, fps, every in (("s.mp4", 30.0, 1), ("s.gif", 50.0, 2)):
        human = HumanSupervisor([KeyboardTeleop(CARTPOLE_CONTROLS)])
        window = TeleopWindow(human, cartpole_scene, SMALL_SIZE, max_fps=fps, record_video=tmp_path / name)
        pygame.event.clear()
        env = PacedEnv(gym.make("reil/ContinuousCartPole-v0"), window, 50.0, 2.0, start_delay_s=0.3)
        session = Session(env, human, train_mode="none", max_steps=15)
        r = session.run_one()
        window.idle(0.2)
        window.close()
        drawn = window.frame_count
        assert not r.quit and drawn >= 5, (len(r.steps), drawn)
        assert window.recorder.frames == -(-drawn // every)
        if name.endswith(".mp4"):
            reader = imageio.get_reader(tmp_path / name)
            frames = [f for f in reader]
            assert reader.get_meta_data()["fps"] == pytest.approx(fps, rel=1e-3)
            reader.close()
        else:
            frames = iio.imread(tmp_path / name, index=None)
        assert len(frames) == window.recorder.frames
        assert frames[0].shape[:2] == (SMALL_SIZE[1], SMALL_SIZE[0])


def test_screenshot_key_saves_the_window_as_png(tmp_path):
    import imageio.v3 as iio

    human = HumanSupervisor([KeyboardTeleop(CARTPOLE_CONTROLS)])
    window = TeleopWindow(human, cartpole_scene, SMALL_SIZE, screenshot_dir=tmp_path)
    pygame.event.clear()
    window.frame()
    pygame.event.post(key(pygame.KEYDOWN, pygame.K_s))
    window.pump()
    window.close()
    assert len(window.screenshots) == 1
    assert iio.imread(window.screenshots[0]).shape == (SMALL_SIZE[1], SMALL_SIZE[0], 3)


def test_teleop_refuses_a_video_name_it_cannot_write_and_writes_nothing(tmp_path, capsys):
    from reil.cli.main import main

    for bad in (str(tmp_path / "v.txt"), str(tmp_path / "no" / "v.mp4")):
        assert main(["teleop", "cartpole", "--record-video", bad, "--run-dir", str(tmp_path / "run"),
                     "--dataset", str(tmp_path / "ds")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--record-video" in err[0]
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow  # a learner is set up and compiled: ~10-40 s on 2 cores
@pytest.mark.filterwarnings("ignore:os.fork")  # reading the video back starts ffmpeg
def test_teleop_command_records_a_video_of_the_session_with_every_frame(tmp_path, capsys, monkeypatch):
    import imageio.v2 as imageio

    from reil.cli.main import main

    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    video = tmp_path / "session.mp4"
    assert main(["teleop", "cartpole", "--supervisor", "simulated", "--episodes", "1", "--speed", "4",
                 "--fps", "30", "--window", "640x300", "--record-video", str(video), "--no-gamepad",
                 "--run-dir", str(tmp_path / "run"), "--dataset", str(tmp_path / "ds"),
                 "--set", "updates_per_step=1"]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("video:"))
    frames = int(line.split(", ")[1].split()[0])
    reader = imageio.get_reader(video)
    got = [f for f in reader]
    reader.close()
    # how many frames the window draws depends on the machine's load (it drew 8 at 30 fps on a
    # loaded 2-core machine, usually more): the claim is that every drawn frame is in the file
    assert frames >= 2 and len(got) == frames
    assert got[0].shape == (300, 640, 3)


# --------------------------------------------------------------------------- the critic's take-over prediction
ASK_COLOR = (235, 90, 220)


def _hud_texts(window, bounds=None):
    return [t for r, t, b in window.text_rects if bounds is None or b == bounds]


@pytest.mark.parametrize("size", [DEFAULT_SIZE, SMALL_SIZE])
def test_the_take_over_prompt_shows_only_while_the_agent_drives_and_a_take_over_is_near(size):
    from reil.teleop.window import takeover_risk

    human = HumanSupervisor([KeyboardTeleop(CARTPOLE_CONTROLS)])
    window = TeleopWindow(human, cartpole_scene, size, ask_within=10, ask_sound=True)
    window.show(np.array([0.3, 0.0, 0.1, 0.0], np.float32), gym.make("reil/ContinuousCartPole-v0"))
    scene = pygame.Rect(0, 0, *window.scene_size)
    held = human.devices[0]._held
    k = {"v": 3.2}
    window.takeover = lambda: k["v"]
    try:
        # (prediction, the person drives) -> (prompt, the gauge's words)
        cases = [(3.2, False, True, "take-over in ~3 steps"), (3.2, True, False, "take-over in ~3 steps"),
                 (10.0, False, True, "take-over in ~10 steps"), (47.0, False, False, "take-over in ~47 steps"),
                 (float("inf"), False, False, "no take-over predicted"), (0.2, False, True, "take-over now"),
                 (None, False, False, "take-over prediction: none yet")]
        for value, driving, prompt, words in cases:
            k["v"] = value
            (held.add if driving else held.discard)(pygame.K_SPACE)
            window.frame()
            for rect, text, bounds in window.text_rects:
                assert bounds.contains(rect), f"{text!r} at {rect} leaves {bounds} ({size})"
            assert words in _hud_texts(window, scene), (value, _hud_texts(window, scene))  # along the scene's foot
            on_scene = [t for t in _hud_texts(window, scene) if t.startswith("TAKE OVER?")]
            assert window.asking == prompt and bool(on_scene) == prompt, (value, driving)
            img = window.grab()
            banner = tuple(img[10, 4])  # the banner's left edge, over the scene's top
            assert (banner == ASK_COLOR) == prompt, (value, driving, banner)
        # the prompt came on three times (off in between); the beep tried each time, never raised
        assert window.asks == 3
        assert window.beep.played == 3 or window.beep.failed
        assert takeover_risk(10.0, 10) == pytest.approx(0.5, rel=1e-9) and takeover_risk(float("inf"), 10) == 0.0
        # a learner without a critic: the gauge says so, and nothing asks
        window.takeover, window.takeover_off = None, "no critic"
        window.frame()
        assert "take-over prediction: no critic" in _hud_texts(window, scene) and not window.asking
    finally:
        window.close()


def _lift_critic(state, q0: float):
    """The critics' output bias raised by `q0`: a critic that values every state at about `q0`
    (an untrained one predicts a take-over now everywhere, which tests nothing)."""
    import jax

    def lift(path, x):
        last = "bias" in str(path[-1]) and x.shape[-1] == 1
        return x + q0 if last else x
    return state._replace(critic=jax.tree_util.tree_map_with_path(lift, state.critic))


def _recompute(learner, states, obs):
    import jax.numpy as jnp

    from reil.algorithms.takeover import steps_to_takeover

    return np.array([float(steps_to_takeover(learner.value(st, jnp.asarray(o, jnp.float32)[None])[0], learner.config.gamma))
                     for st, o in zip(states, obs)])


def _read_predictions(ds):
    import minari

    return [ep.infos["predicted_steps_to_takeover"] for ep in minari.MinariDataset(ds.loc.data_path)]


def test_a_critic_learners_teleop_session_shows_and_records_its_prediction_at_every_step(tmp_path):
    from reil.cli.teleop import run_window_session
    from reil.interaction.train import new_run

    rd = new_run("cartpole", "reil", 0, tmp_path / "run", {"buffer_capacity": 2000})
    human = HumanSupervisor([KeyboardTeleop(CARTPOLE_CONTROLS)])
    window = TeleopWindow(human, cartpole_scene, SMALL_SIZE, max_fps=1000.0, ask_within=100)
    pygame.event.clear()
    inner = gym.make("reil/ContinuousCartPole-v0")
    ds = DatasetWriter.open(tmp_path / "ds", inner, "cartpole")
    env = PacedEnv(inner, window, 50.0, FAST)
    session = Session(env, human, run_dir=rd, dataset=ds, train_mode="none", max_steps=12)
    session.online.state = _lift_critic(session.online.state, 50.0)  # k = ln(1 - 0.5) / ln(0.99) ~ 69 steps
    gauges = []
    try:
        assert session.predicts and session.prepare() == []  # "none": nothing to compile ahead
        run_window_session(session, window, episodes=1, prepare=False,
                           on_step=lambda s: gauges.append([t for t in _hud_texts(window) if "take-over" in t]))
    finally:
        session.close()
        window.close()
    (pred,) = _read_predictions(ds)
    obs = load_transitions(tmp_path / "ds").obs
    assert pred.dtype == np.float32 and pred.shape == (len(obs) + 1,) and np.isnan(pred[-1])
    want = _recompute(session.online.learner, [session.online.state] * len(obs), obs)
    assert np.all((want > 40) & (want < 120)), want
    np.testing.assert_allclose(pred[:-1], want, rtol=1e-4)
    assert window.asks >= 1  # agent-driven, a take-over within 100 steps predicted: it asked
    assert any(any(t.startswith("take-over in ~") for t in g) for g in gauges), gauges


def test_the_recording_session_records_the_prediction_of_the_parameters_that_acted(tmp_path):
    """`reil record`'s session: no window, a simulated supervisor, U/S updates every step - each
    step's prediction is the critic's of the learner state that chose its action."""
    from reil.interaction.train import new_run

    rd = new_run("cartpole", "reil", 0, tmp_path / "run", {"updates_per_step": 1, "buffer_capacity": 2000,
                                                          "batch_size": 8})
    sup = reil.Supervisor.from_functions(lambda o: np.clip([2.0 * o[2] + 0.5 * o[3]], -1, 1),
                                         takes_over=lambda o: abs(o[2]) > 0.05)
    env = gym.make("reil/ContinuousCartPole-v0")
    ds = DatasetWriter.open(tmp_path / "ds", env, "cartpole")
    session = Session(env, sup, run_dir=rd, dataset=ds, train_mode="step", max_steps=20)
    session.online.state = _lift_critic(session.online.state, 50.0)
    states = [session.online.state]  # the state the next act reads (after the step's updates)
    try:
        r = session.run_one(lambda s: states.append(session.online.state))
    finally:
        session.close()
    (pred,) = _read_predictions(ds)
    obs = np.stack([s.obs for s in r.steps])
    assert np.isnan(pred[-1]) and not np.isnan(pred[:-1]).any()
    np.testing.assert_allclose(pred[:-1], _recompute(session.online.learner, states[:-1], obs), rtol=1e-4)
    assert len({float(p) for p in pred[8:-1]}) > 1  # the critic moved with the updates: not one value


def test_a_learner_without_a_critic_records_no_prediction_and_its_gauge_says_so(tmp_path):
    from reil.cli.teleop import run_window_session
    from reil.interaction.train import new_run

    rd = new_run("cartpole", "hg-dagger", 0, tmp_path / "run", {"buffer_capacity": 2000})
    human = HumanSupervisor([KeyboardTeleop(CARTPOLE_CONTROLS)])
    window = TeleopWindow(human, cartpole_scene, SMALL_SIZE, max_fps=1000.0, ask_within=10**6)
    pygame.event.clear()
    inner = gym.make("reil/ContinuousCartPole-v0")
    ds = DatasetWriter.open(tmp_path / "ds", inner, "cartpole")
    session = Session(PacedEnv(inner, window, 50.0, FAST), human, run_dir=rd, dataset=ds, train_mode="none",
                      max_steps=6)
    try:
        run_window_session(session, window, episodes=2, prepare=False)
        assert not session.predicts and session.prediction is None and session.prediction_off == "no critic"
        assert "take-over prediction: no critic" in _hud_texts(window)
    finally:
        session.close()
        window.close()
    preds = _read_predictions(ds)
    assert len(preds) == 2 and all(p.shape == (7,) and np.isnan(p).all() for p in preds)  # the same schema
    assert window.asks == 0


def test_teleop_refuses_an_ask_within_below_one_in_one_line(tmp_path, capsys):
    from reil.cli.main import main

    for bad in ("0", "-3"):
        assert main(["teleop", "cartpole", "--ask-within", bad, "--run-dir", str(tmp_path / "run"),
                     "--dataset", str(tmp_path / "ds")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--ask-within must be >= 1" in err[0] and bad in err[0]
    assert list(tmp_path.iterdir()) == []
