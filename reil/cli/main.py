"""The `reil` command line. Each command lives in its own module under `reil.cli`, exposing
`add_parser(subparsers)`; a command's handler returns an exit code.

Errors a user can cause (bad names, bad values, missing files) are raised as `UserError` and
reported as one line on stderr with exit code 2 - never a traceback.
"""
from __future__ import annotations

import argparse
import importlib
import sys

# command name -> module; a module that is not present yet reports itself as unavailable.
COMMANDS = {
    "train": "reil.cli.train",
    "eval": "reil.cli.evaluate",
    "expert": "reil.cli.expert",
    "bench": "reil.cli.bench",
    "teleop": "reil.cli.teleop",
    "record": "reil.cli.record",
    "run": "reil.cli.run_tasks",
}


class UserError(Exception):
    """A problem with the user's input: printed as one line, exit status 2."""


def import_optional(module: str):
    """The module, or None where it is not part of this installation (a missing dependency of
    a present module still raises)."""
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as e:
        if e.name != module:
            raise
        return None


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="reil", description="Train an agent by correcting it (ReIL).")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for module in COMMANDS.values():
        mod = import_optional(module)
        if mod is not None:
            mod.add_parser(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.handler(args) or 0)
    except UserError as e:
        print(f"reil {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"reil {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    # run through the package module, so UserError is the class the commands raise
    from reil.cli.main import main as _main

    sys.exit(_main())
