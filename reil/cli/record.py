"""`reil record TASK --episodes N --dataset ID`: a simulated supervisor, no window, the agent
learning online as in `reil train`; every episode is appended to a Minari dataset as it ends.

`reil record nav-oa|nav-th` records the navigation expert's (`NavSupervisor`)
interventions on the sequence learner's agent, trained between episodes as in
`reil.protocols.nav` (`reil.teleop.nav`); `--no-learn`: on a zero agent. The dataset's provenance
(docs/datasets.md) names the author, the simulated supervisor (CartPole's expert by its
checkpoint's SHA-256), the algorithm and the seed."""
from __future__ import annotations

import argparse

from reil.cli.teleop import add_nav_learner_args, open_nav_learner
from reil.errors import UserError, parse_overrides, user_errors


def add_parser(sub) -> None:
    from reil.algorithms.config import ALGORITHMS
    from reil.tasks import TASKS

    p = sub.add_parser("record", help="record a dataset with a simulated supervisor (no window)",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("task", help=f"task: {', '.join(TASKS)}")
    p.add_argument("--episodes", type=int, required=True, help="episodes to add")
    p.add_argument("--dataset", required=True, help="Minari dataset id (e.g. reil/cartpole-sim-v0) or a path")
    p.add_argument("--algo", default="reil", help=f"algorithm: {', '.join(ALGORITHMS)}")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--run-dir", default=None, help="learner run directory (default runs/record-TASK-ALGO-sSEED; "
                                                   "an existing one is resumed)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a config field (navigation: any NavSettings or ReILConfig field)")
    p.add_argument("--max-steps", type=int, default=None, help="cut episodes after this many steps")
    p.add_argument("--no-learn", action="store_true", help="record without a learner (the agent proposes zero)")
    p.add_argument("--author", default=None, help="who records (the dataset's provenance; default $REIL_AUTHOR, "
                                                  "else git's user.name, else the login name)")
    add_nav_learner_args(p)
    p.set_defaults(handler=run)


def run(args) -> int:
    import gymnasium as gym

    import reil  # noqa: F401
    from reil.data.dataset import DatasetWriter
    from reil.teleop.nav import NavSession
    from reil.teleop.session import Session, open_run
    from reil.tasks import get_task

    if args.episodes < 1:
        raise UserError(f"--episodes must be >= 1, got {args.episodes}")
    if args.max_steps is not None and args.max_steps < 1:
        raise UserError(f"--max-steps must be >= 1, got {args.max_steps}")
    with user_errors():
        nav = get_task(args.task).family == "nav"
        if nav:
            from reil.protocols.nav import NAV_ENVS, make_supervisor

            short = args.task.removeprefix("nav-")
            task_name, env, sup, rd = args.task, gym.make(NAV_ENVS[short]), make_supervisor(), None
            mode = "none"
            if not args.no_learn:
                rd = open_nav_learner("record", short, args)
        else:
            task = get_task(args.task)
            task_name, env, sup = task.name, gym.make(task.env_id), task.make_supervisor()
            rd, mode = None, "none"
            if not args.no_learn:
                run_dir = args.run_dir or f"runs/record-{task.name}-{args.algo}-s{args.seed}"
                rd, resumed = open_run(task.name, args.algo, args.seed, run_dir, parse_overrides(args.set))
                print(f"run directory: {rd.path}{' (resumed)' if resumed else ''}")
                mode = "step"
        try:
            ds = DatasetWriter.open(args.dataset, env, task_name, author=args.author)  # the session names the rest
        except BaseException:
            if rd is not None:
                rd.discard_new()  # a bad dataset leaves no learner run directory behind
            raise
        print(f"dataset: {ds.loc.dataset_id} ({ds.loc.data_path}), {ds.total_episodes} episodes before")
        make = NavSession if nav else Session
        session = make(env, sup, run_dir=rd, dataset=ds, train_mode=mode, seed=args.seed, max_steps=args.max_steps)
        try:
            for _ in range(args.episodes):
                r = session.run_one()
                print(f"episode {r.index}: {len(r.steps)} steps, {int(sum(s.f_demo for s in r.steps))} supervised")
        finally:
            session.close()
    print(f"dataset {ds.loc.dataset_id}: {ds.total_episodes} episodes, {ds.meta['total_steps']} steps")
    return 0
