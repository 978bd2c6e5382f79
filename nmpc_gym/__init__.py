"""nmpc_gym: real-time NMPC safety filters and Gymnasium environments.

Importing the package registers its environments with Gymnasium (idempotently),
under the ``nmpc_gym/`` namespace:

>>> import gymnasium as gym
>>> import nmpc_gym
>>> gym.register_envs(nmpc_gym)  # keeps linters from flagging the import as unused
>>> env = gym.make("nmpc_gym/Pendubot-v0")
"""

from __future__ import annotations

import os as _os
import sys as _sys

# The `nmpc-gym` command runs real-time control loops: multithreaded BLAS on small
# matrices only adds latency and p99 spikes there, so the command (not the library)
# defaults to one BLAS thread. Set OPENBLAS_NUM_THREADS / OMP_NUM_THREADS to override.
if (
    _os.path.basename(_sys.argv[0] if _sys.argv else "") == "nmpc-gym"
    and "numpy" not in _sys.modules
):
    for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        _os.environ.setdefault(_var, "1")

from nmpc_gym._registration import register_envs as _register_envs

__version__ = "0.1.0"
__all__ = ["__version__"]

_register_envs()
