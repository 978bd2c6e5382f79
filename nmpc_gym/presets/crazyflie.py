"""Crazyflie preset (thesis ch. 5): OCP (5.1) with the weights of sec. 5.4.3."""

from __future__ import annotations

from typing import Any

import numpy as np

from nmpc_gym.models.quadrotor import Crazyflie
from nmpc_gym.nmpc.ocp import OCP
from nmpc_gym.presets import Preset, register_preset

__all__ = ["CrazyfliePreset", "crazyflie_ocp", "crazyflie_weights"]


def crazyflie_weights() -> tuple[np.ndarray, np.ndarray]:
    """``(W, W_N)`` of thesis sec. 5.4.3: ``W_N = 50 * W`` restricted to the states.

    ``W = blkdiag(120, 100 I_2, 1e-3 I_4, 0.7, 1, 4, 1e-5 I_2, 10, 6e-2 I_4)`` on
    ``(p, q, v_b, omega, u)``.
    """
    wx = np.array([120, 100, 100, 1e-3, 1e-3, 1e-3, 1e-3, 0.7, 1, 4, 1e-5, 1e-5, 10.0])
    W = np.diag(np.concatenate([wx, np.full(4, 6e-2)]))
    return W, np.diag(50 * wx)


class CrazyfliePreset(Preset):
    """OCP (5.1): hover reference, weights of sec. 5.4.3, the model's input bounds; the
    safety filter's default horizon is N = 20."""

    N = 20

    def ocp(  # type: ignore[override]
        self, model: Crazyflie, *, position: Any = (0.0, 0.0, 0.0), **kw: Any
    ) -> OCP:
        x_eq, u_eq = model.hover(tuple(position))
        W, W_e = crazyflie_weights()
        kw.setdefault("W", W)
        kw.setdefault("W_e", W_e)
        kw.setdefault("yref", np.concatenate([x_eq, u_eq]))
        kw.setdefault("yref_e", x_eq)
        return super().ocp(model, **kw)


def crazyflie_ocp(
    N: int = 50,
    dt: float | None = None,
    model: Crazyflie | None = None,
    position: Any = (0.0, 0.0, 0.0),
    **options: Any,
) -> OCP:
    """OCP (5.1) of the Crazyflie (thesis ch. 5) with the weights of sec. 5.4.3.

    Hover at ``position`` as reference: quaternion ``(1, 0, 0, 0)`` (Remark 2), zero
    velocities, the hover propeller speed as input reference; inputs within the model's
    bounds (``[0, omega_max]`` krpm); ERK4 over ``dt`` (default: the control period of
    ``nmpc_gym/Crazyflie-v0``, the thesis' 15 ms). Extra ``options`` go to
    :class:`~nmpc_gym.nmpc.OCP`.
    """
    model = Crazyflie() if model is None else model
    if dt is None:
        from nmpc_gym.envs.quadrotor import CrazyflieEnv

        dt = CrazyflieEnv.DEFAULT_DT
    return CrazyfliePreset().ocp(model, N=N, dt=dt, position=position, **options)


register_preset(Crazyflie, CrazyfliePreset())
