"""The NMPC safety filter core: RTI NMPC that keeps a robot's limits over any policy.

Usable without Gymnasium: ``u, report = filt(x, proposal)`` (action filter) or
``u, report = filt(x)`` (reference-policy mode) from any control loop — another
simulator, a robot driver, a benchmark harness. :class:`nmpc_gym.wrappers.NMPCSafetyFilter`
is a thin Gymnasium wrapper around it.

The thesis' design (ch. 4, "Reference trajectory"): at every sampling instant the
reference is rolled out on the dynamic model with ERK4 over the prediction horizon from
the current state — the proposal held constant, or the (unconstrained) policy in closed
loop; the state-control trajectory becomes the time-varying reference of the OCP (4.1)
and one RTI (Algorithm 1) returns the closest input that respects the hard input bounds
and the soft state constraints.

Example:
    >>> from nmpc_gym.models import Pendubot
    >>> from nmpc_gym.presets import preset_for
    >>> m = Pendubot(u_max=0.3)
    >>> filt = SafetyFilter(m, preset_for(m).ocp(m, dt=0.002), codegen=False)
    >>> u, report = filt(m.down_down, [1.0])      # beyond the 0.3 N m actuator
    >>> float(u[0]), report["modified"]
    (0.3, True)
"""

from __future__ import annotations

import math
import time
from typing import Any, TypedDict

import casadi as ca
import numpy as np

from nmpc_gym._casadi import BufferedFunction
from nmpc_gym._codegen import compile_function
from nmpc_gym._rebuild import Rebuildable
from nmpc_gym._validate import as_finite_float, as_mapping, as_vector
from nmpc_gym.models.base import Model
from nmpc_gym.nmpc.ocp import OCP
from nmpc_gym.nmpc.solver import RTIResult, RTISolver
from nmpc_gym.protocols import StatePolicy

__all__ = ["FilterReport", "SafetyFilter", "filter_ocp"]


class FilterReport(TypedDict):
    """What one filter call did (``info["safety_filter"]`` in the wrapper).

    Times in microseconds.
    """

    proposed: np.ndarray
    applied: np.ndarray
    modified: bool
    max_slack: float
    predicted_violation: float
    qp_status: str
    fallback: bool
    reference_repaired: bool
    qp_iter: int
    solve_time_us: float
    rollout_time_us: float
    loop_time_us: float


def filter_ocp(
    model: Model,
    period: float,
    substeps: int = 1,
    *,
    dt: float | None = None,
    steps: int | None = None,
    mode: str = "reference",
    **options: Any,
) -> OCP:
    """The default safety-filter OCP of ``model`` for a loop that runs every ``period`` s.

    The rule: the shooting interval is the loop's period (``dt = period``: one RTI per
    shooting interval, so the shifted solution is an exact warm start) and each interval
    is integrated with the loop plant's own ERK4 sub-step (``steps = substeps``: the
    filter predicts with bit-for-bit the env's step map). A different ``dt`` keeps the
    plant's integration step, ``steps = ceil(max(dt) / (period / substeps))`` (``dt`` may
    be an array of ``N`` interval lengths, a non-uniform grid). ``N``, weights
    and penalties come from the robot's preset (:func:`nmpc_gym.presets.preset_for`),
    the limits from the model's parameters; ``mode`` (``"reference"`` or ``"action"``)
    tells the preset how the filter uses the OCP; ``options`` override any of them.
    """
    from nmpc_gym.presets import preset_for

    period = as_finite_float("period", period, 0.0, 1e3, lo_open=True, where="filter_ocp")
    if dt is None:
        dt, default_steps = float(period), int(substeps)
    else:
        arr = as_vector("dt", dt if np.ndim(dt) else [dt], None, 0.0, 1e3, where="filter_ocp")
        dt = arr if np.ndim(dt) else float(arr[0])
        h = float(period) / int(substeps)
        default_steps = max(1, math.ceil(float(np.max(dt)) / h - 1e-9))
    return preset_for(model).ocp(
        model, dt=dt, steps=default_steps if steps is None else steps, mode=mode, **options
    )


