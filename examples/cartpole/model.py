"""Cart-pole model: the one module a new robot needs for its dynamics.

A cart of mass ``M`` on a horizontal track, pushed by a force ``u`` [N], carries a
pole (point mass ``m`` at distance ``l`` from the pivot). State
``x = (p, phi, dp, dphi)``: cart position [m], pole angle from the *upward* vertical
[rad], and their rates. Upright is ``phi = 0``, hanging is ``phi = pi``.

What the package needs from a robot (:class:`nmpc_gym.models.Model`):

* a frozen parameter dataclass (``params_cls``), the limits included as parameters;
* ``_build``: ``xdot`` as a CasADi expression, reading parameters only from ``p``
  (it is called with numbers and with symbols, so it must not branch on them);
* ``param_names``: the fields that enter the dynamics (the parametric form's ``p``);
* ``u_min`` / ``u_max``, ``state_limits`` and ``equilibrium()``.

Everything else (ERK4, Jacobians, simulators, the OCP, the filter) derives from this.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from nmpc_gym.models import Model, StateLimits

__all__ = ["CartPole", "CartPoleObservation", "CartPoleParams"]


@dataclass(frozen=True)
class CartPoleParams:
    """Cart-pole parameters (a table-top cart-pole; limits are parameters too).

    Attributes:
        M: cart mass [kg]. m: pole mass [kg]. l: pivot to the pole's mass [m].
        g: gravitational acceleration [m/s^2].
        u_max: actuator force limit [N]; the input set is ``|u| <= u_max``.
        p_max: track half-length: operational limit ``|p| <= p_max`` [m].
        v_max: cart speed limit ``|dp| <= v_max`` [m/s].
    """

    M: float = 1.0
    m: float = 0.1
    l: float = 0.5
    g: float = 9.81
    u_max: float = 10.0
    p_max: float = 1.0
    v_max: float = 1.5

    def __post_init__(self) -> None:
        for name in ("M", "m", "l", "g", "u_max", "p_max", "v_max"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"CartPoleParams.{name} must be positive and finite, got {v}")


class CartPole(Model):
    """Cart-pole dynamics (Lagrange, frictionless), ``phi`` from the upward vertical.

    >>> m = CartPole()
    >>> x_eq, u_eq = m.equilibrium()
    >>> bool(np.allclose(m.xdot(x_eq, u_eq), 0.0))
    True
    """

    name = "cartpole"
    nx = 4
    nu = 1
    state_names = ("p [m]", "phi [rad]", "dp [m/s]", "dphi [rad/s]")
    input_names = ("u [N]",)
    params_cls = CartPoleParams
    params: CartPoleParams
    #: the fields in the dynamics; the limits (u_max, p_max, v_max) are not
    param_names = ("M", "m", "l", "g")

    def _build(self, x: ca.SX, u: ca.SX, p: Any) -> ca.SX:
        phi, dp, dphi = x[1], x[2], x[3]
        s, c = ca.sin(phi), ca.cos(phi)
        den = p.M + p.m * s**2
        ddp = (u[0] - p.m * s * (p.l * dphi**2 - p.g * c)) / den
        ddphi = (u[0] * c - p.m * p.l * dphi**2 * s * c + (p.M + p.m) * p.g * s) / (p.l * den)
        return ca.vertcat(dp, dphi, ddp, ddphi)

    @property
    def u_min(self) -> np.ndarray:
        return np.array([-self.params.u_max])

    @property
    def u_max(self) -> np.ndarray:
        return np.array([self.params.u_max])

    @property
    def state_limits(self) -> StateLimits:
        """``|p| <= p_max`` and ``|dp| <= v_max`` (state indices 0 and 2)."""
        P = self.params
        return StateLimits((0, 2), (-P.p_max, -P.v_max), (P.p_max, P.v_max))

    def equilibrium(self, which: str = "upright") -> tuple[np.ndarray, np.ndarray]:
        """``(x_eq, u_eq)`` at the track centre, pole ``"upright"`` or ``"down"``."""
        phi = {"upright": 0.0, "down": math.pi}.get(which)
        if phi is None:
            raise ValueError(f"CartPole.equilibrium: unknown {which!r}; 'upright' or 'down'")
        return np.array([0.0, phi, 0.0, 0.0]), np.zeros(1)


class CartPoleObservation:
    """Raw state -> observation ``(p, cos phi, sin phi, dp, dphi)``, ``p`` and the rates
    clipped to ``+-clip`` (an :class:`nmpc_gym.protocols.ObservationMap`)."""

    size = 5

    def __init__(self, clip: float = 100.0) -> None:
        self.clip = float(clip)

    def __call__(self, x: Any, dtype: Any = np.float32) -> np.ndarray:
        out = np.empty(self.size)
        self.into(np.asarray(x, dtype=float).ravel(), out)
        return out.astype(dtype, copy=False)

    def into(self, x: np.ndarray, out: np.ndarray) -> None:
        c = self.clip
        out[0] = min(max(float(x[0]), -c), c)
        out[1] = math.cos(x[1])
        out[2] = math.sin(x[1])
        out[3] = min(max(float(x[2]), -c), c)
        out[4] = min(max(float(x[3]), -c), c)
