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


#: The MikroKopter's default envelope: comfort limits (rates, speed) a decade below the
#: crash-class ones (rotor speeds, floor, fence, tilt), and a 0.3 m floor: at full thrust
#: (``omega_max``: 1.9 x hover thrust, ~0.9 g net) and with its 44 ms rotor lag it needs
#: ~0.2 m to stop a 1.5 m/s descent. ``nmpc-gym bench filter --episodes 100``: 2/100
#: random-proposal episodes crash (1 ground, 1 rotor stall; 1/100 with a 0.15 m floor,
#: 1/100 with the Crazyflie's ``rho = 1e4``: differences within the run-to-run spread).
FLIGHT_LIMITS = FlightLimits(rho=1e3, floor=0.3)


class MikroKopterPreset(QuadrotorPreset):
    """Hover reference, soft rotor-speed bounds and flight envelope, N = 10 (150 ms).

    Args:
        limits: the default envelope (a :class:`FlightLimits`).
        rotor_min: the rotor-speed floor as a fraction of the hover speed (a stalled rotor,
            ``Omega < 0``, ends an episode; the filter keeps this margin, soft).
    """

    N = 10
    VEL_IDX, RATE_IDX = VEL_IDX, RATE_IDX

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
