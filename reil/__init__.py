"""reil: train an agent by correcting it (ReIL, Parnichkun, Dailey, Yamashita).

The public Python API (docs/api.md), imported on first use so that `import reil` stays light:
`reil.ReIL`, `reil.Supervisor`, `reil.ReILConfig`, `reil.general_config`, `reil.make_config`,
`reil.load_policy`, `reil.Policy`, `reil.register_task`, `reil.get_task`.
"""
__version__ = "0.1.0"

from reil import envs as _envs  # noqa: F401  (registers the `reil/...` Gymnasium environments)

_API = {
    "ReIL": "reil.api", "load_policy": "reil.api",
    "Supervisor": "reil.supervisors.base", "FunctionSupervisor": "reil.supervisors.base",
    "ReILConfig": "reil.algorithms.config", "general_config": "reil.algorithms.config",
    "make_config": "reil.algorithms.config",
    "Policy": "reil.models.policy",
    "register_task": "reil.tasks", "get_task": "reil.tasks", "Task": "reil.tasks",
    "TrainingDiverged": "reil.interaction.online",
}
__all__ = ["__version__", *_API]


def __getattr__(name):
    if name in _API:
        import importlib

        value = getattr(importlib.import_module(_API[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'reil' has no attribute {name!r}")


def __dir__():
    return sorted({*globals(), *_API})
