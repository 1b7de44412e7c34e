"""Typed fields of the configuration dataclasses (`ReILConfig`, the navigation `NavSettings`).

Each field's annotation is its type, and the one rule for what a value of it may be, wherever
the value comes from: `--set key=value` text, a `--config` JSON/YAML file, `run.json`, or a
Python call. `coerce(cls, name, value)` turns a value into the field's type or raises one
ValueError line naming the field:

- `bool`: True/False, 1/0, or the text true/false/True/False/1/0; nothing else (`"no"` is refused,
  not read as true).
- `int`: an integer, or an integer-valued number (`1e5`); never 2.5, "abc" or a bool. Within
  int32: the learners count and index with int32 arrays.
- `float`: a finite number; inf and nan are refused for every field (no field documents a use).
- `Literal[...]`: one of the listed strings (a text value may carry JSON quotes).
- `tuple[int, ...]`: a list of integers (`[64,64]` or `64,64`), each an `int` as above.
- `dict`: a JSON object.

Ranges and relations between fields stay with each dataclass (`reil.algorithms.config.validate`,
`NavSettings.__post_init__`); the documentation of a field is the string literal right after it
(`field_docs`, read with `ast`), which `reil config show` lists.
"""
from __future__ import annotations

import ast
import dataclasses
import difflib
import functools
import inspect
import json
import math
import numbers
import re
import textwrap
import typing

import numpy as np

INT32_MAX = 2**31 - 1
_TRUE, _FALSE = ("true", "True", "1"), ("false", "False", "0")


@functools.lru_cache(maxsize=None)
def field_types(cls) -> dict[str, object]:
    """`{name: type}` of a dataclass's fields, annotations resolved."""
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)}


def type_name(tp) -> str:
    """How `reil config show` and the errors write a field's type."""
    if typing.get_origin(tp) is typing.Literal:
        return "|".join(typing.get_args(tp))
    if typing.get_origin(tp) is tuple:
        return f"list[{type_name(typing.get_args(tp)[0])}]"
    return getattr(tp, "__name__", str(tp))


def choices(tp) -> tuple[str, ...] | None:
    return typing.get_args(tp) if typing.get_origin(tp) is typing.Literal else None


def _fail(name: str, what: str, value) -> typing.NoReturn:
    raise ValueError(f"{name} must be {what}, got {value!r}")


def _as_int(name: str, v):
    if isinstance(v, str):
        s = v.strip()
        try:
            v = int(s)
        except ValueError:
            try:
                v = float(s)
            except ValueError:
                _fail(name, "an integer", s)
    if isinstance(v, bool) or not isinstance(v, numbers.Real):
        _fail(name, "an integer", v)
    if not isinstance(v, numbers.Integral):
        if not (math.isfinite(v) and float(v).is_integer()):
            _fail(name, "an integer", v)
    v = int(v)
    if abs(v) > INT32_MAX:
        _fail(name, f"an integer of at most {INT32_MAX} in size (int32)", v)
    return v


def _as_float(name: str, v):
    if isinstance(v, str):
        try:
            v = float(v.strip())
        except ValueError:
            _fail(name, "a number", v.strip())
    if isinstance(v, bool) or not isinstance(v, numbers.Real):
        _fail(name, "a number", v)
    v = float(v)
    if not math.isfinite(v):
        _fail(name, "a finite number", v)
    return v


def _as_bool(name: str, v):
    if isinstance(v, str):
        s = v.strip()
        if s in _TRUE or s in _FALSE:
            return s in _TRUE
        _fail(name, "a boolean (true/false, True/False or 1/0)", s)
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, numbers.Integral) and not isinstance(v, bool) and int(v) in (0, 1):
        return bool(int(v))
    _fail(name, "a boolean (true/false, True/False or 1/0)", v)


