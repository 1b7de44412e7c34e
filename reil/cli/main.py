"""The `reil` command line. Each command lives in its own module under `reil.cli`, exposing
`add_parser(subparsers)`; a command's handler returns an exit code.

Errors a user can cause (bad names, bad values, missing files) are raised as `reil.errors.UserError`
and reported as one line on stderr with exit code 2 - never a traceback. An output that cannot
be written (disk full, read-only file system, no permission: any `OSError` that reaches here,
e.g. `reil.data.atomic.WriteError`) is one line naming the file, exit code 1; the files written
before it are intact (`reil.data.atomic`), so the command can be resumed once there is room.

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
    "export": "reil.cli.export",
    "robot": "reil.cli.robot",
    "config": "reil.cli.config",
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
        from reil.cli.common import check_options

        check_options(args)  # the rules an option has in every command (seeds >= 0, counts >= 1)
        return int(args.handler(args) or 0)
    except UserError as e:
        print(f"reil {args.command}: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"reil {args.command}: error: {_os_error(e)}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"reil {args.command}: interrupted", file=sys.stderr)
        return 130


def _os_error(e: OSError) -> str:
    from reil.data.atomic import WriteError

    if isinstance(e, WriteError) or not e.filename:
        return " ".join(str(e).split())
    return f"{e.filename}: {e.strerror}" if e.strerror else str(e)


if __name__ == "__main__":
    sys.exit(main())
