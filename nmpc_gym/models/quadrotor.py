"""Quadrotor models of thesis sec. 3.2: Crazyflie 2.1 (3.33) and MikroKopter (3.35).

Frames (sec. 3.2.1): inertial frame North-West-Up, body frame at the centre of
mass; position ``p`` inertial, linear velocity ``v_b`` and rates ``omega`` in the
body frame. Quaternions are Hamilton, ``(qw, qx, qy, qz)``.

Attitude conventions (resolved from the seed, tested in ``tests/test_models.py``):

* Crazyflie, eqs. (3.12), (3.17), (3.25), (3.33): ``S(q)`` of (3.12) maps inertial
  vectors into the body frame, ``p_dot = S^T v_b``, ``q_dot = q (x) (0, omega) / 2``.
* MikroKopter, eq. (3.35): the matrix printed as (3.10) is the Z-Y-X (yaw-pitch-roll)
  *body-to-inertial* rotation, so we write ``p_dot = R v_b`` and gravity ``R^T g 1_z``
  (the thesis' ``R^T v_b`` with its ``R`` read as inertial-to-body, i.e. the
  transpose of the printed matrix). The Euler-rate matrix printed as (3.26) cannot
  be the kinematics of (3.10): at zero attitude it maps ``omega_z`` to ``phi_dot``
  and ``omega_x`` to ``psi_dot``. We use the Z-Y-X kinematics consistent with (3.10),
  ``E = [[1, s(phi) t(theta), c(phi) t(theta)], [0, c(phi), -s(phi)],
  [0, s(phi)/c(theta), c(phi)/c(theta)]]``; a test checks that Euler and
  quaternion attitude propagate identically.
"""

from __future__ import annotations

import math
from abc import abstractmethod
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import casadi as ca
import numpy as np

from nmpc_gym._casadi import BufferedFunction
from nmpc_gym.models.base import ERK4_STABILITY_REAL, Model, StateLimits, check_param_fields

__all__ = [
    "Crazyflie",
    "CrazyflieParams",
    "MikroKopter",
    "MikroKopterParams",
    "Quadrotor",
    "euler_to_quat",
    "quat_to_euler",
    "rotation_matrix_euler",
    "rotation_matrix_quat",
]


# ----------------------------------------------------------------------------- kinematics
def rotation_matrix_quat(q: ca.SX) -> ca.SX:
    """``S(q)`` of eq. (3.12): rotates inertial-frame vectors into the body frame."""
    qw, qx, qy, qz = q[0], q[1], q[2], q[3]
    return ca.vertcat(
        ca.horzcat(2 * (qw**2 + qx**2) - 1, 2 * (qx * qy + qw * qz), 2 * (qx * qz - qw * qy)),
        ca.horzcat(2 * (qx * qy - qw * qz), 2 * (qw**2 + qy**2) - 1, 2 * (qy * qz + qw * qx)),
        ca.horzcat(2 * (qx * qz + qw * qy), 2 * (qy * qz - qw * qx), 2 * (qw**2 + qz**2) - 1),
    )


def rotation_matrix_euler(gamma: ca.SX) -> ca.SX:
    """Matrix (3.10), ``R = R_z(psi) R_y(theta) R_x(phi)``: body-to-inertial (Z-Y-X)."""
    phi, theta, psi = gamma[0], gamma[1], gamma[2]
    cf, sf = ca.cos(phi), ca.sin(phi)
    ct, st = ca.cos(theta), ca.sin(theta)
    cp, sp = ca.cos(psi), ca.sin(psi)
    return ca.vertcat(
        ca.horzcat(cp * ct, cp * sf * st - cf * sp, sf * sp + cf * cp * st),
        ca.horzcat(ct * sp, cf * cp + sf * sp * st, cf * sp * st - cp * sf),
        ca.horzcat(-st, ct * sf, cf * ct),
    )


