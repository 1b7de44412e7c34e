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


ALGO_KEY = "algo is not a configuration field to set: name the algorithm with --algo"


def parse_overrides(items: list[str] | None) -> dict[str, str]:
    """`--set key=value` pairs as `{key: text}`. The text is typed by the field it sets, not by
    how it looks (`reil.algorithms.fields`: `bc=False` is False, `batch_size=2.5` an error), where
    the configuration is built."""
    out = {}
    for item in items or []:
        if "=" not in item:
            raise UserError(f"--set expects key=value, got {item!r}")
        k, v = item.split("=", 1)
        k = k.strip()
        if not k:
            raise UserError(f"--set expects key=value, got {item!r}")
        if k == "algo":
            raise UserError(ALGO_KEY)
        out[k] = v.strip()
    return out


def read_config_file(path: str | None) -> dict:
    """`--config FILE`: a JSON object, or a YAML mapping (`.yaml`/`.yml`), of field values; {} for None."""
    if path is None:
        return {}
    from pathlib import Path

    p = Path(path)
    if not p.is_file():
        raise UserError(f"--config: no such file {path}")
    text = p.read_text()
    try:
        if p.suffix.lower() in (".yaml", ".yml"):
            import yaml  # PyYAML (a dependency in pyproject.toml)

            data = yaml.safe_load(text)
        else:
            data = json.loads(text)
    except Exception as e:  # noqa: BLE001 - any parse failure is the file's
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise UserError(f"--config {path}: not valid {'YAML' if p.suffix.lower() in ('.yaml', '.yml') else 'JSON'}: {first}") from None
    if data is None:
        data = {}
    if not isinstance(data, dict) or not all(isinstance(k, str) for k in data):
        raise UserError(f"--config {path}: expected a mapping of field names to values, got {type(data).__name__}")
    if "algo" in data:
        raise UserError(ALGO_KEY)
    return data


def config_overrides(config_file: str | None, items: list[str] | None) -> dict:
    """The overrides of `--config FILE` then `--set key=value` (`--set` wins)."""
    return {**read_config_file(config_file), **parse_overrides(items)}