def _as_str(name: str, v):
    if not isinstance(v, str):
        _fail(name, "a string", v)
    s = v.strip()
    if len(s) >= 2 and s[0] == s[-1] == '"':
        try:
            s = json.loads(s)
        except json.JSONDecodeError:
            pass
    return s


def coerce_value(name: str, tp, v):
    """`v` as a value of type `tp` (the rules in the module docstring), or ValueError."""
    origin = typing.get_origin(tp)
    if tp is bool:
        return _as_bool(name, v)
    if tp is int:
        return _as_int(name, v)
    if tp is float:
        return _as_float(name, v)
    if tp is str:
        return _as_str(name, v)
    if origin is typing.Literal:
        s = _as_str(name, v) if isinstance(v, str) else v
        if s not in typing.get_args(tp):
            _fail(name, f"one of {', '.join(typing.get_args(tp))}", s)
        return s
    if origin is tuple:
        item = typing.get_args(tp)[0]
        what, given = f"a list of {type_name(item)}s, e.g. [64,64]", v
        if isinstance(v, str):
            s = given = v.strip()
            try:
                v = json.loads(s) if s.startswith("[") else s.replace(",", " ").split()
            except json.JSONDecodeError:
                _fail(name, what, s)
        if not isinstance(v, (list, tuple)):
            _fail(name, what, given)
        out = []
        for x in v:
            try:
                out.append(coerce_value(name, item, x))
            except ValueError:
                _fail(name, what, given if isinstance(given, str) else list(v))
        return tuple(out)
    if tp is dict:
        if isinstance(v, str):
            try:
                v = json.loads(v)
            except json.JSONDecodeError:
                pass
        if not isinstance(v, dict):
            _fail(name, "a JSON object", v)
        return dict(v)
    return v


def coerce(cls, name: str, value):
    """`value` as the type of `cls`'s field `name`."""
    return coerce_value(name, field_types(cls)[name], value)


def unknown_names(given, valid, what: str = "config field") -> str:
    """One line for names that are not fields: each with its closest valid names, then the list."""
    valid = sorted(valid)
    parts = []
    for n in sorted(given):
        close = difflib.get_close_matches(n, valid, n=3, cutoff=0.6)
        parts.append(f"{n} (did you mean {' or '.join(close)}?)" if close else n)
    return f"unknown {what}(s) {', '.join(parts)}; valid: {', '.join(valid)}"


def coerce_fields(cls, values: dict, *, exclude: tuple[str, ...] = (), what: str = "config field") -> dict:
    """`values` with each one coerced to its field's type; an unknown name (or one of `exclude`)
    is a ValueError listing the valid ones."""
    types = field_types(cls)
    valid = set(types) - set(exclude)
    unknown = set(values) - valid
    if unknown:
        raise ValueError(unknown_names(unknown, valid, what))
    return {k: coerce_value(k, types[k], v) for k, v in values.items()}


@functools.lru_cache(maxsize=None)
def field_docs(cls) -> dict[str, str]:
    """`{name: docstring}` of a dataclass's fields: the string literal under each field's line
    in the class source (the CleanRL convention config.py follows); "" where there is none."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    body = tree.body[0].body
    docs = {}
    for node, after in zip(body, body[1:] + [None]):
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            text = ""
            if isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant) and isinstance(after.value.value, str):
                text = inspect.cleandoc(after.value.value)
            docs[node.target.id] = text
    return {f.name: docs.get(f.name, "") for f in dataclasses.fields(cls)}


def first_sentence(doc: str) -> str:
    """A docstring's first line of prose, joined across its wrapped lines."""
    para = " ".join(doc.split("\n\n")[0].split())
    m = re.search(r"(?<!e\.g)(?<!i\.e)\. ", para)
    return para if m is None else para[:m.start() + 1]


__all__ = ["coerce", "coerce_value", "coerce_fields", "field_types", "field_docs", "type_name", "choices",
           "unknown_names", "first_sentence", "INT32_MAX"]
