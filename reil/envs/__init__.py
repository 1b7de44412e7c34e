"""Gymnasium environments of reil, registered with string entry points on import of `reil`."""
import gymnasium as gym

from reil.envs.cartpole import MAX_EPISODE_STEPS as _CARTPOLE_STEPS
from reil.envs.nav import register_nav as _register_nav


def _register(env_id: str, entry_point: str, **kw) -> None:
    if env_id not in gym.registry:
        gym.register(id=env_id, entry_point=entry_point, **kw)


_register("reil/ContinuousCartPole-v0", "reil.envs.cartpole:ContinuousCartPoleEnv", max_episode_steps=_CARTPOLE_STEPS)
# the simulated robot: MuJoCo is a hard dependency, so a failing import here is an error to see
_register_nav()
