"""The training env: ``gym.make`` plus the shaping wrappers and a ``[-1, 1]`` action box."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

import nmpc_gym
from nmpc_gym.wrappers.shaping import LQRAssist, UprightBonus

__all__ = ["make_train_env"]


def make_train_env(
    env_id: str,
    env_kwargs: dict[str, Any] | None = None,
    upright_bonus: float = 0.0,
    bonus_width: float = 0.1,
    lqr_assist: bool = False,
    switch_entry: Any = None,
    switch_exit: Any = None,
) -> gym.Env:
    """``gym.make(env_id, **env_kwargs)`` with the action rescaled to ``[-1, 1]``.

    The env must have a ``Box`` action space (physical units); SB3 then sees the
    normalised action its ``tanh`` actor produces. ``upright_bonus > 0`` adds the
    :class:`~nmpc_gym.wrappers.shaping.UprightBonus` reward term, ``lqr_assist`` the
    :class:`~nmpc_gym.wrappers.shaping.LQRAssist` switch with the boxes ``switch_entry`` /
    ``switch_exit`` (default: the preset's) (both need the robot's preset to provide them,
    e.g. the Pendubot's).

    Raises:
        TypeError: for a non-``Box`` action space.
    """
    gym.register_envs(nmpc_gym)
    env = gym.make(env_id, **dict(env_kwargs or {}))
    if upright_bonus > 0:
        env = UprightBonus(env, upright_bonus, bonus_width)
    if lqr_assist:
        env = LQRAssist(env, switch_entry, switch_exit)
    if not isinstance(env.action_space, gym.spaces.Box):
        raise TypeError(f"make_train_env: need a Box action space, got {env.action_space}")
    box = env.action_space
    lo = np.full(box.shape, -1.0, dtype=box.dtype)
    return gym.wrappers.RescaleAction(env, lo, -lo)
