"""Registration of the package's environments with Gymnasium.

Called at ``import nmpc_gym``. Idempotent: re-importing or calling it again does
not re-register (Gymnasium 1.x no longer reads entry points, so the package must
register itself).
"""

from __future__ import annotations

import gymnasium as gym

__all__ = ["ENV_IDS", "register_envs"]

#: ``id -> (entry point, max_episode_steps)``
ENV_IDS: dict[str, tuple[str, int]] = {
    "nmpc_gym/Pendubot-v0": ("nmpc_gym.envs.pendubot:PendubotEnv", 500),
    "nmpc_gym/Crazyflie-v0": ("nmpc_gym.envs.quadrotor:CrazyflieEnv", 1000),
    "nmpc_gym/MikroKopter-v0": ("nmpc_gym.envs.quadrotor:MikroKopterEnv", 1000),
    # The Pendubot behind the NMPC safety filter (actions are proposals), for training
    # policies through the filter.
    "nmpc_gym/PendubotFiltered-v0": ("nmpc_gym.wrappers.safety_filter:make_filtered_pendubot", 500),
    # The same with a 60 ms look-ahead of the held proposal (N = 3): the id to train on.
    "nmpc_gym/PendubotFilteredShort-v0": (
        "nmpc_gym.wrappers.safety_filter:make_filtered_pendubot_short",
        500,
    ),
}


def register_envs() -> None:
    """Register every ``nmpc_gym/...`` id that is not registered yet."""
    for env_id, (entry_point, steps) in ENV_IDS.items():
        if env_id in gym.registry:
            continue
        gym.register(id=env_id, entry_point=entry_point, max_episode_steps=steps)
