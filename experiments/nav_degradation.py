#!/usr/bin/env python3
"""Does ReIL online on obstacle avoidance still degrade after episode 70 when the learner is the
authors' (issue 25, item 6)? Runs `reil.protocols.nav.run_online` (ReIL, OA, 100 episodes, the
`cpu` preset of docs/results/nav) three ways, one after the other:

- `now`: as `docs/results/nav/oa-online-100/` was made (same seed, same settings);
- `bc-raw`: the authors' BC error `||pi(s) - a||` unsquared and raw actions into the critics
  (`--set bc_form=euclidean --set critic_action=raw`);
- `bc-raw-schedule`: that plus the authors' schedule (`schedule=authors`, `batch_size=1`: every
  stored episode visited per epoch with the recency decay `exp(-0.005 visits)`, one sequence a
  minibatch, an actor update after every critic update).

Each variant is one run directory `OUT/VARIANT` (checkpointed after every episode: run the same
command again and it continues where it stopped; a finished variant is skipped). Each episode's
metrics row gets `probe/q_params` and `probe/bc_params`: the global norms of the gradients of the
actor loss's Q part (`alpha Q(s, pi(s))`) and BC part with respect to the actor's parameters, on
8 sequences drawn from the memory with a key of their own (the run's draws are untouched); the
learner's own rows carry `grads/q_action` and `grads/bc_action` (the same two parts' gradients
with respect to the actions, from the episode's last update). `OUT/summary.json` and
`OUT/summary.md`, rewritten after every episode: per 10 episodes, per variant, successes, the
nav metrics (supervised steps, episode length, action error, angular acceleration), Q and the
four gradient norms.

    nohup nice -n 10 python experiments/nav_degradation.py --out runs/nav-degradation \\
        > runs/nav-degradation/log.txt 2>&1 &
    python experiments/nav_degradation.py --out runs/nav-degradation --summary-only
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

VARIANTS: dict[str, dict] = {
    "now": {},
    "bc-raw": dict(bc_form="euclidean", critic_action="raw"),
    "bc-raw-schedule": dict(bc_form="euclidean", critic_action="raw", schedule="authors", batch_size=1),
}
PROBE_BATCH = 8
"""Sequences of the gradient-norm probe, the same for every variant (their minibatches differ)."""
BLOCK = 10
ROW_KEYS = ("supervised_steps", "episode_length", "action_error", "angular_acceleration")
"""The per-episode metrics docs/results/nav reports (`reil.metrics.nav.METRICS`)."""
LEARNER_KEYS = ("values/q", "losses/bc", "losses/critic", "grads/q_action", "grads/bc_action",
                "probe/q_params", "probe/bc_params")


def parse(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, help="folder of the variants' run directories and the summary")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--task", default="oa", choices=("oa", "th"))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--variants", default=",".join(VARIANTS), help=f"comma-separated, in order ({', '.join(VARIANTS)})")
    p.add_argument("--summary-only", action="store_true", help="write the summary from the run directories, run nothing")
    args = p.parse_args(argv)
    args.variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    bad = [v for v in args.variants if v not in VARIANTS]
    if bad or not args.variants:
        p.error(f"unknown variant(s) {', '.join(bad) or args.variants}; choose from {', '.join(VARIANTS)}")
    if args.episodes < 1:
        p.error("--episodes must be >= 1")
    return args


def settings_of(variant: str):
    from reil.protocols.nav_settings import NavSettings

    return NavSettings.from_preset("cpu", **VARIANTS[variant])


def probe(seed: int):
    """`extra` for `run_online`: the parameter-space gradient norms on `PROBE_BATCH` sequences."""
    import jax

    from reil.algorithms.sequence import sequence_memory_sample

    base = jax.random.PRNGKey(10_000 + seed)

    def extra(run) -> dict:
        i = len(run.episodes) - 1
        batch = sequence_memory_sample(run.memory, jax.random.fold_in(base, i), PROBE_BATCH)
        return {f"probe/{k.split('/')[1]}": float(v) for k, v in run.learner.actor_gradient_norms(run.state, batch).items()}

    return extra


def run_variant(args, variant: str) -> None:
    from reil.protocols.nav import run_online

    out = Path(args.out) / variant
    if (out / "summary.json").exists():  # finished: its checkpoint may be left out of a resume archive
        print(f"[{variant}] finished, skipped", flush=True)
        return
    t0 = time.perf_counter()

    def progress(run):
        r = run.episodes[-1]
        m = run.metrics
        print(f"[{variant}] episode {r['episode']:3d}: success {int(bool(r['success']))} steps {r['episode_length']:.0f} "
              f"supervised {r['supervised_steps']:.0f} Q {m.get('values/q', float('nan')):.2f} "
              f"dQ/da {m.get('grads/q_action', float('nan')):.2e} dBC/da {m.get('grads/bc_action', float('nan')):.2e} "
              f"train {r['train_wall_s']:.1f} s, {time.perf_counter() - t0:.0f} s in this process", flush=True)
        write_summary(args)

    print(f"[{variant}] settings {settings_of(variant).to_dict()}", flush=True)
    run_online("reil", [args.task], args.episodes, seed=args.seed, settings=settings_of(variant),
               progress=progress, run_dir=out, extra=probe(args.seed))
    write_summary(args)


def read_rows(path: Path) -> list[dict]:
    """A run directory's metrics rows, last row per episode (a resumed run may repeat one)."""
    f = path / "metrics.jsonl"
    if not f.exists():
        return []
    rows = {}
    for line in f.read_text().splitlines():
        if line.strip():
            r = json.loads(line)
            rows[int(r["episode"])] = r
    return [rows[k] for k in sorted(rows)]


