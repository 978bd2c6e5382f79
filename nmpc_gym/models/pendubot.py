"""The Pendubot: a two-link planar arm actuated at the shoulder (thesis sec. 3.1).

State ``x = (q1, q2, dq1, dq2)``: ``q1`` is the shoulder angle measured from the
*upward* vertical, ``q2`` the elbow angle relative to link 1 (Fig. 3.1). Input
``u``: the shoulder torque in N m. Up-up is ``(0, 0, 0, 0)``, down-down is
``(-pi, 0, 0, 0)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import casadi as ca
import numpy as np

from nmpc_gym.models.base import Model

__all__ = ["Pendubot", "PendubotParams"]


@dataclass(frozen=True)
class PendubotParams:
    """Physical parameters of the Pendubot; defaults are thesis Table 3.1 (Quanser).

    Attributes:
        m1: total mass of link 1 [kg].
        l1: length of link 1 [m].
        a1: distance from joint 1 to the centre of mass of link 1 [m].
        J1: inertia moment of link 1 about its centre of mass [kg m^2].
        m2: total mass of link 2 [kg].
        l2: length of link 2 [m] (enters only the rendering / tip position).
        a2: distance from joint 2 to the centre of mass of link 2 [m].
        J2: inertia moment of link 2 about its centre of mass [kg m^2].
        Jm: rotor inertia reflected to the shoulder [kg m^2].
        g: gravitational acceleration [m/s^2].
        b1, b2: viscous joint friction [N m s/rad] (0: the thesis' frictionless model).
        fc1, fc2: Coulomb joint friction [N m] (0 by default), smoothed as
            ``fc * tanh(dq / fc_eps)`` so the dynamics stay differentiable.
        fc_eps: velocity scale of the Coulomb smoothing [rad/s].
        u_max: actuator torque limit [N m]; the input set is ``|u| <= u_max``
            (chapter 4: 0.4 N m).
    """

    m1: float = 0.193
    l1: float = 0.1483
    a1: float = 0.1032
    J1: float = 3.54e-4
    m2: float = 0.073
    l2: float = 0.1804
    a2: float = 0.1065
    J2: float = 2.0e-4
    Jm: float = 4.74e-4
    g: float = 9.81
    b1: float = 0.0
    b2: float = 0.0
    fc1: float = 0.0
    fc2: float = 0.0
    fc_eps: float = 0.05
    u_max: float = 0.4

    def __post_init__(self) -> None:
        for name in ("m1", "l1", "m2", "l2", "g", "u_max", "fc_eps"):
            v = getattr(self, name)
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f"PendubotParams.{name} must be positive and finite, got {v}")
        for name in ("a1", "J1", "a2", "J2", "Jm", "b1", "b2", "fc1", "fc2"):
            v = getattr(self, name)
            if not np.isfinite(v) or v < 0:
                raise ValueError(f"PendubotParams.{name} must be >= 0 and finite, got {v}")


class Pendubot(Model):
    """Pendubot dynamics, eqs. (3.1)-(3.8).

    ``M(q) ddq + C(q, dq) + G(q) = tau - friction``, with ``M`` (3.2)-(3.3), ``C``
    (3.4), ``G`` (3.5) and ``tau = (u, 0)`` (3.6); solved for ``ddq`` as in (3.7).
    Optional viscous and Coulomb friction (zero by default) is subtracted from the
    joint torques.

    Example:
        >>> m = Pendubot()
        >>> bool(np.allclose(m.xdot(m.up_up, [0.0]), 0.0))
        True
    """

    name = "pendubot"
    nx = 4
    nu = 1
    state_names = ("q1 [rad]", "q2 [rad]", "dq1 [rad/s]", "dq2 [rad/s]")
    input_names = ("u [N m]",)
    params_cls = PendubotParams
    params: PendubotParams

    #: Joint-velocity bounds of chapter 4, ``|dq| <= (7.8, 5)`` rad/s (operational).
    DQ_MAX = np.array([7.8, 5.0])

    def _mass_matrix(self, q2: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX]:
        """Entries ``(m11, m12, m22)`` of the mass matrix, eq. (3.3)."""
        p = self.params
        c2 = ca.cos(q2)
        m11 = (
            p.m1 * p.a1**2 + p.m2 * (p.l1**2 + p.a2**2 + 2 * p.l1 * p.a2 * c2) + p.J1 + p.J2 + p.Jm
        )
        m12 = p.m2 * (p.a2**2 + p.l1 * p.a2 * c2) + p.J2
        m22 = p.m2 * p.a2**2 + p.J2
        return m11, m12, m22

    def _build(self, x: ca.SX, u: ca.SX) -> ca.SX:
        p = self.params
        q1, q2, dq1, dq2 = x[0], x[1], x[2], x[3]
        s2 = ca.sin(q2)
        m11, m12, m22 = self._mass_matrix(q2)
        # (3.4)
        h = p.m2 * p.l1 * p.a2 * s2
        C1 = -h * dq2**2 - 2 * h * dq1 * dq2
        C2 = h * dq1**2
        # (3.5): cos(q + pi/2) = -sin(q)
        G1 = -(p.m1 * p.a1 + p.m2 * p.l1) * p.g * ca.sin(q1) - p.m2 * p.a2 * p.g * ca.sin(q1 + q2)
        G2 = -p.m2 * p.a2 * p.g * ca.sin(q1 + q2)
        # (3.6) with optional friction
        fr1 = p.b1 * dq1 + (p.fc1 * ca.tanh(dq1 / p.fc_eps) if p.fc1 > 0 else 0)
        fr2 = p.b2 * dq2 + (p.fc2 * ca.tanh(dq2 / p.fc_eps) if p.fc2 > 0 else 0)
        r1 = u[0] - fr1 - C1 - G1
        r2 = -fr2 - C2 - G2
        # (3.7): closed-form inverse of the 2x2 mass matrix
        det = m11 * m22 - m12 * m12
        ddq1 = (m22 * r1 - m12 * r2) / det
        ddq2 = (-m12 * r1 + m11 * r2) / det
        return ca.vertcat(dq1, dq2, ddq1, ddq2)  # (3.8)

    @property
    def u_min(self) -> np.ndarray:
        return np.array([-self.params.u_max])

    @property
    def u_max(self) -> np.ndarray:
        return np.array([self.params.u_max])

    @property
    def up_up(self) -> np.ndarray:
        """Unstable equilibrium, both links upright: ``(0, 0, 0, 0)``."""
        return np.zeros(4)

    @property
    def down_down(self) -> np.ndarray:
        """Stable equilibrium, both links hanging: ``(-pi, 0, 0, 0)``."""
        return np.array([-np.pi, 0.0, 0.0, 0.0])

    def equilibrium(self, which: str = "up-up") -> tuple[np.ndarray, np.ndarray]:
        """``(x_eq, u_eq)`` for ``"up-up"`` or ``"down-down"`` (zero torque for both)."""
        table = {"up-up": self.up_up, "down-down": self.down_down}
        if which not in table:
            raise ValueError(f"Pendubot.equilibrium: unknown {which!r}; choose from {list(table)}")
        return table[which], np.zeros(1)

    @cached_property
    def energy(self) -> ca.Function:
        """Total mechanical energy ``(x) -> E`` [J], kinetic ``dq' M dq / 2`` plus potential.

        The potential is the one whose gradient is ``G(q)`` of eq. (3.5) (zero at the
        shoulder height); with zero torque and friction ``E`` is conserved, which the
        tests check as a consistency test of (3.3)-(3.5).
        """
        p = self.params
        q1, q2, dq1, dq2 = self.x[0], self.x[1], self.x[2], self.x[3]
        m11, m12, m22 = self._mass_matrix(q2)
        T = 0.5 * (m11 * dq1**2 + 2 * m12 * dq1 * dq2 + m22 * dq2**2)
        V = (p.m1 * p.a1 + p.m2 * p.l1) * p.g * ca.cos(q1) + p.m2 * p.a2 * p.g * ca.cos(q1 + q2)
        return ca.Function("energy", [self.x], [T + V], ["x"], ["E"])

    def tip_positions(self, x: np.ndarray) -> np.ndarray:
        """Cartesian ``(elbow_xy, tip_xy)`` for rendering; y points up, x right."""
        p = self.params
        q1, q2 = float(x[0]), float(x[1])
        elbow = np.array([-p.l1 * np.sin(q1), p.l1 * np.cos(q1)])
        tip = elbow + np.array([-p.l2 * np.sin(q1 + q2), p.l2 * np.cos(q1 + q2)])
        return np.stack([elbow, tip])
