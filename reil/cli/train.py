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
    from reil.supervisors.cartpole import D_GOOD_SETS, SPEC_RULE

    sup = p.add_argument_group("the simulated CartPole supervisor (recorded in run.json; a resume uses the recorded one)")
    sup.add_argument("--d-good", default=None, choices=tuple(D_GOOD_SETS),
                     help=f"the acceptable set: SPEC 3's (default, {SPEC_RULE['d_good']!r}) or the paper text's "
                          "(|x| and |theta| only); the same option as `reil bench cartpole`'s")
    sup.add_argument("--handback", type=float, default=None, metavar="SCALE",
                     help="hand back inside D_good scaled by SCALE (default 1: on the first step inside, SPEC 3)")
    sup.add_argument("--expert", default=None, metavar="CHECKPOINT",
                     help="the supervisor's expert (default: the shipped one); with --resume, where the run's "
                          "recorded expert lies now (its SHA-256 must match)")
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


def _say_if_not_spec_supervisor(record: dict | None) -> None:
    from reil.supervisors.cartpole import SPEC_RULE, is_shipped_expert

    if record is None:
        return
    if {k: record[k] for k in SPEC_RULE} != SPEC_RULE:
        print(f"supervisor rule: D_good {record['d_good']!r}, hand-back scale {record['handback']} "
              "(not SPEC 3's: a diagnostic)")
    if not is_shipped_expert(record["expert"]):
        print(f"supervisor expert: {record['expert']['path']} (not the shipped one: a diagnostic)")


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
            if args.d_good is not None or args.handback is not None:
                raise UserError("a resumed run keeps the supervisor rule in its run.json; "
                                "--d-good and --handback are for new runs")
            rd = RunDir.open(args.resume)
            _refuse_navigation(rd.run["task"])
        else:
            if not args.task:
                raise UserError("a TASK is required (e.g. `reil train cartpole`), or --resume RUN_DIR")
            _refuse_navigation(args.task)
            rule = {k: v for k, v in (("d_good", args.d_good), ("handback", args.handback)) if v is not None}
            rd = new_run(args.task, args.algo, args.seed, args.run_dir, parse_overrides(args.set), args.budget,
                         supervisor=rule or None, expert=args.expert)
        print(f"run directory: {rd.path}")
        _say_if_not_spec_supervisor(rd.run.get("supervisor"))
        try:
            s = train(rd, progress=not args.no_progress, expert=args.expert)
        except TrainingDiverged as e:
            raise UserError(str(e)) from None
    status = "success" if s["success"] else ("no success within the budget" if s["finished"] else "stopped")
    print(f"{s['task']} {s['algo']} seed {s['seed']}: {status} | supervised steps {s['supervised_steps']} | "
          f"environment steps {s['env_steps']} | episodes {s['episodes']} | wall time {s['wall_time_s']:.1f} s")
    return 0
