"""Time-varying tracking NMPC for any trajectory of any model (issue 11).

:class:`TrajectoryTracker` follows a state-input trajectory ``(t, X, U)`` with RTI NMPC
(:class:`~nmpc_gym.nmpc.RTISolver`, Algorithm 1): at every call the OCP's stage
references are the trajectory sampled at the shooting nodes ahead of the tracker's
clock, and its terminal cost is the *cost-to-go of the time-varying LQR* along the
trajectory (:func:`tvlqr`: the backward Riccati recursion of the linearisation along
the trajectory, ending in the infinite-horizon Riccati matrix of the goal). When the
trajectory ends the references become the goal and the terminal cost that Riccati
matrix -- the hand-over to regulation, without which a short horizon lets the state
fall off an unstable goal. The terminal weight changes along the trajectory, so it
enters the OCP as a stage parameter: ``y_e = L (x - x_ref)`` with ``L' L = P``.

Nothing here knows the robot: the model, weights, goal, angle components and the
optional (soft) state limits come from the caller (e.g.
:func:`nmpc_gym.presets.pendubot_swingup.library_tracker`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any

import casadi as ca
import numpy as np
from scipy.linalg import solve_discrete_are

from nmpc_gym._validate import as_finite_float, as_int
from nmpc_gym.models.base import Model
from nmpc_gym.nmpc.ocp import OCP
from nmpc_gym.nmpc.solver import RTISolver

__all__ = ["TrajectoryTracker", "tvlqr"]


def _diag(W: Any, n: int, name: str) -> np.ndarray:
    a = np.asarray(W, dtype=float)
    if a.ndim == 0:
        a = np.full(n, float(a))
    if a.ndim == 1:
        if a.size != n:
            raise ValueError(f"TrajectoryTracker: {name} must have {n} entries, got {a.size}")
        a = np.diag(a)
    if a.shape != (n, n) or not np.all(np.isfinite(a)):
        raise ValueError(f"TrajectoryTracker: {name} must be ({n}, {n}) and finite")
    return 0.5 * (a + a.T)


def tvlqr(
    model: Model,
    X: np.ndarray,
    U: np.ndarray,
    dt: float,
    Q: np.ndarray,
    R: np.ndarray,
    P_end: np.ndarray,
    steps: int = 1,
) -> np.ndarray:
    """Cost-to-go matrices ``P_k`` of the time-varying LQR along ``(X, U)``.

    ``P_K = P_end``; ``P_k = Q + A' P A - A' P B (R + B' P B)^-1 B' P A`` with
    ``(A, B)`` the ERK4 sensitivities over ``dt`` at ``(X_k, U_k)`` (``K = len(U)``).
    Returns ``(K+1, nx, nx)``.
    """
    jac = model.discrete_jacobians(float(dt), int(steps))
    K = len(U)
    P = np.empty((K + 1, model.nx, model.nx))
    P[K] = P_end
    for k in range(K - 1, -1, -1):
        _, A, B = jac(X[k], U[k])
        A, B = np.asarray(A), np.asarray(B)
        Pn = P[k + 1]
        BtP = B.T @ Pn
        G = np.linalg.solve(R + BtP @ B, BtP @ A)
        Pk = Q + A.T @ Pn @ A - (BtP @ A).T @ G
        P[k] = 0.5 * (Pk + Pk.T)
    return P


class TrajectoryTracker:
    """RTI NMPC tracking a trajectory, with the time-varying LQR cost-to-go as terminal cost.

    Args:
        model: any :class:`~nmpc_gym.models.Model`.
        period: time between calls [s] (the loop's period); the clock advances by it.
        dt: shooting interval [s] (default: ``period``). N: shooting intervals.
        steps: ERK4 sub-steps per interval (default: intervals of at most ``period``).
        Q, R: stage weights on the state and input errors (scalars, diagonals or
            matrices); the TVLQR and the goal's Riccati matrix use the same.
        x_goal, u_goal: where the trajectory ends (regulated afterwards).
        P_goal: terminal Riccati matrix at the goal for the interval ``dt``
            (default: the discrete algebraic Riccati equation at the goal).
        angle_indices: state components that are angles: the measured state is moved
            to the reference's branch (by multiples of ``2 pi``) before each solve.
        idxbx, lbx, ubx, rho, slack: optional soft state bounds (e.g. velocity limits)
            with penalty ``rho`` (``"l1"`` or ``"l2"``).
        codegen, qp_solver, sqp_iters, levenberg_marquardt, time_budget_us: passed to
            :class:`~nmpc_gym.nmpc.RTISolver`.

    Calling ``tracker(x)`` returns the input and advances the clock; :meth:`start`
    sets a new trajectory (and the clock within it). Without a trajectory the tracker
    regulates at the goal.
    """

    def __init__(
        self,
        model: Model,
        period: float,
        *,
        dt: float | None = None,
        N: int = 10,
        steps: int | None = None,
        Q: Any = 1.0,
        R: Any = 1.0,
        x_goal: Sequence[float] | np.ndarray | None = None,
        u_goal: Sequence[float] | np.ndarray | None = None,
        P_goal: np.ndarray | None = None,
        angle_indices: Sequence[int] = (),
        idxbx: Sequence[int] = (),
        lbx: Sequence[float] = (),
        ubx: Sequence[float] = (),
        rho: float = 1e3,
        slack: str = "l1",
        codegen: bool = True,
        qp_solver: str = "auto",
        sqp_iters: int = 1,
        levenberg_marquardt: float = 0.0,
        time_budget_us: float | None = None,
    ) -> None:
        if not isinstance(model, Model):
            raise TypeError(f"TrajectoryTracker: model must be a Model, got {type(model).__name__}")
        where = "TrajectoryTracker"
        self.period = as_finite_float("period", period, 0.0, 10.0, lo_open=True, where=where)
        self.dt = (
            self.period
            if dt is None
            else as_finite_float("dt", dt, 0.0, 10.0, lo_open=True, where=where)
        )
        self.N = as_int("N", N, 1, 1000, where=where)
        if steps is None:
            steps = max(1, math.ceil(self.dt / self.period - 1e-9))
        self.steps = as_int("steps", steps, 1, 1000, where=where)
        if slack not in ("l1", "l2"):
            raise ValueError(f"TrajectoryTracker: slack must be 'l1' or 'l2', got {slack!r}")
        nx, nu = model.nx, model.nu
        self.model, self.nx, self.nu = model, nx, nu
        self.Q, self.R = _diag(Q, nx, "Q"), _diag(R, nu, "R")
        if x_goal is None or u_goal is None:
            xe, ue = model.equilibrium()
            x_goal = xe if x_goal is None else x_goal
            u_goal = ue if u_goal is None else u_goal
        self.x_goal = model.check_state(x_goal, "TrajectoryTracker x_goal")
        self.u_goal = model.check_input(u_goal, "TrajectoryTracker u_goal")
        self.angle_indices = tuple(int(i) for i in angle_indices)
        if any(not 0 <= i < nx for i in self.angle_indices):
            raise ValueError(f"TrajectoryTracker: angle_indices must be in [0, {nx})")
        if P_goal is None:
            _, A, B = model.discrete_jacobians(self.dt, self.steps)(self.x_goal, self.u_goal)
            P_goal = solve_discrete_are(np.asarray(A), np.asarray(B), self.Q, self.R)
        self.P_goal = _diag(P_goal, nx, "P_goal")
        self._L_goal = self._chol(self.P_goal)

        # OCP: y = (x, u) with per-stage references; y_e = L(p) (x - x_ref(p))
        n_p = nx + nx * nx
        W = np.zeros((nx + nu, nx + nu))
        W[:nx, :nx], W[nx:, nx:] = self.Q, self.R

        def y_e(x: ca.SX, p: ca.SX) -> ca.SX:
            L = ca.reshape(p[nx:], nx, nx)
            return L @ (x - p[:nx])

        opts: dict[str, Any] = {
            "N": self.N,
            "dt": self.dt,
            "steps": self.steps,
            "W": W,
            "W_e": np.eye(nx),
            "n_p": n_p,
            "cost_y_expr_e": y_e,
            "name": "tracker_" + model.name,
        }
        idxbx = [int(i) for i in idxbx]
        if idxbx:
            ns = len(idxbx)
            rho = as_finite_float("rho", rho, 0.0, 1e12, lo_open=True, where=where)
            pen = {"Zl": 0.0, "Zu": 0.0, "zl": 0.0, "zu": 0.0}
            pen.update({"zl": rho, "zu": rho} if slack == "l1" else {"Zl": rho, "Zu": rho})
            opts.update(
                idxbx=idxbx,
                lbx=list(lbx),
                ubx=list(ubx),
                idxsbx=list(range(ns)),
                **{k: np.full(ns, v) for k, v in pen.items()},
            )
        self.ocp = OCP(model, **opts)
        self.solver = RTISolver(
            self.ocp,
            codegen=codegen,
            qp_solver=qp_solver,
            shift=False,
            sqp_iters=sqp_iters,
            levenberg_marquardt=levenberg_marquardt,
            time_budget_us=time_budget_us,
        )
        self._yref = np.zeros((self.N, nx + nu))
        self._P = np.zeros((self.N + 1, n_p))
        self._Xg = np.zeros((self.N + 1, nx))
        self._Ug = np.zeros((self.N, nu))
        self._tk = self.dt * np.arange(self.N + 1)
        self.traj: dict[str, np.ndarray] | None = None
        self.clock = 0.0
        self.last_result: Any = None
        self.solve_us: float = 0.0

    # ------------------------------------------------------------------ trajectory
    @staticmethod
    def _chol(P: np.ndarray) -> np.ndarray:
        w, V = np.linalg.eigh(0.5 * (P + P.T))
        return (V * np.sqrt(np.clip(w, 0.0, None))).T  # L' L = P

    def prepare(self, t: Any, X: Any, U: Any) -> dict[str, np.ndarray]:
        """Precompute what tracking ``(t, X, U)`` needs: the trajectory resampled on the
        tracker's interval grid and its TVLQR cost-to-go factors (done once per
        trajectory, offline for a library). ``t`` ``(K+1,)`` increasing from 0, ``X``
        ``(K+1, nx)``, ``U`` ``(K+1, nu)`` or ``(K+1,)`` (inputs at the node times,
        linearly interpolated)."""
        t = np.asarray(t, dtype=float).ravel()
        X = np.asarray(X, dtype=float).reshape(t.size, self.nx)
        U = np.asarray(U, dtype=float).reshape(t.size, self.nu)
        if t.size < 2 or t[0] != 0.0 or np.any(np.diff(t) <= 0) or not np.all(np.isfinite(X)):
            raise ValueError("TrajectoryTracker.prepare: t must increase from 0; X finite")
        n = max(1, round(t[-1] / self.dt))
        tg = self.dt * np.arange(n + 1)
        Xg = np.stack([np.interp(tg, t, X[:, i]) for i in range(self.nx)], axis=-1)
        Ug = np.stack([np.interp(tg, t, U[:, i]) for i in range(self.nu)], axis=-1)
        P = tvlqr(self.model, Xg, Ug[:-1], self.dt, self.Q, self.R, self.P_goal, self.steps)
        L = np.stack([self._chol(Pk) for Pk in P])
        goal = Xg[-1]  # the goal on the trajectory's own angle branch
        return {"t": tg, "X": Xg, "U": Ug, "L": L.reshape(n + 1, -1, order="F"), "goal": goal}

    def start(self, prepared: dict[str, np.ndarray] | None, clock: float = 0.0) -> None:
        """Track a :meth:`prepare` d trajectory from time ``clock`` [s] in it (``None``:
        regulate at the goal). The solver's iterate is reset."""
        self.traj = prepared
        self.clock = float(clock)
        self.solver.reset()

    @property
    def finished(self) -> bool:
        """Whether the clock is past the trajectory's end (regulating at the goal)."""
        return self.traj is None or self.clock >= self.traj["t"][-1]

    def reference(self, clock: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The reference state and input at ``clock`` (default: now)."""
        tr = self.traj
        c = self.clock if clock is None else clock
        if tr is None:
            return self.x_goal.copy(), self.u_goal.copy()
        i = min(round(c / self.dt), len(tr["t"]) - 1)
        if c >= tr["t"][-1]:
            return tr["goal"].copy(), self.u_goal.copy()
        return tr["X"][i].copy(), tr["U"][i].copy()

    def _fill(self) -> None:
        nx, N = self.nx, self.N
        tr = self.traj
        if tr is None:
            self._Xg[:] = self.x_goal
            self._Ug[:] = self.u_goal
            self._P[:, :nx] = self.x_goal
            self._P[:, nx:] = self._L_goal.reshape(-1, order="F")
        else:
            n = len(tr["t"]) - 1
            i0 = round(self.clock / self.dt)
            idx = np.minimum(i0 + np.arange(N + 1), n)
            past = (i0 + np.arange(N + 1)) >= n
            self._Xg[:] = tr["X"][idx]
            self._Xg[past] = tr["goal"]
            self._Ug[:] = tr["U"][idx[:N]]
            self._Ug[past[:N]] = self.u_goal
            self._P[:, :nx] = self._Xg
            self._P[:, nx:] = tr["L"][idx]
            self._P[past, nx:] = self._L_goal.reshape(-1, order="F")
        self._yref[:, :nx] = self._Xg[:N]
        self._yref[:, nx:] = self._Ug

    def to_branch(self, x: np.ndarray, ref: np.ndarray) -> np.ndarray:
        """``x`` with its angle components moved by multiples of ``2 pi`` next to ``ref``."""
        x = np.array(x, dtype=float)
        for i in self.angle_indices:
            x[i] = ref[i] + math.remainder(x[i] - ref[i], 2 * math.pi)
        return x

    def __call__(self, x: Any) -> np.ndarray:
        """One RTI from state ``x``: the input to apply now; the clock advances by ``period``.

        A failed QP never raises: the solver's fallback input (finite, inside the input
        bounds) is returned.
        """
        t0 = time.perf_counter()
        x = np.asarray(x, dtype=float).reshape(self.nx)
        self._fill()
        xs = self.to_branch(x, self._Xg[0])
        self.solver.set_reference(self._yref)
        self.solver.set_params(self._P)
        self.solver.init_trajectory(self._Xg, self._Ug)
        res = self.solver.step(xs)
        self.last_result = res
        self.clock += self.period
        u = np.asarray(res.u0, dtype=float).copy()
        if not np.all(np.isfinite(u)):
            u = np.clip(self.u_goal, self.ocp.lbu, self.ocp.ubu)
        self.solve_us = (time.perf_counter() - t0) * 1e6
        return u