def _mean(xs):
    xs = [float(x) for x in xs if x is not None and not (isinstance(x, float) and math.isnan(x))]
    return sum(xs) / len(xs) if xs else None


def blocks(rows: list[dict]) -> list[dict]:
    """Per 10 episodes: successes, the nav metrics' means, the learner's metrics' means."""
    out = []
    for start in range(0, len(rows), BLOCK):
        chunk = rows[start:start + BLOCK]
        proto = [r.get("row", {}) for r in chunk]
        b = {"episodes": f"{start}-{start + len(chunk) - 1}", "n": len(chunk),
             "successes": sum(bool(p.get("success")) for p in proto)}
        b.update({k: _mean(p.get(k) for p in proto) for k in ROW_KEYS})
        b.update({k: _mean(r.get(k) for r in chunk) for k in LEARNER_KEYS})
        out.append(b)
    return out


def write_summary(args) -> dict:
    out = Path(args.out)
    summary = {"task": args.task, "episodes": args.episodes, "seed": args.seed, "preset": "cpu",
               "block": BLOCK, "variants": {}}
    for v in VARIANTS:
        rd = out / v
        rows = read_rows(rd)
        if not rows and v not in args.variants:
            continue
        summary["variants"][v] = {"overrides": VARIANTS[v], "episodes_done": len(rows),
                                  "finished": (rd / "summary.json").exists(),
                                  "wall_time_s": rows[-1].get("wall_time_s") if rows else None,
                                  "blocks": blocks(rows)}
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    (out / "summary.md").write_text(markdown(summary))
    return summary


def _fmt(x, spec):
    return "-" if x is None else format(x, spec)


def markdown(summary: dict) -> str:
    lines = [f"# ReIL online, nav-{summary['task']}, {summary['episodes']} episodes, `cpu` preset, seed {summary['seed']}",
             "", "Per block of 10 episodes: successes, supervised steps / episode, steps / episode, action error, "
             "angular acceleration, mean Q, BC loss; gradient norms of the actor loss's Q part and BC part with respect "
             "to the actions (`grads/*_action`, the episode's last update) and the actor's parameters (`probe/*_params`, "
             "8 sequences after the episode's training).", ""]
    head = "| episodes | success | supervised | steps | action error | ang. acc. | Q | BC loss | dQ/da | dBC/da | dQ/dθ | dBC/dθ |"
    for v, s in summary["variants"].items():
        state = "finished" if s["finished"] else f"{s['episodes_done']} of {summary['episodes']} episodes, not finished"
        wall = s["wall_time_s"]
        lines += [f"## `{v}` ({state}; {_fmt(wall, '.0f')} s)", "", f"overrides of the `cpu` preset: `{s['overrides'] or 'none'}`",
                  "", head, "|" + "---|" * 12]
        for b in s["blocks"]:
            lines.append(f"| {b['episodes']} | {b['successes']}/{b['n']} | {_fmt(b['supervised_steps'], '.1f')} | "
                         f"{_fmt(b['episode_length'], '.1f')} | {_fmt(b['action_error'], '.3f')} | "
                         f"{_fmt(b['angular_acceleration'], '.3f')} | {_fmt(b['values/q'], '.2f')} | "
                         f"{_fmt(b['losses/bc'], '.4f')} | {_fmt(b['grads/q_action'], '.2e')} | "
                         f"{_fmt(b['grads/bc_action'], '.2e')} | {_fmt(b['probe/q_params'], '.2e')} | "
                         f"{_fmt(b['probe/bc_params'], '.2e')} |")
        lines.append("")
    return "\n".join(lines)


def main(argv=None) -> int:
    args = parse(argv)
    if args.summary_only:
        write_summary(args)
        print((Path(args.out) / "summary.md").read_text())
        return 0
    for v in args.variants:
        run_variant(args, v)
    return 0


if __name__ == "__main__":
    sys.exit(main())
