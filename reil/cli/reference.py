"""docs/cli.md, generated from the argparse definitions: `python -m reil.cli.reference > docs/cli.md`.

`tests/test_cli_reference.py` fails when the committed file is stale, so the reference never
drifts from what `reil COMMAND --help` prints.
"""
from __future__ import annotations

import argparse
import os

WIDTH = 100  # argparse wraps to the terminal; a fixed width makes the file the same everywhere


def _subparsers(p: argparse.ArgumentParser):
    for a in p._actions:
        if isinstance(a, argparse._SubParsersAction):
            return a
    return None


def _walk(p: argparse.ArgumentParser, path: list[str]):
    yield path, p
    sub = _subparsers(p)
    if sub is not None:
        for name, child in sub.choices.items():
            yield from _walk(child, path + [name])


def cli_reference() -> str:
    os.environ["COLUMNS"] = str(WIDTH)
    from reil.cli.main import build_parser

    out = ["# Command reference", "",
           "Generated from the commands' own definitions by `python -m reil.cli.reference > docs/cli.md`;",
           "`reil COMMAND --help` prints the same.", ""]
    for path, p in _walk(build_parser(), ["reil"]):
        out += [f"## `{' '.join(path)}`", "", "```", p.format_help().rstrip(), "```", ""]
    return "\n".join(out)


if __name__ == "__main__":
    print(cli_reference(), end="")
