"""Mixed-initiative human-quadrotor control on the MikroKopter (thesis ch. 7).

* :class:`MixedInitiativeParams` - Table 7.1 in one place (the limits come from the
  model: ``MikroKopterParams.tau_max`` / ``omega_max``, never retyped);
* :func:`mi_ocp` - Problem 1 (7.2): the blended cost ``(1 - lambda)`` on task tracking
  ``Q_eta``, the extra outputs ``h = (psi, v_b, omega)`` (7.11)-(7.12) with ``Q_e`` and the
  torques ``R``; ``lambda`` on pilot-input tracking ``Q_nu`` of ``nu = (phi, theta,
  Omega_1..4)``; the rotor-speed state bounds (7.2d) and torque bounds (7.2e) of Table 7.1
  (hard), and the safe ball ``B`` (7.4) around the reference as a soft constraint per
  stage (sec. 7.4.3: "softly constrained to move inside of a ball");
* :func:`pilot_reference` - Remark 3: ``(phi_h, theta_h, F_z,h) -> nu^r`` with
  ``Omega_ss = sqrt(F_z,h / (4 C_T))``;
* :class:`MixedInitiative` - the controller: pilot command in, rotor torques out; the PH
  index (:class:`~nmpc_gym.control.blending.PHIndex`) from the previous solution each step;
  the deadline rule of sec. 7.5.4;
* :class:`SimulatedPilot` - the pilot emulator (7.9)-(7.10): a second NMPC whose stage-1
  state gives ``(phi_h, theta_h, Omega_h)``; :data:`PILOTS` holds the novice and
  experienced weightings (the thesis gives none; ours are documented there).

How ``lambda`` enters without a rebuild: every stage carries the parameter vector
``p_i = (lambda, eta^r_i (3), nu^r_i (6))`` and the least-squares outputs are scaled by
``sqrt(1 - lambda)`` and ``sqrt(lambda)``: ``y = (sqrt(1-lambda) (p - eta^r),
sqrt(lambda) (nu - nu^r), sqrt(1-lambda) h, sqrt(1-lambda) u)`` with the constant
``W = blkdiag(Q_eta, Q_nu, Q_e, R)``, so ``0.5 ||y||_W^2`` is exactly the stage cost
``L`` of (7.2) (and the Gauss-Newton Hessian is exact in ``lambda``). ZOH pilot
prediction (Assumption 3): ``nu^r_i = nu^r_0`` on every stage.

Ball constraint: ``sqrt(||p - eta^r||^2 + eps^2) <= sqrt(r^2 + eps^2)`` (``eps = 1 mm``):
the Euclidean form (7.3), whose RTI linearisation is the tangent half-space (the least
conservative, cf. ch. 6), smoothed at the centre where the norm is not differentiable.
Soft with an exact L1 penalty and an L2 term (:attr:`MixedInitiativeParams.ball_l1`,
``ball_l2``; the thesis gives no slack weights).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from nmpc_gym._validate import as_finite_float, as_vector
from nmpc_gym.control.blending import PHIndex
from nmpc_gym.models.quadrotor import MikroKopter
from nmpc_gym.nmpc.ocp import OCP
from nmpc_gym.nmpc.solver import RTIResult, RTISolver
from nmpc_gym.references import position_reference

__all__ = [
    "NU_IDX",
    "PILOTS",
    "MIStep",
    "MixedInitiative",
    "MixedInitiativeParams",
    "PilotWeights",
    "SimulatedPilot",
    "mi_ocp",
    "pilot_ocp",
    "pilot_reference",
]

#: MikroKopter state indices: position, the pilot variables ``nu = (phi, theta, Omega_1..4)``
#: and the extra outputs ``h = (psi, v_b, omega)`` of (7.11).
POS_IDX = (0, 1, 2)
NU_IDX = (3, 4, 12, 13, 14, 15)
H_IDX = (5, 6, 7, 8, 9, 10, 11)
#: Smoothing of the ball constraint's norm at the centre [m].
BALL_EPS = 1e-3


@dataclass(frozen=True)
class MixedInitiativeParams:
    """Parameters of the blending mechanism and the MI NMPC, thesis Table 7.1.

    The bounds ``0 <= Omega <= 0.09 kHz`` and ``|u| <= 0.1285 N m`` of Table 7.1 are the
    model's (``MikroKopterParams.omega_max``, ``tau_max``) and are read from it.

    Attributes:
        r: radius of the safe ball ``B`` [m]. n_b: virtual horizon ``N_b``.
        mu1, mu2, theta2, zeta: the Richards curve (7.7).
        lambda0: ``lambda`` before a previous solution exists (sec. 7.5.3).
        t_N: horizon [s]. N: shooting intervals (``t_N / N`` = 15 ms).
        Q_eta: diagonal of ``Q_eta = Q_eta_N`` (positions).
        Q_nu: diagonal of ``Q_nu = Q_nu_N`` (``phi, theta, Omega_1..4``).
        Q_e: diagonal of ``Q_e = Q_e_N`` (``psi, v_b, omega``).
        R: diagonal of ``R`` (torques).
        ball_l1, ball_l2: L1 / L2 penalties of the ball's slack (not in the thesis; both 0:
            no ball rows). L2 only by default: an exact-L1 side sits at the kink, which the
            engine leaves to the dense QP (10-400 ms at N = 50 here, measured), while a
            violated L2 side stays in its Riccati active-set path.
        omega_min: lower rotor-speed bound [kHz] (Table 7.1: 0).
        rotor_margin: the rotor-speed bounds are tightened by this [kHz] and made soft
            (L2 weight ``rotor_l2``; Table 7.1 has them hard, see :func:`_rotor_bounds`):
            the plant stays inside the true bounds (measured in the experiment).
        rotor_l2: L2 penalty of the rotor-speed slack [1/kHz^2].
    """

    r: float = 0.175
    n_b: int = 10
    mu1: float = 0.99
    mu2: float = 0.3
    theta2: float = 55.0
    zeta: float = 1e-13
    lambda0: float = 0.5
    t_N: float = 0.75
    N: int = 50
    Q_eta: tuple[float, ...] = (100.0, 100.0, 200.0)
    Q_nu: tuple[float, ...] = (800.0,) * 6
    Q_e: tuple[float, ...] = (10.0, 3.0, 3.0, 3.0, 3.0, 3.0, 10.0)
    R: tuple[float, ...] = (70.0,) * 4
    ball_l1: float = 0.0
    ball_l2: float = 1e3
    omega_min: float = 0.0
    rotor_margin: float = 5e-3
    rotor_l2: float = 1e4

    def __post_init__(self) -> None:
        self.blending()  # validates r, n_b, mu1, mu2, theta2, zeta, lambda0
        as_finite_float("t_N", self.t_N, 0.0, 1e3, lo_open=True, where="MixedInitiativeParams")
        if not isinstance(self.N, int) or isinstance(self.N, bool) or not 1 <= self.N <= 10_000:
            raise ValueError(
                f"MixedInitiativeParams: N must be an integer in [1, 10000], got {self.N!r}"
            )
        if self.n_b > self.N:
            raise ValueError(
                f"MixedInitiativeParams: n_b must be <= N (the virtual horizon lies in the "
                f"prediction), got n_b={self.n_b}, N={self.N}"
            )
        for name, n in (("Q_eta", 3), ("Q_nu", 6), ("Q_e", 7), ("R", 4)):
            v = as_vector(name, getattr(self, name), n, 0.0, 1e12, where="MixedInitiativeParams")
            object.__setattr__(self, name, tuple(v.tolist()))
        for name in ("ball_l1", "ball_l2"):
            as_finite_float(name, getattr(self, name), 0.0, 1e12, where="MixedInitiativeParams")
        as_finite_float("omega_min", self.omega_min, 0.0, 1.0, where="MixedInitiativeParams")
        as_finite_float("rotor_margin", self.rotor_margin, 0.0, 0.01, where="MixedInitiativeParams")
        as_finite_float(
            "rotor_l2", self.rotor_l2, 0.0, 1e12, lo_open=True, where="MixedInitiativeParams"
        )

    @property
    def has_ball(self) -> bool:
        """Whether the OCP has the ball as a soft constraint (``ball_l1 = ball_l2 = 0``: no,
        the thesis' Problem 1 with (7.2b)-(7.2e) only; ``B`` then acts through ``lambda``)."""
        return self.ball_l1 > 0 or self.ball_l2 > 0

    @property
    def dt(self) -> float:
        """Shooting interval ``t_N / N`` [s]."""
        return self.t_N / self.N

    def blending(self, **changes: Any) -> PHIndex:
        """The :class:`~nmpc_gym.control.blending.PHIndex` of these parameters."""
        kw = {k: getattr(self, k) for k in ("r", "n_b", "mu1", "mu2", "theta2", "zeta", "lambda0")}
        kw.update(changes)
        return PHIndex(**kw)

    def as_dict(self) -> dict[str, Any]:
        """The parameters (for result files)."""
        return asdict(self)


def pilot_reference(command: Any, model: MikroKopter) -> np.ndarray:
    """Remark 3: the joystick command ``(phi_h [rad], theta_h [rad], F_z,h [N])`` as the
    pilot-input reference ``nu^r = (phi_h, theta_h, Omega_ss 1_4)``, ``Omega_ss =
    sqrt(F_z,h / (4 C_T))`` [kHz] (hover assumption, eq. (3.20); the desired yaw rate is
    zero, sec. 7.5.1).

    Raises:
        ValueError: not 3 finite numbers, or a negative thrust.
    """
    c = as_vector("command", command, 3, where="pilot_reference", labels=("phi", "theta", "F_z"))
    if c[2] < 0:
        raise ValueError(f"pilot_reference: the thrust F_z,h must be >= 0 N, got {c[2]:g}")
    om = math.sqrt(c[2] / (4.0 * model.params.C_T))
    return np.array([c[0], c[1], om, om, om, om])


def _rotor_bounds(model: MikroKopter, params: MixedInitiativeParams) -> dict[str, Any]:
    """``omega_min + m <= Omega <= omega_max - m`` (``m = rotor_margin``), soft with the
    L2 weight ``rotor_l2``: a violated soft row stays in the engine's Riccati active-set
    path, a violated *hard* row sends the step to the dense QP (200 inputs at N = 50:
    10-40 ms here, measured). The margin keeps the plant inside the true bounds."""
    lim = model.state_limits  # Omega in [0, omega_max] from MikroKopterParams
    m = params.rotor_margin
    n = len(lim.idx)
    return {
        "idxbx": list(lim.idx),
        "lbx": np.maximum(np.asarray(lim.lb, float), params.omega_min) + m,
        "ubx": np.asarray(lim.ub, float) - m,
        "idxsbx": list(range(n)),
    }


def mi_ocp(model: MikroKopter | None = None, params: MixedInitiativeParams | None = None) -> OCP:
    """Problem 1 (7.2) for the MikroKopter with the Table-7.1 parameters.

    Stage parameters ``p_i = (lambda, eta^r_i, nu^r_i)`` (10 numbers); ``yref = 0``.
    Hard: ``model.u_min <= u <= model.u_max``, ``omega_min <= Omega <= omega_max``.
    Soft: the ball ``||p - eta^r|| <= r`` on every stage (see the module docstring).
    """
    model = MikroKopter() if model is None else model
    params = MixedInitiativeParams() if params is None else params
    pos, nu_idx, h_idx = list(POS_IDX), list(NU_IDX), list(H_IDX)

    def outputs(x: ca.SX, p: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX]:
        lam = p[0]
        a, b = ca.sqrt(1 - lam), ca.sqrt(lam)
        return a * (x[pos] - p[1:4]), b * (x[nu_idx] - p[4:10]), a * x[h_idx]

    def y(x: ca.SX, u: ca.SX, p: ca.SX) -> ca.SX:
        return ca.vertcat(*outputs(x, p), ca.sqrt(1 - p[0]) * u)

    def y_e(x: ca.SX, p: ca.SX) -> ca.SX:
        return ca.vertcat(*outputs(x, p))

    def ball(x: ca.SX, p: ca.SX) -> ca.SX:
        d = x[pos] - p[1:4]
        return ca.sqrt(ca.dot(d, d) + BALL_EPS**2)

    W_e = np.diag(np.concatenate([params.Q_eta, params.Q_nu, params.Q_e]))
    W = np.diag(np.concatenate([np.diag(W_e), params.R]))
    x_hover, _ = model.hover()
    p0 = np.concatenate([[params.lambda0], x_hover[pos], x_hover[nu_idx]])
    ub = math.sqrt(params.r**2 + BALL_EPS**2)
    l1, l2 = params.ball_l1, params.ball_l2
    zr, z0 = [params.rotor_l2] * 4, [0.0] * 4
    opts: dict[str, Any] = {
        "Zl": zr, "Zu": zr, "zl": z0, "zu": z0, "Zl_e": zr, "Zu_e": zr, "zl_e": z0, "zu_e": z0,
    }  # fmt: skip
    if params.has_ball:
        opts = {
            "con_h_expr": lambda x, u, p: ball(x, p), "lh": [0.0], "uh": [ub],
            "con_h_expr_e": ball, "lh_e": [0.0], "uh_e": [ub], "idxsh": [0], "idxsh_e": [0],
            **{k: [*v, l2 if k[0] == "Z" else l1] for k, v in opts.items()},
        }  # fmt: skip
    return OCP(
        model,
        N=params.N,
        dt=params.dt,
        W=W,
        W_e=W_e,
        cost_y_expr=y,
        cost_y_expr_e=y_e,
        n_p=10,
        p=p0,
        lbu=model.u_min,
        ubu=model.u_max,
        **_rotor_bounds(model, params),
        **opts,
        name="mikrokopter_mi",
    )


@dataclass
class MIStep:
    """One step of :class:`MixedInitiative`.

    Attributes:
        u: rotor torques to apply [N m] (inside the model's bounds, finite).
        lam: the PH index used in this step.
        nu_ref: the pilot-input reference ``nu^r`` of this step.
        nu_cmd: the MI NMPC's command, ``nu`` of its predicted stage-1 state (the
            counterpart of the pilot's (7.10)).
        d_res: largest residual (7.5) of the previous prediction [m] (``nan`` at start).
        status: the RTI status (``"deadline"``: the solve exceeded the period).
        fallback: the previous solution's stage-1 input was applied (sec. 7.5.4).
        time_us: wall time of the RTI [us] (what the deadline rule sees).
        cpu_us: CPU time of this thread during the RTI [us] (excludes the time the OS gave
            to other processes: the cost of the solve on a loaded machine).
        result: the engine's :class:`~nmpc_gym.nmpc.RTIResult`.
    """

    u: np.ndarray
    lam: float
    nu_ref: np.ndarray
    nu_cmd: np.ndarray
    d_res: float
    status: str
    fallback: bool
    time_us: float
    cpu_us: float
    result: RTIResult = field(repr=False)


class MixedInitiative:
    """The mixed-initiative controller of thesis ch. 7 on the MikroKopter.

    Per call: ``lambda`` from the previous solution's predicted positions over the
    virtual horizon (7.5)-(7.8) (``lambda0`` before one exists), the stage parameters
    ``(lambda, eta^r(t + i dt), nu^r)`` with the ZOH pilot prediction, one Gauss-Newton
    RTI (:class:`~nmpc_gym.nmpc.RTISolver`, condensed DAQP by default), and the torques
    of stage 0. A solve that fails or takes longer than ``period`` applies the previous
    solution's stage-1 input (sec. 7.5.4: the engine's deadline rule, ``status ==
    "deadline"``); the control loop never raises on a QP failure and never returns NaN.

    Args:
        reference: the collision-free position reference ``eta^r`` (callable ``t -> (3,)``,
            samples or a point, see :func:`~nmpc_gym.references.position_reference`).
        period: control period [s] (the env's ``dt``); the deadline of a solve.
        model: the MikroKopter (default parameters: Table 3.3).
        params: :class:`MixedInitiativeParams` (Table 7.1).
        deadline: apply the deadline rule (``False``: always use the new solution).
        **solver_options: for :class:`~nmpc_gym.nmpc.RTISolver` (``qp_solver``, ``codegen``,
            ``levenberg_marquardt``, ...).

    Example:
        >>> mi = MixedInitiative((0.0, 0.0, 1.0), period=0.015, codegen=False, deadline=False)
        >>> x, _ = mi.model.hover((0.0, 0.0, 1.0))
        >>> step = mi.step(x, 0.0, pilot_reference(mi.hover_command(), mi.model))
        >>> round(step.lam, 2), step.status
        (0.5, 'success')
    """

    def __init__(
        self,
        reference: Any,
        period: float,
        model: MikroKopter | None = None,
        params: MixedInitiativeParams | None = None,
        deadline: bool = True,
        **solver_options: Any,
    ) -> None:
        self.model = MikroKopter() if model is None else model
        self.params = MixedInitiativeParams() if params is None else params
        self.period = as_finite_float(
            "period", period, 0.0, 10.0, lo_open=True, where="MixedInitiative"
        )
        self.blend = self.params.blending()
        self.reference = position_reference(reference, self.params.dt, "MixedInitiative: reference")
        self.ocp = mi_ocp(self.model, self.params)
        if deadline:
            solver_options.setdefault("time_budget_us", self.period * 1e6)
        self.solver = RTISolver(self.ocp, **solver_options)
        self._times = self.params.dt * np.arange(self.params.N + 1)
        self._P = np.tile(self.ocp.p[0], (self.params.N + 1, 1))
        #: a constant ``lambda`` in ``(0, 1)`` instead of the PH index (``None``: blend);
        #: e.g. just below 1 for unassisted flight (the NMPC tracks the pilot only)
        self.fixed_lambda: float | None = None
        self.reset()

    def hover_command(self) -> np.ndarray:
        """The joystick command that hovers level: ``(0, 0, m g)``."""
        p = self.model.params
        return np.array([0.0, 0.0, p.m * p.g])

    def reset(self, x0: Any = None, t0: float = 0.0) -> None:
        """Forget the previous solution (``lambda`` back to ``lambda0``); warm start at ``x0``."""
        self._prev_eta: np.ndarray | None = None
        self._prev_ref: np.ndarray | None = None
        self.lam = self.params.lambda0 if self.fixed_lambda is None else self.fixed_lambda
        if x0 is None:
            self.solver.reset()
        else:
            x0 = self.model.check_state(x0, what="MixedInitiative.reset x0")
            self.solver.reset(x0, self.model.hover()[1])
        self.last: MIStep | None = None

    def reference_horizon(self, t: float) -> np.ndarray:
        """``eta^r`` at the ``N + 1`` nodes from ``t`` [s], ``(N + 1, 3)``."""
        return np.array([self.reference(float(t + s)) for s in self._times])

    def step(self, x: Any, t: float, nu_ref: Any) -> MIStep:
        """One control step at state ``x``, time ``t`` [s], pilot reference ``nu^r`` (6,).

        Use :func:`pilot_reference` for a joystick command ``(phi_h, theta_h, F_z,h)``.

        Raises:
            ValueError: ``nu_ref`` not 6 finite numbers (the state may be NaN: then the
                engine falls back and the torques stay finite).
        """
        nu = as_vector("nu_ref", nu_ref, 6, where="MixedInitiative.step")
        t = as_finite_float("t", t, -1e9, 1e9, where="MixedInitiative.step")
        d_res = math.nan
        if self._prev_eta is not None:
            nb1 = self.params.n_b + 1
            diff = self._prev_eta[:nb1] - self._prev_ref[:nb1]
            d_res = float(np.sqrt(np.max(np.einsum("ij,ij->i", diff, diff))))
            if math.isfinite(d_res):
                self.lam = self.blend.from_distance(d_res)
        if self.fixed_lambda is not None:
            self.lam = self.fixed_lambda
        ref = self.reference_horizon(t)
        P = self._P
        P[:, 0] = self.lam
        P[:, 1:4] = ref
        P[:, 4:10] = nu  # ZOH (Assumption 3)
        self.solver.set_params(P)
        t0, c0 = time.perf_counter(), time.thread_time()
        res = self.solver.step(np.asarray(x, dtype=np.float64))
        t_us = (time.perf_counter() - t0) * 1e6
        cpu_us = (time.thread_time() - c0) * 1e6
        if not res.fallback and np.all(np.isfinite(res.x)):
            # eta_{i|k} and eta^r_{i|k}, i = 0..N: read by (7.5) at the next step
            self._prev_eta, self._prev_ref = res.x[:, 0:3].copy(), ref
        nu_cmd = res.x[1, list(NU_IDX)] if np.all(np.isfinite(res.x[1])) else nu.copy()
        self.last = MIStep(
            u=res.u0.copy(), lam=float(self.lam), nu_ref=nu.copy(), nu_cmd=nu_cmd.copy(),
            d_res=d_res, status=str(res.status), fallback=bool(res.fallback),
            time_us=float(res.time_total or t_us), cpu_us=cpu_us, result=res,
        )  # fmt: skip
        return self.last


# ============================================================================= pilots
@dataclass(frozen=True)
class PilotWeights:
    """Weights of the pilot emulator (7.9) and its noise (diagonals; thesis: none given).

    Attributes:
        Q1: position ``(x, y, z)``. Q2: attitude ``gamma``. Q3: body velocity. Q4: body
            rates. Q5: rotor-speed error ``Omega - Omega_hov``. R1: torques.
        terminal: ``Q_jN = terminal * Q_j``.
        noise_std: standard deviation of the pilot's attitude noise [rad] (roll, pitch),
            an Ornstein-Uhlenbeck process with correlation time ``noise_tau`` [s].
        thrust_noise_std: the same on the rotor-speed command [kHz].
        N: horizon of the emulator (intervals of the MI's ``t_N / N``).
    """

    Q1: tuple[float, float, float]
    Q2: tuple[float, float, float]
    Q3: tuple[float, float, float]
    Q4: tuple[float, float, float]
    Q5: float
    R1: float
    terminal: float = 1.0
    noise_std: float = 0.0
    noise_tau: float = 0.3
    thrust_noise_std: float = 0.0
    N: int = 25


#: The two pilots of sec. 7.5.1 (our choice; the thesis gives no numbers): the novice with
#: small weights (a loosely tracked, weakly damped reference: oscillatory inputs) and
#: strong correlated attitude noise; the experienced with heavy position and velocity
#: weights (well damped, precise) and little noise.
PILOTS: dict[str, PilotWeights] = {
    "novice": PilotWeights(
        Q1=(10.0, 10.0, 40.0), Q2=(0.3, 0.3, 1.0), Q3=(0.05, 0.05, 1.0),
        Q4=(0.3, 0.3, 1.0), Q5=10.0, R1=1e-3, terminal=1.0,
        noise_std=0.025, noise_tau=0.5, thrust_noise_std=8e-4,
    ),
    "experienced": PilotWeights(
        Q1=(200.0, 200.0, 400.0), Q2=(1.0, 1.0, 10.0), Q3=(20.0, 20.0, 20.0),
        Q4=(1.0, 1.0, 10.0), Q5=10.0, R1=1e-3, terminal=5.0,
        noise_std=0.004, noise_tau=0.3, thrust_noise_std=1e-4,
    ),
}  # fmt: skip


def pilot_ocp(model: MikroKopter, weights: PilotWeights, dt: float) -> OCP:
    """The pilot emulator's OCP (7.9): ``(p - eta^r, gamma, v_b, omega, Omega - Omega_hov,
    u)`` with the diagonal weights of ``weights``, the MI's constraints (7.2b)-(7.2e).

    ``yref`` of stage ``i`` is ``(eta^r_i, 0, 0, 0, Omega_hov 1_4, 0)`` (set per step);
    ``u^T R_1 u`` as printed: ``R_1`` must be small against ``Q_5`` (rotor speeds in kHz,
    torques in N m), or the emulator plans to lower the hover torque and its thrust
    command sags (with ``R_1 = Q_5 = 1`` the planned rotor speed fell from 0.066 to 0.052 kHz).
    """
    w = weights
    mi = MixedInitiativeParams()  # the same rotor-speed bounds (the interface's limits)
    wx = np.concatenate([w.Q1, w.Q2, w.Q3, w.Q4, np.full(4, w.Q5)])
    x_hover, _ = model.hover()
    yref = np.concatenate([x_hover, np.zeros(model.nu)])
    return OCP(
        model,
        N=w.N,
        dt=dt,
        W=np.diag(np.concatenate([wx, np.full(model.nu, w.R1)])),
        W_e=np.diag(w.terminal * wx),
        yref=yref,
        yref_e=x_hover,
        lbu=model.u_min,
        ubu=model.u_max,
        **_rotor_bounds(model, mi),
        Zl=[mi.rotor_l2] * 4,
        Zu=[mi.rotor_l2] * 4,
        zl=[0.0] * 4,
        zu=[0.0] * 4,
        name="mikrokopter_pilot",
    )


class SimulatedPilot:
    """A pilot emulated by a second NMPC (7.9); its stage-1 state is the command (7.10).

    ``command(x, t)`` returns ``nu^r = (phi_1*, theta_1*, Omega_1*)`` plus the pilot's
    seeded noise (an Ornstein-Uhlenbeck process per channel, :class:`PilotWeights`),
    clipped to the model's rotor-speed range; ``joystick(x, t)`` the same as the joystick
    command ``(phi_h, theta_h, F_z,h)`` of sec. 7.5.1 (what the experiment uses: the four
    rotor speeds of a pilot's plan are no joystick input, and fed to the MI NMPC as
    references they drove single rotors to a stall, measured). The pilot tracks the same
    reference as the MI controller (the helix), but sees nothing of the ball or the obstacles.

    Args:
        reference: callable ``t -> (3,)`` (or samples / a point).
        skill: ``"novice"``, ``"experienced"`` or a :class:`PilotWeights`.
        dt: interval of the emulator's horizon and of the noise process [s].
        model: the MikroKopter the pilot believes it flies.
        seed: seed of the pilot noise.
        **solver_options: for :class:`~nmpc_gym.nmpc.RTISolver`.
    """

    def __init__(
        self,
        reference: Any,
        skill: str | PilotWeights,
        dt: float,
        model: MikroKopter | None = None,
        seed: int | None = None,
        **solver_options: Any,
    ) -> None:
        if isinstance(skill, str):
            if skill not in PILOTS:
                raise ValueError(
                    f"SimulatedPilot: skill must be one of {sorted(PILOTS)}, got {skill!r}"
                )
            skill = PILOTS[skill]
        if not isinstance(skill, PilotWeights):
            raise TypeError(f"SimulatedPilot: skill must be a name or PilotWeights, got {skill!r}")
        self.weights = skill
        self.model = MikroKopter() if model is None else model
        self.dt = as_finite_float("dt", dt, 0.0, 10.0, lo_open=True, where="SimulatedPilot")
        self.reference: Callable[[float], np.ndarray] = position_reference(
            reference, self.dt, "SimulatedPilot: reference"
        )
        self.ocp = pilot_ocp(self.model, skill, self.dt)
        solver_options.setdefault("sqp_iters", 1)
        self.solver = RTISolver(self.ocp, **solver_options)
        self._yref = np.tile(self.ocp.yref[0], (skill.N, 1))
        self._times = self.dt * np.arange(skill.N + 1)
        self.seed(seed)
        self.last: RTIResult | None = None

    def seed(self, seed: int | None) -> None:
        """Restart the noise process from ``seed`` and forget the previous solution."""
        self.rng = np.random.default_rng(seed)
        self._noise = np.zeros(3)
        self.solver.reset()

    def reset(self, x0: Any, seed: int | None = None) -> None:
        """Warm start at ``x0``; restart the noise from ``seed``."""
        self.seed(seed)
        self.solver.reset(np.asarray(x0, float), self.model.hover()[1])

    def command(self, x: Any, t: float) -> np.ndarray:
        """The pilot input ``nu^r`` (6,) at state ``x`` and time ``t``."""
        refs = np.array([self.reference(float(t + s)) for s in self._times])
        self._yref[:, 0:3] = refs[:-1]
        yref_e = self.ocp.yref_e.copy()
        yref_e[0:3] = refs[-1]
        self.solver.set_reference(self._yref, yref_e)
        res = self.solver.step(np.asarray(x, dtype=np.float64))
        self.last = res
        x1 = res.x[1] if np.all(np.isfinite(res.x[1])) else np.asarray(x, float)
        nu = x1[list(NU_IDX)].copy()
        w = self.weights
        a = math.exp(-self.dt / w.noise_tau)
        s = math.sqrt(1.0 - a * a)
        std = np.array([w.noise_std, w.noise_std, w.thrust_noise_std])
        self._noise = a * self._noise + s * std * self.rng.standard_normal(3)
        nu[0:2] += self._noise[0:2]
        nu[2:6] += self._noise[2]
        om_max = float(self.model.params.omega_max)
        nu[2:6] = np.clip(nu[2:6], 0.0, om_max)
        return nu

    def joystick(self, x: Any, t: float) -> np.ndarray:
        """The pilot's joystick command ``(phi_h, theta_h, F_z,h)`` (sec. 7.5.1): the attitude
        of (7.10) and the total thrust ``F_z,h = C_T sum_i Omega_h,i^2`` (3.20) of its rotor
        speeds, which :func:`pilot_reference` maps back to ``Omega_ss 1_4`` (Remark 3)."""
        nu = self.command(x, t)
        return np.array([nu[0], nu[1], self.model.params.C_T * float(np.sum(nu[2:6] ** 2))])
