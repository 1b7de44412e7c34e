"""`reil train TASK --algo ALGO --seed N` (online, simulated supervisor), `reil train --resume RUN_DIR`.

Flat-vector tasks only (CartPole). The navigation tasks (image observations, the sequence
learner, an episode-based protocol) are refused with a pointer to `reil bench nav`, which runs
`reil.interaction.nav_online.run_online` and writes their results."""
from __future__ import annotations

import argparse

from reil.cli.common import parse_overrides, user_errors
from reil.cli.main import UserError


def add_parser(sub) -> None:
    from reil.algorithms.config import ALGORITHMS
    from reil.tasks import TASKS

    p = sub.add_parser("train", help="train an agent online with a simulated supervisor",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    flat = [n for n, t in TASKS.items() if t.family != "nav"]
    p.add_argument("task", nargs="?", help=f"task: {', '.join(flat)} (navigation tasks: `reil bench nav`)")
    p.add_argument("--algo", default="reil", help=f"algorithm: {', '.join(ALGORITHMS)}")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--run-dir", default=None, help="where to write the run (default runs/TASK-ALGO-sSEED-TIME)")
    p.add_argument("--budget", type=int, default=None, help="environment-step budget (default: the task's)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a config field, e.g. --set beta=0.2")
    p.add_argument("--resume", metavar="RUN_DIR", default=None, help="continue a stopped run exactly")
    p.add_argument("--offline", metavar="DATASET", default=None, help="train from a recorded dataset (no environment)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    from reil.cli.offline import add_offline_args

    add_offline_args(p)  # --epochs and the navigation learner sizes, for navigation datasets
    p.set_defaults(handler=run)


def _refuse_navigation(task_name: str) -> None:
    from reil.tasks import get_task

    task = get_task(task_name)
    if task.family == "nav":
        short = task_name.removeprefix("nav-")
        raise UserError(f"{task_name} is a navigation task and `reil train` runs flat-vector tasks only; "
                        f"use `reil bench nav --task {short} --mode online`")


def run(args) -> int:
    from reil.data.rundir import RunDir
    from reil.interaction.train import TrainingDiverged, new_run, train

    if args.offline:
        from reil.cli.offline import run_offline

        return run_offline(args)
    with user_errors():
        if args.resume:
            if args.task:
                raise UserError("give either TASK or --resume RUN_DIR, not both")
            rd = RunDir.open(args.resume)
            _refuse_navigation(rd.run["task"])
        else:
            if not args.task:
                raise UserError("a TASK is required (e.g. `reil train cartpole`), or --resume RUN_DIR")
            _refuse_navigation(args.task)
            rd = new_run(args.task, args.algo, args.seed, args.run_dir, parse_overrides(args.set), args.budget)
        print(f"run directory: {rd.path}")
        try:
            s = train(rd, progress=not args.no_progress)
        except TrainingDiverged as e:
            raise UserError(str(e)) from None
    status = "success" if s["success"] else ("no success within the budget" if s["finished"] else "stopped")
    print(f"{s['task']} {s['algo']} seed {s['seed']}: {status} | supervised steps {s['supervised_steps']} | "
          f"environment steps {s['env_steps']} | episodes {s['episodes']} | wall time {s['wall_time_s']:.1f} s")
    return 0
