"""`reil teleop cartpole` / `reil teleop nav --task oa|th`: you are the supervisor.

A window shows the scene and a HUD; hold Space (or the gamepad's right shoulder) to take
over, steer with the arrows (left stick), Enter (A) for task end, P pause, Esc quit. Each
episode is appended to a Minari dataset when it ends; the learner's run directory is
checkpointed after each episode, and running the same command again resumes both.

Before the first episode the window shows "preparing the learner" while the learner is set
up and compiled, so that it trains from the first episode on; the HUD then says what it does.
`--record-video PATH` saves what the window shows (MP4 or GIF), S saves a screenshot, and
`--supervisor simulated` lets the task's simulated supervisor drive instead of you.

With a critic (ReIL and its variants with one), the HUD shows the critic's take-over prediction
as a risk gauge, and "TAKE OVER?" over the scene while the agent drives and a take-over is
predicted within `--ask-within` steps (`--ask-sound`: with a beep); you still decide.

Navigation learns with the sequence learner between episodes (`reil.teleop.nav`): the window
keeps drawing while it trains; the sizes below default to small CPU ones (`--preset cpu`,
`reil.protocols.nav.PRESETS`; `--set` takes any other navigation setting) and are fixed by the
run directory once created.
"""
from __future__ import annotations

import argparse

from reil.errors import UserError, config_overrides, user_errors

CARTPOLE_HZ, NAV_HZ = 50.0, 2.0
VIDEO_SUFFIXES = (".mp4", ".mkv", ".mov", ".webm", ".gif")
MIN_WINDOW = (480, 240)


