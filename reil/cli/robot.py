"""`reil robot ros2 --task oa|th`: you supervise the agent on a real robot, over ROS 2.

The navigation session of `reil teleop nav` (`reil.teleop.nav.NavSession`: the sequence agent
acts, the person takes over with the joystick, each episode goes into a Minari dataset and the
learner trains between episodes, the run directory resumes) on a `reil.robots.ros2.RobotNode`:
the camera on `--image-topic`, commands on `--cmd-vel-topic` behind a watchdog, the joystick on
`--joy-topic`, success / failure on `--success-topic` (or the joystick's buttons), and a reset
service or a person between episodes (docs/robots.md). `--fake` runs the same node on the
simulated robot behind an in-process transport, with the navigation expert at the joystick: the
command without ROS or a robot.
"""
from __future__ import annotations

import argparse

from reil.errors import user_errors

ROBOT_DEFAULTS = {"image_topic": "/camera/image_raw", "cmd_vel_topic": "/cmd_vel", "joy_topic": "/joy",
                  "success_topic": "/reil/success", "ready_topic": "/reil/ready"}


def add_parser(sub) -> None:
    from reil.cli.common import add_session_options
    from reil.cli.teleop import add_nav_learner_args

    p = sub.add_parser("robot", help="supervise the agent on a real robot (ROS 2)")
    middleware = p.add_subparsers(dest="middleware", metavar="MIDDLEWARE")
    middleware.required = True
    q = middleware.add_parser("ros2", help="a ROS 2 robot: camera, /cmd_vel, /joy (docs/robots.md)",
                              formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    q.add_argument("--task", choices=("oa", "th"), default="oa", help="navigation task")
    add_session_options(q, dataset="reil/nav-TASK-robot-v0", run_dir="runs/robot-nav-TASK-ALGO-sSEED",
                        set_help="override a navigation setting or config field")
    q.add_argument("--episodes", type=int, default=None, help="stop after this many episodes (default: until the "
                                                              "joystick's quit button or Ctrl-C)")
    q.add_argument("--max-steps", type=int, default=None, help="cut episodes after this many steps (default: the "
                                                               "learner's, 75)")
    q.add_argument("--author", default=None, help="who records (the dataset's provenance; default $REIL_AUTHOR, "
                                                  "else git's user.name, else the login name)")
    for name, default in ROBOT_DEFAULTS.items():
        q.add_argument(f"--{name.replace('_', '-')}", default=default, help=f"the {name.split('_topic')[0]} topic")
    q.add_argument("--reset-service", default="", help="a std_srvs/Trigger service that puts the robot back between "
                                                       "episodes (default: a person does, then presses A)")
    q.add_argument("--stamped", action="store_true", help="publish geometry_msgs/TwistStamped, not Twist")
    q.add_argument("--frame-id", default="base_link", help="the TwistStamped header's frame")
    q.add_argument("--hz", type=float, default=2.0, help="control rate (the learner's: the simulated robot's 2 Hz)")
    q.add_argument("--keepalive", action="store_true", help="re-publish the current command ten times a period "
                                                            "(for bases that stop when cmd_vel pauses)")
    q.add_argument("--image-timeout", type=float, default=2.0, help="seconds without a camera image that stop the session")
    q.add_argument("--joy-timeout", type=float, default=1.0, help="seconds without a /joy message after which the "
                                                                  "joystick reads as released")
    q.add_argument("--joy-map", default=None, metavar="NAME=N,...",
                   help="joystick buttons and axes: takeover_button, task_done_button, quit_button, success_button, "
                        "failure_button, axis_x, axis_y, deadzone (defaults: an Xbox pad under joy_node)")
    q.add_argument("--fake", action="store_true", help="no ROS: the simulated robot behind an in-process transport, "
                                                       "the navigation expert at the joystick")
    add_nav_learner_args(q)
    q.set_defaults(handler=run)


def robot_config(args):
    """The `RobotConfig` of the command line (a bad value: one `UserError` line)."""
    from reil.robots.ros2 import RobotConfig, parse_joy_map

    with user_errors():
        config = RobotConfig(**{k: getattr(args, k) for k in ROBOT_DEFAULTS}, reset_service=args.reset_service,
                             stamped=args.stamped, frame_id=args.frame_id, hz=args.hz, keepalive=args.keepalive,
                             image_timeout=args.image_timeout, joy_timeout=args.joy_timeout)
        return parse_joy_map(args.joy_map, config)


def run(args) -> int:
    config = robot_config(args)
    if args.fake:
        from reil.robots.fake import FakeTransport, SimulatedNavRobot

        world = SimulatedNavRobot(args.task, seed=args.seed, mapping=config.joy)
        transport = FakeTransport(world)
    else:
        from reil.robots.ros2 import Ros2Transport

        world, transport = None, Ros2Transport(config)  # without rclpy: how to install ROS 2, exit 2
    with user_errors():
        from reil.data.dataset import DatasetWriter
        from reil.protocols.nav import make_learner, nav_settings, open_session_run
        from reil.robots import robot_supervisor
        from reil.robots.ros2 import RobotNode
        from reil.teleop.nav import NavSession

        settings = nav_settings(args)
        learner = make_learner(args.algo, settings)  # a bad setting is refused before anything is written
        cap = settings.max_steps if args.max_steps is None else min(args.max_steps, settings.max_steps)
        node = RobotNode(transport, config, task=args.task,
                         success_reward=2.0 / (1.0 - learner.config.gamma))  # reil.envs.nav's universal reward
        session = None
        try:
            node.connect()
            # a person supervising online: the teleop protocol, whatever carries the frames
            run_dir = args.run_dir or f"runs/robot-nav-{args.task}-{args.algo}-s{args.seed}"
            rd, resumed = open_session_run(f"nav-{args.task}", args.algo, args.seed, run_dir, settings, "teleop",
                                           args.memory)
            print(f"run directory: {rd.path}{' (resumed)' if resumed else ''}")
            try:
                env = node.env(max_steps=cap)
                ds = DatasetWriter.open(args.dataset or f"reil/nav-{args.task}-robot-v0", env, f"nav-{args.task}",
                                        author=args.author, description=_description(args, config))
            except BaseException:
                rd.discard_new()  # a bad dataset leaves no learner run directory behind
                raise
            print(f"dataset: {ds.loc.dataset_id} ({ds.loc.data_path}), {ds.total_episodes} episodes before")
            if world is not None:  # the one at the joystick is the simulated expert, not a person
                ds.begin_source(world.expert, algorithm=args.algo, seed=args.seed)
            session = NavSession(env, robot_supervisor([node.joy]), run_dir=rd, dataset=ds, train_mode="none",
                                 seed=args.seed, max_steps=cap)
            done = 0
            while args.episodes is None or done < args.episodes:
                r = session.run_one()
                done += 1
                if r.steps:
                    last = r.steps[-1].info
                    end = "success" if last.get("success") else "failure" if last.get("failure") else "cut"
                    print(f"episode {r.index}: {len(r.steps)} steps, {int(sum(s.f_demo for s in r.steps))} supervised, "
                          f"{'stopped by the person' if r.quit else end}")
                if r.quit:
                    break
        finally:
            try:
                if session is not None:
                    session.close()  # closes the env: the robot is stopped
            finally:
                node.disconnect()
                if world is not None:
                    world.close()
    print(f"dataset {ds.loc.dataset_id}: {ds.total_episodes} episodes, {ds.meta['total_steps']} steps")
    return 0


def _description(args, config) -> str:
    if args.fake:
        return (f"reil robot ros2 --fake nav-{args.task}: the navigation expert at the joystick correcting the "
                f"{args.algo} agent on the simulated robot, through reil's in-process transport")
    return (f"reil robot ros2 nav-{args.task}: a person at the joystick correcting the {args.algo} agent on a ROS 2 "
            f"robot (camera {config.image_topic}, commands {config.cmd_vel_topic})")