class SafetyFilter(Rebuildable):
    """RTI NMPC over proposals or a reference policy; ``filt(x, proposal) -> (u, report)``.

    Two modes:

    1. **Action filter** — ``filt(x, a)``: ``a`` is the proposed input; held over the
       horizon, its rollout on the model is the reference, and the first NMPC input is
       returned. If the reference satisfies every constraint, the optimum *is* the
       reference and the proposal passes unchanged. If not, ``proposal_reference``
       says what is tracked: the held rollout, or (``"first"``) the proposal on the
       first input and the filter's own shifted plan beyond it.
    2. **Reference policy** (thesis ch. 4) — ``filt(x)`` with ``policy`` given: the
       policy is rolled out on the model from ``x`` over the horizon (closed loop) and
       the NMPC tracks that state-control trajectory.

    A QP failure never raises: the solver falls back to the shifted previous solution,
    the report says so, and the returned input is always finite and inside the hard
    input bounds.

    Args:
        model: the prediction model.
        ocp: the OCP (limits, weights, horizon); see :func:`filter_ocp` for the default.
        period: time between calls [s] (the loop's period); default: the first shooting
            interval. With ``warm_start="shift"`` the previous solution is shifted by it.
        policy: a reference policy on raw states (:class:`~nmpc_gym.protocols.StatePolicy`,
            e.g. from :func:`nmpc_gym.policies.as_policy`); ``None``: action filter only.
        warm_start: ``"reference"`` (initialise each RTI at the rollout, default),
            ``"auto"`` (at the rollout when it satisfies every constraint -- then it *is*
            the solution and passes exactly -- else at the shifted previous solution, a
            safe plan; the action filter's default) or
            ``"shift"`` (the shifted previous solution, thesis sec. 2.5).
        qp_solver, qp_options, codegen: passed to :class:`~nmpc_gym.nmpc.RTISolver`.
        solver_options: further :class:`~nmpc_gym.nmpc.RTISolver` options, e.g.
            ``{"sqp_iters": 2}`` or ``{"levenberg_marquardt": 1.0}`` (robust iterations).
        tol: ``|applied - proposed|`` above this counts as modified.
        proposal_reference: what a proposal is the reference of when its rollout breaks
            a constraint (action filter). ``"held"`` (default): of every input of the
            horizon (the proposal held over it). ``"first"``: of the first input only,
            the rest of the horizon tracking the filter's own shifted plan (the solver's
            iterate) -- a predictive safety filter in the sense of Wabersich & Zeilinger:
            the continuation is a backup plan kept close to the last one, not a held
            input, so each new proposal changes the plan only as far as the first input
            needs. A proposal whose rollout satisfies every constraint passes unchanged
            in both (``warm_start="auto"``). Needs a carried-over plan: ``"first"``
            requires ``warm_start`` ``"auto"`` or ``"shift"``.

    Raises:
        TypeError: if ``policy`` is not a :class:`~nmpc_gym.protocols.StatePolicy`.
        ValueError: for an OCP of other dimensions than the model, a bad ``warm_start``
            or ``period``.
    """

    def __init__(
        self,
        model: Model,
        ocp: OCP,
        *,
        period: float | None = None,
        policy: StatePolicy | None = None,
        warm_start: str = "reference",
        qp_solver: str = "auto",
        qp_options: dict[str, Any] | None = None,
        codegen: bool = True,
        tol: float = 1e-6,
        solver_options: dict[str, Any] | None = None,
        proposal_reference: str = "held",
    ) -> None:
        if not isinstance(model, Model):
            raise TypeError(f"SafetyFilter: model must be a Model, got {type(model).__name__}")
        if not isinstance(ocp, OCP):
            raise TypeError(f"SafetyFilter: ocp must be an OCP, got {type(ocp).__name__}")
        if ocp.nx != model.nx or ocp.nu != model.nu:
            raise ValueError(
                f"SafetyFilter: OCP has nx={ocp.nx}, nu={ocp.nu}; "
                f"the model has nx={model.nx}, nu={model.nu}"
            )
        if warm_start not in ("reference", "shift", "auto"):
            raise ValueError(
                "SafetyFilter: warm_start must be 'reference', 'shift' or 'auto', "
                f"got {warm_start!r}"
            )
        if policy is not None and not isinstance(policy, StatePolicy):
            raise TypeError(
                "SafetyFilter: policy must have act_state(x) and rollout(...) "
                f"(nmpc_gym.protocols.StatePolicy), got {type(policy).__name__}; "
                "adapt it with nmpc_gym.policies.as_policy"
            )
        h = ocp.dt
        where = "SafetyFilter"
        period = (
            float(h[0])
            if period is None
            else as_finite_float("period", period, 0.0, 1e3, lo_open=True, where=where)
        )
        tol = as_finite_float("tol", tol, 0.0, where=where)
        if proposal_reference not in ("held", "first"):
            raise ValueError(
                "SafetyFilter: proposal_reference must be 'held' or 'first', "
                f"got {proposal_reference!r}"
            )
        if proposal_reference == "first" and warm_start == "reference":
            raise ValueError(
                "SafetyFilter: proposal_reference='first' tracks the shifted plan beyond the "
                "first input; it needs warm_start 'auto' or 'shift', got 'reference'"
            )
        self.proposal_reference = proposal_reference
        self.model, self.ocp, self.policy = model, ocp, policy
        self.period, self.warm_start, self.tol = period, warm_start, float(tol)
        self._uniform = bool(np.all(h == h[0]))
        # The solver's own shift drops one shooting node: the right warm start only when
        # the filter runs once per shooting interval. Otherwise the filter shifts the
        # previous solution by its period itself (interpolating states).
        self._solver_shift = (
            warm_start in ("shift", "auto") and self._uniform and abs(h[0] - period) < 1e-12
        )
        extra = as_mapping("solver_options", solver_options, where=where)
        clash = sorted(set(extra) & {"ocp", "qp_solver", "codegen", "shift", "qp_options"})
        if clash:
            raise ValueError(
                f"{where}: solver_options must not set {clash} (the filter's own arguments)"
            )
        self.solver = RTISolver(
            ocp, qp_solver=qp_solver, codegen=codegen, shift=self._solver_shift,
            qp_options=qp_options, **extra,
        )  # fmt: skip
        N, nx, nu = ocp.N, model.nx, model.nu
        self._X = np.zeros((N + 1, nx))
        self._U = np.zeros((N, nu))
        self._yref = np.zeros((N, nx + nu))
        self._sims = [model.simulator(float(hk), ocp.steps) for hk in h]
        # the held-input rollout: one ERK4 mapaccum call per run of equal intervals (one
        # call on a uniform grid, two on the action filter's [period, 10 ms, ...] grid)
        self._hold_runs: list[tuple[int, int, BufferedFunction]] = []
        start = 0
        while start < N:
            stop = start + 1
            while stop < N and h[stop] == h[start]:
                stop += 1
            F = model.discretize(float(h[start]), ocp.steps).mapaccum(stop - start)
            if codegen:  # compiled like the solver's own functions (cached on disk)
                F = compile_function(F)[0]
            self._hold_runs.append((start, stop, BufferedFunction(F)))
            start = stop
        self._t_nodes = np.concatenate([[0.0], np.cumsum(h)])
        self._shift_cache: tuple | None = None
        self._lbu = np.asarray(ocp.lbu, dtype=float)
        self._ubu = np.asarray(ocp.ubu, dtype=float)
        self._idxbx = np.asarray(ocp.idxbx, dtype=int)
        self._lbx = np.asarray(ocp.lbx, dtype=float)
        self._ubx = np.asarray(ocp.ubx, dtype=float)
        self._initialised = False
        #: the input of the model's operating point: the first iterate of the "auto" warm
        #: start when the first proposal's rollout is infeasible
        self._u_rest = np.asarray(model.equilibrium()[1], dtype=float).reshape(model.nu)
        self.last_result: RTIResult | None = None
        # constraint evaluation for the episode report: box rows and h rows of the OCP
        names = list(getattr(model, "state_names", ())) or [f"x{i}" for i in range(model.nx)]
        self._box_names = [names[i] for i in self._idxbx]
        self._h_fun = None
        if ocp.nh:
            self._h_fun = BufferedFunction(ca.Function("h", [ocp.x, ocp.u, ocp.pp], [ocp.h_expr]))
            self._lh, self._uh = np.asarray(ocp.lh, float), np.asarray(ocp.uh, float)
        self._last_p = np.zeros(ocp.pp.numel()) if ocp.n_p else np.zeros(0)
        #: the stage parameters of the last call, (N+1, n_p) (None: all stages _last_p)
        self._stage_p: np.ndarray | None = None
        self._stats_reset()

    # ------------------------------------------------------------------ public API
    @property
    def node_times(self) -> np.ndarray:
        """Times of the shooting nodes relative to now, ``(N+1,)`` [s] (for stage parameters)."""
        return self._t_nodes.copy()

    @property
    def reference(self) -> tuple[np.ndarray, np.ndarray]:
        """The last reference ``(X (N+1, nx), U (N, nu))`` (copies): the rollout of the
        proposal held (action filter) or of the policy. With ``proposal_reference="first"``
        and a rollout that breaks a constraint, the NMPC tracked the proposal on the first
        input and its shifted plan beyond instead."""
        return self._X.copy(), self._U.copy()

    def reset(self) -> None:
        """Forget the previous solution and the episode statistics (call at every episode
        start)."""
        self.solver.reset()
        self._initialised = False
        self.last_result = None
        self._stats_reset()

    # ------------------------------------------------------------------ episode report
    def _stats_reset(self) -> None:
        self._n = self._n_mod = self._n_fb = 0
        self._mod_sum = 0.0
        self._status: dict[str, int] = {}
        self._loop: list[float] = []
        self._solve: list[float] = []
        nb = len(self._box_names) if hasattr(self, "_box_names") else 0
        self._box_excess = np.zeros(nb)
        self._h_excess = np.zeros(self.ocp.nh)

    def record_state(self, x: Any, u: Any = None) -> None:
        """Count the constraint excess of a (measured) state into the episode report.

        The filter records every state it is called with; a loop records the last state
        of an episode too (the wrapper does). Non-finite states are skipped.
        """
        x = np.asarray(x, dtype=float).reshape(self.model.nx)
        if not np.all(np.isfinite(x)):
            return
        if self._idxbx.size:
            z = x[self._idxbx]
            e = np.maximum(np.maximum(self._lbx - z, z - self._ubx), 0.0)
            np.maximum(self._box_excess, e, out=self._box_excess)
        if self._h_fun is not None:
            uu = np.zeros(self.model.nu) if u is None else u
            h = self._h_fun(x, uu, self._last_p)[0].ravel()
            e = np.maximum(np.maximum(self._lh - h, h - self._uh), 0.0)
            np.maximum(self._h_excess, e, out=self._h_excess)

    def episode_report(self) -> dict[str, Any]:
        """What the filter did since the last :meth:`reset`, JSON-ready.

        Keys: ``steps``, ``modified_steps``, ``modified_fraction``, ``mean_modification``
        (mean ``max|applied - proposed|`` over the modified steps), ``fallbacks``,
        ``qp_status`` (counts), ``max_excess`` (per constraint: the largest violation of
        each state bound and nonlinear constraint over the recorded states, in the
        constraint's units), ``loop_time_us`` / ``solve_time_us`` (median, p99, max).
        """

        def pct(v: list[float]) -> dict[str, float | None]:
            if not v:
                return {"median": None, "p99": None, "max": None}
            a = np.asarray(v)
            return {
                "median": float(np.median(a)),
                "p99": float(np.percentile(a, 99)),
                "max": float(a.max()),
            }

        excess = {f"{n} bound": float(e) for n, e in zip(self._box_names, self._box_excess)}  # noqa: B905
        excess.update({f"h[{j}]": float(e) for j, e in enumerate(self._h_excess)})
        n = self._n
        return {
            "steps": n,
            "modified_steps": self._n_mod,
            "modified_fraction": self._n_mod / n if n else 0.0,
            "mean_modification": self._mod_sum / self._n_mod if self._n_mod else 0.0,
            "fallbacks": self._n_fb,
            "qp_status": dict(self._status),
            "max_excess": excess,
            "loop_time_us": pct(self._loop),
            "solve_time_us": pct(self._solve),
        }

    def __call__(
        self, x: Any, proposal: Any = None, *, params: Any = None
    ) -> tuple[np.ndarray, FilterReport]:
        """One filter step from state ``x``: ``(applied input, report)``.

        Args:
            x: the current state ``(nx,)`` (a non-finite estimate is tolerated: the solver
                falls back and the report says so).
            proposal: the proposed input ``(nu,)``; ``None`` uses the reference policy.
            params: stage parameters of the OCP for this step, ``(N+1, n_p)`` or ``(n_p,)``
                for all stages (e.g. predicted obstacle positions); ``None`` keeps the last.

        Raises:
            ValueError: for a proposal or parameters of the wrong shape or non-finite, or
                ``None`` without a policy (before any state changes).
        """
        t0 = time.perf_counter()
        a = None if proposal is None else self._check_proposal(proposal)
        if a is None and self.policy is None:
            raise ValueError("SafetyFilter: proposal is None but no reference policy was given")
        P = None if params is None else self._check_params(params)
        x = self._check_state(x)
        if P is not None:
            self.solver.set_params(P)
            self._last_p = P[0]
            self._stage_p = P
        repaired = False
        if np.all(np.isfinite(x)):
            if a is None:
                self._rollout_policy(x)
            else:
                self._rollout_hold(x, a)
            repaired = self._sanitize_reference()
            t1 = time.perf_counter()
            nx = self.model.nx
            feasible = self.warm_start == "auto" and self._reference_feasible()
            if (
                a is not None
                and self.proposal_reference == "first"
                and self._initialised
                and not feasible
            ):
                # the proposal is the first input's reference; beyond it, the filter's
                # own shifted plan (the solver's iterate): the continuation stays near a
                # plan instead of a held input's rollout
                PX, PU = self.solver.X, self.solver.U
                self._yref[:, :nx] = PX[:-1]
                self._yref[0, :nx] = x
                self._yref[:, nx:] = PU
                self._yref[0, nx:] = self._U[0]
                self.solver.set_reference(self._yref, PX[-1])
            else:
                self._yref[:, :nx] = self._X[:-1]
                self._yref[:, nx:] = self._U
                self.solver.set_reference(self._yref, self._X[-1])
            if (
                self.warm_start == "reference"
                or feasible
                or (not self._initialised and self.warm_start == "shift")
            ):
                self.solver.init_trajectory(self._X, np.clip(self._U, self._lbu, self._ubu))
                self._initialised = True
            elif not self._initialised:
                # "auto", no plan yet, and the proposal's rollout breaks the limits: start
                # at rest at x with the model's operating input, not on that rollout (a
                # linearisation far from any safe plan; and it would be the fallback input
                # if the first QP failed -- the unsafe proposal itself)
                N = self.ocp.N
                u_rest = np.clip(self._u_rest, self._lbu, self._ubu)
                self.solver.init_trajectory(np.tile(x, (N + 1, 1)), np.tile(u_rest, (N, 1)))
                self._initialised = True
        else:  # a broken state estimate: the solver falls back (status "nan_input")
            t1 = time.perf_counter()
            if a is not None:
                self._U[0] = a
        res = self.solver.step(x)
        self.last_result = res
        if self.warm_start in ("shift", "auto") and not self._solver_shift:
            self._shift_by_period(res)
        applied = np.clip(res.u0, self._lbu, self._ubu)
        fallback = bool(res.fallback)
        if not np.all(np.isfinite(applied)):  # never hand NaN to the plant
            u0 = self._U[0] if np.all(np.isfinite(self._U[0])) else np.zeros(self.model.nu)
            applied, fallback = np.clip(u0, self._lbu, self._ubu), True
        proposed = self._U[0].copy() if a is None else a
        t2 = time.perf_counter()
        dev = float(np.max(np.abs(applied - proposed)))
        modified = dev > self.tol
        status = str(res.status)
        self._n += 1
        self._n_mod += modified
        self._mod_sum += dev if modified else 0.0
        self._n_fb += fallback
        self._status[status] = self._status.get(status, 0) + 1
        self._loop.append((t2 - t0) * 1e6)
        self._solve.append(float(res.time_total))
        self.record_state(x)
        report: FilterReport = {
            "proposed": proposed,
            "applied": applied.copy(),
            "modified": modified,
            "max_slack": float(max(np.max(res.sl, initial=0.0), np.max(res.su, initial=0.0))),
            "predicted_violation": self._predicted_violation(res.x),
            "qp_status": status,
            "fallback": fallback,
            "reference_repaired": repaired,
            "qp_iter": int(res.qp_iter),
            "solve_time_us": float(res.time_total),
            "rollout_time_us": (t1 - t0) * 1e6,
            "loop_time_us": (t2 - t0) * 1e6,
        }
        return applied, report

    def close(self) -> None:
        """Release the solver and the compiled functions."""
        self.solver = None  # type: ignore[assignment]
        self._sims = []
        self._hold_runs = []

    # ------------------------------------------------------------------ internals
    def _check_state(self, x: Any) -> np.ndarray:
        # non-finite entries pass: a broken estimate makes the solver fall back
        return as_vector("x", x, self.model.nx, allow_nan=True, where="SafetyFilter")

    def _check_params(self, params: Any) -> np.ndarray:
        n_p, rows = self.ocp.n_p, self.ocp.N + 1
        if params is None or isinstance(params, str | bytes | dict):
            raise TypeError(f"SafetyFilter: params must be numeric, got {type(params).__name__}")
        try:
            P = np.asarray(params, dtype=float)
        except (TypeError, ValueError, OverflowError) as exc:
            raise ValueError(f"SafetyFilter: params must be numeric, got {params!r}") from exc
        if P.ndim <= 1 and P.size == n_p:
            P = np.tile(P.reshape(1, n_p), (rows, 1))
        if P.shape != (rows, n_p):
            raise ValueError(
                f"SafetyFilter: params must have shape ({rows}, {n_p}) or ({n_p},), got {P.shape}"
            )
        if not np.all(np.isfinite(P)):
            raise ValueError("SafetyFilter: params must be finite")
        return P

    def _check_proposal(self, proposal: Any) -> np.ndarray:
        return as_vector("proposal", proposal, self.model.nu, where="SafetyFilter")

    def _rollout_hold(self, x: np.ndarray, a: np.ndarray) -> None:
        """Reference = the model driven by the proposed input held over the horizon.

        The proposal enters as the actuator would apply it, saturated to the hard input
        bounds: the input reference is ``sat(a)`` and the state reference the motion it
        causes. An unsaturated reference (a proposal of 1e3 N m) would make the input
        tracking term outweigh any finite slack penalty.
        """
        X, U = self._X, self._U
        X[0] = x
        U[:] = np.clip(a, self._lbu, self._ubu)
        for start, stop, hold in self._hold_runs:
            X[start + 1 : stop + 1] = hold(X[start], U[start:stop].T)[0].T

    def _rollout_policy(self, x: np.ndarray) -> None:
        """Reference = the policy rolled out on the model (ERK4) from ``x``."""
        pol = self.policy
        if self._uniform:
            pol.rollout(  # type: ignore[union-attr]
                x, self.ocp.N, float(self.ocp.dt[0]), self.ocp.steps, out=(self._X, self._U)
            )
            return
        X, U = self._X, self._U
        X[0] = x
        for k, sim in enumerate(self._sims):
            U[k] = pol.act_state(X[k])  # type: ignore[union-attr]
            X[k + 1] = sim(X[k], U[k])[0]

    def _sanitize_reference(self) -> bool:
        """Replace a diverging (non-finite) rollout by holding its last finite state."""
        X, U = self._X, self._U
        ok_x = np.all(np.isfinite(X), axis=1)
        ok_u = np.all(np.isfinite(U), axis=1)
        if ok_x.all() and ok_u.all():
            return False
        if not ok_u.all():
            U[~ok_u] = np.clip(0.0, self._lbu, self._ubu)
        if not ok_x.all():
            bad = max(int(np.argmin(ok_x)), 1)  # X[0] is the (finite) measured state
            X[bad:] = X[bad - 1]
        return True

    def _shift_by_period(self, res: RTIResult) -> None:
        """Warm start: the new solution shifted by one period (states interpolated)."""
        cache = self._shift_cache
        if cache is None or cache[0] != self.period:  # linear interpolation weights
            t = self._t_nodes
            tq = np.minimum(t + self.period, t[-1])
            i0 = np.clip(np.searchsorted(t, tq, side="right") - 1, 0, t.size - 2)
            w = ((tq - t[i0]) / (t[i0 + 1] - t[i0]))[:, None]
            k = np.minimum(np.searchsorted(t, tq[:-1], side="right") - 1, self.ocp.N - 1)
            cache = self._shift_cache = (self.period, i0, i0 + 1, w, 1.0 - w, k)
        _, i0, i1, w, w0, k = cache
        X = res.x
        self.solver.init_trajectory(X[i0] * w0 + X[i1] * w, res.u[k])

    def _reference_feasible(self) -> bool:
        """Whether the current reference satisfies the state bounds and the nonlinear
        constraints on stages ``1..N`` (input bounds hold: the reference is saturated)."""
        if self._predicted_violation(self._X) > 0.0:
            return False
        if self._h_fun is None:
            return True
        for k in range(1, self.ocp.N):
            # each stage with its own parameters (moving obstacles: where the ball is then)
            pk = self._last_p if self._stage_p is None else self._stage_p[k]
            h = self._h_fun(self._X[k], self._U[k], pk)[0].ravel()
            if np.any(h < self._lh) or np.any(h > self._uh):
                return False
        return True

    def _predicted_violation(self, Xp: np.ndarray) -> float:
        if self._idxbx.size == 0:
            return 0.0
        z = Xp[1:, self._idxbx]
        return float(max(np.max(self._lbx - z), np.max(z - self._ubx), 0.0))

    def __repr__(self) -> str:
        mode = "reference policy" if self.policy is not None else "action filter"
        return (
            f"SafetyFilter({self.model.name}, {mode}, N={self.ocp.N}, "
            f"dt={self.ocp.dt[0]:g}, steps={self.ocp.steps})"
        )
