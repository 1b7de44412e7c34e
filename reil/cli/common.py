"""Helpers shared by the CLI commands: turning library errors into one-line user errors."""
from __future__ import annotations

import contextlib
import json

from reil.cli.main import UserError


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
