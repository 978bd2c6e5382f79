"""The Pendubot: a two-link planar arm actuated at the shoulder (thesis sec. 3.1).

State ``x = (q1, q2, dq1, dq2)``: ``q1`` is the shoulder angle measured from the
*upward* vertical, ``q2`` the elbow angle relative to link 1 (Fig. 3.1). Input
``u``: the shoulder torque in N m. Up-up is ``(0, 0, 0, 0)``, down-down is
``(-pi, 0, 0, 0)``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import casadi as ca
import numpy as np

from nmpc_gym._validate import as_vector
from nmpc_gym.models.base import Model, StateLimits, check_param_fields, is_symbolic, wrap_angle

__all__ = ["Pendubot", "PendubotObservation", "PendubotParams"]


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
        Jm: rotor inertia reflected to the shoulder [kg m^2] (Table 3.1, already joint
            side; it enters ``m11`` only, eq. (3.3)).
        Jr1: rotor inertia of a geared shoulder motor on the *motor* side [kg m^2]
            (0 by default), reflected through the gear ratio ``n1``: adds
            ``n1^2 Jr1`` to ``m11`` (see :meth:`Pendubot.rotor_terms`).
        n1: gear ratio of the shoulder drive (motor turns per joint turn, 1 by default).
        Jr2: rotor inertia [kg m^2] of a geared rotor at the elbow whose stator rides on
            link 1 (an elbow motor left unpowered, a geared encoder or brake; 0 by
            default): adds ``Jr2`` to ``m11``, ``n2 Jr2`` to ``m12`` and ``n2^2 Jr2``
            to ``m22``.
        n2: gear ratio of the elbow rotor (1 by default).
        g: gravitational acceleration [m/s^2].
        b1, b2: viscous joint friction [N m s/rad] (0: the thesis' frictionless model).
        fc1, fc2: Coulomb joint friction [N m] (0 by default), smoothed as
            ``fc * tanh(dq / fc_eps)`` so the dynamics stay differentiable.
        fa1, fa2: Coulomb joint friction [N m] of the arctangent shape (0 by default):
            ``fa * (2 / pi) * atan(dq / fc_eps)`` (the ``atan(k dq)`` fits of measured
            Pendubot friction, ``k = 1 / fc_eps``); tends to ``fa sign(dq)`` like the
            ``tanh`` shape, but more slowly (``1 - 2 fc_eps / (pi |dq|)``).
        fs1, fs2: Coulomb joint friction [N m] of the algebraic shape (0 by default):
            ``fs * dq / sqrt(dq^2 + fc_eps^2)``.
        fc_eps: velocity scale of the three Coulomb smoothings [rad/s].
        u_max: actuator torque limit [N m]; the input set is ``|u| <= u_max``
            (chapter 4: 0.4 N m).
        dq_max: operational joint-velocity limits ``|dq_i| <= dq_max_i`` [rad/s]
            (chapter 4: (7.8, 5)); not enforced by the dynamics, reported by the env,
            enforced (soft) by the safety filter.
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
    Jr1: float = 0.0
    n1: float = 1.0
    Jr2: float = 0.0
    n2: float = 1.0
    g: float = 9.81
    b1: float = 0.0
    b2: float = 0.0
    fc1: float = 0.0
    fc2: float = 0.0
    fa1: float = 0.0
    fa2: float = 0.0
    fs1: float = 0.0
    fs2: float = 0.0
    fc_eps: float = 0.05
    u_max: float = 0.4
    dq_max: tuple[float, float] = (7.8, 5.0)

    def __post_init__(self) -> None:
        dq = as_vector("dq_max", self.dq_max, 2, 1e-12, 1e12, where="PendubotParams")
        object.__setattr__(self, "dq_max", (float(dq[0]), float(dq[1])))
        check_param_fields(
            self,
            positive=("m1", "l1", "m2", "l2", "g", "u_max", "fc_eps", "n1", "n2"),
            nonneg=_NONNEG,
        )


class Pendubot(Model):
    """Pendubot dynamics, eqs. (3.1)-(3.8).

    ``M(q) ddq + C(q, dq) + G(q) = tau - friction``, with ``M`` (3.2)-(3.3), ``C``
    (3.4), ``G`` (3.5) and ``tau = (u, 0)`` (3.6); solved for ``ddq`` as in (3.7).
    Optional viscous and Coulomb friction (:meth:`friction`: ``tanh``, ``atan`` and
    algebraic shapes) is subtracted from the joint torques, and geared rotor inertias
    (:meth:`rotor_terms`) are added to ``M``; all are zero by default, which gives the
    thesis' frictionless model (3.8) exactly.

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
    #: Valid state range: angles within 1e6 rad (wound up), velocities within 500 rad/s
    #: (64x the chapter-4 limit; ERK4 at the thesis' 2 ms step stays stable there). The
    #: frictionless model does get fast: saturated random torques pump 0.7 % of 10 s
    #: episodes beyond 200 rad/s (the same with 4x finer integration), none beyond 210.
    STATE_RANGE = ((-1e6, 1e6), (-1e6, 1e6), (-500.0, 500.0), (-500.0, 500.0))

    #: Fields of :class:`PendubotParams` in the parameter vector ``p`` (the dynamics);
    #: ``l2`` (rendering), ``u_max`` and ``dq_max`` (limits) are not.
    param_names = (
        "m1", "l1", "a1", "J1", "m2", "a2", "J2", "Jm", "g",
        "b1", "b2", "fc1", "fc2", "fc_eps",
        "Jr1", "n1", "Jr2", "n2", "fa1", "fa2", "fs1", "fs2",
    )  # fmt: skip

    @staticmethod
    def rotor_terms(p: Any) -> tuple[Any, Any, Any]:
        """What geared rotors add to ``(m11, m12, m22)`` of eq. (3.3) (constants).

        Derivation (Euler-Lagrange, as for (3.1)-(3.3)). A rotor of inertia ``J`` about
        its own axis, parallel to the joint axes, adds ``J w^2 / 2`` to the kinetic energy,
        ``w`` its *absolute* angular velocity (its mass and its inertia as a body carried
        along are part of the link that holds it, ``m_i``, ``a_i``, ``J_i``):

        * shoulder motor, stator on the base, gear ratio ``n1``: the rotor turns at
          ``w = n1 dq1``, so ``T += Jr1 n1^2 dq1^2 / 2``: ``m11 += n1^2 Jr1``. (The
          thesis' ``Jm`` is this term already reflected, ``n1^2 Jr1`` of its motor.)
        * elbow rotor, stator on link 1, gear ratio ``n2``: it turns at ``n2 dq2``
          relative to link 1, which itself turns at ``dq1``, so ``w = dq1 + n2 dq2`` and
          ``T += Jr2 (dq1^2 + 2 n2 dq1 dq2 + n2^2 dq2^2) / 2``: ``m11 += Jr2``,
          ``m12 += n2 Jr2``, ``m22 += n2^2 Jr2``.

        The added matrix ``Jr2 (1, n2)' (1, n2) + diag(n1^2 Jr1, 0)`` is constant and
        positive semi-definite: ``M`` stays symmetric positive definite, ``C`` (3.4)
        (from ``dM/dq2``) and ``G`` (3.5) are unchanged, and the energy of
        :attr:`Pendubot.energy` is still conserved without torque and friction. The
        input ``u`` stays the *joint-side* shoulder torque (the motor's times ``n1``).
        """
        return p.n1**2 * p.Jr1 + p.Jr2, p.n2 * p.Jr2, p.n2**2 * p.Jr2

    @staticmethod
    def _mass_matrix(q2: ca.SX, p: Any) -> tuple[ca.SX, ca.SX, ca.SX]:
        """Entries ``(m11, m12, m22)`` of the mass matrix, eq. (3.3), plus the geared
        rotors of :meth:`rotor_terms` (left out of a numeric build without them)."""
        c2 = ca.cos(q2)
        m11 = (
            p.m1 * p.a1**2 + p.m2 * (p.l1**2 + p.a2**2 + 2 * p.l1 * p.a2 * c2) + p.J1 + p.J2 + p.Jm
        )
        m12 = p.m2 * (p.a2**2 + p.l1 * p.a2 * c2) + p.J2
        m22 = p.m2 * p.a2**2 + p.J2
        if _has(p.Jr1) or _has(p.Jr2):
            r11, r12, r22 = Pendubot.rotor_terms(p)
            m11, m12, m22 = m11 + r11, m12 + r12, m22 + r22
        return m11, m12, m22

    @staticmethod
    def friction(dq: Any, b: Any, fc: Any, fa: Any, fs: Any, eps: Any) -> Any:
        """Friction torque of one joint at velocity ``dq`` [N m] (numbers or SX).

        ``b dq + fc tanh(dq / eps) + fa (2 / pi) atan(dq / eps) + fs dq / sqrt(dq^2 + eps^2)``:
        viscous plus three smooth Coulomb shapes, each tending to its coefficient times
        ``sign(dq)``; a shape whose coefficient is the number 0 is left out.
        """
        out = b * dq
        if _has(fc):
            out = out + fc * ca.tanh(dq / eps)
        if _has(fa):
            out = out + fa * (2.0 / math.pi) * ca.atan(dq / eps)
        if _has(fs):
            out = out + fs * dq / ca.sqrt(dq**2 + eps**2)
        return out

    def _build(self, x: ca.SX, u: ca.SX, p: Any) -> ca.SX:
        q1, q2, dq1, dq2 = x[0], x[1], x[2], x[3]
        s2 = ca.sin(q2)
        m11, m12, m22 = self._mass_matrix(q2, p)
        # (3.4)
        h = p.m2 * p.l1 * p.a2 * s2
        C1 = -h * dq2**2 - 2 * h * dq1 * dq2
        C2 = h * dq1**2
        # (3.5): cos(q + pi/2) = -sin(q)
        G1 = -(p.m1 * p.a1 + p.m2 * p.l1) * p.g * ca.sin(q1) - p.m2 * p.a2 * p.g * ca.sin(q1 + q2)
        G2 = -p.m2 * p.a2 * p.g * ca.sin(q1 + q2)
        # (3.6) with optional friction; the Coulomb terms are left out of a numeric build
        # with their coefficient 0, and are exactly 0 there in the parametric one
        fr1 = self.friction(dq1, p.b1, p.fc1, p.fa1, p.fs1, p.fc_eps)
        fr2 = self.friction(dq2, p.b2, p.fc2, p.fa2, p.fs2, p.fc_eps)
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
    def state_limits(self) -> StateLimits:
        """``|dq| <= dq_max`` on ``(dq1, dq2)`` (chapter 4), from :attr:`PendubotParams.dq_max`."""
        dq = self.params.dq_max
        return StateLimits((2, 3), (-dq[0], -dq[1]), dq)

    @property
    def up_up(self) -> np.ndarray:
        """Unstable equilibrium, both links upright: ``(0, 0, 0, 0)``."""
        return np.zeros(4)

    @property
    def down_down(self) -> np.ndarray:
        """Stable equilibrium, both links hanging: ``(-pi, 0, 0, 0)``."""
        return np.array([-np.pi, 0.0, 0.0, 0.0])

    @staticmethod
    def is_upright(x: Sequence[float] | np.ndarray, tol: float = 0.1) -> Any:
        """Whether both links are within ``tol`` rad of up-up (wrapped angles, strict ``<``).

        The goal test of chapter 4 (``tol`` = 0.1 rad); the env's ``info["upright"]`` and
        the swing-up success test (``nmpc_gym.evaluation``) use it. ``x``: one state
        ``(4,)`` (returns a ``bool``) or rows of states ``(T, 4)`` (a ``bool`` array).

        >>> Pendubot.is_upright([2 * np.pi + 0.05, -0.05, 9.0, 9.0])
        True
        """
        a = np.asarray(x, dtype=float)
        if a.ndim == 1:
            return abs(wrap_angle(float(a[0]))) < tol and abs(wrap_angle(float(a[1]))) < tol
        return np.all(np.abs(wrap_angle(a[..., :2])) < tol, axis=-1)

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
        m11, m12, m22 = self._mass_matrix(q2, p)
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