def euler_rate_matrix(gamma: ca.SX) -> ca.SX:
    """``E(gamma)`` with ``gamma_dot = E omega`` for the Z-Y-X angles of (3.10)."""
    phi, theta = gamma[0], gamma[1]
    cf, sf = ca.cos(phi), ca.sin(phi)
    ct, tt = ca.cos(theta), ca.tan(theta)
    return ca.vertcat(
        ca.horzcat(1, sf * tt, cf * tt),
        ca.horzcat(0, cf, -sf),
        ca.horzcat(0, sf / ct, cf / ct),
    )


def quat_rate(q: ca.SX, omega: ca.SX) -> ca.SX:
    """Eq. (3.25): ``q_dot = q (x) (0, omega) / 2`` with body rates ``omega``."""
    wx, wy, wz = omega[0], omega[1], omega[2]
    Om = ca.vertcat(
        ca.horzcat(0, -wx, -wy, -wz),
        ca.horzcat(wx, 0, wz, -wy),
        ca.horzcat(wy, -wz, 0, wx),
        ca.horzcat(wz, wy, -wx, 0),
    )
    return 0.5 * Om @ q


def euler_to_quat(phi: float, theta: float, psi: float) -> np.ndarray:
    """Unit quaternion whose body-to-inertial rotation equals (3.10) at these angles.

    This is the conjugate of the expression printed as eq. (3.11), which yields the
    inertial-to-body quaternion (``S(q) = R``); with ``S`` of (3.12) being
    inertial-to-body for the Crazyflie state, the state quaternion is the conjugate.
    """
    cf, sf = np.cos(phi / 2), np.sin(phi / 2)
    ct, st = np.cos(theta / 2), np.sin(theta / 2)
    cp, sp = np.cos(psi / 2), np.sin(psi / 2)
    return np.array(
        [
            cf * ct * cp + sf * st * sp,
            sf * ct * cp - cf * st * sp,
            cf * st * cp + sf * ct * sp,
            cf * ct * sp - sf * st * cp,
        ]
    )


def quat_to_euler(q: np.ndarray) -> np.ndarray:
    """Z-Y-X angles ``(phi, theta, psi)`` of a (body-to-inertial) unit quaternion."""
    qw, qx, qy, qz = np.asarray(q, dtype=float) / np.linalg.norm(q)
    phi = np.arctan2(2 * (qw * qx + qy * qz), 1 - 2 * (qx**2 + qy**2))
    theta = np.arcsin(np.clip(2 * (qw * qy - qz * qx), -1.0, 1.0))
    psi = np.arctan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy**2 + qz**2))
    return np.array([phi, theta, psi])


def _rigid_body_rates(J: tuple[Any, Any, Any], M: ca.SX, omega: ca.SX) -> ca.SX:
    """Eq. (3.24): ``omega_dot = J^-1 (M - omega x J omega)`` for diagonal ``J``."""
    Jv = ca.vertcat(*J)
    return (M - ca.cross(omega, Jv * omega)) / Jv


