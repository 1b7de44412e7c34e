"""Errors a user can cause (bad names, bad values, missing files), at the bottom of the layers so
that any module may raise them: `reil.cli.main` reports a `UserError` as one line on stderr with
exit status 2, never a traceback."""
from __future__ import annotations

import contextlib
import json


class UserError(Exception):
    """A problem with the user's input: printed as one line, exit status 2."""


@contextlib.contextmanager
def user_errors():
    """Library input errors (ValueError, FileNotFoundError, run-dir errors) become UserError."""
    try:
        yield
    except UserError:
        raise
    except (ValueError, FileNotFoundError, NotADirectoryError, IsADirectoryError, PermissionError) as e:
        raise UserError(str(e)) from None


def parse_overrides(items: list[str] | None) -> dict:
    """`--set key=value` pairs; values parsed as JSON where they parse (numbers, bools, lists)."""
    out = {}
    for item in items or []:
        if "=" not in item:
            raise UserError(f"--set expects key=value, got {item!r}")
        k, v = item.split("=", 1)
        try:
            out[k.strip()] = json.loads(v)
        except json.JSONDecodeError:
            out[k.strip()] = v
    return out
