"""Named tasks: which environment, which supervisor, which hyper-parameter table, when a run
ends. `reil train TASK`, `reil eval`, `reil record` and the benchmarks look tasks up here."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable


@dataclass(frozen=True)
class Task:
    name: str
    env_id: str
    family: str  # key of reil.algorithms.config.PAPER_HPARAMS
    make_supervisor: Callable[[], object]
    budget: int  # environment steps before a run counts as failed
    success_len: int | None = None  # CartPole: consecutive agent steps that end a run
    max_episodes: int | None = None  # navigation: episodes per online run
    # A task whose simulated supervisor has settings (CartPole: the D_good rule and the expert)
    # records them in run.json and rebuilds the supervisor from that record, so a resumed run
    # never changes supervisor: `record_supervisor(rule, expert) -> dict` and
    # `supervisor_from_record(record, expert)`. None: `make_supervisor()`, which has no settings.
    record_supervisor: Callable[[dict | None, object], dict] | None = None
    supervisor_from_record: Callable[[dict | None, object], object] | None = None


def _cartpole_supervisor():
    from reil.supervisors.cartpole import DGoodSupervisor

    return DGoodSupervisor()


def _cartpole_record(rule, expert):
    from reil.supervisors.cartpole import supervisor_record

    return supervisor_record(rule, expert)


def _cartpole_from_record(record, expert):
    from reil.supervisors.cartpole import run_supervisor

    return run_supervisor(record, expert)


def _nav_supervisor():
    from reil.supervisors.nav import NavSupervisor

    return NavSupervisor()


TASKS: dict[str, Task] = {
    "cartpole": Task("cartpole", "reil/ContinuousCartPole-v0", "cartpole", _cartpole_supervisor,
                     budget=50_000, success_len=3000, record_supervisor=_cartpole_record,
                     supervisor_from_record=_cartpole_from_record),
    # SPEC 4: 100 online episodes of at most 75 steps (reil.interaction.nav_online)
    "nav-oa": Task("nav-oa", "reil/NavObstacleAvoidance-v0", "nav", _nav_supervisor, budget=100 * 75,
                   max_episodes=100),
    "nav-th": Task("nav-th", "reil/NavTargetHitting-v0", "nav", _nav_supervisor, budget=100 * 75,
                   max_episodes=100),
}


def get_task(name: str) -> Task:
    if name not in TASKS:
        raise ValueError(f"unknown environment {name!r}; choose from {', '.join(TASKS)}")
    return TASKS[name]
