"""Discrete-time LQR at an equilibrium of any model, and LQR switching with hysteresis.

The linearisation comes from the model's single CasADi source: the exact Jacobians
of its ERK4 map, ``model.discrete_jacobians(dt, steps)(x_eq, u_eq)``, so the gain is
designed for the same discrete dynamics an NMPC or a simulator uses at that period.

Reduced coordinates (``state_map``): when the state has redundant components (the
Crazyflie's unit quaternion: 13 states, 12 degrees of freedom) or angles that must
be wrapped, the LQR works on an error ``z`` of the state instead of ``x - x_eq``.
Its linear part ``P = dz/dx`` at the equilibrium and a lifting ``L`` with
``P L = I`` (default ``pinv(P)``) give the reduced pair
``A_r = P A L``, ``B_r = P B``.

Example:
    >>> from nmpc_gym.models import Pendubot
    >>> m = Pendubot()
    >>> lqr = LQR(m, 0.002, [10, 10, 1, 1], 1.0, *m.equilibrium("up-up"), angle_indices=(0, 1))
    >>> bool(lqr.closed_loop_spectral_radius() < 1)
    True
    >>> lqr([0.05, -0.05, 0.0, 0.0]).shape
    (1,)
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from scipy.linalg import solve_discrete_are

from nmpc_gym.models.base import Model, wrap_angle

__all__ = [
    "LQR",
    "HysteresisSwitch",
    "SwitchingController",
    "quaternion_state_map",
    "wrap_angles",
]

StateMap = np.ndarray | Callable[[np.ndarray], np.ndarray]
_TWO_PI = 2.0 * math.pi


def wrap_angles(e: np.ndarray, indices: Sequence[int]) -> np.ndarray:
    """Return a copy of ``e`` with the components ``indices`` wrapped to ``[-pi, pi)``."""
    e = np.array(e, dtype=float)
    if len(indices):
        idx = list(indices)
        e[idx] = wrap_angle(e[idx])
    return e


def _weight(W: Any, n: int, what: str) -> np.ndarray:
    W = np.asarray(W, dtype=float)
    if W.ndim == 0:
        W = W * np.eye(n)
    elif W.ndim == 1:
        if W.size != n:
            raise ValueError(f"LQR: {what} has {W.size} diagonal entries, expected {n}")
        W = np.diag(W)
    if W.shape != (n, n):
        raise ValueError(f"LQR: {what} matrix is the wrong shape {W.shape}, expected ({n}, {n})")
    if not np.all(np.isfinite(W)):
        raise ValueError(f"LQR: {what} must be finite")
    if not np.allclose(W, W.T, atol=1e-12 * max(1.0, np.abs(W).max())):
        raise ValueError(f"LQR: {what} must be symmetric")
    return (W + W.T) / 2


class LQR:
    """Infinite-horizon discrete-time LQR ``u = u_eq - K z(x)``, saturated at the model's bounds.

    Args:
        model: any :class:`~nmpc_gym.models.Model`.
        dt: sampling period [s] of the controller.
        Q: state weight in the (possibly reduced) coordinates ``z``: scalar, diagonal
            vector or matrix.
        R: input weight (scalar, diagonal vector or matrix).
        x_eq, u_eq: the equilibrium (checked: the ERK4 map must keep it fixed).
        steps: ERK4 sub-steps of the discretisation.
        state_map: ``None`` (``z = x - x_eq``), a matrix ``P`` (``z = P (x - x_eq)``),
            or a callable ``x -> z`` with ``z(x_eq) = 0`` (e.g. a quaternion
            attitude error). Angles listed in ``angle_indices`` are wrapped in
            ``x - x_eq`` before a matrix map is applied; a callable does its own wrapping.
        state_map_jacobian: ``P = dz/dx`` at ``x_eq`` for a callable ``state_map``
            (default: central finite differences).
        lift: ``L`` with ``P L = I`` mapping reduced perturbations to state ones
            (default ``pinv(P)``).
        angle_indices: state components that are angles (wrapped in the error).
        saturate: clip the output at ``model.u_min`` / ``model.u_max``.
        check_equilibrium: raise if ``(x_eq, u_eq)`` is not a fixed point of the
            discretised dynamics.

    Attributes:
        A, B: the discrete pair in the reduced coordinates.
        K: the gain, shape ``(nu, nz)``.
        S: the stabilising solution of the discrete algebraic Riccati equation.
    """

    def __init__(
        self,
        model: Model,
        dt: float,
        Q: Any,
        R: Any,
        x_eq: Sequence[float] | np.ndarray | None = None,
        u_eq: Sequence[float] | np.ndarray | None = None,
        steps: int = 1,
        state_map: StateMap | None = None,
        state_map_jacobian: np.ndarray | None = None,
        lift: np.ndarray | None = None,
        angle_indices: Sequence[int] = (),
        saturate: bool = True,
        check_equilibrium: bool = True,
    ) -> None:
        if not isinstance(model, Model):
            raise TypeError(f"LQR: model must be a nmpc_gym Model, got {type(model).__name__}")
        if x_eq is None or u_eq is None:
            if not hasattr(model, "equilibrium"):
                raise ValueError("LQR: give x_eq and u_eq (the model has no default equilibrium)")
            xe, ue = model.equilibrium()  # type: ignore[attr-defined]
            x_eq = xe if x_eq is None else x_eq
            u_eq = ue if u_eq is None else u_eq
        self.model = model
        self.dt = float(dt)
        self.steps = int(steps)
        self.x_eq = model.check_state(x_eq, "LQR x_eq")
        self.u_eq = model.check_input(u_eq, "LQR u_eq")
        self.angle_indices = tuple(int(i) for i in angle_indices)
        self.saturate = bool(saturate)
        self.u_min = model.u_min.astype(float)
        self.u_max = model.u_max.astype(float)

        x_next, Ad, Bd = model.discrete_jacobians(self.dt, self.steps)(self.x_eq, self.u_eq)
        x_next, Ad, Bd = np.array(x_next).ravel(), np.array(Ad), np.array(Bd)
        drift = float(np.max(np.abs(wrap_angles(x_next - self.x_eq, self.angle_indices))))
        if check_equilibrium and drift > 1e-8 * max(1.0, float(np.max(np.abs(self.x_eq)))):
            raise ValueError(
                f"LQR: (x_eq, u_eq) is not an equilibrium of {model.name} at dt={self.dt}: "
                f"the state moves by {drift:.3g} in one step"
            )

        # reduced coordinates
        self._map_fn: Callable[[np.ndarray], np.ndarray] | None = None
        if state_map is None:
            P = np.eye(model.nx)
        elif callable(state_map):
            self._map_fn = state_map
            z0 = np.asarray(state_map(self.x_eq.copy()), dtype=float).ravel()
            if np.max(np.abs(z0), initial=0.0) > 1e-9:
                raise ValueError(f"LQR: state_map(x_eq) must be 0, got {z0.tolist()}")
            if state_map_jacobian is None:
                P = _fd_jacobian(state_map, self.x_eq, z0.size)
            else:
                P = np.atleast_2d(np.asarray(state_map_jacobian, dtype=float))
        else:
            P = np.atleast_2d(np.asarray(state_map, dtype=float))
        if P.ndim != 2 or P.shape[1] != model.nx:
            raise ValueError(
                f"LQR: state map matrix must have shape (nz, {model.nx}), got {P.shape}"
            )
        L = np.linalg.pinv(P) if lift is None else np.atleast_2d(np.asarray(lift, dtype=float))
        if L.shape != (model.nx, P.shape[0]):
            raise ValueError(f"LQR: lift must have shape ({model.nx}, {P.shape[0]}), got {L.shape}")
        if not np.allclose(P @ L, np.eye(P.shape[0]), atol=1e-8):
            raise ValueError("LQR: the state map and lift must satisfy P @ L = I")
        self.P, self.L = P, L
        self.nz = P.shape[0]
        self.A = P @ Ad @ L
        self.B = P @ Bd
        self.Q = _weight(Q, self.nz, "Q")
        self.R = _weight(R, model.nu, "R")
        if np.min(np.linalg.eigvalsh(self.R)) <= 0:
            raise ValueError("LQR: R must be positive definite")
        if np.min(np.linalg.eigvalsh(self.Q)) < -1e-12:
            raise ValueError("LQR: Q must be positive semi-definite")
        try:
            S = solve_discrete_are(self.A, self.B, self.Q, self.R)
        except (np.linalg.LinAlgError, ValueError) as exc:
            raise ValueError(
                f"LQR: the Riccati equation has no stabilising solution at this equilibrium ({exc})"
            ) from exc
        self.S = S
        BtS = self.B.T @ S
        self.K = np.linalg.solve(self.R + BtS @ self.B, BtS @ self.A)
        # scalar path for the plain (unmapped) error: Python floats beat numpy's per-call
        # overhead on the few-state systems an LQR balances
        self._scalar = state_map is None and model.nx * model.nu <= 64
        self._xeq_list = self.x_eq.tolist()
        self._wrap_mask = [i in self.angle_indices for i in range(model.nx)]
        self._rows = list(
            zip(self.u_eq.tolist(), self.K.tolist(), self.u_min.tolist(), self.u_max.tolist())  # noqa: B905
        )

    def error(self, x: Sequence[float] | np.ndarray) -> np.ndarray:
        """Reduced error ``z(x)`` the gain acts on."""
        x = np.asarray(x, dtype=float).reshape(self.model.nx)
        if self._map_fn is not None:
            return np.asarray(self._map_fn(x), dtype=float).ravel()
        e = wrap_angles(x - self.x_eq, self.angle_indices)
        return (
            e
            if self.P.shape[0] == self.model.nx and np.array_equal(self.P, np.eye(self.model.nx))
            else self.P @ e
        )

    def unsaturated(self, x: Sequence[float] | np.ndarray) -> np.ndarray:
        """``u_eq - K z(x)`` without saturation."""
        return self.u_eq - self.K @ self.error(x)

    def __call__(self, x: Sequence[float] | np.ndarray) -> np.ndarray:
        """Control ``u = sat(u_eq - K z(x))`` for the raw state ``x``."""
        if self._scalar:
            e = []
            xs = x.tolist() if type(x) is np.ndarray else [float(v) for v in x]
            for xi, xe, wrap in zip(xs, self._xeq_list, self._wrap_mask):  # noqa: B905
                d = xi - xe
                e.append((d + math.pi) % _TWO_PI - math.pi if wrap else d)  # wrap_angle inlined
            u = []
            for ue, row, lo, hi in self._rows:
                acc = ue
                for k, d in zip(row, e):  # noqa: B905
                    acc -= k * d
                u.append((lo if acc < lo else (hi if acc > hi else acc)) if self.saturate else acc)
            return np.array(u)
        u = self.unsaturated(x)
        if self.saturate:
            u = np.clip(u, self.u_min, self.u_max)
        return u

    def closed_loop_matrix(self) -> np.ndarray:
        """``A - B K`` in the reduced coordinates."""
        return self.A - self.B @ self.K

    def closed_loop_spectral_radius(self) -> float:
        """Largest eigenvalue modulus of ``A - B K`` (< 1: locally stable)."""
        return float(np.max(np.abs(np.linalg.eigvals(self.closed_loop_matrix()))))

    def __repr__(self) -> str:
        return (
            f"LQR({self.model.name}, dt={self.dt}, nz={self.nz}, "
            f"rho={self.closed_loop_spectral_radius():.4f})"
        )


def _fd_jacobian(fn: Callable[[np.ndarray], np.ndarray], x: np.ndarray, nz: int) -> np.ndarray:
    J = np.zeros((nz, x.size))
    for i in range(x.size):
        h = 1e-6 * max(1.0, abs(x[i]))
        xp, xm = x.copy(), x.copy()
        xp[i] += h
        xm[i] -= h
        J[:, i] = (np.asarray(fn(xp), float).ravel() - np.asarray(fn(xm), float).ravel()) / (2 * h)
    return J


def quaternion_state_map(
    x_eq: Sequence[float] | np.ndarray, q_index: int = 3
) -> Callable[[np.ndarray], np.ndarray]:
    """Error map for states with a unit quaternion ``(qw, qx, qy, qz)`` at ``q_index``.

    ``z = (x - x_eq)`` on every other component, and on the attitude the vector part
    of the error quaternion ``q_eq^* (x) q`` times ``2 sign(w)`` (small-angle rotation
    vector, sign fixed so ``q`` and ``-q`` agree): ``nx - 1`` components, e.g. the
    Crazyflie's 13 states -> the 12 of the chapter-5 LQR baseline.

    Args:
        x_eq: the equilibrium state (its quaternion need not be the identity).
        q_index: index of ``qw``.
    """
    x_eq = np.asarray(x_eq, dtype=float).ravel()
    qe = x_eq[q_index : q_index + 4] / np.linalg.norm(x_eq[q_index : q_index + 4])
    w0, v0 = qe[0], -qe[1:]  # conjugate of q_eq
    i0, i1 = q_index, q_index + 4

    def z(x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float).ravel()
        q = x[i0:i1]
        w, v = q[0], q[1:]
        ew = w0 * w - v0 @ v  # Hamilton product q_eq^* (x) q
        ev = w0 * v + w * v0 + np.cross(v0, v)
        att = 2.0 * (1.0 if ew >= 0 else -1.0) * ev
        return np.concatenate([x[:i0] - x_eq[:i0], att, x[i1:] - x_eq[i1:]])

    return z


class HysteresisSwitch:
    """Box regions with hysteresis around an equilibrium.

    The switch turns *on* when every component of the (angle-wrapped) error
    ``|x - x_eq|`` is within ``entry`` and turns *off* only when some component
    leaves the larger ``exit`` box, so it does not chatter on the boundary.

    Args:
        entry: half-widths of the entry box, one per state component.
        exit: half-widths of the exit box (each >= the entry one).
        x_eq: the equilibrium.
        angle_indices: components wrapped to ``[-pi, pi)`` in the error.
    """

    def __init__(
        self,
        entry: Sequence[float],
        exit: Sequence[float],
        x_eq: Sequence[float],
        angle_indices: Sequence[int] = (),
    ) -> None:
        self.entry = np.asarray(entry, dtype=float).ravel()
        self.exit = np.asarray(exit, dtype=float).ravel()
        self.x_eq = np.asarray(x_eq, dtype=float).ravel()
        n = self.x_eq.size
        if self.entry.size != n or self.exit.size != n:
            raise ValueError(
                f"HysteresisSwitch: entry/exit need {n} half-widths, "
                f"got {self.entry.size}/{self.exit.size}"
            )
        if np.any(self.entry <= 0) or np.any(self.exit < self.entry):
            raise ValueError("HysteresisSwitch: need 0 < entry <= exit componentwise")
        self.angle_indices = tuple(int(i) for i in angle_indices)
        self.active = False

    def error(self, x: Sequence[float] | np.ndarray) -> np.ndarray:
        """``|x - x_eq|`` with angles wrapped."""
        return np.abs(
            wrap_angles(np.asarray(x, dtype=float).ravel() - self.x_eq, self.angle_indices)
        )

    def update(self, x: Sequence[float] | np.ndarray) -> bool:
        """Advance the switch with state ``x``; returns whether it is on."""
        e = self.error(x)
        if self.active:
            self.active = bool(np.all(e <= self.exit))
        else:
            self.active = bool(np.all(e <= self.entry))
        return self.active

    def reset(self) -> None:
        """Turn the switch off."""
        self.active = False


class SwitchingController:
    """``primary`` far from the equilibrium, ``lqr`` inside the hysteresis region.

    Args:
        primary: the swing-up policy. With ``observe`` it is called as
            ``primary(observe(x))`` (an observation policy such as
            :class:`~nmpc_gym.policies.ReferencePolicy`); without, as ``primary(x)``.
        lqr: the local controller, called with the raw state.
        switch: the hysteresis region (e.g. ``preset_for(model).switch()``).
        observe: raw state -> observation of ``primary`` (default: ``primary.observe``
            if it has one).

    Calling it with a raw state returns the physical input; :attr:`active` tells
    which controller acted last (``True``: LQR).
    """

    def __init__(
        self,
        primary: Callable[[np.ndarray], Any],
        lqr: Callable[[np.ndarray], np.ndarray],
        switch: HysteresisSwitch,
        observe: Callable[[np.ndarray], np.ndarray] | None = None,
    ) -> None:
        self.primary = primary
        self.lqr = lqr
        if not isinstance(switch, HysteresisSwitch):
            raise TypeError(
                "SwitchingController: switch must be a HysteresisSwitch, "
                f"got {type(switch).__name__}"
            )
        self.switch = switch
        if observe is None:
            observe = getattr(primary, "observe", None)
        self.observe = observe

    @property
    def active(self) -> bool:
        """Whether the LQR is in charge."""
        return self.switch.active

    def __call__(self, x: Sequence[float] | np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if self.switch.update(x):
            return np.asarray(self.lqr(x), dtype=float)
        obs = self.observe(x) if self.observe is not None else x
        return np.asarray(self.primary(obs), dtype=float).ravel()

    def reset(self) -> None:
        """Reset the switch (call at every episode start)."""
        self.switch.reset()
