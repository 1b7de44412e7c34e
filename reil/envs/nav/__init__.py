"""Simulated visual navigation (SPEC 4): MuJoCo differential-drive robot, obstacle avoidance and
target hitting. `register_nav()` makes `reil/NavObstacleAvoidance-v0` and
`reil/NavTargetHitting-v0` available to `gymnasium.make`; nothing heavy is imported until an
environment is made (string entry points)."""
from __future__ import annotations

import gymnasium

ENV_IDS = {
    "reil/NavObstacleAvoidance-v0": "reil.envs.nav.env:NavObstacleAvoidanceEnv",
    "reil/NavTargetHitting-v0": "reil.envs.nav.env:NavTargetHittingEnv",
}
# the episode limit's home is reil.envs.nav.env.MAX_EPISODE_STEPS; repeated here only so that
# registering stays import-free, and checked equal by the tests
MAX_EPISODE_STEPS = 75


def register_nav() -> None:
    """Register both navigation environments (idempotent)."""
    for env_id, entry in ENV_IDS.items():
        if env_id in gymnasium.registry:
            continue
        gymnasium.register(id=env_id, entry_point=entry, max_episode_steps=MAX_EPISODE_STEPS)
