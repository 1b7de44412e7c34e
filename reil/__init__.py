"""reil: train an agent by correcting it (ReIL, Parnichkun, Dailey, Yamashita)."""
__version__ = "0.1.0"

from reil import envs as _envs  # noqa: F401  (registers the `reil/...` Gymnasium environments)
