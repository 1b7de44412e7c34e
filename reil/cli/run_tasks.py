"""`reil run --tasks oa,th,...`: one MimeticSNAIL agent runs a queue of navigation tasks; the
next task starts by itself as soon as the agent raises `f_tf` (`P(f_tf) > 0.5`) or the
supervisor signals `f_s` (`reil.protocols.nav.run_task_queue`).

The agent is that of `--run-dir RUN_DIR` (any navigation run directory: `reil train nav-oa`,
`reil teleop nav`, `reil record nav-oa`, `reil train --offline`), each task with the run's
demonstration of it; or, without `--run-dir`, one trained here first, online, for
`--train-episodes` episodes alternating the queue's tasks, each conditioned on that task's
whole-task supervisor demonstration (the demonstration tells it which task it is doing).
Prints one JSON object per task of the queue.
"""
from __future__ import annotations

import json

from reil.cli.common import say
from reil.errors import UserError, user_errors


def add_parser(sub) -> None:
    from reil.protocols.nav_settings import add_nav_options

    p = sub.add_parser("run", help="run a queue of navigation tasks with one multi-task agent (prints JSON)")
    p.add_argument("--tasks", required=True, help="comma-separated queue, e.g. oa,th,oa")
    p.add_argument("--run-dir", default=None, help="the agent of this navigation run directory (read only)")
    p.add_argument("--algo", default="reil")
    p.add_argument("--train-episodes", type=int, default=0,
                   help="without --run-dir: online training episodes before the queue runs")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threshold", type=float, default=0.5, help="P(f_tf) above which the agent ends a task")
    add_nav_options(p, preset="paper", with_set=True)
    p.set_defaults(handler=handler)


def handler(args) -> int:
    from reil.data.rundir import RunDir
    from reil.protocols.nav import NavRun, given_nav_options, nav_settings, parse_tasks, queue_run, run_online

    if args.train_episodes < 0 or not 0.0 < args.threshold < 1.0:
        raise UserError("--train-episodes must be >= 0 and --threshold in (0, 1)")
    with user_errors():
        queue = parse_tasks(args.tasks)
        if args.run_dir is not None:
            if args.train_episodes or args.set or args.config or given_nav_options(args):
                raise UserError("--run-dir runs that run's agent; --train-episodes and the learner options "
                                "are for an agent trained here")
            rd = RunDir.open(args.run_dir)
            if "nav" not in rd.run:
                raise UserError(f"{rd.path} is not a navigation run directory (task {rd.run.get('task')!r})")
            if not rd.checkpoint_path.exists():
                raise UserError(f"no checkpoint in {rd.path} (the run stopped before its first episode ended)")
            run = NavRun(rd, resume=False)
        else:
            settings = nav_settings(args, defaults={"demo": "expert"})
            say(f"reil run: training {args.algo} for {args.train_episodes} episodes first (compiling the learner)")
            run = run_online(args.algo, list(dict.fromkeys(queue)), args.train_episodes, args.seed, settings,
                             train=args.train_episodes > 0)
        say(f"reil run: the task queue {', '.join(queue)} (compiling the policy first; a line per task at "
            "the end)")
        rows = queue_run(run, queue, seed=args.seed, threshold=args.threshold)
    for r in rows:
        print(json.dumps(r))
    return 0
