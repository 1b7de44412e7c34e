"""`reil train TASK --algo ALGO --seed N` (online, simulated supervisor), `reil train --resume RUN_DIR`.

CartPole runs `reil.interaction.train`; the navigation tasks (`reil train nav-oa|nav-th`: image
observations, the sequence learner, an episode-based protocol) run `reil.protocols.nav.run_online`
(`_train_nav`), into the same run directory layout."""
from __future__ import annotations

import argparse

from reil.cli.common import add_config_option, add_profile_option, config_overrides, profile_overrides, user_errors
from reil.cli.main import UserError

DEFAULT_ALGO, DEFAULT_SEED = "reil", 0


def add_parser(sub) -> None:
    from reil.algorithms.config import ALGORITHMS
    from reil.tasks import TASKS

    p = sub.add_parser("train", help="train an agent online with a simulated supervisor",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("task", nargs="?", help=f"task: {', '.join(TASKS)}")
    # None: not given (a resumed run refuses them); a new run resolves them to DEFAULT_ALGO / DEFAULT_SEED
    p.add_argument("--algo", default=None, help=f"algorithm: {', '.join(ALGORITHMS)} (unset: {DEFAULT_ALGO})")
    p.add_argument("--seed", type=int, default=None, help=f"seed, >= 0 (unset: {DEFAULT_SEED})")
    p.add_argument("--run-dir", default=None, help="where to write the run (default runs/TASK-ALGO-sSEED-TIME)")
    p.add_argument("--budget", type=int, default=None, help="environment-step budget (default: the task's)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a config field, e.g. --set beta=0.2")
    add_config_option(p)
    add_profile_option(p)
    p.add_argument("--resume", metavar="RUN_DIR", default=None,
                   help="continue a stopped run exactly: its run.json keeps algorithm, seed, budget, config and "
                        "supervisor rule, so the options that set them are refused (--expert says where its expert lies)")
    p.add_argument("--offline", metavar="DATASET", default=None, help="train from a recorded dataset (no environment)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    from reil.supervisors.cartpole import D_GOOD_SETS, SPEC_RULE

    sup = p.add_argument_group("the simulated CartPole supervisor (recorded in run.json; a resume uses the recorded one)")
    sup.add_argument("--d-good", default=None, choices=tuple(D_GOOD_SETS),
                     help=f"the acceptable set: the protocol's four-variable box (default, {SPEC_RULE['d_good']!r}) or the paper text's "
                          "(|x| and |theta| only); the same option as `reil bench cartpole`'s")
    sup.add_argument("--handback", type=float, default=None, metavar="SCALE",
                     help="hand back inside D_good scaled by SCALE (default 1: on the first step inside, the paper's protocol)")
    sup.add_argument("--expert", default=None, metavar="CHECKPOINT",
                     help="the supervisor's expert (default: the shipped one); with --resume, where the run's "
                          "recorded expert lies now (its SHA-256 must match)")
    from reil.cli.offline import add_offline_args

    add_offline_args(p)  # --epochs and --memory, for navigation datasets
    _add_nav_args(p)
    p.set_defaults(handler=run)


def _add_nav_args(p) -> None:
    """The navigation learner's options (`reil train nav-oa|nav-th`, `reil train --offline` on a
    navigation dataset); `--set` takes any other navigation setting there."""
    from reil.protocols.nav_settings import add_nav_options

    add_nav_options(p, preset="paper", preset_help="paper; --offline on a navigation dataset: cpu")
    p.add_argument("--episodes", type=int, default=None,
                   help="navigation: online episodes of the run (default: the task's, the paper's 100)")


def _train_nav(args) -> int | None:
    """`reil train nav-oa|nav-th` (online, the simulated supervisor; `reil.protocols.nav.run_online`)
    and `reil train --resume` of such a run; None for every other task."""
    from pathlib import Path

    from reil.data.rundir import RunDir
    from reil.errors import UserError, user_errors
    from reil.protocols.nav_settings import given_nav_options, nav_settings
    from reil.tasks import TASKS

    if args.offline:
        return None
    with user_errors():
        if args.resume:
            if not (Path(args.resume) / "run.json").is_file():
                return None  # not a run directory: `run` says so
            rd = RunDir.open(args.resume)
            if "nav" not in rd.run and not str(rd.run.get("task", "")).startswith("nav-"):
                return None
        elif args.task not in TASKS or TASKS[args.task].family != "nav":
            if args.episodes is not None or given_nav_options(args):
                raise UserError(f"--episodes and {', '.join(given_nav_options(args)) or 'the navigation options'} "
                                "are for navigation tasks (nav-oa, nav-th)")
            return None
        from reil.interaction.online import TrainingDiverged
        from reil.interaction.train import default_run_dir
        from reil.protocols.nav import NavSettings, parse_tasks, run_online

        foreign = [f for f, v in (("--d-good", args.d_good), ("--handback", args.handback), ("--expert", args.expert),
                                  ("--budget", args.budget), ("--profile", args.profile)) if v is not None]
        if foreign:
            raise UserError(f"{', '.join(foreign)}: CartPole options; a navigation run counts --episodes")
        if args.resume:
            if args.task:
                raise UserError("give either TASK or --resume RUN_DIR, not both")
            nav = rd.run.get("nav") or {}
            if nav.get("protocol") != "online":
                raise UserError(f"{rd.path} is not an online navigation run (made by "
                                f"{nav.get('protocol', 'an earlier reil')!r}); `reil teleop nav` / `reil record` "
                                "continue theirs with --run-dir")
            algo, seed, tasks, n = rd.run["algo"], int(rd.run["seed"]), nav["tasks"], int(nav["episodes"])
            settings, path = NavSettings.from_dict(nav["settings"]), rd.path
        else:
            algo, seed, tasks = args.algo, args.seed, parse_tasks(args.task)
            n = TASKS[args.task].max_episodes if args.episodes is None else args.episodes
            if n < 1:
                raise UserError(f"--episodes must be >= 1, got {n}")
            settings = nav_settings(args)
            path = args.run_dir or default_run_dir(args.task, algo, seed)
        print(f"run directory: {path}")

        def shown(run) -> None:
            if not args.no_progress:
                r = run.episodes[-1]
                print(f"episode {r['episode']}: {r['episode_length']:.0f} steps, {r['supervised_steps']:.0f} supervised, "
                      f"{'success' if r['success'] else r['failure'] or 'time limit'}", flush=True)
        try:
            run = run_online(algo, tasks, n, seed, settings, run_dir=path, progress=shown)
        except TrainingDiverged as e:
            raise UserError(str(e)) from None
    s = run.summary()
    print(f"{s['task']} {s['algo']} seed {s['seed']}: {s['successes']} of {s['episodes']} episodes successful | "
          f"supervised steps {s['supervised_steps']} | environment steps {s['env_steps']} | "
          f"wall time {s['wall_time_s']:.1f} s")
    return 0


# Options a resumed run would otherwise ignore: run.json keeps what they set, and `--resume`
# continues bit for bit. Not --budget either: a run that stopped at its budget cut its last
# episode there, so going on would not be the run a larger budget gives from the start.
RESUME_REFUSES = ("algo", "seed", "run_dir", "budget", "set", "config", "profile", "offline", "d_good", "handback",
                  "episodes", "epochs", "memory")


def _check_resume(args) -> None:
    if not args.resume:
        return
    from reil.cli.common import flag
    from reil.protocols.nav_settings import given_nav_options

    given = [flag(d) for d in RESUME_REFUSES if getattr(args, d, None) is not None] + given_nav_options(args)
    if given:
        raise UserError(f"{', '.join(given)}: options for new runs; a resumed run keeps the settings in its run.json "
                        "(algorithm, seed, budget or episodes, configuration, supervisor rule)")


def _engine_check(expert):
    """What `reil.protocols.cartpole` refuses of a CartPole run (budget below the demonstrations,
    updates between episodes, the expert checkpoint itself), checked before the run directory is made."""
    def check(run: dict) -> None:
        from reil.algorithms.config import ReILConfig

        if run["task"] != "cartpole":  # the Python loop's
            from reil.interaction.online import check_loop_config

            return check_loop_config(ReILConfig.from_dict(run["config"]))
        from reil.protocols.cartpole import make_protocol

        make_protocol(ReILConfig.from_dict(run["config"]), int(run["budget"]), expert=expert)
    return check


def _say_if_not_spec_supervisor(record: dict | None) -> None:
    from reil.supervisors.cartpole import SPEC_RULE, is_shipped_expert

    if record is None:
        return
    if {k: record[k] for k in SPEC_RULE} != SPEC_RULE:
        print(f"supervisor rule: D_good {record['d_good']!r}, hand-back scale {record['handback']} "
              "(not the paper's: a diagnostic)")
    if not is_shipped_expert(record["expert"]):
        print(f"supervisor expert: {record['expert']['path']} (not the shipped one: a diagnostic)")


def run(args) -> int:
    from reil.data.rundir import RunDir
    from reil.interaction.train import TrainingDiverged, new_run, train

    _check_resume(args)
    if not args.resume:
        args.algo = DEFAULT_ALGO if args.algo is None else args.algo
        args.seed = DEFAULT_SEED if args.seed is None else args.seed
        # the profile's fields first, then --config, then --set: the later wins
        args.overrides = {**profile_overrides(args.profile), **config_overrides(args.config, args.set)}
    navigation = _train_nav(args)
    if navigation is not None:
        return navigation
    if args.offline:
        from reil.cli.offline import run_offline

        return run_offline(args)
    with user_errors():
        if args.resume:
            if args.task:
                raise UserError("give either TASK or --resume RUN_DIR, not both")
            rd = RunDir.open(args.resume)
        else:
            if not args.task:
                raise UserError("a TASK is required (e.g. `reil train cartpole`), or --resume RUN_DIR")
            rule = {k: v for k, v in (("d_good", args.d_good), ("handback", args.handback)) if v is not None}
            rd = new_run(args.task, args.algo, args.seed, args.run_dir, args.overrides, args.budget,
                         supervisor=rule or None, expert=args.expert, check=_engine_check(args.expert))
        print(f"run directory: {rd.path}")
        _say_if_not_spec_supervisor(rd.run.get("supervisor"))
        try:
            if rd.run["task"] == "cartpole":  # the JAX engine of `reil bench cartpole`, one seed
                from reil.protocols.cartpole import train_run

                s = train_run(rd, progress=not args.no_progress, expert=args.expert)
            else:  # any other registered task: the Python interaction loop
                s = train(rd, progress=not args.no_progress, expert=args.expert)
        except TrainingDiverged as e:
            raise UserError(str(e)) from None
    status = "success" if s["success"] else ("no success within the budget" if s["finished"] else "stopped")
    print(f"{s['task']} {s['algo']} seed {s['seed']}: {status} | supervised steps {s['supervised_steps']} | "
          f"environment steps {s['env_steps']} | episodes {s['episodes']} | wall time {s['wall_time_s']:.1f} s")
    return 0
