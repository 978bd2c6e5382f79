"""Crazyflie position controllers of thesis ch. 5: RTI NMPC (OCP 5.1) and the LQR baseline.

Both are policies ``controller(x, t) -> u``: the raw 13-state ``x`` (the state the
input will act on: the measurement, or a :class:`~nmpc_gym.control.StatePredictor`
prediction) and the time ``t`` [s] it refers to, at which the time-varying position
reference is sampled. A reference is a point ``(3,)``, a callable ``t -> (3,)`` or a
:class:`~nmpc_gym.control.Trajectory`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from nmpc_gym.control.references import Trajectory
from nmpc_gym.models.quadrotor import Crazyflie
from nmpc_gym.nmpc import OCP, RTISolver
from nmpc_gym.presets.crazyflie import crazyflie_ocp
from nmpc_gym.nmpc.solver import RTIResult
from nmpc_gym.policies.lqr import LQR, quaternion_state_map

__all__ = [
    "LQR_Q",
    "LQR_R",
    "PositionLQR",
    "PositionNMPC",
    "crazyflie_lqr",
    "reference_function",
]

PositionReference = Any  # (3,) point | Callable[[float], (3,)] | Trajectory


def reference_function(reference: PositionReference) -> Callable[[float], np.ndarray]:
    """Normalise a position reference to a callable ``t -> (3,)`` (validated at ``t = 0``)."""
    if isinstance(reference, Trajectory):
        return reference.position
    if callable(reference):
        fn = reference
    else:
        p = np.asarray(reference, dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(
                f"reference: expected a finite (3,) point, a callable t -> (3,) or a Trajectory, "
                f"got {reference!r}"
            )
        p = p.copy()

        def fn(t: float) -> np.ndarray:
            return p

    r0 = np.asarray(fn(0.0), dtype=float)
    if r0.shape != (3,) or not np.all(np.isfinite(r0)):
        raise ValueError(f"reference(0.0): expected a finite (3,) position, got {r0!r}")
    return fn


class PositionNMPC:
    """RTI NMPC position controller, OCP (5.1) with the weights of sec. 5.4.3.

    LLS cost on ``(x, u)`` (5.4) with ``W`` and ``W_N = 50 W`` of
    :func:`~nmpc_gym.nmpc.crazyflie_weights`, bounds ``0 <= u <= 22`` krpm (hard, so
    the applied input never violates them), ERK4 with ``dt`` (15 ms), horizon ``N``
    (10..50). Stage references ``(p_ref(t + i dt), q = (1, 0, 0, 0), 0, 0, u_hover)``
    (Remark 2); with a :class:`Trajectory` that carries states and inputs (an
    optimised reference) and ``full_reference=True`` its states and inputs are the
    stage references instead. One Gauss-Newton RTI per call
    (:class:`~nmpc_gym.nmpc.RTISolver`, shifted warm start).

    Args:
        reference: position reference (point, callable or :class:`Trajectory`).
        N: horizon (shooting intervals).
        dt: shooting interval = control period [s].
        model: the Crazyflie model (default parameters: Table 3.2, mass 0.033 kg).
        qp_solver, codegen, condensing: passed to :class:`~nmpc_gym.nmpc.RTISolver`.
        full_reference: use a trajectory's states/inputs as references (if it has them).
        warmup_iterations: SQP iterations of :meth:`~nmpc_gym.nmpc.RTISolver.solve`
            on the very first call (from a cold start; 0 = plain RTI from the start).
        max_position_error: optional radius [m] of a clamped ("carrot") position
            reference: every stage reference ``p_ref_i`` further than this from the
            current position ``p`` is moved onto the sphere, ``p + d (p_ref_i - p) /
            |p_ref_i - p|`` (direction kept; only positions, the rest of the reference
            untouched). ``None`` (default) is the plain thesis formulation. One
            Gauss-Newton RTI per sample linearises at the shifted previous plan; with
            the 5.4.3 weights (attitude 1e-3, roll/pitch rates 1e-5) the QP at hover
            trades almost unpenalised rotation (``|q_v|`` up to 2, i.e. > 180 deg) for
            position, so a 1.4 m step flips the RTI for N <= 40 although the NLP itself
            (IPOPT, line-search SQP) flies it. ``0.3`` keeps every N = 10..50 in the
            RTI's region of attraction (see ``nmpc-gym crazyflie horizons``).
        **ocp_options: overrides for :func:`~nmpc_gym.nmpc.crazyflie_ocp` (``W``, ...).

    Attributes:
        ocp: the :class:`~nmpc_gym.nmpc.OCP` (also usable as the configuration of
            :class:`~nmpc_gym.wrappers.NMPCSafetyFilter`: ``NMPCSafetyFilter(env, ocp=nmpc.ocp)``).
        solver: the :class:`~nmpc_gym.nmpc.RTISolver`.
        last: the last :class:`~nmpc_gym.nmpc.RTIResult` (``time_total`` in us).

    Example:
        >>> nmpc = PositionNMPC((0.0, 0.0, 1.0), N=10, codegen=False)
        >>> x, u = nmpc.model.hover((0.0, 0.0, 1.0))
        >>> bool(np.allclose(nmpc(x, 0.0), u, atol=1e-6))
        True
    """

    def __init__(
        self,
        reference: PositionReference = (0.0, 0.0, 0.4),
        N: int = 50,
        dt: float = 0.015,
        model: Crazyflie | None = None,
        qp_solver: str = "auto",
        codegen: bool = True,
        condensing: str = "auto",
        full_reference: bool = True,
        warmup_iterations: int = 0,
        max_position_error: float | None = None,
        **ocp_options: Any,
    ) -> None:
        if max_position_error is not None and not (
            np.isfinite(max_position_error) and max_position_error > 0
        ):
            raise ValueError(
                f"PositionNMPC: max_position_error must be > 0 or None, got {max_position_error!r}"
            )
        self.max_position_error = None if max_position_error is None else float(max_position_error)
        self.model = Crazyflie() if model is None else model
        self.N, self.dt = int(N), float(dt)
        self.ocp: OCP = crazyflie_ocp(N=self.N, dt=self.dt, model=self.model, **ocp_options)
        self.solver = RTISolver(
            self.ocp, qp_solver=qp_solver, codegen=codegen, condensing=condensing
        )
        self.full_reference = bool(full_reference)
        self.warmup_iterations = int(warmup_iterations)
        self.x_hover, self.u_hover = self.model.hover()
        self._steps = self.dt * np.arange(self.N + 1)
        self.last: RTIResult | None = None
        self.set_reference(reference)

    @property
    def qp_solver(self) -> str:
        """The QP backend in use."""
        return self.solver.qp_solver

    def set_reference(self, reference: PositionReference) -> None:
        """Change the position reference (takes effect at the next call)."""
        self._traj = reference if isinstance(reference, Trajectory) else None
        self._ref = reference_function(reference)
        self._full = (
            self.full_reference
            and self._traj is not None
            and self._traj.x is not None
            and self._traj.u is not None
        )

    def reference_window(self, t: float, x: Any = None) -> tuple[np.ndarray, np.ndarray]:
        """Stage references ``yref (N, 17)``, ``yref_e (13,)`` of the horizon starting at ``t``.

        ``x``: the current state; with ``max_position_error`` the positions are
        clamped around ``x[0:3]`` (ignored without a clamp or without ``x``).
        """
        ts = float(t) + self._steps
        N = self.N
        if self._full:
            assert self._traj is not None
            X = np.array(self._traj.state(ts), dtype=float)
            U = self._traj.input(ts[:N])
            assert X is not None and U is not None
        else:
            if self._traj is not None:
                P = self._traj.position(ts)
            else:
                P = np.array([self._ref(float(s)) for s in ts], dtype=float)
            X = np.tile(self.x_hover, (N + 1, 1))
            X[:, 0:3] = P
            U = np.tile(self.u_hover, (N, 1))
        if self.max_position_error is not None and x is not None:
            p = np.asarray(x, dtype=float).reshape(-1)[0:3]
            if np.all(np.isfinite(p)):
                e = X[:, 0:3] - p
                n = np.linalg.norm(e, axis=1)
                scale = np.minimum(1.0, self.max_position_error / np.maximum(n, 1e-300))
                X[:, 0:3] = p + e * scale[:, None]
        return np.hstack([X[:N], U]), X[N]

    def reset(self, x0: Any = None) -> None:
        """Cold-start the solver: the iterate becomes ``x0`` held, hover inputs."""
        self.solver.reset(x0, self.u_hover if x0 is not None else None)
        self._cold = True
        self.last = None

    _cold = True

    def __call__(self, x: Any, t: float = 0.0) -> np.ndarray:
        """One RTI from state ``x`` with the reference window starting at time ``t``."""
        x = np.asarray(x, dtype=float).reshape(-1)
        yref, yref_e = self.reference_window(t, x)
        self.solver.set_reference(yref, yref_e)
        if self._cold:
            if np.all(np.isfinite(x)):
                self.solver.reset(x, self.u_hover)
            if self.warmup_iterations > 0:
                self.solver.solve(x, tol=1e-8, max_iter=self.warmup_iterations)
            self._cold = False
        self.last = res = self.solver.step(x)
        return res.u0.copy()


#: State weight of the LQR baseline, thesis sec. 5.4.3, on the 12 reduced states
#: ``(p, q_v = (qx, qy, qz), v_b, omega)``.
LQR_Q = (12.24e3, 10.2e3, 9e5, 0.102, 0.102, 0.102, 71.4, 102.0, 408.0, 1.02e-3, 1.02e-3, 1.02e3)
#: Input weight of the LQR baseline (``R = 0.12 I_4``, krpm).
LQR_R = 0.12


def crazyflie_lqr(
    dt: float = 0.015,
    Q: Any = LQR_Q,
    R: Any = LQR_R,
    model: Crazyflie | None = None,
    steps: int = 3,
) -> LQR:
    """The LQR baseline of sec. 5.4.1 at hover (origin), saturated at 0..22 krpm.

    Linearises (3.33) at hover with the exact Jacobians of the ERK4 map over ``dt``
    (15 ms, ``steps`` sub-steps as the env integrates), reduces the quaternion to its
    vector part (12 states; the 13-state pair is not controllable), solves the DARE
    with the weights of 5.4.3 and saturates at the bounds.

    ``Q`` weighs the thesis' vector part ``q_v``; the reduced coordinates of
    :func:`~nmpc_gym.policies.lqr.quaternion_state_map` are the rotation vector
    ``2 sign(q_w) q_v`` (they agree to first order and keep ``q`` / ``-q`` equal), so
    the attitude entries are divided by 4 to weigh the same thing.
    """
    model = Crazyflie() if model is None else model
    x_eq, u_eq = model.hover()
    Qd = np.array(Q, dtype=float)
    if Qd.ndim == 1:
        if Qd.size != 12:
            raise ValueError(f"crazyflie_lqr: Q needs 12 diagonal entries, got {Qd.size}")
        Qd = np.diag(Qd)
    Qd = Qd.copy()
    Qd[3:6, :] /= 2.0
    Qd[:, 3:6] /= 2.0
    return LQR(model, dt, Qd, R, x_eq, u_eq, steps=steps, state_map=quaternion_state_map(x_eq))


class PositionLQR:
    """The LQR baseline tracking a position reference: ``u = sat(u_hover - K z(x - p_ref))``.

    The dynamics are invariant to translations, so the hover gain holds at any
    reference position; the reference enters by shifting the position error.

    Args:
        reference: position reference (point, callable or :class:`Trajectory`).
        lqr: the gain (default :func:`crazyflie_lqr`).
        max_position_error: optional clamp [m] of each component of the position error
            fed to the gain (a common fix that keeps a saturated LQR in its linear
            region on large steps; ``None``: the plain thesis baseline).
    """

    def __init__(
        self,
        reference: PositionReference = (0.0, 0.0, 0.4),
        lqr: LQR | None = None,
        max_position_error: float | None = None,
    ) -> None:
        self.lqr = crazyflie_lqr() if lqr is None else lqr
        if max_position_error is not None and not max_position_error > 0:
            raise ValueError(
                f"PositionLQR: max_position_error must be > 0, got {max_position_error}"
            )
        self.max_position_error = max_position_error
        self.set_reference(reference)
        self.last_unsaturated: np.ndarray | None = None

    def set_reference(self, reference: PositionReference) -> None:
        """Change the position reference."""
        self._ref = reference_function(reference)

    def reset(self, *args: Any, **kwargs: Any) -> None:
        """Stateless; present for the controller protocol."""
        self.last_unsaturated = None

    def __call__(self, x: Any, t: float = 0.0) -> np.ndarray:
        x = np.array(x, dtype=float).reshape(-1)
        e = x[0:3] - np.asarray(self._ref(float(t)), dtype=float)
        if self.max_position_error is not None:
            e = np.clip(e, -self.max_position_error, self.max_position_error)
        x[0:3] = self.lqr.x_eq[0:3] + e
        self.last_unsaturated = self.lqr.unsaturated(x)
        return np.clip(self.last_unsaturated, self.lqr.u_min, self.lqr.u_max)
