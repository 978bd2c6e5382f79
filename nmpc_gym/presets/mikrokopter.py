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
from nmpc_gym.nmpc.ocp import OCP
from nmpc_gym.presets import Preset, register_preset
from nmpc_gym.presets._quadrotor import FlightLimits, flight_limit_options

__all__ = ["MikroKopterPreset"]

#: Indices of the MikroKopter state: position, body velocity, body rates.
POS_IDX, VEL_IDX, RATE_IDX = (0, 1, 2), (6, 7, 8), (9, 10, 11)


class MikroKopterPreset(Preset):
    """Hover reference, soft rotor-speed bounds and flight envelope, N = 10.

    N = 10 (150 ms at 15 ms): at N = 20 the condensed QP with its soft rows per stage
    (two slack variables each) exceeds DAQP's iteration limit when a rotor is driven into
    its bound (measured; the soft-constraint scaling of the engine is issue 9).

    Args:
        limits: the default envelope (a :class:`FlightLimits`).
        rotor_min: the rotor-speed floor as a fraction of the hover speed (a stalled rotor,
            ``Omega < 0``, ends an episode; the filter keeps this margin, soft).
    """

    N = 10

    def __init__(self, limits: FlightLimits | None = None, rotor_min: float = 0.3) -> None:
        if not 0 <= rotor_min < 1:
            raise ValueError(f"MikroKopterPreset.rotor_min must be in [0, 1), got {rotor_min}")
        self.limits = FlightLimits() if limits is None else limits
        self.rotor_min = float(rotor_min)

    def env_options(self, env: Any) -> dict[str, Any]:
        arena = getattr(env, "arena", None)
        return {} if arena is None else {"arena": np.asarray(arena, dtype=float)}

    def ocp(  # type: ignore[override]
        self,
        model: MikroKopter,
        *,
        position: Any = (0.0, 0.0, 0.0),
        mode: str = "reference",
        limits: FlightLimits | bool | None = None,
        arena: Any = None,
        **kw: Any,
    ) -> OCP:
        x_eq, u_eq = model.hover(tuple(position))
        if mode == "action":
            scale = np.concatenate([np.full(model.nx, 1e-3), np.full(model.nu, 1.0)])
            kw.setdefault("W", np.diag(scale))
            kw.setdefault("W_e", np.diag(np.full(model.nx, 1e-3)))
        kw.setdefault("yref", np.concatenate([x_eq, u_eq]))
        kw.setdefault("yref_e", x_eq)
        if limits is not False:
            env_limits = (self.limits if limits in (None, True) else limits).with_arena(arena)
            opts = flight_limit_options(
                model, env_limits, vel_idx=VEL_IDX, rate_idx=RATE_IDX, pos_idx=POS_IDX
            )
            # keep the rotors away from a stall: Omega >= rotor_min * hover speed
            rotors = [opts["idxbx"].index(i) for i in model.state_limits.idx]
            opts["lbx"][rotors] = np.maximum(
                opts["lbx"][rotors], self.rotor_min * model.hover_speed
            )
            for k, v in opts.items():
                kw.setdefault(k, v)
        return super().ocp(model, mode=mode, **kw)


register_preset(MikroKopter, MikroKopterPreset())