def add_parser(sub) -> None:
    from reil.cli.common import add_session_options

    p = sub.add_parser("teleop", help="supervise the agent yourself (keyboard or gamepad)",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("env", choices=["cartpole", "nav"])
    p.add_argument("--task", choices=("oa", "th"), default="oa", help="navigation task")
    add_session_options(p, dataset="reil/ENV-teleop-v0", run_dir="runs/teleop-ENV-ALGO-sSEED",
                        set_help="override a config field (navigation: any NavSettings or ReILConfig field)")
    p.add_argument("--train", choices=["background", "step"], default="background",
                   help="learner updates in a background thread, or U/S updates inside every step")
    p.add_argument("--speed", type=float, default=1.0, help="real-time factor (0.5 = half speed)")
    p.add_argument("--episodes", type=int, default=None, help="stop after this many episodes (default: until Esc)")
    p.add_argument("--max-steps", type=int, default=None, help="cut episodes after this many steps")
    p.add_argument("--no-gamepad", action="store_true", help="ignore connected gamepads")
    p.add_argument("--supervisor", choices=["person", "simulated"], default="person",
                   help="who supervises: you (keyboard, gamepad), or the task's simulated supervisor "
                        "(a demonstration or a video; the keyboard then only pauses and quits)")
    p.add_argument("--record-video", metavar="PATH", default=None,
                   help="save what the window shows: .mp4 (.mkv, .mov, .webm) through ffmpeg, or .gif (short clips)")
    p.add_argument("--fps", type=float, default=60.0, help="the window's frame rate (and the video's)")
    p.add_argument("--window", default="900x400", metavar="WxH", help="window size in pixels (scene and HUD)")
    p.add_argument("--ask-within", type=int, default=None, metavar="K",
                   help="show \"TAKE OVER?\" while the agent drives and the critic predicts a take-over within K "
                        "steps (default: the run config's ask_within if > 0, else 10)")
    p.add_argument("--ask-sound", action="store_true", help="beep when the take-over prompt appears")
    add_nav_learner_args(p)
    p.set_defaults(handler=run)


def add_nav_learner_args(p) -> None:
    """The navigation learner's options of `reil teleop nav` and `reil record nav` (default: the
    CPU preset) and the sequence memory's capacity; their `--set` serves both families."""
    from reil.protocols.nav_settings import MEMORY_CAPACITY, TEACHABLE_DEMOS, add_nav_options

    add_nav_options(p, preset="cpu", demos=TEACHABLE_DEMOS)
    p.add_argument("--memory", type=int, default=MEMORY_CAPACITY, help="navigation: sequence memory capacity (a ring)")


def open_nav_learner(kind: str, task: str, args):
    """The run directory of `runs/KIND-nav-TASK-ALGO-sSEED` (or `--run-dir`): continued, or new."""
    from reil.protocols.nav import nav_settings, open_session_run

    name = f"nav-{task}"
    run_dir = args.run_dir or f"runs/{kind}-{name}-{args.algo}-s{args.seed}"
    rd, resumed = open_session_run(name, args.algo, args.seed, run_dir, nav_settings(args), kind, args.memory)
    print(f"run directory: {rd.path}{' (resumed)' if resumed else ''}")
    return rd


def run(args) -> int:
    from pathlib import Path

    import gymnasium as gym

    import reil  # noqa: F401
    from reil.data.dataset import DatasetWriter
    from reil.protocols.nav_settings import NAV_ENVS
    from reil.supervisors.human import CARTPOLE_CONTROLS, NAV_CONTROLS, GamepadTeleop, HumanSupervisor, KeyboardTeleop
    from reil.teleop.nav import NavSession
    from reil.teleop.session import Session, open_run
    from reil.teleop import window as W

    if args.speed <= 0:
        raise UserError(f"--speed must be > 0, got {args.speed}")
    if args.episodes is not None and args.episodes < 1:
        raise UserError(f"--episodes must be >= 1, got {args.episodes}")
    if args.max_steps is not None and args.max_steps < 1:
        raise UserError(f"--max-steps must be >= 1, got {args.max_steps}")
    if not 1.0 <= args.fps <= 240.0:
        raise UserError(f"--fps must be in [1, 240], got {args.fps}")
    if args.ask_within is not None and args.ask_within < 1:
        raise UserError(f"--ask-within must be >= 1, got {args.ask_within}")
    size = parse_window_size(args.window)
    if args.record_video is not None:
        video = Path(args.record_video)
        if video.suffix.lower() not in VIDEO_SUFFIXES:
            raise UserError(f"--record-video {video}: the name must end in one of {', '.join(VIDEO_SUFFIXES)}")
        if not video.parent.is_dir():
            raise UserError(f"--record-video {video}: the folder {video.parent} does not exist")
    with user_errors():
        nav = args.env == "nav"
        if not nav:  # the learner's configuration, checked before the dataset or a run directory is touched
            from reil.algorithms.config import make_config

            overrides = config_overrides(args.config, args.set)
            make_config(args.algo, "cartpole", **overrides)
        elif args.run_dir is None or not (Path(args.run_dir) / "run.json").exists():  # a new navigation learner
            from reil.protocols.nav import make_learner, nav_settings

            make_learner(args.algo, nav_settings(args))
        controls = NAV_CONTROLS if nav else CARTPOLE_CONTROLS
        devices = [KeyboardTeleop(controls)]
        import pygame

        pygame.init()
        pad = None if args.no_gamepad else GamepadTeleop.first_connected(controls)
        if pad is not None:
            devices.append(pad)
            print(f"gamepad: {pad.joystick.get_name()}")
        human = HumanSupervisor(devices)
        if args.supervisor == "simulated":
            human = W.WatchedSupervisor(simulated_supervisor(nav), devices[0])
        if nav:
            task_name, env_id, scene, hz = f"nav-{args.task}", NAV_ENVS[args.task], W.nav_scene, NAV_HZ
        else:
            task_name, env_id, scene, hz = "cartpole", "reil/ContinuousCartPole-v0", W.cartpole_scene, CARTPOLE_HZ
        inner = gym.make(env_id)
        ds = DatasetWriter.open(args.dataset or f"reil/{args.env}{'-' + args.task if nav else ''}-teleop-v0", inner, task_name)
        print(f"dataset: {ds.loc.dataset_id} ({ds.loc.data_path}), {ds.total_episodes} episodes before")
        rd, mode = None, "none"
        if nav:
            rd = open_nav_learner("teleop", args.task, args)
        else:
            rd, resumed = open_run("cartpole", args.algo, args.seed,
                                   args.run_dir or f"runs/teleop-cartpole-{args.algo}-s{args.seed}", overrides)
            print(f"run directory: {rd.path}{' (resumed)' if resumed else ''}")
            mode = args.train
        window = W.TeleopWindow(human, scene, size, title=f"reil teleop {task_name}", max_fps=args.fps,
                                record_video=args.record_video, ask_within=ask_within(args, rd),
                                ask_sound=args.ask_sound)
        window.frame()  # the window shows at once; the learner is set up behind `prepare`'s screen
        env = W.PacedEnv(inner, window, hz, args.speed, start_delay_s=1.0)
        box: dict = {}

        def make_session():
            if nav:
                s = NavSession(env, human, run_dir=rd, dataset=ds, train_mode="none", seed=args.seed,
                               max_steps=args.max_steps, between=window.run_while)
                s.compile_in_background = True
            else:
                s = Session(env, human, run_dir=rd, dataset=ds, train_mode=mode, seed=args.seed,
                            max_steps=args.max_steps)
            box["session"] = s
            return s.preparation()

        try:
            window.prepare([("setting up the learner (its parameters and memory)", make_session)])
            run_window_session(box["session"], window, args.episodes, prepare=False)
        finally:
            if "session" in box:
                box["session"].close()
            window.close()
        if args.record_video is not None:
            r = window.recorder
            print(f"video: {r.path}, {r.frames} frames at {r.fps:g} frames per second")
        for shot in window.screenshots:
            print(f"screenshot: {shot}")
    print(f"dataset {ds.loc.dataset_id}: {ds.total_episodes} episodes, {ds.meta['total_steps']} steps")
    return 0


def ask_within(args, rd) -> int:
    """`--ask-within`, else the run config's `ask_within` where it asks, else the window's default."""
    from reil.teleop.window import DEFAULT_ASK_WITHIN

    if args.ask_within is not None:
        return args.ask_within
    config = rd.run.get("config") if rd is not None else None
    run_k = int(config.get("ask_within") or 0) if isinstance(config, dict) else 0
    return run_k if run_k > 0 else DEFAULT_ASK_WITHIN


def parse_window_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise UserError(f"--window must look like 900x400, got {text!r}") from None
    if w < MIN_WINDOW[0] or h < MIN_WINDOW[1]:
        raise UserError(f"--window must be at least {MIN_WINDOW[0]}x{MIN_WINDOW[1]}, got {text}")
    return w, h


def simulated_supervisor(nav: bool):
    """The task's simulated supervisor (the one `reil record` uses)."""
    if nav:
        from reil.protocols.nav import make_supervisor

        return make_supervisor()
    from reil.tasks import get_task

    return get_task("cartpole").make_supervisor()


def run_window_session(session, window, episodes: int | None = None, on_step=None, prepare: bool = True) -> None:
    """Episodes until Esc / window closed or `episodes` reached, with the HUD kept current (the
    learner's line is read at every frame). `prepare`: first compile the learner
    (`Session.preparation`) behind the window's "preparing the learner" screen."""
    window.hud["rates"] = session.rates
    window.learner_status = session.learner_status
    window.takeover = (lambda: session.prediction) if session.predicts else None
    window.takeover_off = session.prediction_off or ""
    if prepare:
        window.prepare(session.preparation())
    done = 0
    while (episodes is None or done < episodes) and not window.quit:
        window.hud.update(episode=session.counters["episodes"], supervised=0, steps=0,
                          supervised_total=session.counters["supervised_steps"])
        if hasattr(window.human, "between_episodes"):
            window.human.between_episodes()

        def _on_step(s, h=window.hud):
            h["steps"] += 1
            h["supervised"] += s.f_demo
            h["supervised_total"] += s.f_demo
            if on_step is not None:
                on_step(s)

        r = session.run_one(_on_step)
        done += 1
        if r.quit:
            break
