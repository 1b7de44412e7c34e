"""The `reil` command line. Each command lives in its own module under `reil.cli`, exposing
`add_parser(subparsers)`; a command's handler returns an exit code.

Errors a user can cause (bad names, bad values, missing files) are raised as `reil.errors.UserError`
and reported as one line on stderr with exit code 2 - never a traceback.

Every command module is imported when the parser is built: one that fails to import is an error,
never a command silently missing from `reil --help`. So that `reil --help` stays quick, command
modules keep their heavy imports (JAX, MuJoCo) inside their handlers.
"""
from __future__ import annotations

import argparse
import importlib
import sys

from reil.errors import UserError  # also re-exported: some commands still import it from here

# command name -> module, in `reil --help`'s order
COMMANDS = {
    "train": "reil.cli.train",
    "eval": "reil.cli.evaluate",
    "expert": "reil.cli.expert",
    "bench": "reil.cli.bench",
    "teleop": "reil.cli.teleop",
    "record": "reil.cli.record",
    "run": "reil.cli.run_tasks",
}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="reil", description="Train an agent by correcting it (ReIL).")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for module in COMMANDS.values():
        importlib.import_module(module).add_parser(sub)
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
    sys.exit(main())
