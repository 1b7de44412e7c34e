"""`reil eval RUN_DIR --episodes N`: run a run directory's trained agent and print one JSON line.

CartPole: without a supervisor (episode lengths, failures). Navigation: the sequence learner
with the simulated supervisor watching, as SPEC 4 evaluates offline runs (the four navigation
metrics, successes, failures); see `reil.interaction.evaluate` and `reil.protocols.nav.evaluate_run`.
Every command that writes a run directory writes one this reads. The results also go into the
run's TensorBoard as `eval/*` curves at the checkpoint's step (`--no-tensorboard`: not)."""
from __future__ import annotations

import json

from reil.cli.common import say
from reil.errors import user_errors


def add_parser(sub) -> None:
    p = sub.add_parser("eval", help="evaluate a trained agent (CartPole: no supervisor; navigation: supervisor watching)")
    p.add_argument("run_dir")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--seed", type=int, default=0, help="evaluation reset seed")
    p.add_argument("--no-tensorboard", action="store_true",
                   help="do not add the results to the run's TensorBoard (eval/* at the checkpoint's step); "
                        "for a run directory that is read-only")
    p.set_defaults(handler=run)


def run(args) -> int:
    from reil.data.rundir import RunDir
    from reil.interaction.evaluate import evaluate, log_eval
    from reil.protocols.nav import evaluate_run, is_nav_run

    with user_errors():
        rd = RunDir.open(args.run_dir)
        # stderr, so stdout stays one JSON line; the first episode waits for JAX to compile
        say(f"reil eval: {rd.path}: loading the checkpoint, compiling the policy, then {args.episodes} "
            "episodes")
        r = (evaluate_run if is_nav_run(rd) else evaluate)(rd, args.episodes, args.seed)
    if not args.no_tensorboard:
        log_eval(rd, r)  # a file that cannot be written: one line, exit 1 (reil.cli.main)
    print(json.dumps(r))
    return 0
