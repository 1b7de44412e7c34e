"""Helpers shared by the CLI commands. `UserError` and the `--set` / `--config` parsers have their
home in `reil.errors` (any layer may raise a `UserError`); re-exported here.

`check_options` holds the rules that an option has in every command that takes it (`MINIMUM`):
`reil.cli.main` applies them to every command's arguments before its handler runs, so `--seed -1`
is refused alike by `reil train`, `reil train --offline`, `reil record` and the benchmarks."""
import sys

from reil.errors import UserError, config_overrides, parse_overrides, read_config_file, user_errors  # noqa: F401

# argparse dest -> the least value it may take, in every command that has the option (None: unset)
MINIMUM = {
    "seed": 0, "first_seed": 0,  # seeds derive every random stream (reil.interaction.seeding): >= 0
    "seeds": 1, "budget": 1, "episodes": 1, "eval_episodes": 1, "train_episodes": 0, "epochs": 0,
    "offline_epochs": 0, "memory": 1, "max_steps": 1, "jobs": 1, "chunk": 1, "success_len": 1, "trials": 1,
    "repeats": 1, "seed_group": 0,
}


def flag(dest: str) -> str:
    return "--" + dest.replace("_", "-")


def check_options(args) -> None:
    """`MINIMUM`'s rules on a parsed command line: one `UserError` line for the first option broken."""
    for dest, least in MINIMUM.items():
        v = getattr(args, dest, None)
        if isinstance(v, int) and not isinstance(v, bool) and v < least:
            raise UserError(f"{flag(dest)} must be >= {least}, got {v}")


def add_config_option(p) -> None:
    """`--config FILE` beside a command's `--set`."""
    p.add_argument("--config", metavar="FILE", default=None,
                   help="a JSON or YAML mapping of configuration fields (`reil config show` lists them); "
                        "--set wins over it")


def add_session_options(p, *, dataset: str, run_dir: str, set_help: str) -> None:
    """The options of a session a person supervises and records (`reil teleop`, `reil robot`):
    the dataset appended to, the learner's run directory, its algorithm, seed and fields."""
    from reil.algorithms.config import ALGORITHMS

    p.add_argument("--dataset", default=None, help=f"Minari dataset id or path (default {dataset}); appended")
    p.add_argument("--run-dir", default=None, help=f"learner run directory (default {run_dir}; an existing one "
                                                   f"is resumed)")
    p.add_argument("--algo", default="reil", help=f"algorithm: {', '.join(ALGORITHMS)}")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help=set_help)
    p.add_argument("--config", metavar="FILE", default=None,
                   help="a JSON or YAML mapping of the same fields (`reil config show`); --set wins over it")


def add_profile_option(p) -> None:
    """`--profile NAME` (`reil.algorithms.config.PROFILES`): config fields set before `--config`
    and `--set`. None when not given, so that `--resume` can refuse it."""
    from reil.algorithms.config import DEFAULT_PROFILE, PROFILES

    p.add_argument("--profile", default=None, choices=tuple(PROFILES),
                   help=f"'{DEFAULT_PROFILE}' (default): the paper's equations; 'authors': every place where the "
                        "authors' CartPole code reads them otherwise, as config switches (`reil config show` "
                        "lists them; --config and --set win over the profile)")


def profile_overrides(name: str | None) -> dict:
    from reil.algorithms.config import DEFAULT_PROFILE, PROFILES

    return dict(PROFILES[DEFAULT_PROFILE if name is None else name])


def say(message: str) -> None:
    """What a long step is doing, on stderr, before it goes quiet (compiling, loading, training).
    Only on a terminal: in a pipe or a log stderr carries errors alone, one line each."""
    if sys.stderr.isatty():
        print(message, file=sys.stderr, flush=True)
