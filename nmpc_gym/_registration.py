"""Registration of the package's environments with Gymnasium.

Called at ``import nmpc_gym``; imports nothing of the package (entry points are
strings, resolved by ``gym.make``). Idempotent: re-importing or calling it again does
not re-register (Gymnasium 1.x no longer reads entry points, so the package must
register itself).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

__all__ = ["ENV_IDS", "register_envs"]

_FILTERED = "nmpc_gym.wrappers.safety_filter:make_filtered_env"

#: ``id -> (entry point, max_episode_steps, kwargs)``
ENV_IDS: dict[str, tuple[str, int, dict[str, Any]]] = {
    "nmpc_gym/Pendubot-v0": ("nmpc_gym.envs.pendubot:PendubotEnv", 500, {}),
    "nmpc_gym/Crazyflie-v0": ("nmpc_gym.envs.quadrotor:CrazyflieEnv", 1000, {}),
    "nmpc_gym/MikroKopter-v0": ("nmpc_gym.envs.quadrotor:MikroKopterEnv", 1000, {}),
    # Thesis ch. 6: the Crazyflie among thrown balls / static spheres (6 s episodes).
    "nmpc_gym/CrazyflieBalls-v0": ("nmpc_gym.envs.obstacles:CrazyflieBallsEnv", 400, {}),
    "nmpc_gym/CrazyflieClutter-v0": ("nmpc_gym.envs.obstacles:CrazyflieClutterEnv", 400, {}),
    # Thesis ch. 7: the MikroKopter along the helix among spheres (raw, torques), and the
    # same behind the mixed-initiative NMPC (actions: the pilot's command); 22 s episodes.
    "nmpc_gym/MikroKopterArena-v0": ("nmpc_gym.envs.arena:MikroKopterArenaEnv", 1467, {}),
    "nmpc_gym/MikroKopterMixedInitiative-v0": (
        "nmpc_gym.wrappers.mixed_initiative:make_mixed_initiative_env",
        1467,
        {},
    ),
    # The Pendubot behind the NMPC safety filter (actions are proposals), for training
    # policies through the filter; settings: the Pendubot preset's "filtered".
    "nmpc_gym/PendubotFiltered-v0": (
        _FILTERED,
        500,
        {"env_id": "nmpc_gym/Pendubot-v0", "preset": "filtered"},
    ),
    # The same with a 60 ms look-ahead of the held proposal (N = 3): the id to train on.
    "nmpc_gym/PendubotFilteredShort-v0": (
        _FILTERED,
        500,
        {"env_id": "nmpc_gym/Pendubot-v0", "preset": "filtered-short"},
    ),
}


#: ``id -> vector entry point``: native batched envs (``gym.make_vec(id, num_envs,
#: vectorization_mode="vector_entry_point")``, :mod:`nmpc_gym.envs.vector`).
VECTOR_ENTRY_POINTS: dict[str, str] = {
    "nmpc_gym/Pendubot-v0": "nmpc_gym.envs.vector:PendubotVectorEnv",
    "nmpc_gym/Crazyflie-v0": "nmpc_gym.envs.vector:CrazyflieVectorEnv",
    "nmpc_gym/MikroKopter-v0": "nmpc_gym.envs.vector:MikroKopterVectorEnv",
}


def register_envs() -> None:
    """Register every ``nmpc_gym/...`` id that is not registered yet."""
    for env_id, (entry_point, steps, kwargs) in ENV_IDS.items():
        if env_id in gym.registry:
            continue
        gym.register(
            id=env_id,
            entry_point=entry_point,
            max_episode_steps=steps,
            kwargs=kwargs,
            vector_entry_point=VECTOR_ENTRY_POINTS.get(env_id),
        )