# ----------------------------------------------------------------------------- common
class Quadrotor(Model):
    """Attitude helpers shared by the quadrotor models, derived from their own rotation.

    Each model names the body-to-inertial rotation of its attitude state once
    (:meth:`_attitude_rotation`, built from :func:`rotation_matrix_quat` /
    :func:`rotation_matrix_euler`); the CasADi functions and the fast numpy
    evaluators below derive from it, so nothing else writes the matrix again.
    """

    @staticmethod
    @abstractmethod
    def _attitude_rotation(x: ca.SX) -> ca.SX:
        """Body-to-inertial rotation matrix of the attitude in state ``x`` (SX)."""

    @cached_property
    def body_to_inertial(self) -> ca.Function:
        """``(x) -> R``: body-to-inertial rotation of the attitude of state ``x``."""
        x = ca.SX.sym("x", self.nx)
        R = self._attitude_rotation(x)
        return ca.Function(f"R_{self.name}", [x], [R], ["x"], ["R"])

    @cached_property
    def up_z(self) -> ca.Function:
        """``(x) -> R[2, 2]``: vertical component of the body z-axis (cosine of the tilt)."""
        x = ca.SX.sym("x", self.nx)
        return ca.Function(
            f"up_z_{self.name}", [x], [self.body_to_inertial(x)[2, 2]], ["x"], ["up_z"]
        )

    @cached_property
    def _attitude_buffered(self) -> BufferedFunction:
        x = ca.SX.sym("x", self.nx)
        R = self.body_to_inertial(x)
        return BufferedFunction(ca.Function(f"attitude_{self.name}", [x], [R, R[2, 2]]))

    def body_to_inertial_numpy(self, x: np.ndarray) -> np.ndarray:
        """:attr:`body_to_inertial` at a numeric state, as a new ``(3, 3)`` array."""
        fun = self._attitude_buffered
        fun.args[0][:] = x
        return fun.eval()[0].copy()

    def up_z_numpy(self, x: np.ndarray) -> float:
        """:attr:`up_z` at a numeric state, as a float."""
        fun = self._attitude_buffered
        fun.args[0][:] = x
        return fun.eval()[1].item()

    def _as_params(self, params: Any) -> Any:
        return params if type(params) is self.params_cls else self.make_params(params)

    @abstractmethod
    def max_stable_step(self, params: Any = None) -> float:
        """Largest stable ERK4 step [s] for this robot's stiffest mode (``params``:
        another parameter set of the same robot, default the model's own)."""

    @property
    def hover_speed(self) -> float:
        """Rotor speed at which the four rotors carry the weight, ``sqrt(m g / (4 C_T))``
        (Crazyflie: krpm, MikroKopter: kHz)."""
        p = self.params
        return float(np.sqrt(p.m * p.g / (4 * p.C_T)))


# ----------------------------------------------------------------------------- Crazyflie
@dataclass(frozen=True)
class CrazyflieParams:
    """Crazyflie 2.1 parameters; defaults from thesis Table 3.2, except the mass.

    Attributes:
        m: total mass [kg]. **0.033 kg, not the 0.33 kg printed in Table 3.2.** With
            ``C_T = 3.25e-4 N/krpm^2`` and 22 krpm the four rotors lift at most
            ``4 * 3.25e-4 * 22^2 = 0.63 N``, less than the 3.2 N weight of 0.33 kg;
            the Crazyflie 2.1 weighs 27 g plus battery/markers (Bitcraze datasheet:
            27 g take-off weight), and 0.033 kg hovers at 15.8 krpm, inside the bounds.
        l: half the distance between rotors (= arm length / sqrt 2) [m].
        Jxx, Jyy, Jzz: principal inertia moments [kg m^2].
        C_D: drag (yaw-moment) coefficient [N m / krpm^2].
        C_T: thrust coefficient [N / krpm^2].
        g: gravitational acceleration [m/s^2].
        omega_max: maximum propeller speed [krpm] (input bounds are ``[0, omega_max]``).
        quat_gain: gain ``k`` [1/s] of the norm-correction term ``k (1 - |q|^2) q``
            added to (3.25). It vanishes on unit quaternions (so the dynamics equal
            (3.33) there) and pulls the norm back to 1 against integration drift.
    """

    m: float = 0.033
    l: float = 0.0325
    Jxx: float = 1.395e-5
    Jyy: float = 1.395e-5
    Jzz: float = 2.173e-5
    C_D: float = 7.9379e-6
    C_T: float = 3.25e-4
    g: float = 9.81
    omega_max: float = 22.0
    quat_gain: float = 1.0

    def __post_init__(self) -> None:
        check_param_fields(
            self,
            positive=("m", "l", "Jxx", "Jyy", "Jzz", "C_D", "C_T", "g", "omega_max"),
            ranges={"quat_gain": (0.0, 1e6)},
        )


