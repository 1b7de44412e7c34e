"""Gymnasium environments of reil, registered with string entry points on import of `reil`."""
import gymnasium as gym

from reil.envs.cartpole import MAX_EPISODE_STEPS as _CARTPOLE_STEPS


def _register(env_id: str, entry_point: str, **kw) -> None:
    if env_id not in gym.registry:
        gym.register(id=env_id, entry_point=entry_point, **kw)


_register("reil/ContinuousCartPole-v0", "reil.envs.cartpole:ContinuousCartPoleEnv", max_episode_steps=_CARTPOLE_STEPS)

try:  # the simulated robot (MuJoCo); registered where its module is present
    from reil.envs.nav import register_nav as _register_nav
except ImportError:  # pragma: no cover - the nav package is optional at import time
    _register_nav = None
if _register_nav is not None:
    _register_nav()
