"""`reil config show [--algo A] [--family cartpole|nav|general]`: every configuration field that
`--set` and `--config` take, with its type, its value for that algorithm and family, and its
one-line documentation (the field docstrings of `ReILConfig` and, for `nav`, `NavSettings`).
`--json` prints the values as one JSON object, a file `--config` reads back."""
from __future__ import annotations

import json

from reil.errors import UserError, user_errors

DERIVED = ("r_int", "r_task_min", "alpha")  # the general family derives them from the task's reward bounds


def add_parser(sub) -> None:
    p = sub.add_parser("config", help="list the configuration fields that --set and --config take")
    csub = p.add_subparsers(dest="config_command", metavar="ACTION")
    csub.required = True
    s = csub.add_parser("show", help="fields with types, values and docs")
    s.add_argument("--algo", default="reil", help="algorithm whose values to show")
    s.add_argument("--family", default="cartpole", help="hyper-parameter family: cartpole, nav or general")
    s.add_argument("--preset", default=None, help="nav: the model sizes (paper, cpu; default paper)")
    s.add_argument("--reward-bounds", default=None, metavar="LOW,HIGH",
                   help="general: the bounds of one step's task reward r_int and alpha derive from "
                        "(unset: those fields are shown as derived)")
    s.add_argument("--json", action="store_true", help="print the values as a JSON object (a --config file)")
    s.set_defaults(handler=show)


def rows(algo: str, family: str, preset: str | None = None, reward_bounds=None) -> list[dict]:
    """One dict per field: name, type, value, doc, and where it belongs (config / nav)."""
    from reil.algorithms.config import FAMILIES, GENERAL_FAMILY, ReILConfig, make_config
    from reil.algorithms.fields import field_docs, field_types, first_sentence, type_name

    if family not in FAMILIES:
        raise UserError(f"unknown family {family!r}; choose from {', '.join(FAMILIES)}")
    if preset is not None and family != "nav":
        raise UserError("--preset is for --family nav")
    if reward_bounds is not None and family != GENERAL_FAMILY:
        raise UserError("--reward-bounds is for --family general")
    derived = family == GENERAL_FAMILY and reward_bounds is None
    with user_errors():
        if family == GENERAL_FAMILY:
            config = make_config(algo, family, reward_bounds=reward_bounds if reward_bounds is not None else (0.0, 1.0))
        else:
            config = make_config(algo, family)
    out = []
    own: set[str] = set()
    if family == "nav":
        from reil.protocols.nav_settings import NavSettings

        with user_errors():
            settings = NavSettings.from_preset(preset or "paper")
        types, docs = field_types(NavSettings), field_docs(NavSettings)
        for name, tp in types.items():
            if name == "config":
                continue
            own.add(name)
            out.append({"name": name, "type": type_name(tp), "value": getattr(settings, name),
                        "doc": first_sentence(docs[name]), "of": "NavSettings"})
    types, docs = field_types(ReILConfig), field_docs(ReILConfig)
    for name, tp in types.items():
        if name == "algo" or name in own:
            continue
        value = getattr(config, name)
        out.append({"name": name, "type": type_name(tp), "value": list(value) if isinstance(value, tuple) else value,
                    "doc": first_sentence(docs[name]), "of": "ReILConfig",
                    "derived": derived and name in DERIVED})
    return out


def _bounds(text: str | None):
    if text is None:
        return None
    try:
        low, high = (float(x) for x in text.split(","))
    except ValueError:
        raise UserError(f"--reward-bounds expects LOW,HIGH, got {text!r}") from None
    return low, high


def show(args) -> int:
    table = rows(args.algo, args.family, args.preset, _bounds(args.reward_bounds))
    if args.json:
        print(json.dumps({r["name"]: r["value"] for r in table if not r.get("derived")}, indent=2))
        return 0
    print(f"# {args.algo} on the {args.family} family: --set NAME=VALUE or --config FILE (--set wins)")
    w_name = max(len(r["name"]) for r in table)
    w_type = max(len(r["type"]) for r in table)
    shown = ["derived" if r.get("derived") else json.dumps(r["value"]) for r in table]
    w_val = max(len(v) for v in shown)
    for r, v in zip(table, shown):
        print(f"{r['name']:<{w_name}}  {r['type']:<{w_type}}  {v:<{w_val}}  {r['doc']}".rstrip())
    return 0