#: Fields of :class:`PendubotParams` that must be >= 0.
_NONNEG = (
    "a1", "J1", "a2", "J2", "Jm", "Jr1", "Jr2", "b1", "b2",
    "fc1", "fc2", "fa1", "fa2", "fs1", "fs2",
)  # fmt: skip


def _has(fc: Any) -> bool:
    """Whether a friction coefficient enters the expression: a symbol or a number > 0."""
    return is_symbolic(fc) or fc > 0


class PendubotObservation:
    """Raw Pendubot state ``(q1, q2, dq1, dq2)`` -> the ``PendubotEnv`` observation.

    ``(cos q1, sin q1, cos q2, sin q2, dq1, dq2)`` with the velocities clipped to
    ``+-vel_max``, float32 like the env. The env observes through this map and the
    policies' rollouts (numpy and compiled CasADi, :meth:`symbolic`) use the same one.

    Args:
        vel_max: velocity clip [rad/s].
    """

    size = 6

    def __init__(self, vel_max: float = 100.0) -> None:
        self.vel_max = float(vel_max)

    def __call__(self, x: Sequence[float] | np.ndarray, dtype: Any = np.float32) -> np.ndarray:
        out = np.empty(6, dtype=np.float64)
        self.into(np.asarray(x, dtype=float).ravel(), out)
        return out.astype(dtype, copy=False)

    def symbolic(self, x: Any) -> Any:
        """The same map on a CasADi symbol (for rollouts compiled with ERK4)."""
        import casadi as ca

        vm = self.vel_max
        return ca.vertcat(
            ca.cos(x[0]),
            ca.sin(x[0]),
            ca.cos(x[1]),
            ca.sin(x[1]),
            ca.fmin(ca.fmax(x[2], -vm), vm),
            ca.fmin(ca.fmax(x[3], -vm), vm),
        )

    def into(self, x: np.ndarray, out: np.ndarray) -> None:
        """Write the observation of ``x`` into ``out[:6]`` (float64, no allocation)."""
        q1, q2, v1, v2 = float(x[0]), float(x[1]), float(x[2]), float(x[3])
        vm = self.vel_max
        out[0] = math.cos(q1)
        out[1] = math.sin(q1)
        out[2] = math.cos(q2)
        out[3] = math.sin(q2)
        out[4] = v1 if -vm <= v1 <= vm else math.copysign(vm, v1)
        out[5] = v2 if -vm <= v2 <= vm else math.copysign(vm, v2)