class Crazyflie(Quadrotor):
    """Crazyflie 2.1 nano-quadrotor, eq. (3.33), X configuration (3.27).

    State ``xi = (p [m], q = (qw, qx, qy, qz), v_b [m/s], omega [rad/s])`` (13);
    input ``u = (Omega_1..Omega_4)`` propeller speeds in krpm, ``0 <= u <= 22``.

    Example:
        >>> cf = Crazyflie()
        >>> x, u = cf.hover()
        >>> round(float(u[0]), 2)
        15.78
    """

    name = "crazyflie"
    nx = 13
    nu = 4
    state_names = (
        "x [m]", "y [m]", "z [m]", "qw", "qx", "qy", "qz",
        "vx [m/s]", "vy [m/s]", "vz [m/s]", "wx [rad/s]", "wy [rad/s]", "wz [rad/s]",
    )  # fmt: skip
    input_names = ("Omega1 [krpm]", "Omega2 [krpm]", "Omega3 [krpm]", "Omega4 [krpm]")
    params_cls = CrazyflieParams
    params: CrazyflieParams
    #: Valid state range: positions within 1000 km, quaternion entries within 2 (and its
    #: norm in [0.5, 2], see :meth:`check_state`), body velocities within 1 km/s, body
    #: rates within 500 rad/s (ERK4 at 5 ms stays stable on the rotation modes up to ~1100).
    STATE_RANGE = (
        ((-1e6, 1e6),) * 3 + ((-2.0, 2.0),) * 4 + ((-1e3, 1e3),) * 3 + ((-500.0, 500.0),) * 3
    )
    #: Fields of :class:`CrazyflieParams` in the parameter vector ``p`` (all but the
    #: actuator limit ``omega_max``).
    param_names = ("m", "l", "Jxx", "Jyy", "Jzz", "C_D", "C_T", "g", "quat_gain")

    def _build(self, x: ca.SX, u: ca.SX, p: Any) -> ca.SX:
        q, vb, w = x[3:7], x[7:10], x[10:13]
        S = rotation_matrix_quat(q)
        O2 = u * u
        Fz = p.C_T * ca.sum1(O2)  # (3.20)
        M = ca.vertcat(  # (3.27)
            p.C_T * p.l * (-O2[0] - O2[1] + O2[2] + O2[3]),
            p.C_T * p.l * (-O2[0] + O2[1] + O2[2] - O2[3]),
            p.C_D * (-O2[0] + O2[1] - O2[2] + O2[3]),
        )
        pdot = S.T @ vb  # (3.17)
        qdot = quat_rate(q, w) + p.quat_gain * (1 - ca.dot(q, q)) * q  # (3.25) + norm correction
        vdot = ca.vertcat(0, 0, Fz / p.m) - S @ ca.vertcat(0, 0, p.g) - ca.cross(w, vb)  # (3.16)
        wdot = _rigid_body_rates((p.Jxx, p.Jyy, p.Jzz), M, w)  # (3.24)
        return ca.vertcat(pdot, qdot, vdot, wdot)

    @property
    def u_min(self) -> np.ndarray:
        return np.zeros(4)

    @property
    def u_max(self) -> np.ndarray:
        return np.full(4, self.params.omega_max)

    @staticmethod
    def _attitude_rotation(x: ca.SX) -> ca.SX:
        """``S(q / |q|)^T`` of eq. (3.12): for a unit quaternion the ``S^T`` of (3.17)."""
        q = x[3:7]
        return rotation_matrix_quat(q / ca.norm_2(q)).T

    def _extra_state_ok(self, x: np.ndarray) -> bool:
        n2 = float(x[3] * x[3] + x[4] * x[4] + x[5] * x[5] + x[6] * x[6])
        return 0.25 <= n2 <= 4.0

    def _extra_state_ok_sx(self, x: ca.SX) -> ca.SX:
        n2 = ca.sumsqr(x[3:7])
        return ca.logic_and(n2 >= 0.25, n2 <= 4.0)

    def _extra_state_error(self, x: np.ndarray) -> str:
        return (
            f"the quaternion (entries 3..6) must have a norm in [0.5, 2] (the model "
            f"renormalises it), got {float(np.linalg.norm(x[3:7])):.6g}"
        )

    def max_stable_step(self, params: Any = None) -> float:
        """Largest ERK4 step [s] stable for the quaternion norm correction.

        ``k (1 - |q|^2) q`` has the eigenvalue ``-2 k`` along ``q`` at ``|q| = 1``
        (``inf`` for ``k = 0``); the rigid-body modes of (3.33) are not stiff.
        """
        p = self.params if params is None else self._as_params(params)
        k = float(p.quat_gain)
        return ERK4_STABILITY_REAL / (2.0 * k) if k > 0 else float("inf")

    def hover(
        self, position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    ) -> tuple[np.ndarray, np.ndarray]:
        """Hover equilibrium ``(x_eq, u_eq)`` at ``position`` with identity attitude."""
        x = np.zeros(13)
        x[0:3] = position
        x[3] = 1.0
        return x, np.full(4, self.hover_speed)

    equilibrium = hover


