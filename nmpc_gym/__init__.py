"""nmpc_gym: real-time NMPC safety filters and Gymnasium environments.

Importing the package registers its environments with Gymnasium (idempotently),
under the ``nmpc_gym/`` namespace:

>>> import gymnasium as gym
>>> import nmpc_gym
>>> gym.register_envs(nmpc_gym)  # keeps linters from flagging the import as unused
>>> env = gym.make("nmpc_gym/Pendubot-v0")
"""

from __future__ import annotations

from nmpc_gym.envs.registration import register_envs as _register_envs

__version__ = "0.1.0"
__all__ = ["__version__"]

_register_envs()
