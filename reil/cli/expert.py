"""`reil expert train cartpole`: train the simulated supervisor's TD3 expert (and `reil expert check`,
`reil expert lqr`, `reil expert import`)."""
from __future__ import annotations

import json
import sys

from reil.algorithms.config import ACTIVATIONS, NOISE_FORMS  # plain data, no JAX: the parser stays quick
from reil.errors import UserError, parse_overrides, user_errors


def add_parser(sub) -> None:
    p = sub.add_parser("expert", help="the simulated supervisor's expert policy")
    esub = p.add_subparsers(dest="expert_cmd", metavar="ACTION")
    esub.required = True
    t = esub.add_parser("train", help="train the expert with plain TD3 (no interventions) until it balances from "
                                      "reset, recovers edge states and hands back parked carts")
    t.add_argument("task", choices=["cartpole"])
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--max-steps", type=int, default=150_000)
    t.add_argument("--out", default=None, help="checkpoint path (default: the packaged expert)")
    t.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a field of the expert's TD3 settings (EXPERT_TD3), e.g. --set actor_lr=1e-4; "
                        "recorded in the checkpoint's metadata")
    t.add_argument("--upright-target", type=float, default=None, metavar="MAX",
                   help="a fourth target: mean |action| near upright (`reil expert check`'s upright_mean_abs_action) "
                        "at most MAX, for smooth labels; default: none (the paper's protocol)")
    t.set_defaults(handler=_train)
    q = esub.add_parser("lqr", help="write a saturated LQR controller as an expert checkpoint (not the paper's TD3 "
                                    "expert: a model-based supervisor for diagnostics, or to start without training one)")
    q.add_argument("task", choices=["cartpole"])
    q.add_argument("--out", required=True, help="checkpoint path; give it to --expert or `reil expert check --path`")
    q.set_defaults(handler=_lqr)
    i = esub.add_parser("import", help="convert a PyTorch actor's state dict (torch.save(actor.state_dict(), PATH), "
                                       "nn.Linear layers with an activation between them and tanh at the end, e.g. "
                                       "the authors' CartPole expert) to an expert checkpoint; torch is not needed")
    i.add_argument("path", metavar="PATH.pth", help="the state dict, in torch.save's zip format (torch >= 1.6)")
    i.add_argument("--out", required=True, help="checkpoint path (its sidecar is the same name with .json); give it "
                                                "to --expert or `reil expert check --path`")
    i.add_argument("--activation", choices=ACTIVATIONS, default="silu",
                   help="the activation between the layers (a state dict does not record it); default silu, the "
                        "authors' NNActor's")
    i.set_defaults(handler=_import)
    c = esub.add_parser("check", help="how many of N seeded trials the expert balances for 3000 steps, how many "
                                      "of 200 edge-of-D_good states it recovers, how many of 100 parked carts it "
                                      "hands back within 50 steps, and how hard it pushes near upright")
    c.add_argument("task", choices=["cartpole"])
    c.add_argument("--trials", type=int, default=100)
    c.add_argument("--path", default=None)
    c.add_argument("--noise", type=float, default=0.0, metavar="STD",
                   help="Gaussian noise added to the expert's actions (the protocol adds 0.2 to the supervisor's: "
                        "does the expert still recover under it?); default 0: deterministic")
    c.add_argument("--noise-form", choices=NOISE_FORMS, default="additive",
                   help="how --noise acts (ReILConfig.exploration_noise_form): 'additive', clip(a + STD N(0,1)); "
                        "'mixture', the authors' (1 - STD) a + STD U(-1, 1)")
    c.set_defaults(handler=_check)


def _train(args) -> int:
    from reil.supervisors.cartpole import expert_path
    from reil.experts.train_expert import train_cartpole_expert

    if args.max_steps < 1:
        raise UserError(f"--max-steps must be >= 1, got {args.max_steps}")
    out = args.out or expert_path()
    with user_errors():
        from reil.algorithms.config import typed_overrides

        r = train_cartpole_expert(out, seed=args.seed, max_steps=args.max_steps,
                                  overrides=typed_overrides(parse_overrides(args.set)),
                                  upright_target=args.upright_target)
    print(json.dumps({"checkpoint": str(out), **r}))
    if not r.get("met_targets"):
        # the best checkpoint so far is still written, but it is not an expert the protocol can use
        print(f"reil: the expert did not meet its targets within --max-steps {args.max_steps}; "
              "the best checkpoint so far is at the path above", file=sys.stderr)
        return 1
    return 0


def _lqr(args) -> int:
    from reil.experts.train_expert import write_lqr_expert

    with user_errors():
        record = write_lqr_expert(args.out)
    print(json.dumps({"checkpoint": str(args.out), **record}))
    return 0


def _import(args) -> int:
    import hashlib
    from pathlib import Path

    from reil.models.torch_state import actor_params, linear_chain, read_state_dict

    src, out = Path(args.path), Path(args.out)
    if out.suffix == ".json":
        raise UserError(f"--out {out}: the checkpoint's sidecar is NAME.json, so the checkpoint cannot be one; "
                        "name it e.g. NAME.msgpack")
    if out.resolve() == src.resolve():
        raise UserError(f"--out {out} is the file being imported")
    with user_errors():
        layers = linear_chain(read_state_dict(src), str(src))
    from reil.models.mlp import Actor
    from reil.models.policy import actor_meta, save_policy

    shapes = [{"name": l.name, "weight": list(l.weight.shape), "bias": list(l.bias.shape)} for l in layers]
    actor = Actor(act_dim=int(layers[-1].weight.shape[0]), hidden=tuple(int(l.weight.shape[0]) for l in layers[:-1]),
                  activation=args.activation, squash="tanh", low=-1.0, high=1.0)
    made = {"command": "reil expert import", "source": str(src),
            "source_sha256": hashlib.sha256(src.read_bytes()).hexdigest(), "torch_layers": shapes,
            "obs_dim": int(layers[0].weight.shape[1])}
    save_policy(out, actor_params(layers), actor_meta(actor, trained_with=made))
    print(json.dumps({"checkpoint": str(out), "sidecar": str(out.with_suffix(".json")), "source": str(src),
                      "layers": shapes, "obs_dim": made["obs_dim"], "act_dim": actor.act_dim,
                      "hidden": list(actor.hidden), "activation": actor.activation, "squash": actor.squash}))
    return 0


def _check(args) -> int:
    from reil.models.policy import load_policy
    from reil.supervisors.cartpole import expert_path
    from reil.experts.train_expert import expert_report

    if args.trials < 1:
        raise UserError(f"--trials must be >= 1, got {args.trials}")
    if not args.noise >= 0.0:
        raise UserError(f"--noise must be >= 0, got {args.noise}")
    if args.noise_form == "mixture" and args.noise > 1.0:
        raise UserError(f"--noise is a weight in [0, 1] with --noise-form mixture, got {args.noise}")
    with user_errors():
        params, meta, _ = load_policy(args.path or expert_path())
    from reil.models.policy import actor_from_meta

    act_fn = actor_from_meta(meta).apply
    print(json.dumps(expert_report(act_fn, params, args.trials, args.noise, args.noise_form)))
    return 0