# ----------------------------------------------------------------------------- MikroKopter
@dataclass(frozen=True)
class MikroKopterParams:
    """MikroKopter parameters, thesis Table 3.3, read in one consistent unit system.

    Rotor speed ``Omega`` is a state in **kHz**, torques in **N m**, time in s:

    * ``C_T = 595 N/kHz^2`` and ``C_D = 10 N m/kHz^2`` as printed;
    * ``D = 0.5 mN m s`` = 0.5 N m/kHz (1 kHz^-1 = 1e-3 s);
    * ``J_m = 0.08 g m^2`` = 8e-5 kg m^2 = 0.08 N m/(kHz/s) in eq. (3.31).

    Checks (tested): hover at ``Omega = sqrt(m g / (4 C_T)) = 0.0655 kHz`` needs
    ``tau = C_D Omega^2 + D Omega = 0.0756 N m``, inside ``|tau| <= 0.1285`` of
    Table 7.1; the largest sustainable speed at 0.1285 N m is 0.091 kHz (Table 7.1
    bounds ``Omega <= 0.09 kHz``); the rotor time constant at hover is
    ``J_m / (2 C_D Omega + D) = 44 ms``, so ERK4 at 15 ms is stable (``lambda dt = -0.34``).

    Attributes:
        m: mass [kg]. l: arm length [m].
        Jxx, Jyy, Jzz: principal inertia moments [kg m^2]. ``Jzz = 0.07`` is the thesis
            value (its simulations used it) although it violates ``Jzz <= Jxx + Jyy``,
            which every rigid body satisfies; override it for a physical body
            (e.g. ``Jzz=0.018``).
        C_T: thrust coefficient [N/kHz^2]. C_D: drag coefficient [N m/kHz^2].
        J_m: rotor inertia [N m s/kHz]. D: rotor damping [N m/kHz].
        g: gravity [m/s^2].
        tau_max: rotor torque limit [N m], inputs ``|tau| <= tau_max`` (Table 7.1).
        omega_max: operational rotor-speed bound [kHz] (Table 7.1; a state bound for
            controllers, not enforced by the dynamics).
    """

    m: float = 1.04
    l: float = 0.23
    Jxx: float = 0.01
    Jyy: float = 0.01
    Jzz: float = 0.07
    C_T: float = 595.0
    C_D: float = 10.0
    J_m: float = 0.08
    D: float = 0.5
    g: float = 9.81
    tau_max: float = 0.1285
    omega_max: float = 0.09

    def __post_init__(self) -> None:
        check_param_fields(
            self,
            positive=(
                "m", "l", "Jxx", "Jyy", "Jzz", "C_T", "C_D", "J_m", "D", "g", "tau_max",
                "omega_max",
            ),
        )  # fmt: skip
        hover = math.sqrt(self.m * self.g / (4 * self.C_T))
        if hover > MikroKopter.STATE_RANGE[12][1]:
            raise ValueError(
                f"MikroKopterParams: the hover speed sqrt(m g / (4 C_T)) = {hover:.4g} kHz is "
                f"beyond the model's valid rotor range ({MikroKopter.STATE_RANGE[12][1]:g} kHz): "
                f"check m = {self.m:g}, g = {self.g:g}, C_T = {self.C_T:g}"
            )


