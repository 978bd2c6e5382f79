"""Real-time iteration NMPC (thesis Algorithm 1, lines 1014-1054) with Gauss-Newton.

:class:`RTISolver` keeps a primal iterate ``(X, U)`` of the multiple-shooting NLP
(2.17) and per sampling instant

* :meth:`RTISolver.prepare` — preparation phase: ERK4 sensitivities and the
  Gauss-Newton blocks (2.56)-(2.57) of all ``N`` stages in *one* call of a mapped,
  optionally compiled CasADi function evaluated into preallocated buffers, the
  linearised constraints, and (for the condensed backends) full condensing (2.4.1);
* :meth:`RTISolver.feedback` — feedback phase: insert ``x0`` (initial value
  embedding: it only enters the QP through ``dx_0 = x0 - X_0``, eq. (2.36b)), solve
  the QP, take the full step and shift the trajectory (thesis sec. 2.5).

With ``daqp_condensed`` and the compiled kernel the QP (2.58) is solved by the first of
four paths that applies (``RTISolver.last_path``), the first three ``O(N)`` Riccati
recursions: the unconstrained Riccati recursion (``"shortcut"``: no inequality active);
the Riccati active set (``"riccati_active_set"``: active input bounds fixed, violated
soft sides as eliminated slacks, exact-L1 sides at their kink held as equalities with
their multiplier checked in ``[0, z]``, warm-started from the previous sampling
instant's sets shifted with the trajectory; :meth:`RTISolver._riccati_active_set`);
a primal-dual interior-point method whose Newton steps are Riccati sweeps
(``"riccati_ipm"``: Mehrotra predictor-corrector over every soft side, hard row and input
bound, its solution polished by the active set on the sets it identifies; ``ipm`` in
``condense_kernel.c``); or the condensed QP (2.37) in the ``N nu`` inputs with slack
variables only on demand (``"qp"``, :class:`~nmpc_gym.nmpc.qp.DAQPDense`). Options for
robustness far from the solution (Levenberg-Marquardt, merit line search, several SQP
iterations under a time budget, the deadline rule of sec. 7.5.4) are off by default:
plain RTI as in the thesis.

With the compiled preparation and the C kernel, a plain RTI :meth:`RTISolver.step` whose
QP the shortcut solves is *one* call into C (``compiled_step``): the kernel calls the
CasADi-generated preparation through its C entry point, sweeps, checks, steps, shifts
and writes the result (one copy, handed out as views); only steps that need the active
set or the QP continue in Python from where the kernel stopped. References and initial
guesses are validated once, when they are set.

:meth:`RTISolver.solve` iterates prepare/feedback (SQP) to convergence. A failed QP,
a NaN input or a NaN linearisation never raises: the result then carries the shifted
previous solution's first input, clipped to the hard input bounds, with
``fallback=True`` and a ``status`` saying what happened.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field
from enum import Enum
from typing import Any

import numpy as np

from nmpc_gym._casadi import BufferedFunction
from nmpc_gym._rebuild import Rebuildable
from nmpc_gym._validate import as_bool, as_finite_float, as_int, as_mapping, as_vector
from nmpc_gym.nmpc.codegen import compile_function_lib
from nmpc_gym.nmpc.condensing import (
    CONDENSED_OUTPUTS,
    CasadiEntry,
    CCondenser,
    NumpyCondenser,
    condense_sx,
    sx_condensing_ops,
)
from nmpc_gym.nmpc.ocp import OCP
from nmpc_gym.nmpc.qp import (
    DAQPDense,
    OSQPDense,
    OSQPSparse,
    QPOutput,
    SoftRows,
    daqp_available,
)
from nmpc_gym.nmpc.stages import PREP_OUTPUTS, build_prep

__all__ = ["QP_SOLVERS", "RTIResult", "RTISolver", "RTIStatus", "choose_qp_solver"]

#: QP backends. ``osqp_sparse`` (ADMM on the sparse QP (2.58)) is unsuitable for the
#: Crazyflie at N = 50: warm-started from the shifted solution it still needs up to
#: thousands of iterations on some steps (p99 ~57 ms, max ~280 ms, issue 9); with
#: ``time_budget_us`` its ``time_limit`` is the budget (late steps fall back).
QP_SOLVERS = ("auto", "daqp_condensed", "osqp_condensed", "osqp_sparse")

#: Largest condensing (multiply-adds, :func:`sx_condensing_ops`) done inside the CasADi
#: function; above it the numpy condenser is used (the SX expansion and its C code grow
#: as O(N^2) and compile times would leave the seconds range).
SX_CONDENSING_LIMIT = {True: 30_000, False: 20_000}

#: Quadratic regularisation added to every slack variable, so pure-L1 slacks keep the
#: condensed Hessian positive definite (DAQP needs it). Far below any useful ``Z``; an
#: L1 slack stays exactly zero whenever its constraint can be met. 1e-6 rather than
#: smaller: at 1e-8 DAQP's factorisations are ill-conditioned and its solves 3x slower
#: (Pendubot, L1 slacks, N = 10: 273 -> 83 us median QP time, identical closed loop).
SLACK_REG = 1e-6

#: Bound / row violation accepted from the unconstrained Riccati solution before the
#: QP solver is called instead (far below DAQP's default ``primal_tol = 1e-9``).
FAST_TOL = 1e-10
#: kink penalty of the Riccati active set: W = KINK_W z holds an L1 side at s = 0 to
#: s <= 1 / KINK_W; KINK_EPS: tolerance of the multiplier box 0 <= lambda <= z (same
#: constants in ``condense_kernel.c``)
KINK_W = 1e4
KINK_EPS = 1e-6
#: augmented-Lagrangian refinement sweeps of the kinks (the residual shrinks by ~W each)
KINK_REFINE = 2
#: complementarity tolerance of the Riccati interior-point path, relative to the largest
#: L1 penalty: it bounds how far a weakly active row stays from its bound (mu / lambda),
#: (cart-pole, inputs vs the dense QP: 1e-9 left up to 5e-3, 1e-12 <= 1e-5; at 1e-13 the
#: barrier weights lambda / t ~ 1e19 break the sweeps down: tighter is not better)
IPM_TOL = 1e-12


class RTIStatus(str, Enum):
    """Outcome of one RTI / SQP call (a ``str``, so ``result.status == "success"`` works)."""

    SUCCESS = "success"
    MAX_ITER = "max_iter"  # QP iteration cap, or SQP not converged in solve()
    INFEASIBLE = "infeasible"  # QP (primal) infeasible
    QP_FAILED = "qp_failed"  # QP solver error / non-finite QP solution
    NAN_INPUT = "nan_input"  # x0 contained NaN or inf
    NAN_LINEARIZATION = "nan_linearization"  # non-finite sensitivities / QP data
    DEADLINE = "deadline"  # step exceeded time_budget_us: previous plan's input applied

    def __str__(self) -> str:
        return self.value


@dataclass
class RTIResult:
    """Result of :meth:`RTISolver.feedback`, :meth:`~RTISolver.step` or :meth:`~RTISolver.solve`.

    Attributes:
        u0: input to apply, always finite and inside ``[lbu, ubu]`` of stage 0.
        x: predicted states ``(N+1, nx)`` (the new iterate, before the shift).
        u: predicted inputs ``(N, nu)``.
        sl, su: lower / upper slacks ``(N+1, ns_max)``, zero where a stage has fewer
            soft constraints (stage 0 has no state bounds).
        status: an :class:`RTIStatus`.
        qp_iter: QP solver iterations (summed over SQP iterations in ``solve``).
        sqp_iter: SQP iterations performed.
        fallback: True if ``u0`` is the shifted previous solution, not a QP solution.
        time_prep, time_feedback, time_qp, time_total: wall times in microseconds.
        cost: NLP objective at the linearisation point (without slack penalties).
    """

    u0: np.ndarray
    x: np.ndarray
    u: np.ndarray
    sl: np.ndarray
    su: np.ndarray
    status: RTIStatus
    qp_iter: int = 0
    sqp_iter: int = 0
    fallback: bool = False
    time_prep: float = 0.0
    time_feedback: float = 0.0
    time_qp: float = 0.0
    time_total: float = 0.0
    cost: float = float("nan")
    info: dict[str, Any] = field(default_factory=dict)


def choose_qp_solver(ocp: OCP) -> str:
    """The ``"auto"`` rule (measurements of ``nmpc-gym bench rti`` on a 2-core EPYC).

    Condensing + DAQP was the fastest robust backend on every problem measured
    (Pendubot OCP 4.1, Crazyflie OCP 5.1 for N = 10..50, the soft-constraint cases of
    issue 9): its dense cost grows as ``(N nu)^3`` but with the compiled kernel most
    steps never reach the dense QP (the per-problem choice happens per step, see
    ``RTISolver.last_path``), while OSQP needs a KKT refactorisation per RTI (the
    sensitivities change) and many ADMM iterations for tight tolerances. Without DAQP,
    condensed OSQP is used while the condensed QP is small (``N nu <= 60``), sparse
    OSQP above.
    """
    if daqp_available():
        return "daqp_condensed"
    return "osqp_condensed" if ocp.N * ocp.nu <= 60 else "osqp_sparse"


class RTISolver(Rebuildable):
    """Gauss-Newton RTI / SQP solver of an :class:`~nmpc_gym.nmpc.OCP`.

    Args:
        ocp: the problem.
        qp_solver: one of :data:`QP_SOLVERS`; ``"auto"`` uses :func:`choose_qp_solver`.
        codegen: compile the preparation function to C (cached, see
            :mod:`nmpc_gym.nmpc.codegen`); falls back to the CasADi VM with a warning.
        condensing: ``"auto"``, ``"casadi"`` (condensing inside the compiled
            preparation function), ``"c"`` (the compiled C kernel
            ``condense_kernel.c``, see :class:`~nmpc_gym.nmpc.condensing.CCondenser`;
            numpy with a warning if it cannot be compiled) or ``"numpy"``
            (structure-exploiting numpy). ``"auto"`` uses ``"c"`` when ``codegen`` is
            on, else ``"casadi"`` for small and ``"numpy"`` for large problems.
        shift: shift the iterate after every feedback (warm start, thesis sec. 2.5).
        qp_options: options of the QP backend (OSQP settings, or DAQP ``iter_limit``,
            ``primal_tol``, ``dual_tol``, ``screen``).
        riccati_iters: sweeps of the Riccati active-set path for active input bounds
            and soft constraints (``daqp_condensed`` with the C kernel, see
            :meth:`_riccati_active_set`); 0 solves the dense QP whenever an
            inequality is active.
        levenberg_marquardt: ``lambda >= 0`` added to the diagonal of every
            Gauss-Newton block (2.56)-(2.57) (stages and terminal): steps shorter and
            turned towards the gradient far from the solution; the SQP fixed point is
            unchanged. With ``condensing="casadi"`` the numpy condenser is used instead.
        sqp_iters: Gauss-Newton SQP iterations per :meth:`step` (1 = the thesis'
            RTI); the shift follows the last one. With ``time_budget_us`` another
            iteration starts only if the one before fits in the remaining budget.
        line_search: backtrack each step on the exact-penalty merit function
            (:meth:`solve`'s ``line_search``) instead of the full step (2.5).
        time_budget_us: deadline of one :meth:`step` in microseconds (``None``: none).
            A step that ends later, or fails, applies the previous solution's stage-1
            input (thesis sec. 7.5.4) with ``status == "deadline"`` (or the failure's
            status) and ``fallback=True``; the new iterate is kept as warm start.
        c_glue: run the shortcut's forward sweep and checks in one compiled call
            (``False``: the numpy checks of before, kept for ``bench rti --compare``).
        ipm_iters: iterations of the Riccati interior-point path (``daqp_condensed``
            with the C kernel, ``ipm`` in ``condense_kernel.c``): when the active set
            does not settle, the QP is solved by a primal-dual interior-point method
            whose Newton steps are Riccati sweeps (``O(N)``, every soft side and bound
            included); 0 goes to the dense QP instead.
        dense_qp: with the C kernel and ``daqp_condensed``, solve the dense condensed QP
            when the Riccati paths do not apply (exact, but at N = 50 a dense QP with
            hundreds of slack columns can take seconds); ``False`` falls back instead
            (status ``"qp_failed"``, the shifted previous plan's input: a bounded step
            time for real-time loops).
        compiled_step: with the compiled preparation and the C kernel
            (``daqp_condensed``), run a plain RTI step (``sqp_iters=1``, no budget, no
            line search, no Levenberg-Marquardt) as *one* call into C: the kernel calls
            the generated preparation function, the Riccati sweep, the shortcut, the
            step, the result and the shift; only steps that need the active set or the
            QP continue in Python. Bit-identical to ``False`` (the Python glue of
            before, kept for ``bench rti --compare``).

    Example:
        >>> from nmpc_gym.presets.pendubot import pendubot_ocp
        >>> solver = RTISolver(pendubot_ocp(), codegen=False)
        >>> res = solver.step([0.05, 0.0, 0.0, 0.0])
        >>> str(res.status), bool(abs(res.u0[0]) <= 0.4)
        ('success', True)
    """

    #: the shortcut steps' shared read-only zero slacks are rebuilt, never restored
    _rebuild_transient = ("_zero_slacks",)

    def __init__(
        self,
        ocp: OCP,
        qp_solver: str = "auto",
        codegen: bool = True,
        condensing: str = "auto",
        shift: bool = True,
        qp_options: dict[str, Any] | None = None,
        riccati_iters: int = 10,
        levenberg_marquardt: float = 0.0,
        sqp_iters: int = 1,
        line_search: bool = False,
        time_budget_us: float | None = None,
        c_glue: bool = True,
        compiled_step: bool = True,
        ipm_iters: int = 50,
        dense_qp: bool = True,
    ) -> None:
        # issue 14: argument types first (TypeError), before anything is built
        for key, val in (("qp_solver", qp_solver), ("condensing", condensing)):
            if not isinstance(val, str):
                raise TypeError(f"RTISolver.{key}: expected a string, got {val!r}")
        codegen = as_bool("codegen", codegen, where="RTISolver")
        shift = as_bool("shift", shift, where="RTISolver")
        qp_options = as_mapping("qp_options", qp_options, where="RTISolver") or None
        if not isinstance(ocp, OCP):
            raise ValueError(f"RTISolver.ocp: expected an OCP, got {type(ocp).__name__}")
        if qp_solver not in QP_SOLVERS:
            raise ValueError(
                f"RTISolver.qp_solver: expected one of {QP_SOLVERS}, got {qp_solver!r}"
            )
        if condensing not in ("auto", "casadi", "numpy", "c"):
            raise ValueError(
                "RTISolver.condensing: expected 'auto', 'casadi', 'c' or 'numpy', "
                f"got {condensing!r}"
            )
        if qp_solver == "daqp_condensed" and not daqp_available():
            raise ValueError("RTISolver.qp_solver: 'daqp_condensed' needs daqp (pip install daqp)")
        self.c_glue = bool(c_glue)
        ipm_iters = as_int("ipm_iters", ipm_iters, 0, 1000, where="RTISolver")
        self.dense_qp = as_bool("dense_qp", dense_qp, where="RTISolver")
        compiled_step = as_bool("compiled_step", compiled_step, where="RTISolver")
        self.levenberg_marquardt = float(levenberg_marquardt)
        if not (math.isfinite(self.levenberg_marquardt) and self.levenberg_marquardt >= 0):
            raise ValueError(
                "RTISolver.levenberg_marquardt: expected a number >= 0, "
                f"got {levenberg_marquardt!r}"
            )
        if isinstance(sqp_iters, bool) or not isinstance(sqp_iters, (int, np.integer)):
            raise ValueError(f"RTISolver.sqp_iters: expected an integer >= 1, got {sqp_iters!r}")
        if not 1 <= int(sqp_iters) <= 1000:
            raise ValueError(f"RTISolver.sqp_iters: expected 1..1000, got {sqp_iters!r}")
        self.sqp_iters = int(sqp_iters)
        self.line_search = bool(line_search)
        if time_budget_us is not None:
            time_budget_us = float(time_budget_us)
            if not (math.isfinite(time_budget_us) and time_budget_us > 0):
                raise ValueError(
                    f"RTISolver.time_budget_us: expected a positive number, got {time_budget_us!r}"
                )
        self.time_budget_us = time_budget_us
        if self.levenberg_marquardt > 0 and condensing == "casadi":
            condensing = "numpy"  # the casadi condensing runs before LM could be added
        self.ocp = ocp
        self.qp_solver = choose_qp_solver(ocp) if qp_solver == "auto" else qp_solver
        self.condensed = self.qp_solver != "osqp_sparse"
        self.shift = bool(shift)
        N, nx, nu = ocp.N, ocp.nx, ocp.nu
        self.N, self.nx, self.nu = N, nx, nu
        nbx = ocp.nbx
        self.ng = ng = nbx + ocp.nh
        self.ng_e = ng_e = nbx + ocp.nh_e

        # -- preparation function: mapped stages (+ condensing), compiled -------------------
        ops = sx_condensing_ops(N, nx, nu, ng, ng_e)
        self.kernel_compile_time = 0.0
        kernel = None
        if self.condensed and (condensing == "c" or (condensing == "auto" and codegen)):
            kernel, self.kernel_compile_time = CCondenser.compile(nx, nu, ng, ng_e)
            if kernel is not None:
                condensing = "c"
            elif condensing == "c":
                condensing = "numpy"
        if condensing == "auto":
            casadi_ok = ops <= SX_CONDENSING_LIMIT[bool(codegen)] and not self.levenberg_marquardt
            condensing = "casadi" if casadi_ok else "numpy"
        self.condensing = condensing if self.condensed else "none"
        condenser = condense_sx(N, nx, nu, ng, ng_e) if self.condensing == "casadi" else None
        prep = build_prep(ocp, condenser)
        self.compile_time = 0.0
        self.compiled = False
        prep_name, prep_lib = prep.name(), None
        if codegen:
            prep, self.compile_time, self.compiled, prep_lib = compile_function_lib(prep)
        self._prep = BufferedFunction(prep)
        names = list(PREP_OUTPUTS) + (list(CONDENSED_OUTPUTS) if condenser is not None else [])
        out = dict(zip(names, self._prep.res, strict=True))
        nw = nx + nu
        self._M = _stack(out["M"], N, nx, nw + 1)
        self._H = _stack(out["H"], N, nw, nw)
        self._g = out["g"].reshape(nw, N, order="F").T if N > 1 else out["g"].reshape(1, nw)
        self._C = _stack(out["C"], N, ng, nw)
        self._v = out["v"].reshape(ng, N, order="F").T
        self._He, self._ge = out["H_e"].reshape(nx, nx, order="F"), out["g_e"]
        self._Ce, self._ve = out["C_e"].reshape(ng_e, nx, order="F"), out["v_e"].reshape(ng_e)
        #: views of the linearisation in the order the condensers and QP backends take it
        self._blocks = (
            self._M, self._H, self._g, self._C, self._v, self._He, self._ge, self._Ce, self._ve
        )  # fmt: skip
        self._cost, self._cost_e = out["cost"], out["cost_e"]
        self._cond_out = {k: out[k] for k in CONDENSED_OUTPUTS} if condenser is not None else None
        if self._cond_out is not None:
            self._cond_out["gu"] = self._cond_out["gu"].reshape(-1)
            self._cond_out["gc"] = self._cond_out["gc"].reshape(-1)
        self._np_condenser = (
            NumpyCondenser(N, nx, nu, ng, ng_e) if self.condensing == "numpy" else None
        )
        self._stage_bufs = tuple(
            out[k] for k in ("M", "H", "g", "C", "v", "H_e", "g_e", "C_e", "v_e")
        )

        # -- run-time data live directly in the argument buffers of ``prep`` ---------------
        a = dict(
            zip(("X", "U", "P", "Yref", "Yref_e", "W", "W_e", "DT"), self._prep.args, strict=True)
        )
        self._X, self._U, self._P = (
            _mat(a["X"], nx, N + 1),
            _mat(a["U"], nu, N),
            _mat(a["P"], ocp.n_p, N + 1),
        )
        self._Yref, self._Yref_e = _mat(a["Yref"], ocp.ny, N), a["Yref_e"].reshape(-1)
        self._Wst, self._We = _mat(a["W"], ocp.ny, N * ocp.ny), _mat(a["W_e"], ocp.ny_e, ocp.ny_e)
        self._X_flat = self._prep._flat_args[0]
        self._U_flat = self._prep._flat_args[1]
        self._DT = a["DT"].reshape(-1)
        self._DT[:] = ocp.dt
        self._Yref[:] = ocp.yref.T
        self._Yref_e[:] = ocp.yref_e
        self._P[:] = ocp.p.T
        for k in range(N):
            self._Wst[:, k * ocp.ny : (k + 1) * ocp.ny] = ocp.W
        self._We[:] = ocp.W_e

        # -- bounds and rows ---------------------------------------------------------------
        self._lbu_flat = np.tile(ocp.lbu, N)
        self._ubu_flat = np.tile(ocp.ubu, N)
        self.lbu = self._lbu_flat.reshape(N, nu)  # views: set() writes through
        self.ubu = self._ubu_flat.reshape(N, nu)
        self._lg = np.concatenate(
            [np.tile(np.concatenate([ocp.lbx, ocp.lh]), N), ocp.lbx, ocp.lh_e]
        )
        self._ug = np.concatenate(
            [np.tile(np.concatenate([ocp.ubx, ocp.uh]), N), ocp.ubx, ocp.uh_e]
        )
        rows, soft, wts = [], [], []  # (stage, row) of QP rows; soft: index into rows
        for k, j, w in ocp.constraint_rows():
            if w is not None:
                soft.append(len(rows))
                wts.append(w)
            rows.append((k, j))
        self._rows = rows
        self._row_idx = np.array([k * ng + j for k, j in rows], dtype=int)
        # all rows but the stage-0 state bounds: a contiguous block of the stacked rows
        assert np.array_equal(self._row_idx, np.arange(nbx, N * ng + ng_e))
        self._rs = slice(nbx, N * ng + ng_e)
        self._soft = np.array(soft, dtype=int)
        self._lgA = self._lg[self._rs]  # views: set() writes through
        self._ugA = self._ug[self._rs]
        wts_arr = np.array(wts, dtype=float).reshape(-1, 4)
        self._Zl, self._Zu, self._zl, self._zu = (wts_arr[:, i].copy() for i in range(4))
        self._soft_stage, self._soft_col, self._ns_max = ocp.soft_slots()
        nsr = len(soft)
        self._nsr = nsr
        nU = N * nu
        self._nU = nU

        # -- QP backend ----------------------------------------------------------------------
        qp_options = dict(qp_options or {})
        if time_budget_us is not None and self.qp_solver.startswith("osqp"):
            # OSQP's ADMM tail (thousands of iterations on some Crazyflie N = 50 QPs) is
            # cut at the step's budget; the step then reports max_iter and falls back
            qp_options.setdefault("time_limit", time_budget_us * 1e-6)
        if self.qp_solver == "osqp_sparse":
            self._backend: Any = OSQPSparse(
                N,
                nx,
                nu,
                rows,
                ng,
                ng_e,
                soft,
                self._Zl + SLACK_REG,
                self._Zu + SLACK_REG,
                **qp_options,
            )
        elif self.qp_solver == "daqp_condensed":
            # slack columns on demand (DAQPDense._solve_soft): the QP handed to the
            # backend has the N nu inputs only
            soft_rows = SoftRows(self._soft, self._Zl, self._Zu, self._zl, self._zu, reg=SLACK_REG)
            self._backend = DAQPDense(soft=soft_rows, **qp_options)
            where = {kj: i for i, kj in enumerate(rows)}
            row_src = np.array([where.get((k + 1, j), -1) for k, j in rows], dtype=int)
            soft_pos = {r: i for i, r in enumerate(soft)}
            soft_src = np.array(
                [soft_pos.get(int(row_src[r]), -1) if row_src[r] >= 0 else -1 for r in soft],
                dtype=int,
            )
            u_src = np.where(np.arange(nU) + nu < nU, np.arange(nU) + nu, -1)
            self._backend.set_shift_map(u_src, row_src, soft_src)
        else:
            self._backend = OSQPDense(**qp_options)
        self._daqp = self.qp_solver == "daqp_condensed"
        #: slack columns inside the condensed QP arrays (OSQP condensed: all of them)
        self._slack_cols = self.qp_solver == "osqp_condensed"
        if self.condensed:
            nv = nU + 2 * nsr if self._slack_cols else nU
            self._Hqp = np.zeros((nv, nv))
            nr = len(rows)
            self._Aqp = np.zeros((nr, nv))
            self._fqp = np.zeros(nv)
            if self._slack_cols:
                idx = np.arange(nU, nv)
                self._Hqp[idx, idx] = np.concatenate([self._Zl, self._Zu]) + SLACK_REG
                self._Aqp[self._soft, nU + np.arange(nsr)] = 1.0
                self._Aqp[self._soft, nU + nsr + np.arange(nsr)] = -1.0
                self._fqp[nU:] = np.concatenate([self._zl, self._zu])
            self._lo = np.concatenate([np.zeros(nv), np.zeros(nr)])
            self._hi = np.concatenate([np.zeros(nU), np.full(nv - nU, np.inf), np.zeros(nr)])
            self._tmp_u = np.zeros(nU)
            self._tmp_r = np.zeros(nr)
            self._zt = np.zeros(nx + 1 + nU)
            self._zt[nx] = 1.0

        # -- compiled condensing kernel (+ unconstrained Riccati shortcut) ---------------
        self._cc: CCondenser | None = None
        if self.condensing == "c":
            try:
                self._cc = CCondenser(
                    N, nx, nu, ng, ng_e, self._stage_bufs, self._Hqp, self._Aqp, nbx, kernel
                )
            except (OSError, ValueError) as exc:
                warnings.warn(
                    f"nmpc_gym: C condensing kernel unusable ({exc}); using numpy",
                    RuntimeWarning,
                    stacklevel=2,
                )
                self.condensing = "numpy"
                self._np_condenser = NumpyCondenser(N, nx, nu, ng, ng_e)
        if self._cc is not None:
            self._dx0 = np.zeros(nx)
            self._dxb = np.zeros((N + 1) * nx)
            self._dub = np.zeros(nU)
            self._rowb = np.zeros(N * ng + ng_e)
            self._dvf = np.zeros(nU + 2 * nsr)  # fast-path step: slacks stay 0
            self._fwd = self._cc.forward_pointers(self._dx0, self._dxb, self._dub, self._rowb)
            self._sfwd = self._cc.shortcut_pointers(
                self._fwd, self._lbu_flat, self._ubu_flat, self._U_flat, self._lg, self._ug,
                FAST_TOL,
            )  # fmt: skip
            self._GxA, self._gcA = self._cc.Gx, self._cc.gc
            self._lbdu = np.zeros(nU)
            self._ubdu = np.zeros(nU)
        #: exact shortcut of the DAQP backend: if the unconstrained Riccati solution of the
        #: QP satisfies every bound and row, it is the QP solution (slacks zero)
        self._fast = self._cc is not None and self.qp_solver == "daqp_condensed"
        self._ric_ok = False
        self._cond_ready = False
        self._fast_miss = True
        #: soft sides (2 nsr: lower sides of the soft rows, then upper sides) in the
        #: stacked rows of the stage functions, for the Riccati active-set path
        self._riccati_iters = int(riccati_iters) if self._fast else 0
        ab = nbx + self._soft
        self._side_row = np.concatenate([ab, ab])
        self._side_up = np.arange(2 * nsr) >= nsr
        self._side_Z = np.concatenate([self._Zl, self._Zu])
        self._side_z = np.concatenate([self._zl, self._zu])
        self._hard_rows = np.setdiff1d(np.arange(nbx, N * ng + ng_e), ab)
        #: active sets of the Riccati path, kept from one sampling instant to the next
        #: (shifted with the trajectory) as the next one's guess: per soft side 0 / 1 / 2
        #: (inactive / penalised / at the kink), per input step -1 / 0 / 1 (at the lower
        #: bound / free / at the upper bound); _as_warm[0]: the guess is valid
        self._as_state = np.zeros(max(2 * nsr, 1), dtype=np.int32)
        self._as_fix = np.zeros(nU, dtype=np.int32)
        self._as_warm = np.zeros(1, dtype=np.int32)
        # the side of the same row one stage later (the last stage and the terminal rows
        # keep their own: the shift repeats the last node)
        sides = list(zip(self._side_row.tolist(), self._side_up.tolist(), strict=True))
        where = {side: j for j, side in enumerate(sides)}
        self._side_next = np.array(
            [where.get((r + ng, u), j) if r + ng < N * ng else j for j, (r, u) in enumerate(sides)],
            dtype=np.int64,
        )
        if self._cc is not None:
            self._side_s = np.zeros(max(2 * nsr, 1))
            self._afwd = self._cc.active_set_pointers(
                self._fwd, self._side_row, self._side_up, self._side_Z, self._side_z,
                self._lbdu, self._ubdu, self._lg, self._ug, self._hard_rows,
                self._side_s[: 2 * nsr], self._as_fix, self._as_state, self._as_warm,
                self._riccati_iters, FAST_TOL,
            )  # fmt: skip
        #: the Riccati interior-point path: every soft side (as above) and both sides of
        #: every hard row (infinite bounds are skipped at run time)
        self._ipm_iters = int(ipm_iters) if self._fast else 0
        if self._cc is not None and self._ipm_iters:
            hard = self._hard_rows
            nh = hard.size
            self._ipm_slack = np.zeros(2 * nsr + 2 * nh)
            self._cc.ipm_setup(
                np.concatenate([self._side_row, hard, hard]),
                np.concatenate([self._side_up, np.zeros(nh, bool), np.ones(nh, bool)]),
                np.concatenate([np.ones(2 * nsr, bool), np.zeros(2 * nh, bool)]),
                np.concatenate([self._side_Z, np.zeros(2 * nh)]),
                np.concatenate([self._side_z, np.zeros(2 * nh)]),
                self._lbdu, self._ubdu, self._lg, self._ug, self._ipm_slack,
                self._ipm_iters, IPM_TOL, self._as_fix, self._as_state, 2 * nsr,
            )  # fmt: skip
            self._ipm_keep = (np.zeros_like(self._dxb), np.zeros_like(self._dub),
                              np.zeros_like(self._rowb))  # fmt: skip
        #: how the last QP was solved: "shortcut" (unconstrained Riccati),
        #: "riccati_active_set", "riccati_ipm", "qp" (dense condensed QP) or "none"
        self.last_path = "none"

        # -- one compiled call per RTI step (issue 9): the C kernel calls the generated
        # preparation function itself, then Riccati, shortcut, step and shift
        self._sref: Any = None
        self._skip_shortcut = False
        if self._fast and prep_lib is not None and self.c_glue and compiled_step:
            try:
                entry = CasadiEntry(prep_lib, prep_name, self._prep.args, self._prep.res)
                self._x0buf = np.zeros(nx)
                self._step_out = np.zeros((N + 1) * nx + nU + nu + 1)
                self._step_times = np.zeros(2)
                self._sref = self._cc.step_pointers(
                    entry, self._fwd, self._x0buf, self._X_flat, self._U_flat,
                    self._lbu_flat, self._ubu_flat, self._lg, self._ug,
                    self._cost.reshape(-1), self._cost_e.reshape(-1), self._step_out,
                    self._step_times, FAST_TOL, self.shift,
                )  # fmt: skip
                self._sref_shift = self.shift
            except (OSError, AttributeError, ValueError) as exc:
                warnings.warn(
                    f"nmpc_gym: one-call RTI step unusable ({exc}); using the Python glue",
                    RuntimeWarning,
                    stacklevel=2,
                )
                self._sref = None
        self._zero_slacks = np.zeros((N + 1, self._ns_max))
        self._zero_slacks.flags.writeable = False
        nX = (N + 1) * nx
        self._out_slices = (slice(nX + nU, nX + nU + nu), nX, nU)

        self._prepared = False
        self._initialized = False
        self._time_prep = 0.0
        self._backend_shift = getattr(self._backend, "shift", None)
        self.reset()

    # ------------------------------------------------------------------------ state
    @property
    def X(self) -> np.ndarray:
        """Current state iterate ``(N+1, nx)`` (a copy)."""
        return self._X.T.copy()

    @property
    def U(self) -> np.ndarray:
        """Current input iterate ``(N, nu)`` (a copy)."""
        return self._U.T.copy()

    def reset(self, x0: Any = None, u: Any = None) -> None:
        """Reset the iterate to a constant trajectory ``x0`` (default 0) and input ``u``.

        ``u`` defaults to the input reference (for the default outputs ``y = (x, u)``)
        clipped to the bounds, else to ``clip(0, lbu, ubu)``.
        """
        ocp = self.ocp
        x = np.zeros(self.nx) if x0 is None else self._check_vec("x0", x0, self.nx)
        if u is None:
            if ocp.cost_y_expr is None:
                u = np.clip(ocp.yref[0, self.nx :], ocp.lbu, ocp.ubu)
            else:
                u = np.clip(np.zeros(self.nu), ocp.lbu, ocp.ubu)
        u = self._check_vec("u", u, self.nu)
        self._X[:] = x[:, None]
        self._U[:] = u[:, None]
        self._prepared = False
        self._initialized = x0 is not None
        # every warm start goes: the QP backend's (active sets, OSQP iterates) and the
        # shortcut's guess, so a replay after reset() is bit-identical
        self._backend.reset()
        self._fast_miss = True
        self._as_warm[0] = 0
        self._cond_ready = False
        self._skip_shortcut = False
        self.last_path = "none"

    def init_trajectory(self, X: Any, U: Any) -> None:
        """Initial guess from a given trajectory (e.g. a policy rollout).

        Args:
            X: states ``(N+1, nx)``.
            U: inputs ``(N, nu)``.
        """
        X = _check_array("X", X, (self.N + 1, self.nx))
        U = _check_array("U", U, (self.N, self.nu))
        self._X[:] = X.T
        self._U[:] = U.T
        self._prepared = False
        self._initialized = True

    # ------------------------------------------------------------------------ setters
    def set(self, stage: int, field: str, value: Any) -> None:
        """Set a stage-wise quantity (acados ``solver.set``).

        Fields: ``"yref"`` (stage ``0..N-1``, or ``N`` for ``yref_e``), ``"p"``
        (``0..N``), ``"W"`` (``0..N-1``), ``"lbu"``/``"ubu"`` (``0..N-1``),
        ``"lbx"``/``"ubx"`` (``1..N``), ``"lh"``/``"uh"`` (``0..N-1``),
        ``"lh_e"``/``"uh_e"`` (``N``), ``"x"`` (``0..N``) and ``"u"`` (``0..N-1``) of
        the iterate.

        Raises:
            ValueError: unknown field, stage out of range, wrong shape, NaN, or
                bounds with ``lb > ub``.
        """
        ocp, N = self.ocp, self.N
        if not isinstance(stage, (int, np.integer)):
            raise ValueError(f"RTISolver.set: stage must be an integer, got {stage!r}")
        stage = int(stage)

        def need(lo: int, hi: int) -> None:
            if not lo <= stage <= hi:
                raise ValueError(
                    f"RTISolver.set({field!r}): stage must be in [{lo}, {hi}], got {stage}"
                )

        if field == "yref":
            need(0, N)
            if stage == N:
                self._Yref_e[:] = self._check_vec("yref_e", value, ocp.ny_e)
            else:
                self._Yref[:, stage] = self._check_vec("yref", value, ocp.ny)
        elif field == "p":
            need(0, N)
            self._P[:, stage] = self._check_vec("p", value, ocp.n_p)
        elif field == "W":
            need(0, N - 1)
            Wk = _check_array("W", value, (ocp.ny, ocp.ny))
            if np.linalg.eigvalsh(0.5 * (Wk + Wk.T)).min() < -1e-10 * max(1.0, np.abs(Wk).max()):
                raise ValueError("RTISolver.set('W'): must be positive semidefinite")
            self._Wst[:, stage * ocp.ny : (stage + 1) * ocp.ny] = 0.5 * (Wk + Wk.T)
        elif field in ("lbu", "ubu"):
            need(0, N - 1)
            vec = self._check_vec(field, value, self.nu, allow_inf=True)
            lb = vec if field == "lbu" else self.lbu[stage]
            ub = vec if field == "ubu" else self.ubu[stage]
            if np.any(lb > ub):
                raise ValueError(
                    f"RTISolver.set({field!r}): infeasible bounds, lbu > ubu at stage {stage}"
                )
            getattr(self, field)[stage] = vec
        elif field in ("lbx", "ubx", "lh", "uh", "lh_e", "uh_e"):
            terminal = field.endswith("_e")
            if field in ("lbx", "ubx"):
                need(1, N)
                n, off = ocp.nbx, 0
            else:
                if terminal:
                    need(N, N)
                else:
                    need(0, N - 1)
                n, off = (ocp.nh_e if terminal else ocp.nh), ocp.nbx
            vec = self._check_vec(field, value, n, allow_inf=True)
            sl = slice(stage * self.ng + off, stage * self.ng + off + n)
            target = self._lg if field.startswith("l") else self._ug
            other = self._ug if field.startswith("l") else self._lg
            lo, hi = (vec, other[sl]) if field.startswith("l") else (other[sl], vec)
            if np.any(lo > hi):
                raise ValueError(
                    f"RTISolver.set({field!r}): infeasible bounds (lower > upper) at stage {stage}"
                )
            target[sl] = vec
        elif field == "x":
            need(0, N)
            self._X[:, stage] = self._check_vec("x", value, self.nx)
            self._prepared = False
        elif field == "u":
            need(0, N - 1)
            self._U[:, stage] = self._check_vec("u", value, self.nu)
            self._prepared = False
        else:
            raise ValueError(
                f"RTISolver.set: unknown field {field!r}; expected one of yref, p, W, lbu, ubu, "
                "lbx, ubx, lh, uh, lh_e, uh_e, x, u"
            )
        if field in ("yref", "p", "W"):
            self._prepared = False

    def set_reference(self, yref: Any, yref_e: Any = None) -> None:
        """Set all stage references ``yref (N, ny)`` (and ``yref_e (ny_e,)``) at once."""
        yref = _check_array("yref", yref, (self.N, self.ocp.ny))
        self._Yref[:] = yref.T
        if yref_e is not None:
            self._Yref_e[:] = self._check_vec("yref_e", yref_e, self.ocp.ny_e)
        self._prepared = False

    def set_params(self, p: Any) -> None:
        """Set the parameters of all stages, ``p (N+1, n_p)`` or ``(n_p,)`` for all."""
        arr = np.asarray(p, dtype=float)
        if arr.ndim <= 1 and arr.size == self.ocp.n_p:
            arr = np.tile(arr.reshape(1, -1), (self.N + 1, 1))
        self._P[:] = _check_array("p", arr, (self.N + 1, self.ocp.n_p)).T
        self._prepared = False

    # ------------------------------------------------------------------------ phases
    def prepare(self) -> float:
        """Preparation phase (Algorithm 1, steps 1-5): returns its duration in microseconds."""
        t0 = time.perf_counter()
        self._prep.eval()
        lm = self.levenberg_marquardt
        if lm:  # Levenberg-Marquardt: H_k + lambda I, H_N + lambda I (before condensing)
            iw, ix = np.arange(self.nx + self.nu), np.arange(self.nx)
            self._H[:, iw, iw] += lm
            self._He[ix, ix] += lm
        if self._cc is not None:
            self._ric_ok = self._fast and self._cc.riccati()
            # condense now unless the Riccati shortcut is expected to hit (it missed
            # last time, or the reduced Hessians are not positive definite)
            if self._ric_ok and not self._fast_miss:
                self._cond_ready = False
                self._finite = True  # checked when needed (condense / forward sweep)
            else:
                self._finite = self._cc.condense()
                self._cond_ready = True
        elif self.condensed:
            if self._np_condenser is not None:
                c = self._np_condenser(*self._blocks)
            else:
                c = self._cond_out
            self._c = c
            nU = self._nU
            self._Hqp[:nU, :nU] = c["Huu"]
            rs = self._rs
            self._Aqp[:, :nU] = c["Gu"][rs]
            self._GxA, self._gcA = c["Gx"][rs], c["gc"][rs]
            self._finite = (
                _finite(c["Huu"])
                and _finite(c["T"])
                and _finite(self._Aqp)
                and _finite(c["gc"])
                and _finite(c["gu"])
            )
        else:
            self._finite = (
                _finite(self._M) and _finite(self._H) and _finite(self._g) and _finite(self._C)
            )
        self._prepared = True
        self._time_prep = (time.perf_counter() - t0) * 1e6
        return self._time_prep

    def feedback(self, x0: Any, shift: bool | None = None) -> RTIResult:
        """Feedback phase (Algorithm 1): embed ``x0``, solve the QP, full step, shift.

        Args:
            x0: current state estimate ``(nx,)``. NaN/inf gives a fallback result.
            shift: override the solver's ``shift`` setting for this call.

        Raises:
            ValueError: if ``x0`` has the wrong shape (NaN does *not* raise).
        """
        t0 = time.perf_counter()
        x0 = _as_state(x0, self.nx)
        if not _finite(x0):
            return self._fallback(RTIStatus.NAN_INPUT, t0, 0.0, 0, shift)
        if not self._initialized:
            self.reset(x0)
        if not self._prepared:
            self.prepare()
        status, dx, dv, iters, tqp = self._qp_step(x0)
        if status != RTIStatus.SUCCESS:
            return self._fallback(status, t0, tqp, iters, shift)
        alpha = 1.0
        if self.line_search:
            alpha = self._line_search(dx, dv, x0)
            dx, dv = alpha * dx, alpha * dv
        res = self._apply(dx, dv, x0)
        res.qp_iter, res.sqp_iter, res.time_qp = iters, 1, tqp
        if alpha != 1.0:
            res.info["step_length"] = alpha
        self._finish(res, t0, shift)
        return res

    def step(self, x0: Any) -> RTIResult:
        """One RTI: :meth:`prepare` then :meth:`feedback` (times of both in the result).

        With ``compiled_step`` (the default where it can be built) the whole step is one
        call into the C kernel whenever the previous step did not need the QP; the
        result is the same to the last bit. ``res.sl`` / ``res.su`` of such a step are a
        shared read-only array of zeros (the shortcut's slacks).
        """
        t0 = time.perf_counter()
        if type(x0) is not np.ndarray or x0.dtype != np.float64:  # issue 14: types
            x0 = as_vector("x0", x0, self.nx, allow_nan=True, where="RTISolver.step")
        x0a = _as_state(x0, self.nx)
        budget = self.time_budget_us
        if (
            self._sref is not None
            and self._initialized
            and not self._fast_miss
            and self.sqp_iters == 1
            and budget is None
            and not self.levenberg_marquardt
            and not self.line_search
            and self.c_glue
            and self.shift == self._sref_shift
        ):
            res = self._step_compiled(x0a, t0)
            if res is not None:
                return res
        if not self._initialized and np.all(np.isfinite(x0a)):
            self.reset(x0a)
        if self.sqp_iters == 1 and budget is None:  # the thesis' RTI (Algorithm 1)
            tp = self.prepare()
            res = self.feedback(x0a)
            res.time_prep = tp
            res.time_total = (time.perf_counter() - t0) * 1e6
            return res
        return self._step_budgeted(x0a, t0, budget)

    def _step_compiled(self, x0: np.ndarray, t0: float) -> RTIResult | None:
        """The thesis' RTI step as one call into the C kernel (``rti_step``).

        Preparation (the compiled CasADi function, called from C), the Riccati sweep, the
        shortcut's forward sweep and checks, the full step, the result and the shift: the
        arithmetic of :meth:`prepare` + :meth:`feedback` on the shortcut path. When the
        shortcut does not apply, the step continues in Python from where the kernel
        stopped (Riccati active set / dense QP); ``None``: take the Python path from
        the start (a non-finite ``x0``, a failed preparation).
        """
        cc = self._cc
        assert cc is not None
        self._x0buf[:] = x0
        rc = cc.rti_step(self._sref)
        times = self._step_times
        if rc == 0:
            self._prepared = False
            self._fast_miss = False
            self._as_warm[0] = 0
            self._ric_ok = self._finite = True
            self._time_prep = float(times[0])
            self.last_path = "shortcut"
            if self.shift and self._backend_shift is not None:
                self._backend_shift()
            o = self._step_out.copy()
            iu0, nX, nU = self._out_slices
            zs = self._zero_slacks
            tp, tq = float(times[0]), float(times[1])
            res = RTIResult(
                u0=o[iu0], x=o[:nX].reshape(self.N + 1, self.nx),
                u=o[nX : nX + nU].reshape(self.N, self.nu), sl=zs, su=zs,
                status=RTIStatus.SUCCESS, sqp_iter=1, time_prep=tp, time_qp=tq,
                cost=float(o[-1]),
            )  # fmt: skip
            total = (time.perf_counter() - t0) * 1e6
            res.time_total, res.time_feedback = total, total - tp
            return res
        if rc == 1 or rc == 4:
            return None
        # prepared in C: continue as prepare() would have left it
        self._prepared = True
        self._time_prep = float(times[0])
        if rc == 2:  # a reduced Hessian not positive definite: condense for the QP
            self._ric_ok = False
            self._finite = cc.condense()
            self._cond_ready = True
        else:  # rc == 3: the unconstrained step (in du, dx, rows) violates a bound / row
            self._ric_ok = True
            self._finite = True
            self._cond_ready = False
            self._skip_shortcut = True
            self._skip_time = float(times[1])
        tp = self._time_prep
        res = self.feedback(x0)
        res.time_prep = tp
        res.time_total = (time.perf_counter() - t0) * 1e6
        return res

    def _step_budgeted(self, x0: np.ndarray, t0: float, budget: float | None) -> RTIResult:
        """:meth:`step` with ``sqp_iters`` SQP iterations and the deadline rule."""
        u_prev = self._U[:, 0].copy()  # the previous solution's stage-1 input (shifted)
        tp = tqp = 0.0
        qi = 0
        res: RTIResult | None = None
        n = self.sqp_iters
        for it in range(n):
            t_it = time.perf_counter()
            tp += self.prepare()
            last = it == n - 1
            r = self.feedback(x0, shift=False)
            qi += r.qp_iter
            tqp += r.time_qp
            if r.fallback:  # a failure keeps the last good result (or this fallback)
                res = r if res is None else res
                break
            res = r
            res.sqp_iter = it + 1
            now = (time.perf_counter() - t0) * 1e6
            dt_it = (time.perf_counter() - t_it) * 1e6
            if last or (budget is not None and now + dt_it > budget):
                break
        assert res is not None
        if self.shift:
            self._shift()
        res.qp_iter, res.time_qp, res.time_prep = qi, tqp, tp
        res.time_total = (time.perf_counter() - t0) * 1e6
        res.time_feedback = res.time_total - tp
        if res.fallback or (budget is not None and res.time_total > budget):
            lb, ub = self.lbu[0], self.ubu[0]
            u0 = np.clip(u_prev, lb, ub)
            res.u0 = np.where(np.isfinite(u0), u0, np.clip(0.0, lb, ub))
            if not res.fallback:
                res.status = RTIStatus.DEADLINE
                res.fallback = True
        return res

    #: Largest ``max_iter`` of :meth:`solve` (bounded work; 10000 Pendubot SQP iterations
    #: take a few seconds).
    MAX_SQP_ITER = 10_000

    def solve(
        self, x0: Any, tol: float = 1e-10, max_iter: int = 200, line_search: bool = False
    ) -> RTIResult:
        """Gauss-Newton SQP to convergence (no shift).

        Full steps by default (local convergence from a good guess, e.g. a shifted
        solution or a rollout); ``line_search=True`` backtracks on the exact-penalty
        merit function (cost + slack penalties + ``mu`` times the L1 norm of the
        defects and hard-constraint violations, ``mu`` from the cost gradient) — more
        robust from poor guesses, slower. RTI steps (:meth:`feedback`) are always full.
        Converged when the infinity norm of the full step ``(dx, du, slacks)`` drops
        below ``tol``; otherwise ``status == "max_iter"`` (the iterate is kept).
        """
        t0 = time.perf_counter()
        # issue 14: bounded work and argument types (ValueError / TypeError naming them)
        tol = as_finite_float("tol", tol, 0.0, 1e6, where="RTISolver.solve")
        max_iter = as_int("max_iter", max_iter, 1, self.MAX_SQP_ITER, where="RTISolver.solve")
        line_search = as_bool("line_search", line_search, where="RTISolver.solve")
        x0 = as_vector("x0", x0, self.nx, allow_nan=True, where="RTISolver.solve")
        x0 = _as_state(x0, self.nx)
        if not np.all(np.isfinite(x0)):
            return self._fallback(RTIStatus.NAN_INPUT, t0, 0.0, 0, False)
        if not self._initialized:
            self.reset(x0)
        iters = 0
        tqp_sum = 0.0
        tprep = 0.0
        res = None
        step = np.inf
        for it in range(1, max_iter + 1):  # noqa: B007 - `it` is reported after the loop
            tprep += self.prepare()
            status, dx, dv, qi, tqp = self._qp_step(x0)
            iters += qi
            tqp_sum += tqp
            if status != RTIStatus.SUCCESS:
                return self._fallback(status, t0, tqp_sum, iters, False)
            sl_prev = None if res is None else (res.sl, res.su)
            alpha = self._line_search(dx, dv, x0) if line_search else 1.0
            res = self._apply(alpha * dx, alpha * dv, x0, slacks=dv)
            step = max(np.abs(dx).max(), np.abs(dv[: self._nU]).max() if self._nU else 0.0)
            if sl_prev is not None:
                step = max(
                    step,
                    np.abs(res.sl - sl_prev[0]).max(initial=0.0),
                    np.abs(res.su - sl_prev[1]).max(initial=0.0),
                )
            if step < tol and alpha == 1.0:
                break
        assert res is not None
        res.qp_iter, res.sqp_iter, res.time_qp, res.time_prep = iters, it, tqp_sum, tprep
        res.status = RTIStatus.SUCCESS if step < tol else RTIStatus.MAX_ITER
        res.info["step_norm"] = step
        self._prepared = False
        res.time_total = (time.perf_counter() - t0) * 1e6
        res.time_feedback = res.time_total - tprep
        return res

    def local_feedback(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The unconstrained RTI feedback law at the current iterate (no inequality active).

        Returns ``(K, k, A, B)``: the first input step of the Gauss-Newton QP (2.58)
        without inequalities is ``du_0 = K dx_0 + k`` (``K (nu, nx)``, Riccati recursion
        of the stage blocks (2.56)-(2.57)), and ``dx_1 = A dx_0 + B du_0 + c_0`` the
        linearised first interval. Around an equilibrium iterate this is the RTI's local
        linear controller, e.g. for a delay-margin analysis of the closed loop.
        Prepares the iterate first if needed (the iterate itself is not changed).
        """
        if not self._prepared:
            self.prepare()
        nx = self.nx
        P, p = self._He.copy(), self._ge.copy()
        K = k = np.zeros((self.nu, nx))
        for j in range(self.N - 1, -1, -1):
            M, H, g = self._M[j], self._H[j], self._g[j]
            A, B, c = M[:, :nx], M[:, nx : nx + self.nu], M[:, nx + self.nu]
            y = P @ c + p
            G = H[nx:, :nx] + B.T @ P @ A
            D = H[nx:, nx:] + B.T @ P @ B
            K = -np.linalg.solve(D, G)
            k = -np.linalg.solve(D, g[nx:] + B.T @ y)
            P = H[:nx, :nx] + A.T @ P @ A + G.T @ K
            P = 0.5 * (P + P.T)
            p = g[:nx] + A.T @ y + G.T @ k
        M0 = self._M[0]
        return K, k, M0[:, :nx].copy(), M0[:, nx : nx + self.nu].copy()

    # ------------------------------------------------------------------------ internals
    def _qp_step_c(self, x0: np.ndarray) -> tuple[RTIStatus, Any, Any, int, float]:
        """Condensed QP with the C kernel: Riccati shortcut, else condensed DAQP/OSQP."""
        nU, cc = self._nU, self._cc
        assert cc is not None
        dx0 = self._dx0
        np.subtract(x0, self._X[:, 0], out=dx0)
        lbdu, ubdu = self._lbdu, self._ubdu
        tqp0 = 0.0
        skip, self._skip_shortcut = self._skip_shortcut, False
        if skip:  # rti_step() tried the shortcut already (its forward sweep is in place)
            tqp0 = self._skip_time
        elif self._ric_ok and self.c_glue:
            # forward sweep + every bound / row / finiteness check in one compiled call
            t1 = time.perf_counter()
            if cc.shortcut(self._sfwd):
                self._fast_miss = False
                self._as_warm[0] = 0
                self.last_path = "shortcut"
                return RTIStatus.SUCCESS, self._dxb, self._dub, 0, (time.perf_counter() - t1) * 1e6
            tqp0 = (time.perf_counter() - t1) * 1e6
        np.subtract(self._lbu_flat, self._U_flat, out=lbdu)
        np.subtract(self._ubu_flat, self._U_flat, out=ubdu)
        if self._ric_ok:
            t1 = time.perf_counter()
            if not self.c_glue:  # the numpy checks (before issue 9), for comparisons
                cc.forward(self._fwd, True)
                du = self._dub
                ok = bool(np.all(du >= lbdu - FAST_TOL) and np.all(du <= ubdu + FAST_TOL))
                if ok and self._rowb.size:
                    vals = self._rowb[self._rs]
                    ok = bool(
                        np.all(vals >= self._lgA - FAST_TOL)
                        and np.all(vals <= self._ugA + FAST_TOL)
                    )
                if ok and _finite(du) and _finite(self._dxb):
                    self._fast_miss = False
                    self._as_warm[0] = 0
                    self._dvf[:nU] = du
                    self._dvf[nU:] = 0.0
                    self.last_path = "shortcut"
                    tq = (time.perf_counter() - t1) * 1e6
                    return RTIStatus.SUCCESS, self._dxb, self._dvf, 0, tq
            if self._riccati_iters and (
                cc.active_set(self._afwd) > 0
                if self.c_glue
                else self._riccati_active_set(lbdu, ubdu)
            ):
                if self.c_glue:
                    dvf, nsr = self._dvf, self._nsr
                    dvf[:nU] = self._dub
                    dvf[nU:] = self._side_s[: 2 * nsr]
                self._fast_miss = False
                self._as_warm[0] = 1
                self.last_path = "riccati_active_set"
                return RTIStatus.SUCCESS, self._dxb, self._dvf, 0, (time.perf_counter() - t1) * 1e6
            self._as_warm[0] = 0
            ipm_it = cc.ipm(self._fwd) if self._ipm_iters else 0
            if ipm_it > 0:
                dvf, nsr = self._dvf, self._nsr
                # polish: the interior point's active sets (written into the guess of the
                # active set) give the exact solution in a sweep or two if they are right
                polished = False
                if self._riccati_iters:
                    kx, ku, kr = self._ipm_keep
                    np.copyto(kx, self._dxb)
                    np.copyto(ku, self._dub)
                    np.copyto(kr, self._rowb)
                    self._as_warm[0] = 1
                    polished = cc.active_set(self._afwd) > 0
                    if not polished:  # keep the interior point's solution and its sets
                        np.copyto(self._dxb, kx)
                        np.copyto(self._dub, ku)
                        np.copyto(self._rowb, kr)
                dvf[:nU] = self._dub
                dvf[nU:] = self._side_s[: 2 * nsr] if polished else self._ipm_slack[: 2 * nsr]
                if self._riccati_iters and not polished:
                    self._warm_from_qp(dvf, lbdu, ubdu)
                self._fast_miss = False
                self.last_path = "riccati_ipm"
                tq = (time.perf_counter() - t1) * 1e6
                return RTIStatus.SUCCESS, self._dxb, self._dvf, ipm_it, tq
            self._fast_miss = True
            tqp0 += (time.perf_counter() - t1) * 1e6
            if not self.dense_qp:  # bounded time: fall back instead of the dense QP
                self.last_path = "none"
                return RTIStatus.QP_FAILED, None, None, 0, tqp0
        self.last_path = "qp"
        if not self._cond_ready:
            self._finite = cc.condense()
            self._cond_ready = True
        if not self._finite:
            return RTIStatus.NAN_LINEARIZATION, None, None, 0, 0.0
        self._lo[:nU] = lbdu
        self._hi[:nU] = ubdu
        guess = self._dub if self._ric_ok and self._daqp else None  # the Riccati step
        out, tqp = self._solve_condensed(cc.Hux, cc.gu, cc.Gx, cc.gc, dx0, guess)
        tqp += tqp0
        if out.status != "success" or out.v is None:
            return _map_status(out.status), None, None, out.iters, tqp
        self._dub[:] = out.v[:nU]
        cc.forward(self._fwd, False)
        dx, dv = self._dxb, out.v
        if not (_finite(dx) and _finite(dv)):
            return RTIStatus.QP_FAILED, None, None, out.iters, tqp
        if self._riccati_iters:
            self._warm_from_qp(dv, lbdu, ubdu)
        return RTIStatus.SUCCESS, dx, dv, out.iters, tqp

    def _warm_from_qp(self, dv: np.ndarray, lbdu: np.ndarray, ubdu: np.ndarray) -> None:
        """The active sets of a dense-QP solution (rows in ``_rowb``), as the guess of
        the Riccati path at the next sampling instant: inputs at a bound are fixed, sides
        with a positive slack penalised, sides on their bound (no slack) at the kink."""
        nU, nsr, tol = self._nU, self._nsr, 1e-8
        du = dv[:nU]
        fx = self._as_fix
        fx[:] = 0
        fx[du <= lbdu + tol] = -1
        fx[du >= ubdu - tol] = 1
        if nsr:
            ab, up, rows = self._side_row, self._side_up, self._rowb
            viol = np.where(up, rows[ab] - self._ug[ab], self._lg[ab] - rows[ab])
            slack = dv[nU : nU + 2 * nsr]
            st = self._as_state
            st[: 2 * nsr] = np.where(
                slack > tol, 1, np.where((viol > -tol) & (self._side_z > 0), 2, 0)
            )
        self._as_warm[0] = 1

    def _riccati_active_set(self, lbdu: np.ndarray, ubdu: np.ndarray) -> bool:
        """Solve the QP by Riccati sweeps on an active set (no dense QP), if it applies.

        Two kinds of inequality are handled inside the Riccati recursion of the
        multiple-shooting QP (2.58), keeping its ``O(N)`` structure:

        * **soft rows** (L1 ``z`` and L2 ``Z`` penalties on the slack, (2.58)): each
          side (signed violation ``s = r - ub`` or ``lb - r`` of the linearised row
          ``r``) is *inactive* (``s <= 0``, multiplier 0), *penalised* (``s > 0``: the
          slack is eliminated, ``z s + Z s^2 / 2`` is a linear-quadratic penalty on
          ``r`` that the recursion absorbs into the stage blocks, ``H += Z C^T C``,
          :meth:`CCondenser.riccati`) or *at its kink* (``s = 0`` with multiplier
          ``lambda`` in ``[0, z]``: the exact-penalty solution of an L1 side usually
          sits there; the row is held as an equality by the quadratic penalty
          ``W s^2 / 2``, ``W = KINK_W z``, so ``lambda = W s`` and the residual is
          ``s <= 1 / KINK_W``);
        * **input bounds** (primal-dual active set): an active bound fixes the input
          step (zero gain, the bound as feed-forward; the free inputs minimise given
          it); its multiplier is the cost-to-go gradient ``mu`` w.r.t. that input,
          which must push against the bound (``mu <= 0`` at an upper bound).

        One iteration = one Riccati sweep + one forward sweep; the sets are updated
        (inactive sides with ``s > 0`` go to the kink, or are penalised if ``z = 0``;
        kinks are released when ``lambda < 0`` and penalised when ``lambda > z``;
        penalised sides with ``s < 0`` return to the kink; fixed inputs are released when
        ``mu`` has the wrong sign, free inputs fixed when they violate a bound) until
        nothing changes: the iterate then satisfies the QP's KKT conditions (to the
        kink residual) — the primal-dual active-set / semismooth Newton method for this
        piecewise quadratic problem, with the box ``0 <= lambda <= z`` of the L1
        multipliers. Returns False (the dense QP is solved instead) if both sides of a
        row are active, a hard row is violated, or the sets do not settle within
        ``riccati_iters`` sweeps. Same arithmetic as ``active_set`` in the C kernel.
        """
        cc = self._cc
        assert cc is not None
        rows = self._rowb
        nsr, nU = self._nsr, self._nU
        lg, ug = self._lg, self._ug
        du, mu, ufix = self._dub, cc.mu, cc.ufix
        tol = FAST_TOL
        soft = nsr > 0
        ab, up = self._side_row, self._side_up
        Zs, zs = self._side_Z, self._side_z
        warm = bool(self._as_warm[0])
        if soft:
            wr, qr, br = cc.wr, cc.qr, cc.br
            b = np.where(up, ug[ab], lg[ab])
            viol = np.where(up, rows[ab] - b, b - rows[ab])
            # 0 inactive, 1 penalised, 2 at the kink
            if warm:  # the previous sampling instant's sets, shifted
                state = self._as_state[: 2 * nsr].copy()
            else:
                state = np.where(viol > tol, np.where(zs > 0, 2, 1), 0)
        if warm:
            fix_lo, fix_hi = self._as_fix < 0, self._as_fix > 0
        else:
            fix_lo = du < lbdu - tol
            fix_hi = (du > ubdu + tol) & ~fix_lo
        for _ in range(self._riccati_iters):
            if soft:
                wr[:] = 0.0
                qr[:] = 0.0
                ia = np.nonzero(state)[0]
                sel = ab[ia]
                if np.unique(sel).size != sel.size:
                    return False  # both sides of one row (lb = ub): leave it to the QP
                kink = state[ia] == 2
                wr[sel] = np.where(kink, KINK_W * zs[ia], Zs[ia])
                qr[sel] = np.where(kink, 0.0, np.where(up[ia], zs[ia], -zs[ia]))
                br[sel] = b[ia]
            ufix[:] = np.nan
            ufix[fix_lo] = lbdu[fix_lo]
            ufix[fix_hi] = ubdu[fix_hi]
            if not cc.riccati(penalised=soft, fixed=True):
                return False
            cc.forward_mu(self._fwd)
            changed = False
            if soft:
                viol = np.where(up, rows[ab] - b, b - rows[ab])
                lam = KINK_W * viol  # lambda / z at a kink
                new = state.copy()
                new[(state == 0) & (viol > tol)] = 9
                new[(state == 1) & (viol < -tol)] = 8
                new[(state == 2) & (lam < -KINK_EPS)] = 0
                new[(state == 2) & (lam > 1.0 + KINK_EPS)] = 1
                new = np.where(new == 9, np.where(zs > 0, 2, 1), new)
                new = np.where(new == 8, np.where(zs > 0, 2, 0), new)
                # one active side per row (lb < ub): the more violated one
                both = (new[:nsr] > 0) & (new[nsr:] > 0)
                if both.any():
                    lo_more = viol[:nsr] >= viol[nsr:]
                    new[nsr:][both & lo_more] = 0
                    new[:nsr][both & ~lo_more] = 0
                changed = not np.array_equal(new, state)
                state = new
            # input bounds: release wrong-signed multipliers, fix violations
            rel_lo = fix_lo & (mu < -tol)
            rel_hi = fix_hi & (mu > tol)
            free = ~(fix_lo | fix_hi)
            new_lo = (fix_lo & ~rel_lo) | (free & (du < lbdu - tol))
            new_hi = (fix_hi & ~rel_hi) | (free & (du > ubdu + tol))
            if not (np.array_equal(new_lo, fix_lo) and np.array_equal(new_hi, fix_hi)):
                fix_lo, fix_hi = new_lo, new_hi
                changed = True
            if not changed:
                break
        else:
            return False
        if soft and np.any(state == 2):
            # augmented-Lagrangian refinement of the kinks (the force of the last sweep
            # as the linear term: the residual lambda / W shrinks by ~W per sweep), then
            # every set checked again
            kr = ab[state == 2]
            for _ in range(KINK_REFINE):
                qr[kr] += wr[kr] * (rows[kr] - br[kr])
                if not cc.riccati(penalised=True, fixed=True):
                    return False
                cc.forward_mu(self._fwd)
            viol = np.where(up, rows[ab] - b, b - rows[ab])
            f = wr[ab] * (rows[ab] - br[ab]) + qr[ab]
            lamz = np.where(up, f, -f) / np.where(zs > 0, zs, 1.0)
            if (
                np.any((state == 0) & (viol > tol))
                or np.any((state == 1) & (viol < -tol))
                or np.any((state == 2) & ((lamz < -KINK_EPS) | (lamz > 1.0 + KINK_EPS)))
                or np.any(fix_lo & (mu < -tol))
                or np.any(fix_hi & (mu > tol))
            ):
                return False
        if not (np.all(du >= lbdu - tol) and np.all(du <= ubdu + tol)):
            return False
        hard = self._hard_rows
        if hard.size:
            hr = rows[hard]
            if not (np.all(hr >= lg[hard] - tol) and np.all(hr <= ug[hard] + tol)):
                return False
        if not (_finite(du) and _finite(self._dxb)):
            return False
        # exact bound values for the fixed inputs (the sweep reproduces them to round-off)
        np.copyto(du, lbdu, where=fix_lo)
        np.copyto(du, ubdu, where=fix_hi)
        self._as_fix[:] = np.where(fix_lo, -1, np.where(fix_hi, 1, 0))
        dvf = self._dvf
        dvf[:nU] = du
        if soft:
            self._as_state[: 2 * nsr] = state
            s = np.where((state > 0) & (viol > 0), viol, 0.0)
            dvf[nU : nU + nsr] = s[:nsr]
            dvf[nU + nsr :] = s[nsr:]
        return True

    def _solve_condensed(
        self,
        Hux: np.ndarray,
        gu: np.ndarray,
        Gx: np.ndarray,
        gc: np.ndarray,
        dx0: np.ndarray,
        guess: np.ndarray | None = None,
    ) -> tuple[QPOutput, float]:
        """Embed ``dx0`` in the condensed QP (gradient, row bounds) and solve it.

        The input bounds ``lo[:nU], hi[:nU]`` are set by the caller. Returns the
        backend's output and the QP time in microseconds.
        """
        nU, nv = self._nU, self._Hqp.shape[0]
        lo, hi, f = self._lo, self._hi, self._fqp
        np.matmul(Hux, dx0, out=self._tmp_u)
        np.add(gu, self._tmp_u, out=f[:nU])
        off = self._tmp_r
        np.matmul(Gx, dx0, out=off)
        off += gc
        np.subtract(self._lgA, off, out=lo[nv:])
        np.subtract(self._ugA, off, out=hi[nv:])
        t1 = time.perf_counter()
        if self._daqp:
            out: QPOutput = self._backend.solve(self._Hqp, f, self._Aqp, lo, hi, guess)
        else:
            out = self._backend.solve(self._Hqp, f, self._Aqp, lo, hi)
        return out, (time.perf_counter() - t1) * 1e6

    def _qp_step(self, x0: np.ndarray) -> tuple[RTIStatus, Any, Any, int, float]:
        if self._cc is not None:
            return self._qp_step_c(x0)
        if not self._finite:
            return RTIStatus.NAN_LINEARIZATION, None, None, 0, 0.0
        _N, nU = self.N, self._nU
        dx0 = x0 - self._X[:, 0]
        if self.condensed:
            c = self._c
            np.subtract(self._lbu_flat, self._U_flat, out=self._lo[:nU])
            np.subtract(self._ubu_flat, self._U_flat, out=self._hi[:nU])
            out, tqp = self._solve_condensed(c["Hux"], c["gu"], self._GxA, self._gcA, dx0)
            if out.status != "success" or out.v is None:
                return _map_status(out.status), None, None, out.iters, tqp
            zt = self._zt
            zt[: self.nx] = dx0
            zt[self.nx + 1 :] = out.v[:nU]
            dx = c["T"] @ zt
            dv = out.v
        else:
            ri = self._rs
            vv = np.concatenate([self._v.reshape(-1), self._ve])
            lg = self._lg[ri] - vv[ri]
            ug = self._ug[ri] - vv[ri]
            lbdu = self.lbu - self._U.T
            ubdu = self.ubu - self._U.T
            t1 = time.perf_counter()
            out = self._backend.solve(
                *self._blocks,
                dx0,
                lbdu,
                ubdu,
                lg,
                ug,
                self._zl,
                self._zu,
            )
            tqp = (time.perf_counter() - t1) * 1e6
            if out.status != "success" or out.v is None:
                return _map_status(out.status), None, None, out.iters, tqp
            dx, dv = out.dx, out.v
        if not (_finite(dx) and _finite(dv)):
            return RTIStatus.QP_FAILED, None, None, out.iters, tqp
        return RTIStatus.SUCCESS, dx, dv, out.iters, tqp

    def _merit(self, x0: np.ndarray, mu: float) -> float:
        """Exact-penalty merit of the current iterate (evaluates the stage functions)."""
        self._prep.eval()
        nw = self.nx + self.nu
        phi = float(self._cost.sum() + self._cost_e.sum())
        phi += mu * (np.abs(self._M[:, :, nw]).sum() + np.abs(self._X[:, 0] - x0).sum())
        vals = np.concatenate([self._v.reshape(-1), self._ve])[self._rs]
        lo = np.maximum(self._lgA - vals, 0.0)
        hi = np.maximum(vals - self._ugA, 0.0)
        soft = np.zeros(lo.size, dtype=bool)
        soft[self._soft] = True
        phi += mu * (lo[~soft].sum() + hi[~soft].sum())
        ls, us = lo[self._soft], hi[self._soft]
        phi += float(
            0.5 * self._Zl @ ls**2 + self._zl @ ls + 0.5 * self._Zu @ us**2 + self._zu @ us
        )
        return phi

    def _line_search(self, dx: np.ndarray, dv: np.ndarray, x0: np.ndarray) -> float:
        """Backtracking (halving) until the merit decreases; returns the step length."""
        mu = 10.0 * max(1.0, float(np.abs(self._g).max()), float(np.abs(self._ge).max()))
        X0, U0 = self._X.copy(), self._U.copy()
        phi0 = self._merit(x0, mu)
        alpha = 1.0
        for _ in range(20):
            self._X_flat[:] = X0.reshape(-1, order="F") + alpha * dx.reshape(-1)
            self._U_flat[:] = U0.reshape(-1, order="F") + alpha * dv[: self._nU]
            if self._merit(x0, mu) < phi0 or alpha < 1e-4:
                break
            alpha *= 0.5
        self._X[:] = X0
        self._U[:] = U0
        return alpha

    def _apply(
        self, dx: np.ndarray, dv: np.ndarray, x0: np.ndarray, slacks: np.ndarray | None = None
    ) -> RTIResult:
        N, _nu, nU, nsr = self.N, self.nu, self._nU, self._nsr
        cost = float(self._cost.sum() + self._cost_e.sum())
        self._X_flat += dx.reshape(-1)
        if slacks is None:
            self._X[:, 0] = x0  # exact after the embedding step (removes round-off)
        self._U_flat += dv[:nU]
        dv = dv if slacks is None else slacks
        sl = np.zeros((N + 1, self._ns_max))
        su = np.zeros((N + 1, self._ns_max))
        if nsr and dv.size > nU:  # (the shortcut's step has no slack entries: all zero)
            sl[self._soft_stage, self._soft_col] = np.maximum(dv[nU : nU + nsr], 0.0)
            su[self._soft_stage, self._soft_col] = np.maximum(dv[nU + nsr :], 0.0)
        self._prepared = False
        u0 = np.minimum(np.maximum(self._U[:, 0], self.lbu[0]), self.ubu[0])
        return RTIResult(
            u0=u0,
            x=self._X.T.copy(),
            u=self._U.T.copy(),
            sl=sl,
            su=su,
            status=RTIStatus.SUCCESS,
            cost=cost,
        )

    def _finish(self, res: RTIResult, t0: float, shift: bool | None) -> None:
        if self.shift if shift is None else shift:
            self._shift()
        res.time_prep = self._time_prep
        res.time_feedback = (time.perf_counter() - t0) * 1e6
        res.time_total = res.time_feedback

    def _shift(self) -> None:
        """Shift initialisation (thesis sec. 2.5): drop stage 0, repeat the last node."""
        self._X[:, :-1] = self._X[:, 1:]
        self._U[:, :-1] = self._U[:, 1:]
        self._prepared = False
        if self._as_warm[0]:  # the active sets move with the trajectory
            st, fx, nu = self._as_state, self._as_fix, self.nu
            st[: self._side_next.size] = st[self._side_next]
            fx[:-nu] = fx[nu:].copy()
        if self._backend_shift is not None:
            self._backend_shift()

    def _fallback(
        self, status: RTIStatus, t0: float, tqp: float, iters: int, shift: bool | None
    ) -> RTIResult:
        """Never crash: the current iterate (= shifted previous solution) gives ``u0``."""
        self._as_warm[0] = 0
        if not (np.all(np.isfinite(self._X)) and np.all(np.isfinite(self._U))):
            x_ok = self._X[:, 0] if np.all(np.isfinite(self._X[:, 0])) else None
            self.reset(x_ok)
        lb, ub = self.lbu[0], self.ubu[0]
        u0 = np.clip(self._U[:, 0], lb, ub)
        u0 = np.where(np.isfinite(u0), u0, np.clip(0.0, lb, ub))
        n = self._ns_max
        res = RTIResult(
            u0=u0,
            x=self._X.T.copy(),
            u=self._U.T.copy(),
            sl=np.zeros((self.N + 1, n)),
            su=np.zeros((self.N + 1, n)),
            status=status,
            qp_iter=iters,
            fallback=True,
            time_qp=tqp,
        )
        self._finish(res, t0, shift)
        return res

    def _check_vec(self, name: str, value: Any, n: int, allow_inf: bool = False) -> np.ndarray:
        if type(value) is np.ndarray and value.dtype == np.float64 and value.ndim == 1:
            arr = value  # the common case: no conversion (validation stays exact)
        else:
            try:
                arr = np.asarray(value, dtype=float).reshape(-1)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"RTISolver: {name} must be numeric, got {value!r}") from exc
        if arr.size != n:
            raise ValueError(f"RTISolver: {name} must have length {n}, got shape {np.shape(value)}")
        if not np.isfinite(arr).all() and (np.isnan(arr).any() or not allow_inf):
            raise ValueError(f"RTISolver: {name} must be {'not NaN' if allow_inf else 'finite'}")
        return arr


def _finite(a: np.ndarray) -> bool:
    """All entries finite (one reduction; a sum overflowing 1e308 counts as non-finite)."""
    return math.isfinite(np.add.reduce(a, axis=None))


def _map_status(status: str) -> RTIStatus:
    return {
        "max_iter": RTIStatus.MAX_ITER,
        "infeasible": RTIStatus.INFEASIBLE,
    }.get(status, RTIStatus.QP_FAILED)


def _as_state(x0: Any, nx: int) -> np.ndarray:
    try:
        arr = np.asarray(x0, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"RTISolver: x0 must be {nx} numbers, got {x0!r}") from exc
    if arr.size != nx:
        raise ValueError(f"RTISolver: x0 must have length nx={nx}, got shape {np.shape(x0)}")
    return arr


def _check_array(name: str, value: Any, shape: tuple[int, ...]) -> np.ndarray:
    if type(value) is np.ndarray and value.dtype == np.float64:
        arr = value  # the common case: no conversion
    else:
        try:
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"RTISolver: {name} must be numeric") from exc
    if arr.shape != shape:
        raise ValueError(f"RTISolver: {name} must have shape {shape}, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"RTISolver: {name} must be finite")
    return arr


def _stack(buf: np.ndarray, N: int, rows: int, cols: int) -> np.ndarray:
    """View a Fortran ``(rows, N*cols)`` buffer as ``(N, rows, cols)`` without copying."""
    return buf.reshape(rows, cols, N, order="F").transpose(2, 0, 1)


def _mat(buf: np.ndarray, rows: int, cols: int) -> np.ndarray:
    return buf.reshape(rows, cols, order="F")
