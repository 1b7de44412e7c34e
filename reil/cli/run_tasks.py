"""`reil run --tasks oa,th,...`: one multi-task MimeticSNAIL agent runs a queue of navigation
tasks; the next task starts by itself as soon as the agent raises `f_tf` (`P(f_tf) > 0.5`)
or the supervisor signals `f_s` (`reil.interaction.nav_online.run_task_queue`).

The agent is trained first, online, for `--train-episodes` episodes alternating the queue's
tasks, each conditioned on that task's whole-task supervisor demonstration (the demonstration
tells it which task it is doing); the queue then gives each task its demonstration. Prints one
JSON object per task of the queue.
"""
from __future__ import annotations

import json

from reil.cli.main import UserError


def add_parser(sub) -> None:
    p = sub.add_parser("run", help="run a queue of navigation tasks with one multi-task agent (prints JSON)")
    p.add_argument("--tasks", required=True, help="comma-separated queue, e.g. oa,th,oa")
    p.add_argument("--algo", default="reil")
    p.add_argument("--train-episodes", type=int, default=0, help="online training episodes before the queue runs")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threshold", type=float, default=0.5, help="P(f_tf) above which the agent ends a task")
    p.add_argument("--latent", type=int, default=100)
    p.add_argument("--tc-length", type=int, default=75)
    p.add_argument("--tc-filters", type=int, default=30)
    p.add_argument("--critic-hidden", type=int, default=100)
    p.add_argument("--batch", type=int, default=None)
    p.add_argument("--epochs-per-episode", type=int, default=None)
    p.set_defaults(handler=handler)


def parse_queue(text: str) -> list[str]:
    from reil.interaction.nav_online import NAV_ENVS

    names = [t.strip().removeprefix("nav-") for t in text.split(",") if t.strip()]
    bad = [t for t in names if t not in NAV_ENVS]
    if not names or bad:
        raise UserError(f"unknown task(s) {', '.join(bad) or repr(text)}; choose from {', '.join(NAV_ENVS)}")
    return names


def handler(args) -> int:
    from reil.interaction.nav_online import (
        NavSettings, SequenceAgent, make_env, run_online, run_task_queue, _supervisor,
    )

    queue = parse_queue(args.tasks)
    if args.train_episodes < 0 or not 0.0 < args.threshold < 1.0:
        raise UserError("--train-episodes must be >= 0 and --threshold in (0, 1)")
    try:
        settings = NavSettings(latent=args.latent, tc_length=args.tc_length, tc_filters=args.tc_filters,
                               critic_hidden=args.critic_hidden, batch_size=args.batch,
                               epochs_per_episode=args.epochs_per_episode, demo="expert")
        trained = run_online(args.algo, list(dict.fromkeys(queue)), args.train_episodes, args.seed, settings,
                             train=args.train_episodes > 0)
    except ValueError as e:
        raise UserError(str(e)) from None
    envs = {t: make_env(t) for t in dict.fromkeys(queue)}
    agent = SequenceAgent(trained.learner.policy(trained.state, capacity=settings.seq_len))
    try:
        rows = run_task_queue([(t, envs[t], trained.demos[t]) for t in queue], agent, _supervisor(),
                              seed=1_000_000 + args.seed, threshold=args.threshold)
    finally:
        for e in envs.values():
            e.close()
    for r in rows:
        print(json.dumps(r))
    return 0
