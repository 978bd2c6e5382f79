"""MikroKopter preset: rotor-speed bounds of Table 7.1 and the quadrotor flight envelope.

The thesis gives no MikroKopter weights before chapter 7: reference mode tracks with
identity weights, action mode (minimal intervention) weighs the proposed torques only.
Hard torque bounds ``|tau| <= tau_max``; soft (exact L1): the rotor speeds
``0 <= Omega <= omega_max`` (the model's state limits) and
:class:`~nmpc_gym.presets._quadrotor.FlightLimits` (tilt, body rates, speed, floor, the
env's arena as geofence).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from nmpc_gym.models.quadrotor import MikroKopter
from nmpc_gym.presets import register_preset
from nmpc_gym.presets._quadrotor import FlightLimits, QuadrotorPreset

__all__ = ["FLIGHT_LIMITS", "MikroKopterPreset"]

#: Indices of the MikroKopter state: position, body velocity, body rates.
POS_IDX, VEL_IDX, RATE_IDX = (0, 1, 2), (6, 7, 8), (9, 10, 11)


#: The MikroKopter's default envelope: the Crazyflie's limits (tilt, rates, speed, the
#: 0.15 m floor, the arena fence) with comfort penalties a decade below the crash-class
#: ones (rotor speeds, floor, fence, tilt, stopping point). The stopping point
#: (:meth:`~nmpc_gym.presets._quadrotor.FlightLimits.stopping`: full thrust 1.9 x the
#: weight, the 44 ms rotor lag in its reaction time) replaces the 0.3 m floor this
#: envelope had to keep for braking a 1.5 m/s descent. ``nmpc-gym bench filter
#: --episodes 100`` (uniformly random torques, 10 s): 0/100 crashes with either floor,
#: 0 fallbacks; 0.15 m: rotor speeds beyond their bounds by <= 0.9e-3 kHz, body rates by
#: <= 0.007 rad/s, every other row held; loop 1.39 ms median (0.3 m: 1.57 ms).
FLIGHT_LIMITS = FlightLimits(rho=1e3)


class MikroKopterPreset(QuadrotorPreset):
    """Hover reference, soft rotor-speed bounds and flight envelope, N = 10 (150 ms).

    Args:
        limits: the default envelope (a :class:`FlightLimits`).
        rotor_min: the rotor-speed floor as a fraction of the hover speed (a stalled rotor,
            ``Omega < 0``, ends an episode; the filter keeps this margin, soft).
    """

    N = 10
    VEL_IDX, RATE_IDX = VEL_IDX, RATE_IDX
    #: One RTI iteration per sample: the torques act through the rotor lag, and the
    #: linearisation error of one iteration stays small (body rates held within
    #: 0.007 rad/s under uniformly random torques).
    ACTION_SQP_ITERS = 1

    def __init__(self, limits: FlightLimits | None = None, rotor_min: float = 0.3) -> None:
        if not 0 <= rotor_min < 1:
            raise ValueError(f"MikroKopterPreset.rotor_min must be in [0, 1), got {rotor_min}")
        super().__init__(FLIGHT_LIMITS if limits is None else limits)
        self.rotor_min = float(rotor_min)

    def weights(self, model: MikroKopter, mode: str) -> dict[str, Any]:  # type: ignore[override]
        if mode != "action":
            return {}
        scale = np.concatenate([np.full(model.nx, 1e-3), np.full(model.nu, 1.0)])
        return {"W": np.diag(scale), "W_e": np.diag(np.full(model.nx, 1e-3))}

    def rotor_speed_max(self, model: MikroKopter) -> float:  # type: ignore[override]
        """The Table-7.1 rotor-speed bound ``omega_max`` (the model's state limit)."""
        return float(np.min(model.state_limits.ub))

    def actuator_lag(self, model: MikroKopter) -> float:  # type: ignore[override]
        """The rotor time constant at hover (44 ms): the thrust lags the torque input."""
        return model.rotor_time_constant

    def envelope_options(self, model: MikroKopter, limits: FlightLimits) -> dict[str, Any]:
        opts = super().envelope_options(model, limits)
        # keep the rotors away from a stall: Omega >= rotor_min * hover speed
        rotors = [opts["idxbx"].index(i) for i in model.state_limits.idx]
        opts["lbx"][rotors] = np.maximum(opts["lbx"][rotors], self.rotor_min * model.hover_speed)
        return opts


register_preset(MikroKopter, MikroKopterPreset())
