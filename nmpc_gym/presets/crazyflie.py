"""Crazyflie preset (thesis ch. 5): OCP (5.1) with the weights of sec. 5.4.3, the position
controllers (RTI NMPC :class:`PositionNMPC`, LQR baseline :class:`PositionLQR`) and the
smooth-step reference of sec. 5.5.5 (:func:`smooth_step`).

Every limit is read from the model (``model.u_min`` / ``model.u_max``, i.e.
``CrazyflieParams.omega_max``), every period from the caller; the defaults are the
period and sub-steps of ``nmpc_gym/Crazyflie-v0`` (``QuadrotorEnv.DEFAULT_DT``,
``DEFAULT_SUBSTEPS``), and ``for_env(env, reference)`` builds a controller from an env.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import casadi as ca
import numpy as np

from nmpc_gym.control.references import Trajectory, TrajoptResult, optimize_trajectory
from nmpc_gym.models.quadrotor import Crazyflie
from nmpc_gym.nmpc.constraints import ObstacleConstraints, tightened_clearance
from nmpc_gym.nmpc.ocp import OCP
from nmpc_gym.nmpc.solver import RTIResult, RTISolver
from nmpc_gym.policies.lqr import LQR, quaternion_state_map
from nmpc_gym.presets import register_preset
from nmpc_gym.presets._quadrotor import FlightLimits, QuadrotorPreset, flight_limit_options
from nmpc_gym.references import position_reference

__all__ = [
    "LQR_Q",
    "LQR_R",
    "OBSTACLE_CLEARANCE",
    "Q_INDEX",
    "CrazyfliePreset",
    "PositionLQR",
    "PositionNMPC",
    "crazyflie_lqr",
    "crazyflie_ocp",
    "crazyflie_weights",
    "obstacle_constraints",
    "obstacle_filter",
    "obstacle_ocp",
    "obstacle_ocp_options",
    "obstacle_reference",
    "obstacle_stage_params",
    "obstacle_weights",
    "smooth_step",
    "smooth_step_weights",
]


def crazyflie_weights() -> tuple[np.ndarray, np.ndarray]:
    """``(W, W_N)`` of thesis sec. 5.4.3: ``W_N = 50 * W`` restricted to the states.

    ``W = blkdiag(120, 100 I_2, 1e-3 I_4, 0.7, 1, 4, 1e-5 I_2, 10, 6e-2 I_4)`` on
    ``(p, q, v_b, omega, u)``.
    """
    wx = np.array([120, 100, 100, 1e-3, 1e-3, 1e-3, 1e-3, 0.7, 1, 4, 1e-5, 1e-5, 10.0])
    W = np.diag(np.concatenate([wx, np.full(4, 6e-2)]))
    return W, np.diag(50 * wx)


#: Indices of the Crazyflie state: position, body velocity, body rates.
POS_IDX, VEL_IDX, RATE_IDX = (0, 1, 2), (7, 8, 9), (10, 11, 12)


class CrazyfliePreset(QuadrotorPreset):
    """The Crazyflie's filter OCP: the model's input bounds (hard) and the flight envelope
    :class:`~nmpc_gym.presets._quadrotor.FlightLimits` (soft, exact L1: tilt, body rates,
    speed, floor, the env's arena as geofence); N = 10 intervals of the env's period (at
    N = 20 the constrained steps cost ~5 ms, measured).

    ``mode="reference"`` tracks a rollout with the weights of sec. 5.4.3 (OCP (5.1));
    ``mode="action"`` (minimal intervention) weighs the proposed input only, the states
    lightly (``1e-3``), so a random proposal is changed only as much as the envelope
    needs. ``limits=False`` gives the thesis' OCP (5.1) with input bounds only.
    """

    N = 10
    VEL_IDX, RATE_IDX = VEL_IDX, RATE_IDX

    def weights(self, model: Crazyflie, mode: str) -> dict[str, Any]:  # type: ignore[override]
        if mode == "action":
            W = np.diag(np.concatenate([np.full(model.nx, 1e-3), np.full(model.nu, 1e-2)]))
            return {"W": W, "W_e": np.diag(np.full(model.nx, 1e-3))}
        W, W_e = crazyflie_weights()
        return {"W": W, "W_e": W_e}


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
    options.setdefault("limits", False)  # OCP (5.1): the input bounds only
    return CrazyfliePreset().ocp(model, N=N, dt=dt, position=position, **options)


register_preset(Crazyflie, CrazyfliePreset())


# ---------------------------------------------------------------------------- position control
# The Crazyflie position controllers of thesis ch. 5: RTI NMPC (OCP 5.1) and the LQR
# baseline. Both are policies ``controller(x, t) -> u``: the raw 13-state ``x`` (the
# state the input will act on: the measurement, or a
# :class:`~nmpc_gym.control.StatePredictor` prediction) and the time ``t`` [s] it refers
# to, at which the time-varying position reference is sampled. A reference is anything
# :func:`nmpc_gym.references.position_reference` takes: a point ``(3,)``, a callable
# ``t -> (3,)``, a :class:`~nmpc_gym.control.Trajectory`.

#: Index of ``q_w`` in the Crazyflie state ``(p, q, v_b, omega)``.
Q_INDEX = 3

#: State weight of the LQR baseline, thesis sec. 5.4.3, on the 12 reduced states
#: ``(p, q_v = (qx, qy, qz), v_b, omega)``.
LQR_Q = (12.24e3, 10.2e3, 9e5, 0.102, 0.102, 0.102, 71.4, 102.0, 408.0, 1.02e-3, 1.02e-3, 1.02e3)
#: Input weight of the LQR baseline (``R = 0.12 I_4``, krpm).
LQR_R = 0.12


def _env_timing() -> tuple[float, int]:
    """``(dt, substeps)`` of ``nmpc_gym/Crazyflie-v0`` by default: the one source of both."""
    from nmpc_gym.envs.quadrotor import QuadrotorEnv

    return QuadrotorEnv.DEFAULT_DT, QuadrotorEnv.DEFAULT_SUBSTEPS


def _env_parts(env: Any) -> tuple[float, int, Crazyflie]:
    """``(dt, substeps, model)`` of a Crazyflie env (or a wrapper of one)."""
    base = env.unwrapped
    model = base.model
    if not isinstance(model, Crazyflie):
        raise TypeError(f"expected a Crazyflie env, got one with a {type(model).__name__} model")
    return float(base.dt), int(base.substeps), model


def crazyflie_lqr(
    dt: float | None = None,
    Q: Any = LQR_Q,
    R: Any = LQR_R,
    model: Crazyflie | None = None,
    steps: int | None = None,
) -> LQR:
    """The LQR baseline of sec. 5.4.1 at hover (origin), saturated at the model's bounds.

    Linearises (3.33) at hover with the exact Jacobians of the ERK4 map over ``dt``
    (default: the env's control period, the thesis' 15 ms) with ``steps`` sub-steps
    (default: as the env integrates), reduces the quaternion to its vector part (12
    states; the 13-state pair is not controllable), solves the DARE with the weights of
    5.4.3 and saturates at ``[model.u_min, model.u_max]``.

    ``Q`` weighs the thesis' vector part ``q_v``; the reduced coordinates of
    :func:`~nmpc_gym.policies.lqr.quaternion_state_map` are the rotation vector
    ``2 sign(q_w) q_v`` (they agree to first order and keep ``q`` / ``-q`` equal), so
    the attitude entries are divided by 4 to weigh the same thing.
    """
    env_dt, env_steps = _env_timing()
    dt = env_dt if dt is None else float(dt)
    steps = env_steps if steps is None else int(steps)
    model = Crazyflie() if model is None else model
    x_eq, u_eq = model.hover()
    Qd = np.array(Q, dtype=float)
    if Qd.ndim == 1:
        if Qd.size != 12:
            raise ValueError(f"crazyflie_lqr: Q needs 12 diagonal entries, got {Qd.size}")
        Qd = np.diag(Qd)
    Qd = Qd.copy()
    Qd[Q_INDEX : Q_INDEX + 3, :] /= 2.0
    Qd[:, Q_INDEX : Q_INDEX + 3] /= 2.0
    return LQR(
        model, dt, Qd, R, x_eq, u_eq, steps=steps, state_map=quaternion_state_map(x_eq, Q_INDEX)
    )


class PositionNMPC:
    """RTI NMPC position controller, OCP (5.1) with the weights of sec. 5.4.3.

    LLS cost on ``(x, u)`` (5.4) with ``W`` and ``W_N = 50 W`` of
    :func:`crazyflie_weights`, the model's input bounds ``[0, omega_max]`` krpm (hard, so
    the applied input never violates them), ERK4 over ``dt``, horizon ``N`` (10..50).
    Stage references ``(p_ref(t + i dt), q = (1, 0, 0, 0), 0, 0, u_hover)`` (Remark 2);
    with a :class:`~nmpc_gym.control.Trajectory` that carries states and inputs (an
    optimised reference) and ``full_reference=True`` its states and inputs are the
    stage references instead. One Gauss-Newton RTI per call
    (:class:`~nmpc_gym.nmpc.RTISolver`, shifted warm start).

    Build it for an env with :meth:`for_env` (period and model from the env).

    Args:
        reference: position reference (point, callable or Trajectory).
        N: horizon (shooting intervals).
        dt: shooting interval = control period [s] (default: the env's, 15 ms).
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
        **ocp_options: overrides for :func:`crazyflie_ocp` (``W``, ...).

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
        reference: Any = (0.0, 0.0, 0.4),
        N: int = 50,
        dt: float | None = None,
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
        self.N = int(N)
        self.dt = _env_timing()[0] if dt is None else float(dt)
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

    @classmethod
    def for_env(cls, env: Any, reference: Any, **kwargs: Any) -> PositionNMPC:
        """The controller of ``env`` (a Crazyflie env or wrapper): its period and nominal model.

        Raises:
            TypeError: if the env's model is not a :class:`~nmpc_gym.models.Crazyflie`.
        """
        dt, _, model = _env_parts(env)
        return cls(reference, dt=dt, model=model, **kwargs)

    @property
    def qp_solver(self) -> str:
        """The QP backend in use."""
        return self.solver.qp_solver

    def set_reference(self, reference: Any) -> None:
        """Change the position reference (takes effect at the next call)."""
        self._traj = reference if isinstance(reference, Trajectory) else None
        self._ref = position_reference(reference, what="PositionNMPC: reference")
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


class PositionLQR:
    """The LQR baseline tracking a position reference: ``u = sat(u_hover - K z(x - p_ref))``.

    The dynamics are invariant to translations, so the hover gain holds at any
    reference position; the reference enters by shifting the position error. Build it
    for an env with :meth:`for_env` (the gain at the env's period, sub-steps and model).

    Args:
        reference: position reference (point, callable or Trajectory).
        lqr: the gain (default :func:`crazyflie_lqr` with its defaults).
        max_position_error: optional clamp [m] of each component of the position error
            fed to the gain (a common fix that keeps a saturated LQR in its linear
            region on large steps; ``None``: the plain thesis baseline).

    Attributes:
        last_unsaturated: the input before saturation of the last call (``None`` before
            the first).
    """

    def __init__(
        self,
        reference: Any = (0.0, 0.0, 0.4),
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

    @classmethod
    def for_env(cls, env: Any, reference: Any, **kwargs: Any) -> PositionLQR:
        """The baseline of ``env``: :func:`crazyflie_lqr` at the env's period, sub-steps and
        nominal model (``kwargs`` go to the constructor).

        Raises:
            TypeError: if the env's model is not a :class:`~nmpc_gym.models.Crazyflie`.
        """
        dt, steps, model = _env_parts(env)
        return cls(reference, lqr=crazyflie_lqr(dt=dt, model=model, steps=steps), **kwargs)

    def set_reference(self, reference: Any) -> None:
        """Change the position reference."""
        self._ref = position_reference(reference, what="PositionLQR: reference")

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


# ---------------------------------------------------------------------------- references
def smooth_step_weights(position_weight: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """``(W, W_N)`` of the smooth-step NLP: sec. 5.4.3 with the stage position weight replaced.

    With the NMPC weights of 5.4.3 on every stage (position 120/100/100) the optimum
    of a 6 s problem is the same fast, slightly overshooting manoeuvre the NMPC
    itself flies (it arrives within 0.8 s and idles for 5 s); the thesis' smooth step
    is a reference spread over the horizon. Setting the *stage* position weight to
    ``position_weight`` (default 0) and keeping ``W_N = 50 W`` on the terminal state
    makes the optimum a minimum-effort transfer (velocities, rates and
    ``u - u_hover`` penalised as in 5.4.3) that arrives at rest at ``T``.
    """
    W, W_N = crazyflie_weights()
    W = W.copy()
    W[0, 0] = W[1, 1] = W[2, 2] = float(position_weight)
    return W, W_N


def smooth_step(
    start: Sequence[float] = (0.0, 0.0, 0.4),
    target: Sequence[float] = (1.0, -1.0, 1.0),
    T: float = 6.0,
    N: int = 400,
    hold: float = 0.0,
    weights: tuple[Any, Any] | None = None,
    model: Crazyflie | None = None,
    tol: float = 1e-8,
) -> TrajoptResult:
    """The dynamically feasible smooth step of sec. 5.5.5 (IPOPT, T = 6 s, N = 400).

    NLP (5.1) from hover at ``start`` with the hover at ``target`` as reference
    (quaternion ``(1, 0, 0, 0)``, hover input), the model's input bounds, ERK4 with
    ``T / N`` intervals (15 ms by default), weights :func:`smooth_step_weights` unless
    ``weights=(W, W_N)`` is given. ``hold`` seconds of hover at ``target`` are
    appended to the returned trajectory (the thesis holds the last point).
    """
    model = Crazyflie() if model is None else model
    W, W_N = smooth_step_weights() if weights is None else weights
    ocp = crazyflie_ocp(
        N=N, dt=T / N, model=model, position=tuple(target), W=W, W_e=W_N, name="smooth_step"
    )
    x0, _ = model.hover(tuple(start))
    # initial guess: straight-line interpolation of the position at hover
    s = np.linspace(0.0, 1.0, N + 1)[:, None]
    X0 = np.tile(x0, (N + 1, 1))
    X0[:, 0:3] = (1 - s) * np.asarray(start, float) + s * np.asarray(target, float)
    res = optimize_trajectory(ocp, x0, X0=X0, tol=tol, name="smooth-step", q_index=Q_INDEX)
    tr = res.trajectory
    if hold > 0:
        dt = T / N
        n = round(hold / dt)
        xe, ue = model.hover(tuple(target))
        t = np.concatenate([tr.t, tr.t[-1] + dt * np.arange(1, n + 1)])
        assert tr.x is not None and tr.u is not None
        x = np.vstack([tr.x, np.tile(xe, (n, 1))])
        u = np.vstack([tr.u[:-1], np.tile(ue, (n + 1, 1))])
        res.trajectory = Trajectory(t, x[:, :3], x, u, tr.name, tr.meta, tr.q_index)
    res.trajectory.meta.update({"start": list(start), "target": list(target), "T": T, "N": N})
    return res


# ---------------------------------------------------------------------------- obstacles (ch. 6)
#: Clearance ``d_C`` of sec. 6.4.1 [m] (robot size, obstacle size and a safety margin).
OBSTACLE_CLEARANCE = 0.2
#: Real-time obstacle rows (the default of the planner presets): an L2 band
#: ``||p - o|| >= d_C + OBSTACLE_BAND`` with ``Z = OBSTACLE_BAND_WEIGHT`` per m^2 of
#: distance (the same per metre for (6.1) and (6.2)) instead of the exact L1 penalty of
#: (6.3a). Why: the engine's Riccati active set stays on the band rows, while exact-L1
#: rows leave it for the Riccati interior point on 1-2.5 % of the constrained RTIs
#: (``nmpc-gym obstacles balls|clutter --scenes 50`` at 3a68fae, N = 50, CPU time of the
#: planner call: p99 1.1 / 1.2 ms with the band vs LCL 1.6-1.7 / 5.5 ms and squared
#: 4.2-5.4 / 6.7 ms with L1 for balls / clutter; max 4.3 vs 11.7 ms; medians 0.55 ms
#: for all; 0 violations for all). The band's violation is ``lambda / Z`` (below 2 mm at
#: these weights), so ``d_C`` itself holds. ``penalty="l1"`` is the thesis' exact
#: formulation (the safety filter's default, :data:`OBSTACLE_FILTER_PENALTY`).
OBSTACLE_BAND = 0.003
OBSTACLE_BAND_WEIGHT = 1.0e6
OBSTACLE_PENALTY = "l2"
#: Riccati active-set sweeps of the obstacle planner (the engine's default 10 left some
#: clutter steps with 3-4 active spheres to the dense QP).
OBSTACLE_RICCATI_ITERS = 30
#: Horizon of the obstacle safety filter (:func:`obstacle_filter`): the 50 intervals of
#: OCP (6.3), 0.75 s at 15 ms. The look-ahead must hold an obstacle (nearly) from the
#: moment it appears: the balls of ``CrazyflieBalls-v0`` fly 0.4-0.8 s at 6-7 m/s, i.e.
#: 2 m in the filter preset's 20 intervals (0.3 s), where they came into view too late
#: to dodge (hover policy: 4/4 episodes collided with 20 intervals, 0/10 with 50).
OBSTACLE_FILTER_N = 50
#: Obstacle rows of the safety filter: the thesis' exact L1 penalty (6.3e-f, (6.5)), not
#: the planner's L2 band. A band row gives way by ``lambda / Z`` whenever its multiplier is
#: positive, and a dodge that fights the tracked rollout and the envelope needs a large
#: one; the exact penalty holds ``d_C`` up to ``lambda = mu_l``. ``nmpc-gym obstacles
#: filter --scenes 100 --filters lcl``: with the band 3 collisions and 1 flip in 300
#: episodes (hover seeds 27, 73, clutter seed 63, random seed 88); with L1 those four
#: episodes fly clear. The new engine keeps L1 rows off the dense QP (Riccati IPM).
OBSTACLE_FILTER_PENALTY = "l1"


def obstacle_weights() -> tuple[np.ndarray, np.ndarray]:
    """``(W, W_N)`` of eq. (6.6) on ``(p, q, v_b, omega, u)``.

    ``W = blkdiag(30 I_2, 60, 0.1 I_4, 2, 3, 5, 3 I_3, 5e-2 I_4)``, ``W_N`` the same
    without the input block.
    """
    wx = np.array([30.0, 30.0, 60.0, 0.1, 0.1, 0.1, 0.1, 2.0, 3.0, 5.0, 3.0, 3.0, 3.0])
    return np.diag(np.concatenate([wx, np.full(4, 5e-2)])), np.diag(wx)


def obstacle_constraints(
    capacity: int = 2,
    formulation: str = "lcl",
    clearance: float = OBSTACLE_CLEARANCE,
    penalty: str = OBSTACLE_PENALTY,
    **kwargs: Any,
) -> ObstacleConstraints:
    """The soft obstacle constraints on the Crazyflie's position ``x[0:3]``, ``d_C = 0.2 m``,
    ``d_M = 1e5 m``: ``penalty="l1"`` is (6.3e-f) with the penalties (6.5)
    (``mu_l = 14.5e3``, ``mu_u = 14.2e3``); the default ``"l2"`` the real-time band
    (:data:`OBSTACLE_BAND`, :data:`OBSTACLE_BAND_WEIGHT`)."""
    if penalty != "l1":
        kwargs.setdefault("band", OBSTACLE_BAND)
        kwargs.setdefault("band_weight", OBSTACLE_BAND_WEIGHT)
    return ObstacleConstraints(
        lambda x: x[0:3], capacity, clearance=clearance, formulation=formulation,
        penalty=penalty, **kwargs,
    )  # fmt: skip


def obstacle_ocp_options(
    capacity: int = 2,
    formulation: str = "lcl",
    clearance: float = OBSTACLE_CLEARANCE,
    N: int = 50,
    terminal: bool = True,
    **constraint_options: Any,
) -> tuple[dict[str, Any], ObstacleConstraints]:
    """The options of OCP (6.3) on top of :func:`crazyflie_ocp`: ``(options, constraints)``.

    Weights (6.6) and, per obstacle slot, the soft constraint (6.3e-f) in the chosen
    ``formulation`` on stages ``0..N`` (``terminal``: also on ``N``) with the L1
    penalties (6.5); every slot parked in the default ``p``. For
    :class:`PositionNMPC` (``PositionNMPC(ref, N=N, **options)``) or :func:`crazyflie_ocp`.
    """
    cons = obstacle_constraints(capacity, formulation, clearance, **constraint_options)
    W, W_e = obstacle_weights()
    opts: dict[str, Any] = {"W": W, "W_e": W_e, **cons.ocp_options(terminal)}
    opts["p"] = cons.stage_params(np.zeros((0, 3)), N + 1)
    opts["name"] = f"crazyflie_obstacles_{formulation}"
    return opts, cons


def obstacle_ocp(
    capacity: int = 2,
    formulation: str = "lcl",
    N: int = 50,
    dt: float | None = None,
    model: Crazyflie | None = None,
    clearance: float = OBSTACLE_CLEARANCE,
    position: Any = (0.0, 0.0, 0.0),
    constraint_options: dict[str, Any] | None = None,
    **options: Any,
) -> tuple[OCP, ObstacleConstraints]:
    """OCP (6.3) of the Crazyflie among ``capacity`` obstacles: ``(ocp, constraints)``.

    Weights (6.6), the model's input bounds (6.3d) (``[0, omega_max]`` krpm), ERK4
    over ``dt`` (default: the env's period, the thesis' 15 ms) with ``N = 50``
    intervals, and per obstacle slot the soft constraint (6.3e-f) in the chosen
    ``formulation`` (``"lcl"``: (6.1), ``"squared"``: (6.2)) on stages ``0..N`` with
    the L1 penalties (6.5) (:func:`obstacle_ocp_options`). Obstacle centres are stage
    parameters: set them with ``solver.set_params(constraints.stage_params(centres,
    N + 1))``; at build every slot is parked. The cost reference is hover at
    ``position`` until set (``set_reference``). ``constraint_options`` go to
    :func:`obstacle_constraints` (``{"penalty": "l1"}``: the thesis' exact L1 rows with
    the penalties (6.5); default the real-time L2 band, :data:`OBSTACLE_BAND`). Extra
    ``options`` go to :class:`~nmpc_gym.nmpc.OCP`.
    """
    model = Crazyflie() if model is None else model
    opts, cons = obstacle_ocp_options(capacity, formulation, clearance, N,
                                      **(constraint_options or {}))  # fmt: skip
    opts.update(options)
    return crazyflie_ocp(N=N, dt=dt, model=model, position=position, **opts), cons


def obstacle_reference(
    target: Sequence[float] = (1.0, -1.0, 1.0),
    start: Sequence[float] = (0.0, 0.0, 0.4),
    T: float = 3.0,
    N: int = 200,
    model: Crazyflie | None = None,
    tol: float = 1e-8,
) -> TrajoptResult:
    """The obstacle-unaware global reference of sec. 6.4.1: NLP (6.7) with IPOPT.

    From hover at ``start`` (thesis: ``(0, 0, 0.4)``) to hover at ``target``
    (``p_1^d = (1, -1, 1)`` or ``p_2^d = (0.5, -0.5, 1)``, ``q^d = (1, 0, 0, 0)``),
    weights (6.6) on every stage, the model's input bounds, ERK4 over ``T / N``
    (3 s / 200 = 15 ms), solved to convergence from a straight-line initial guess.
    """
    model = Crazyflie() if model is None else model
    W, W_e = obstacle_weights()
    ocp = crazyflie_ocp(
        N=N, dt=T / N, model=model, position=tuple(target), W=W, W_e=W_e, name="obstacle_ref"
    )
    x0, _ = model.hover(tuple(start))
    s = np.linspace(0.0, 1.0, N + 1)[:, None]
    X0 = np.tile(x0, (N + 1, 1))
    X0[:, 0:3] = (1 - s) * np.asarray(start, float) + s * np.asarray(target, float)
    res = optimize_trajectory(ocp, x0, X0=X0, tol=tol, name="reference", q_index=Q_INDEX)
    res.trajectory.meta.update({"start": list(start), "target": list(target), "T": T, "N": N})
    return res


def obstacle_stage_params(
    constraints: ObstacleConstraints,
    predictor: Any = None,
    overflow: str = "raise",
    tighten_speed: float | None = None,
) -> Any:
    """``(env, node_times, plan=None) -> (N+1, n_p)``: the obstacles of an obstacle env
    predicted over the horizon, as stage parameters of the OCP built with ``constraints``.

    Reads ``env.unwrapped.obstacles`` (:class:`~nmpc_gym.obstacles.ObstacleSet`: only
    the present ones are predicted) and predicts their centres at ``node_times`` with
    ``predictor`` (default :class:`~nmpc_gym.obstacles.BallisticPredictor` with the
    env model's gravity: exact for thrown balls, the identity for static spheres).
    The ``stage_params`` of :class:`~nmpc_gym.wrappers.NMPCSafetyFilter`, and of any
    loop that calls ``solver.set_params``.

    With more present obstacles than slots and ``overflow="nearest"`` the slots are
    filled **per stage**: stage ``i`` constrains the ``capacity`` obstacles whose
    clearance boundary is nearest to the vehicle's predicted position at ``t_i`` —
    ``plan[i]`` (e.g. the solver's shifted iterate ``solver.X[:, 0:3]``) or, without a
    plan, the current position moved on with the current inertial velocity. (Selecting
    the obstacles nearest to the vehicle *now* for the whole horizon lets the plan run
    into a sphere that is not among them yet: 1 collision in 50 clutter scenes.)

    Args:
        constraints: the :class:`~nmpc_gym.nmpc.ObstacleConstraints` of the OCP.
        predictor: ``(ObstacleSet, times) -> (T, M, 3)`` (a
            :mod:`nmpc_gym.obstacles` predictor or any callable).
        overflow: more present obstacles than slots: ``"raise"`` (``ValueError``, the
            default) or ``"nearest"`` (per stage, see above).
        tighten_speed: if given, the bound [m/s] of the vehicle's speed: each obstacle's
            clearance is tightened for relative speeds up to ``|v_obstacle| +
            tighten_speed`` (:func:`~nmpc_gym.nmpc.constraints.tightened_clearance`,
            sec. 6.3.2), so the clearance also holds between the nodes.
    """
    from nmpc_gym.obstacles import BallisticPredictor, CallablePredictor

    if overflow not in ("raise", "nearest"):
        raise ValueError(
            f"obstacle_stage_params: overflow must be 'raise' or 'nearest', got {overflow!r}"
        )
    pred = predictor
    if pred is not None and not isinstance(pred, BallisticPredictor):
        pred = CallablePredictor(pred)
    K = constraints.capacity

    def stage_params(env: Any, node_times: Any, plan: Any = None) -> np.ndarray:
        base = env.unwrapped
        obs = base.obstacles
        fn = BallisticPredictor(base.model.params.g) if pred is None else pred
        ts = np.asarray(node_times, dtype=float)
        M = obs.n_active
        if M > K and overflow == "raise":
            raise ValueError(
                f"obstacle_stage_params: {M} obstacles present but the solver was built "
                f"for capacity={K}; build it with a larger capacity or use overflow='nearest'"
            )
        C = fn(obs, ts)
        D = np.full(M, constraints.clearance)
        if tighten_speed is not None and M:
            v = np.linalg.norm(obs.velocity[obs.active], axis=1) + float(tighten_speed)
            dt = float(np.max(np.diff(ts))) if ts.size > 1 else 0.0
            D = tightened_clearance(constraints.clearance, v, dt)
        D = np.broadcast_to(D, (ts.size, M))
        if M > K:
            P = _vehicle_path(base, ts, plan)
            gap = np.linalg.norm(C - P[:, None, :], axis=2) - D
            idx = np.argsort(gap, axis=1, kind="stable")[:, :K]
            C = np.take_along_axis(C, idx[:, :, None], axis=1)
            D = np.take_along_axis(D, idx, axis=1)
        return constraints.stage_params(C, ts.size, clearance=D)

    return stage_params


def _vehicle_path(base: Any, ts: np.ndarray, plan: Any) -> np.ndarray:
    """Predicted vehicle positions ``(T, 3)`` at ``ts``: ``plan[:, 0:3]`` if given, else the
    current position moved on with the current inertial velocity (``p_dot`` of the model)."""
    x = np.asarray(base.state, dtype=float)
    if plan is not None:
        P = np.asarray(plan, dtype=float)
        if P.ndim == 2 and P.shape[0] == ts.size and P.shape[1] >= 3 and np.all(np.isfinite(P)):
            return P[:, 0:3]
        raise ValueError(
            f"obstacle_stage_params: plan must be finite ({ts.size}, >= 3), got shape {P.shape}"
        )
    model = base.model
    pdot = np.asarray(model.f(x, model.hover()[1])).reshape(-1)[0:3]
    return x[0:3] + (ts - ts[0])[:, None] * pdot


def obstacle_filter(
    env: Any,
    formulation: str = "lcl",
    capacity: int | None = None,
    predictor: Any = None,
    *,
    mode: str = "reference",
    limits: FlightLimits | bool | None = None,
    clearance: float = OBSTACLE_CLEARANCE,
    overflow: str = "nearest",
    bounds: bool = True,
    constraint_options: dict[str, Any] | None = None,
    **options: Any,
) -> tuple[OCP, Any]:
    """The safety filter's OCP among the obstacles of ``env`` and its ``stage_params``.

    ``NMPCSafetyFilter(env, ocp=ocp, stage_params=stage_params,
    solver_options={"dense_qp": False})`` then keeps the
    Crazyflie ``clearance`` (``d_C``, 0.2 m) away from every obstacle centre, whatever
    the policy proposes, within the flight envelope of the filter preset. The OCP is
    the preset's filter OCP (:class:`CrazyfliePreset`: the env's period with its ERK4
    sub-steps, ``mode``, the envelope ``limits`` with the env's arena as geofence) over
    :data:`OBSTACLE_FILTER_N` intervals (0.75 s: a thrown ball is in view over nearly
    all of its flight) with the soft obstacle rows (6.3e-f) of ``formulation``
    stacked under the envelope's rows (L1 penalties (6.5), on every stage incl. the
    terminal one). In ``"reference"`` mode the rollout is tracked with the weights
    (6.6) of ch. 6: those of 5.4.3 leave rotations almost free (attitude 1e-3, rates
    1e-5), and a dodge then flips the vehicle when the envelope is off.

    With ``dense_qp=False`` a step that no Riccati path of the engine solves falls back
    to the shifted plan instead of the dense 200-input QP (up to seconds at N = 50; the
    obstacles experiment's ``SOLVER_OPTIONS``).

    Args:
        env: an obstacle env (``nmpc_gym/CrazyflieBalls-v0``, ``CrazyflieClutter-v0``) or
            a wrapper of one.
        formulation: ``"lcl"`` (6.1) or ``"squared"`` (6.2).
        capacity: obstacle slots (default: the env's ``n_balls`` / ``n_spheres``).
        predictor: obstacle predictor for :func:`obstacle_stage_params` (default:
            ballistic with the model's gravity).
        mode: ``"reference"`` (track a policy's rollout) or ``"action"``.
        limits: the flight envelope (``None``: the preset's; ``False``: none).
        overflow: more obstacles than slots: ``"nearest"`` (default) or ``"raise"``.
        bounds: keep the envelope's soft box bounds (body rates, floor, geofence);
            ``False`` keeps its nonlinear rows (tilt, speed) and the floor as a row.
        constraint_options: options of :func:`obstacle_constraints` (``penalty``,
            ``band``, ``band_weight``; default: the exact L1 rows,
            :data:`OBSTACLE_FILTER_PENALTY`).
        **options: further :class:`~nmpc_gym.nmpc.OCP` options (``N``, weights, ...).
    """
    base = env.unwrapped
    dt, substeps, model = _env_parts(env)
    if capacity is None:
        capacity = int(getattr(base, "n_balls", getattr(base, "n_spheres", 2)) or 1)
    constraint_options = {"penalty": OBSTACLE_FILTER_PENALTY, **(constraint_options or {})}
    cons = obstacle_constraints(capacity, formulation, clearance, **constraint_options)
    preset = CrazyfliePreset()
    opts: dict[str, Any] = {}
    env_h = None
    if limits is not False:
        chosen = preset.limits if limits in (None, True) else limits
        arena = preset.env_options(base).get("arena")
        if chosen.geofence is None and arena is not None:
            # the fence keeps the margin from walls and ceiling; its lower side is the
            # envelope's floor: the obstacle envs start at 0.4 m (sec. 6.4.1), below the
            # arena's floor plus the margin (0.5 m), i.e. outside a fence built by
            # ``with_arena`` from the first sample on (every RTI in the dense QP)
            m = chosen.margin
            (xl, xh), (yl, yh), (zl, zh) = np.asarray(arena, dtype=float).tolist()
            fence = ((xl + m, xh - m), (yl + m, yh - m), (zl + chosen.floor, zh - m))
            chosen = dataclasses.replace(chosen, geofence=fence)
        env_limits = chosen
        opts = flight_limit_options(
            model, env_limits, vel_idx=VEL_IDX, rate_idx=RATE_IDX, pos_idx=POS_IDX
        )
        env_h = opts.pop("con_h_expr")
        if not bounds:  # the envelope's nonlinear rows (tilt, speed) only
            nb_all = len(opts["idxsbx"])
            for key in ("idxbx", "lbx", "ubx", "idxsbx", "Zl_e", "Zu_e", "zl_e", "zu_e"):
                opts.pop(key)
            for key in ("Zl", "Zu", "zl", "zu"):
                opts[key] = np.append(opts[key][nb_all:], opts[key][-1])
            rows_h, floor = env_h, float(env_limits.floor)  # + the floor as a row
            env_h = lambda x, u, p: ca.vertcat(rows_h(x, u, p), x[POS_IDX[2]])  # noqa: E731
            opts["lh"] = [*opts["lh"], floor]
            opts["uh"] = [*opts["uh"], np.inf]
            opts["idxsh"] = [*opts["idxsh"], len(opts["idxsh"])]
    obs = cons.ocp_options(terminal=True)
    nb = len(opts.get("idxsbx", []))
    n_env_h = len(opts.get("lh", []))
    merged = dict(opts)
    merged["n_p"] = cons.n_p
    merged["con_h_expr"] = (
        cons.h if env_h is None else (lambda x, u, p: ca.vertcat(env_h(x, u, p), cons.h(x, u, p)))
    )
    merged["lh"] = np.concatenate([opts.get("lh", []), obs["lh"]])
    merged["uh"] = np.concatenate([opts.get("uh", []), obs["uh"]])
    merged["idxsh"] = np.concatenate([opts.get("idxsh", []), n_env_h + obs["idxsh"]]).astype(int)
    for key in ("Zl", "Zu", "zl", "zu"):
        merged[key] = np.concatenate([opts.get(key, np.zeros(nb)), obs[key]])
        merged[key + "_e"] = np.concatenate([opts.get(key + "_e", np.zeros(nb)), obs[key + "_e"]])
    for key in ("con_h_expr_e", "lh_e", "uh_e", "idxsh_e"):
        merged[key] = obs[key]
    merged["name"] = f"crazyflie_filter_obstacles_{formulation}"
    if mode == "reference":  # track with the weights of ch. 6 (6.6), not of 5.4.3
        merged["W"], merged["W_e"] = obstacle_weights()
    merged.update(options)
    N = int(merged.pop("N", OBSTACLE_FILTER_N))
    merged.setdefault("p", cons.stage_params(np.zeros((0, 3)), N + 1))
    ocp = preset.ocp(model, dt=dt, steps=substeps, N=N, mode=mode, limits=False, **merged)
    return ocp, obstacle_stage_params(cons, predictor, overflow)
