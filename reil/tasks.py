"""Named tasks: which environment, which supervisor, which hyper-parameter table, when a run
ends. `reil train TASK`, `reil eval`, `reil record` and the benchmarks look tasks up here.

The registry is open: `register_task` adds a task (any Gymnasium env id or env factory, a
supervisor factory, the reward bounds its `general` hyper-parameters derive `r_int` from)
without editing the package; `get_task` then finds it like a built-in one."""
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
    # Tasks outside the paper (`register_task`): the env factory when `env_id` is not a
    # Gymnasium id, and the bounds of one step's task reward (`family="general"` derives `r_int`
    # and `alpha` from them: `reil.algorithms.config.general_config`).
    env_factory: Callable[[], object] | None = None
    reward_bounds: tuple[float, float] | None = None

    def make_env(self):
        """A fresh environment of this task."""
        if self.env_factory is not None:
            return self.env_factory()
        import gymnasium as gym

        return gym.make(self.env_id)

    def config_kwargs(self) -> dict:
        """What `make_config` needs besides the algorithm and the overrides."""
        return {"reward_bounds": self.reward_bounds} if self.reward_bounds is not None else {}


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
    # SPEC 4: 100 online episodes of at most 75 steps (reil.protocols.nav)
    "nav-oa": Task("nav-oa", "reil/NavObstacleAvoidance-v0", "nav", _nav_supervisor, budget=100 * 75,
                   max_episodes=100),
    "nav-th": Task("nav-th", "reil/NavTargetHitting-v0", "nav", _nav_supervisor, budget=100 * 75,
                   max_episodes=100),
}
BUILTIN_TASKS = frozenset(TASKS)


def get_task(name: str) -> Task:
    if name not in TASKS:
        raise ValueError(f"unknown environment {name!r}; choose from {', '.join(TASKS)} "
                         "(or add a task with reil.register_task)")
    return TASKS[name]


def register_task(name: str, env, supervisor: Callable[[], object], *, reward_bounds: tuple[float, float] | None = None,
                  family: str = "general", budget: int = 20_000, success_len: int | None = None,
                  max_episodes: int | None = None, replace: bool = False) -> Task:
    """Add a task to the registry: `env` is a Gymnasium id (`"Pendulum-v1"`) or a factory
    returning an env; `supervisor` a factory returning a `reil.Supervisor` (called once per
    run). `family="general"` (tasks outside the paper) needs `reward_bounds=(low, high)` of one
    step's task reward; `"cartpole"` / `"nav"` use the paper's tables. A name already taken is
    an error unless `replace=True`. Returns the task; `reil train NAME` works in a process that
    registered it (e.g. a script that calls `reil.cli.main`)."""
    from reil.algorithms.config import FAMILIES, GENERAL_FAMILY, general_config

    if not isinstance(name, str) or not name or "/" in name or name != name.strip():
        raise ValueError(f"task name must be a non-empty string without '/' or outer spaces, got {name!r}")
    if name in TASKS and not replace:
        raise ValueError(f"task {name!r} is already registered (pass replace=True to replace it)")
    if family not in FAMILIES:
        raise ValueError(f"unknown family {family!r}; choose from {', '.join(FAMILIES)}")
    if isinstance(env, str):
        env_id, factory = env, None
    elif callable(env):
        env_id, factory = f"<factory {getattr(env, '__qualname__', type(env).__name__)}>", env
    else:
        raise ValueError(f"env must be a Gymnasium id or a factory returning an env, got {type(env).__name__}")
    if not callable(supervisor):
        raise ValueError(f"supervisor must be a factory returning a reil.Supervisor, got {type(supervisor).__name__}")
    if family == GENERAL_FAMILY:
        if reward_bounds is None:
            raise ValueError(f"task {name!r}: the general family derives r_int from reward_bounds=(low, high) "
                             "of one step's task reward; declare them")
        general_config(reward_bounds=reward_bounds)  # bad bounds fail here, not at the first run
        reward_bounds = tuple(float(b) for b in reward_bounds)
    elif reward_bounds is not None:
        raise ValueError(f"task {name!r}: family {family!r} fixes r_int from the paper's table; "
                         "reward_bounds are for family='general'")
    if int(budget) < 1:
        raise ValueError(f"budget must be >= 1 environment step, got {budget}")
    task = Task(name, env_id, family, supervisor, budget=int(budget), success_len=success_len,
                max_episodes=max_episodes, env_factory=factory, reward_bounds=reward_bounds)
    TASKS[name] = task
    return task


def unregister_task(name: str) -> None:
    """Remove a task `register_task` added (tests, notebooks that re-run a cell)."""
    if name in BUILTIN_TASKS:
        raise ValueError(f"{name!r} is a built-in task")
    TASKS.pop(name, None)
