"""`reil export RUN_DIR --out policy.onnx [--format onnx|jax]`: the acting policy of a run alone
(no replay memory, critic or optimiser state) as an ONNX file for onnxruntime, or as a
`jax.export` artefact; `reil.load_policy` reads both (docs/export.md)."""
from __future__ import annotations

import json

from reil.cli.common import say
from reil.errors import UserError, user_errors

FORMATS = ("onnx", "jax")  # reil.models.export.FORMATS, named here so `reil --help` imports no JAX


def add_parser(sub) -> None:
    p = sub.add_parser("export", help="write a run's acting policy alone as ONNX (onnxruntime) or a jax.export file")
    p.add_argument("run_dir", help="a run directory of reil train, reil.ReIL, teleop, record or a navigation run")
    p.add_argument("--out", required=True, help="the file to write (e.g. policy.onnx)")
    p.add_argument("--format", default="onnx", dest="fmt",
                   help=f"{' or '.join(FORMATS)} (default onnx); jax: a jax.export artefact")
    p.add_argument("--task", default=None,
                   help="navigation runs of several tasks: the task whose demonstration conditions the policy "
                        "(default the run's first)")
    p.set_defaults(handler=run)


def run(args) -> int:
    if args.fmt not in FORMATS:
        raise UserError(f"unknown --format {args.fmt!r}; choose from {', '.join(FORMATS)}")
    from reil.api import export_policy

    with user_errors():
        say(f"reil export: {args.run_dir}: tracing the policy for {args.fmt}")
        meta = export_policy(args.run_dir, args.out, args.fmt, task=args.task)
    print(json.dumps({"out": str(args.out), "format": args.fmt, "family": meta["family"], "task": meta["task"],
                      "algo": meta["algo"], "trained_env_steps": meta["source"]["env_steps"]}))
    return 0
