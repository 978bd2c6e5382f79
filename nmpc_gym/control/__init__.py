"""Delay compensation and offline references (thesis ch. 5), for any model.

* :class:`StatePredictor`, :class:`RTTEstimator`, :class:`DelayCompensated` - delay
  compensation by ERK4 prediction over the round-trip time (sec. 5.3.1);
* :class:`Trajectory`, :func:`step_reference`, :func:`helix`, :func:`optimize_trajectory`
  - offline references (sec. 5.5.5, 6.4.1).

The Crazyflie position controllers (RTI NMPC, LQR baseline) and the smooth step are robot
presets: :mod:`nmpc_gym.presets.crazyflie` (``PositionNMPC``, ``PositionLQR``,
``crazyflie_lqr``, ``smooth_step``).
The continuous helix and the position-reference normaliser shared with the envs are in
:mod:`nmpc_gym.references`.
"""

from __future__ import annotations

from nmpc_gym.control.predictor import DelayCompensated, RTTEstimator, StatePredictor
from nmpc_gym.control.references import (
    Trajectory,
    TrajoptResult,
    helix,
    optimize_trajectory,
    step_reference,
)

__all__ = [
    "DelayCompensated",
    "RTTEstimator",
    "StatePredictor",
    "Trajectory",
    "TrajoptResult",
    "helix",
    "optimize_trajectory",
    "step_reference",
]
