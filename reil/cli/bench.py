"""`reil bench NAME ...`: each benchmark is a module `reil.bench.NAME` with
`add_arguments(parser)` and `run(args) -> dict`; the result is printed as one JSON object. Every
benchmark module is imported when the parser is built: one that fails to import is an error, not a
benchmark missing from `reil bench --help`."""
from __future__ import annotations

import importlib
import json

from reil.errors import UserError

BENCHES = {
    "throughput": "reil.bench.throughput",
    "cartpole": "reil.bench.cartpole",
    "model": "reil.bench.model",
    "sim": "reil.bench.sim",
    "nav": "reil.bench.nav",
}


def add_parser(sub) -> None:
    p = sub.add_parser("bench", help="benchmarks: print JSON")
    bsub = p.add_subparsers(dest="bench", metavar="NAME")
    bsub.required = True
    for name, module in BENCHES.items():
        mod = importlib.import_module(module)
        bp = bsub.add_parser(name, help=(mod.__doc__ or "").strip().splitlines()[0] if mod.__doc__ else None)
        mod.add_arguments(bp)
        bp.set_defaults(handler=lambda a, m=mod: _run(m, a))


def _run(mod, args) -> int:
    try:
        result = mod.run(args)
    except (ValueError, FileNotFoundError) as e:  # bad names, values or files: one line, not a traceback
        raise UserError(str(e)) from e
    print(json.dumps(result, indent=None, sort_keys=False))
    return 0
