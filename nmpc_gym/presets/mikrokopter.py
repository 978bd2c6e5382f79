"""MikroKopter preset: the generic OCP around hover, with the rotor-speed bounds of Table 7.1.

The thesis gives no MikroKopter weights before chapter 7; the generic defaults apply
(identity weights, hover as the input/state reference), the model's torque bounds hard
and its rotor-speed bounds ``0 <= Omega <= omega_max`` soft.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from nmpc_gym.models.quadrotor import MikroKopter
from nmpc_gym.nmpc.ocp import OCP
from nmpc_gym.presets import Preset, register_preset

__all__ = ["MikroKopterPreset"]


class MikroKopterPreset(Preset):
    """Generic weights, hover reference, soft rotor-speed bounds (L2, rho = 1e3), N = 10.

    N = 10 (150 ms at 15 ms): at N = 20 the condensed QP with 4 soft bounds per stage
    (160 slack variables) exceeds DAQP's iteration limit when a rotor is driven into its
    bound (measured; the soft-constraint scaling of the engine is issue 9).
    """

    N = 10

    def ocp(  # type: ignore[override]
        self, model: MikroKopter, *, position: Any = (0.0, 0.0, 0.0), **kw: Any
    ) -> OCP:
        x_eq, u_eq = model.hover(tuple(position))
        kw.setdefault("yref", np.concatenate([x_eq, u_eq]))
        kw.setdefault("yref_e", x_eq)
        return super().ocp(model, **kw)


register_preset(MikroKopter, MikroKopterPreset())
