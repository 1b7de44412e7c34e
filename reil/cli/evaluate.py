"""`reil eval RUN_DIR --episodes N`: run the trained agent without a supervisor."""
from __future__ import annotations

import json

from reil.cli.common import user_errors


def add_parser(sub) -> None:
    p = sub.add_parser("eval", help="evaluate a trained agent without a supervisor")
    p.add_argument("run_dir")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--seed", type=int, default=0, help="evaluation reset seed")
    p.set_defaults(handler=run)


def run(args) -> int:
    from reil.data.rundir import RunDir
    from reil.interaction.evaluate import evaluate

    with user_errors():
        r = evaluate(RunDir.open(args.run_dir), args.episodes, args.seed)
    print(json.dumps(r))
    return 0
