"""The thesis' standard OCPs: Pendubot (4.1) and Crazyflie (5.1)."""

from __future__ import annotations

from typing import Any

import numpy as np

from nmpc_gym.models.pendubot import Pendubot
from nmpc_gym.models.quadrotor import Crazyflie
from nmpc_gym.nmpc.ocp import OCP

__all__ = ["crazyflie_ocp", "crazyflie_weights", "pendubot_ocp"]


def pendubot_ocp(
    model: Pendubot | None = None,
    N: int = 10,
    dt: float = 0.002,
    rho: float = 40.0,
    slack: str = "l2",
    u_max: float = 0.4,
    dq_max: Any = None,
    **options: Any,
) -> OCP:
    """OCP (4.1) of the Pendubot swing-up (thesis ch. 4, lines 1470-1490).

    ``W = diag(3, 3, 1, 1, 5)``, ``W_N = diag(3, 3, 1, 1)``, ``|u| <= u_max`` (0.4 N m)
    hard, ``|dq| <= dq_max`` (``Pendubot.DQ_MAX = (7.8, 5)`` rad/s) soft on stages
    ``1..N`` with penalty ``rho`` (40): ``slack="l2"`` puts it on ``Zl = Zu`` (the
    thesis' quadratic penalty), ``"l1"`` on ``zl = zu`` (exact penalty). The shooting
    interval is not given in ch. 4; ``dt = 2 ms`` (the sampling time) is the default.
    Extra ``options`` are passed to :class:`OCP` (e.g. ``yref``).
    """
    model = Pendubot() if model is None else model
    dq = np.asarray(Pendubot.DQ_MAX if dq_max is None else dq_max, dtype=float)
    if slack not in ("l1", "l2"):
        raise ValueError(f"pendubot_ocp.slack: expected 'l1' or 'l2', got {slack!r}")
    w = np.full(2, float(rho))
    soft = {"Zl": w, "Zu": w, "zl": np.zeros(2), "zu": np.zeros(2)}
    if slack == "l1":
        soft = {"Zl": np.zeros(2), "Zu": np.zeros(2), "zl": w, "zu": w}
    kw: dict[str, Any] = {
        "N": N,
        "dt": dt,
        "W": [3.0, 3.0, 1.0, 1.0, 5.0],
        "W_e": [3.0, 3.0, 1.0, 1.0],
        "lbu": [-u_max],
        "ubu": [u_max],
        "idxbx": [2, 3],
        "lbx": -dq,
        "ubx": dq,
        "idxsbx": [0, 1],
        **soft,
    }
    kw.update(options)
    return OCP(model, **kw)


def crazyflie_weights() -> tuple[np.ndarray, np.ndarray]:
    """``(W, W_N)`` of thesis sec. 5.4.3: ``W_N = 50 * W`` restricted to the states.

    ``W = blkdiag(120, 100 I_2, 1e-3 I_4, 0.7, 1, 4, 1e-5 I_2, 10, 6e-2 I_4)`` on
    ``(p, q, v_b, omega, u)``.
    """
    wx = np.array([120, 100, 100, 1e-3, 1e-3, 1e-3, 1e-3, 0.7, 1, 4, 1e-5, 1e-5, 10.0])
    W = np.diag(np.concatenate([wx, np.full(4, 6e-2)]))
    return W, np.diag(50 * wx)


def crazyflie_ocp(
    N: int = 50,
    dt: float = 0.015,
    model: Crazyflie | None = None,
    position: Any = (0.0, 0.0, 0.0),
    **options: Any,
) -> OCP:
    """OCP (5.1) of the Crazyflie (thesis ch. 5) with the weights of sec. 5.4.3.

    Hover at ``position`` as reference: quaternion ``(1, 0, 0, 0)`` (Remark 2), zero
    velocities, the hover propeller speed as input reference; inputs in
    ``[0, 22]`` krpm; ERK4, ``dt = 15 ms``. Extra ``options`` go to :class:`OCP`.
    """
    model = Crazyflie() if model is None else model
    x_eq, u_eq = model.hover(tuple(position))
    W, W_e = crazyflie_weights()
    kw: dict[str, Any] = {
        "N": N,
        "dt": dt,
        "W": W,
        "W_e": W_e,
        "yref": np.concatenate([x_eq, u_eq]),
        "yref_e": x_eq,
        "lbu": model.u_min,
        "ubu": model.u_max,
    }
    kw.update(options)
    return OCP(model, **kw)
