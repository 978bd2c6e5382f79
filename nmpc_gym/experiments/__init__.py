"""Experiment scripts reproducing the thesis' figures (``nmpc-gym crazyflie ...``).

Kept import-light: the names are here, the experiments in their modules.
"""

from __future__ import annotations

#: Experiments of :mod:`nmpc_gym.experiments.crazyflie` (thesis ch. 5).
CRAZYFLIE_EXPERIMENTS = ("horizons", "solvers", "lqr-vs-nmpc", "delay", "helix", "smooth-step")

__all__ = ["CRAZYFLIE_EXPERIMENTS"]