class MikroKopter(Quadrotor):
    """MikroKopter quadrotor with rotor dynamics, eq. (3.35), + configuration (3.28).

    State ``(p [m], gamma = (phi, theta, psi) [rad], v_b [m/s], omega [rad/s],
    Omega [kHz])`` (16); input ``u = (tau_1..tau_4)`` rotor torques in N m,
    ``|u| <= 0.1285``. See the module docstring for the attitude convention.
    """

    name = "mikrokopter"
    nx = 16
    nu = 4
    state_names = (
        "x [m]", "y [m]", "z [m]", "phi [rad]", "theta [rad]", "psi [rad]",
        "vx [m/s]", "vy [m/s]", "vz [m/s]", "wx [rad/s]", "wy [rad/s]", "wz [rad/s]",
        "Omega1 [kHz]", "Omega2 [kHz]", "Omega3 [kHz]", "Omega4 [kHz]",
    )  # fmt: skip
    input_names = ("tau1 [N m]", "tau2 [N m]", "tau3 [N m]", "tau4 [N m]")
    params_cls = MikroKopterParams
    params: MikroKopterParams
    #: Valid state range: positions within 1000 km, roll and yaw within 1e6 rad, pitch
    #: within 1.55 rad (the Z-Y-X angles are singular at 90 deg), body velocities within
    #: 1 km/s, rates within 500 rad/s, rotor speeds within 1 kHz (11x the bound).
    STATE_RANGE = (
        ((-1e6, 1e6),) * 3
        + ((-1e6, 1e6), (-1.55, 1.55), (-1e6, 1e6))
        + ((-1e3, 1e3),) * 3
        + ((-500.0, 500.0),) * 3
        + ((-1.0, 1.0),) * 4
    )
    #: Fields of :class:`MikroKopterParams` in the parameter vector ``p`` (all but the
    #: limits ``tau_max`` and ``omega_max``).
    param_names = ("m", "l", "Jxx", "Jyy", "Jzz", "C_T", "C_D", "J_m", "D", "g")

    def _build(self, x: ca.SX, u: ca.SX, p: Any) -> ca.SX:
        gamma, vb, w, Om = x[3:6], x[6:9], x[9:12], x[12:16]
        R = rotation_matrix_euler(gamma)
        O2 = Om * Om
        Fz = p.C_T * ca.sum1(O2)  # (3.20)
        M = ca.vertcat(  # (3.28)
            p.C_T * p.l * (O2[1] - O2[3]),
            p.C_T * p.l * (O2[2] - O2[0]),
            p.C_D * (O2[0] - O2[1] + O2[2] - O2[3]),
        )
        pdot = R @ vb
        gdot = euler_rate_matrix(gamma) @ w
        vdot = ca.vertcat(0, 0, Fz / p.m) - R.T @ ca.vertcat(0, 0, p.g) - ca.cross(w, vb)
        wdot = _rigid_body_rates((p.Jxx, p.Jyy, p.Jzz), M, w)
        # (3.31) with the drag written C_D * Omega * |Omega|: identical for Omega >= 0 (the
        # thesis' operating range), and it opposes the rotation when a rotor is driven
        # backwards, instead of running away to -inf in finite time.
        Omdot = (u - p.C_D * Om * ca.fabs(Om) - p.D * Om) / p.J_m
        return ca.vertcat(pdot, gdot, vdot, wdot, Omdot)

    @property
    def u_min(self) -> np.ndarray:
        return np.full(4, -self.params.tau_max)

    @property
    def u_max(self) -> np.ndarray:
        return np.full(4, self.params.tau_max)

    @staticmethod
    def _attitude_rotation(x: ca.SX) -> ca.SX:
        """Matrix (3.10) of the Euler angles, the body-to-inertial ``R`` of (3.35)."""
        return rotation_matrix_euler(x[3:6])

    @property
    def state_limits(self) -> StateLimits:
        """Rotor speeds ``0 <= Omega_i <= omega_max`` (Table 7.1), from the parameters."""
        return StateLimits((12, 13, 14, 15), (0.0,) * 4, (self.params.omega_max,) * 4)

    @property
    def hover_torque(self) -> float:
        """Rotor torque [N m] that holds :attr:`hover_speed`, from eq. (3.31)."""
        p = self.params
        w = self.hover_speed
        return float(p.C_D * w**2 + p.D * w)

    @property
    def rotor_time_constant(self) -> float:
        """Time constant [s] of (3.31) linearised at hover, ``J_m / (2 C_D Omega + D)``:
        ``-1 /`` :meth:`rotor_eigenvalues` at :attr:`hover_speed`."""
        return float(-1.0 / self.rotor_eigenvalues(self.hover_speed)[0])

    @cached_property
    def _rotor_jacobian(self) -> BufferedFunction:
        # d Omega_dot / d Omega from the parametric dynamics: rows 12:16 of df/dx are zero
        # outside that diagonal block, so its diagonal are eigenvalues of df/dx.
        par = self._parametric()
        Om = par.x[12:16]
        jac = ca.diag(ca.jacobian(par.expr[12:16], Om))
        return BufferedFunction(ca.Function("rotor_eig", [par.x, par.u, par.p], [jac]))

    def rotor_eigenvalues(self, omega: Any, params: Any = None) -> np.ndarray:
        """Eigenvalues [1/s] of the rotor modes of (3.31) at rotor speeds ``omega`` [kHz].

        The diagonal of ``d Omega_dot / d Omega`` of :attr:`f_p`, i.e. ``-(2 C_D |Omega|
        + D) / J_m`` (real, negative); ``omega`` is a scalar (all rotors) or 4 speeds,
        ``params`` another parameter set (default the model's own).
        """
        fun = self._rotor_jacobian  # x and u buffers stay 0 but for the rotor speeds
        fun.args[0][12:16] = omega
        fun.args[2][:] = self.param_vector(params)
        return fun.eval()[0].copy()

    def hover(
        self, position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    ) -> tuple[np.ndarray, np.ndarray]:
        """Hover equilibrium ``(x_eq, u_eq)``: level attitude, rotors at hover speed."""
        x = np.zeros(16)
        x[0:3] = position
        x[12:16] = self.hover_speed
        return x, np.full(4, self.hover_torque)

    equilibrium = hover

    def max_stable_step(self, params: Any = None, omega: Any = None) -> float:
        """Largest ERK4 step [s] stable for the rotor modes at rotor speeds ``omega``.

        ``ERK4_STABILITY_REAL / max |lambda|`` with ``lambda`` the :meth:`rotor_eigenvalues`
        (largest in magnitude at the highest speed); ``omega`` defaults to the speed
        bound ``omega_max`` of ``params`` (default the model's own parameters).
        """
        p = self.params if params is None else self._as_params(params)
        om = p.omega_max if omega is None else omega
        lam = max(abs(v) for v in self.rotor_eigenvalues(om, p).tolist())
        return ERK4_STABILITY_REAL / lam
