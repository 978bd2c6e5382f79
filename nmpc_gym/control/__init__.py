"""Position control under communication delay (thesis ch. 5).

* :class:`StatePredictor`, :class:`RTTEstimator`, :class:`DelayCompensated` - delay
  compensation by ERK4 prediction over the round-trip time (sec. 5.3.1);
* :class:`PositionNMPC` - RTI NMPC of OCP (5.1) as a policy ``(x, t) -> u``;
* :func:`crazyflie_lqr`, :class:`PositionLQR` - the LQR baseline (sec. 5.4.1);
* :class:`Trajectory`, :func:`step_reference`, :func:`helix`, :func:`smooth_step`,
  :func:`optimize_trajectory` - offline references (sec. 5.5.5, 6.4.1).
"""

from __future__ import annotations

from nmpc_gym.control.position import (
    LQR_Q,
    LQR_R,
    PositionLQR,
    PositionNMPC,
    crazyflie_lqr,
    reference_function,
)
from nmpc_gym.control.predictor import DelayCompensated, RTTEstimator, StatePredictor
from nmpc_gym.control.references import (
    Trajectory,
    TrajoptResult,
    helix,
    optimize_trajectory,
    smooth_step,
    smooth_step_weights,
    step_reference,
)

__all__ = [
    "LQR_Q",
    "LQR_R",
    "DelayCompensated",
    "PositionLQR",
    "PositionNMPC",
    "RTTEstimator",
    "StatePredictor",
    "Trajectory",
    "TrajoptResult",
    "crazyflie_lqr",
    "helix",
    "optimize_trajectory",
    "reference_function",
    "smooth_step",
    "smooth_step_weights",
    "step_reference",
]
