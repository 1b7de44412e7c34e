"""The simulated CartPole supervisor of SPEC 3: a TD3 expert that drives only outside `D_good`.

`in_d_good` is pure comparisons, so it works on NumPy and JAX arrays (the vectorised benchmark
calls the same function). The expert checkpoint ships in `reil/supervisors/experts/` and is made
by `reil expert train cartpole`.
"""
from __future__ import annotations

import math
from importlib import resources
from pathlib import Path

import numpy as np

from reil.supervisors.base import Supervisor

X_GOOD = 2.0
X_DOT_GOOD = 3.0
THETA_GOOD = 12.0 * math.pi / 180.0
THETA_DOT_GOOD = 4.0

EXPERT_NAME = "cartpole_td3"


def in_d_good(obs):
    """SPEC 3's acceptable set: |x| < 2.0, |x_dot| < 3.0, |theta| < 12 deg, |theta_dot| < 4.0."""
    return ((abs(obs[..., 0]) < X_GOOD) & (abs(obs[..., 1]) < X_DOT_GOOD)
            & (abs(obs[..., 2]) < THETA_GOOD) & (abs(obs[..., 3]) < THETA_DOT_GOOD))


def expert_path(name: str = EXPERT_NAME) -> Path:
    return Path(str(resources.files("reil.supervisors") / "experts" / f"{name}.msgpack"))


class ExpertPolicy:
    """A deterministic MLP actor loaded from a checkpoint written by `save_policy`."""

    def __init__(self, path: str | Path | None = None):
        from reil.models.policy import load_policy

        path = Path(path) if path is not None else expert_path()
        self.params, self.meta, self._act = load_policy(path)

    def __call__(self, obs) -> np.ndarray:
        return np.asarray(self._act(self.params, np.asarray(obs, np.float32)))


class DGoodSupervisor(Supervisor):
    """Takes over on leaving `D_good`, hands back on the first step back inside."""

    def __init__(self, policy=None, in_good=in_d_good):
        self.policy = policy if policy is not None else ExpertPolicy()
        self.in_good = in_good

    def wants_control(self, obs, info=None) -> bool:
        return not bool(self.in_good(np.asarray(obs)))

    def act(self, obs, info=None):
        return self.policy(obs)

    def label(self, obs, info=None):
        return self.policy(obs)
