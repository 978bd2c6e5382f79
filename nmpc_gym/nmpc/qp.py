"""QP backends behind one small interface.

Two QP shapes occur in the RTI (thesis sec. 2.4):

* the **condensed** (dense) QP (2.37) in ``v = (du, sl, su)``::

      min 0.5 v^T H v + f^T v   s.t.  lo <= (v, A v) <= hi

  solved by :class:`DAQPDense` (dual active set, DAQP) or :class:`OSQPDense` (OSQP on
  the dense matrices stored as sparse);
* the **sparse** multiple-shooting QP (2.36)/(2.58), built and solved by
  :class:`OSQPSparse` from the stage blocks (``setup`` once, then ``update`` of the
  values only, keeping the sparsity pattern; warm started).

Every backend returns a :class:`QPOutput`; a backend never raises on a bad QP: it
reports ``status`` instead (``"success"``, ``"max_iter"``, ``"infeasible"``,
``"failed"``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

__all__ = ["DAQPDense", "OSQPDense", "OSQPSparse", "QPOutput", "daqp_available"]


@dataclass
class QPOutput:
    """Raw result of one QP solve."""

    status: str
    v: np.ndarray | None
    iters: int
    dx: np.ndarray | None = None  # sparse backends return the state steps too


def daqp_available() -> bool:
    """Whether the optional dense solver DAQP is installed."""
    try:
        import daqp  # noqa: F401
    except ImportError:
        return False
    return True


_DAQP_STATUS = {1: "success", 2: "success", -1: "infeasible", -4: "max_iter"}


class DAQPDense:
    """Condensed QP with DAQP (dual active-set, Arnström et al. 2022).

    Args:
        iter_limit: active-set iteration limit.
        primal_tol, dual_tol: DAQP tolerances.
    """

    name = "daqp"

    def __init__(
        self,
        iter_limit: int = 1000,
        primal_tol: float = 1e-9,
        dual_tol: float = 1e-12,
        warm_start: bool = True,
    ) -> None:
        import daqp

        self._daqp = daqp
        self._opts = {"iter_limit": iter_limit, "primal_tol": primal_tol, "dual_tol": dual_tol}
        self.warm_start = bool(warm_start)
        self._sense: np.ndarray | None = None
        self._zeros: np.ndarray | None = None

    def solve(self, H, f, A, lo, hi) -> QPOutput:
        """``lo <= (v, A v) <= hi``: the first ``n`` entries are simple bounds.

        Warm start: the active set of the previous solve (read off its multipliers:
        ``sense = 1`` upper, ``3`` lower bound active) seeds the next one. In RTI the
        active set changes little between sampling instants, so this cuts DAQP's
        iterations several-fold, most of all with many slack variables whose
        ``s >= 0`` bounds are active (L1 penalties). DAQP repairs a wrong guess; if
        the warm-started solve fails it is retried cold.
        """
        m = hi.shape[0]
        if self._sense is None or self._sense.shape[0] != m:
            self._sense = np.zeros(m, dtype=np.int32)
            self._zeros = np.zeros(m, dtype=np.int32)
        out = self._solve(H, f, A, lo, hi, self._sense if self.warm_start else self._zeros)
        if out[0] != "success" and self.warm_start and np.any(self._sense):
            cold = self._solve(H, f, A, lo, hi, self._zeros.copy())
            out = (cold[0], cold[1], cold[2] + out[2], cold[3])
        status, x, iters, lam = out
        if self.warm_start:
            self._sense[:] = 0
            if status == "success" and lam is not None:
                self._sense[lam > 0] = 1
                self._sense[lam < 0] = 3
        return QPOutput(status, x, iters)

    def reset(self) -> None:
        """Forget the warm-start active set."""
        if self._sense is not None:
            self._sense[:] = 0

    def _solve(self, H, f, A, lo, hi, sense):
        try:
            x, _, flag, info = self._daqp.solve(H, f, A, hi, lo, sense.copy(), **self._opts)
        except Exception:  # never let a solver exception escape into a control loop
            return ("failed", None, 0, None)
        status = _DAQP_STATUS.get(int(flag), "failed")
        if status != "success":
            return (status, None, int(info["iterations"]), None)
        return (status, np.asarray(x), int(info["iterations"]), np.asarray(info["lam"]))


def _osqp_status(res) -> str:
    import osqp

    val = res.info.status_val
    S = osqp.SolverStatus
    if val == S.OSQP_SOLVED:
        return "success"
    if val == S.OSQP_MAX_ITER_REACHED or val == S.OSQP_SOLVED_INACCURATE:
        return "max_iter"
    if val in (S.OSQP_PRIMAL_INFEASIBLE, S.OSQP_PRIMAL_INFEASIBLE_INACCURATE):
        return "infeasible"
    return "failed"


_OSQP_DEFAULTS = {
    "eps_abs": 1e-7,
    "eps_rel": 1e-7,
    "max_iter": 10000,
    "polishing": True,
    "warm_starting": True,
    "verbose": False,
    "adaptive_rho": True,
}


class _OSQPPolishOnDemand:
    """Polishing only when the ADMM solution has an active set.

    OSQP 1.x prints ``"Polishing not needed - no active set detected at optimal
    point"`` from C on stdout (even with ``verbose=False``) whenever polishing is on
    and no constraint is active - in an RTI that is most solves. With
    ``polishing=True`` (the default) the backend therefore sets OSQP up *without*
    polishing; after a solve it applies OSQP's own active-set test (``z - l < -y``:
    lower active, ``u - z < y``: upper active; here on the unscaled iterate and only
    for duals with ``|y| > eps_abs``) and, if some row is active, re-solves once with
    ``polishing=True, check_termination=1`` from the warm start (one ADMM iteration
    plus the polish). Result: polished whenever polishing does something, silent
    otherwise, and no extra cost on inactive solves.
    """

    def _init_polish(self, settings: dict) -> dict:
        self.settings = {**_OSQP_DEFAULTS, **settings}
        self._polish = bool(self.settings.get("polishing", False))
        self._check_term = int(self.settings.get("check_termination", 25))
        self._ytol = float(self.settings.get("eps_abs", 1e-7))
        return {**self.settings, "polishing": False}

    def _solve_polished(self, solver, z_of_x, lo, hi):
        res = solver.solve(raise_error=False)
        if not self._polish or res.info.status_val != self._osqp.SolverStatus.OSQP_SOLVED:
            return res, res.info.iter
        x, y = res.x, res.y
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
            return res, res.info.iter
        z = np.clip(z_of_x(x), lo, hi)
        t = self._ytol
        active = np.any(((y < -t) & (z - lo < -y)) | ((y > t) & (hi - z < y)))
        if not active:
            return res, res.info.iter
        iters = res.info.iter
        solver.update_settings(polishing=True, check_termination=1)
        try:
            res = solver.solve(raise_error=False)
        finally:
            solver.update_settings(polishing=False, check_termination=self._check_term)
        return res, iters + res.info.iter


class OSQPDense(_OSQPPolishOnDemand):
    """Condensed QP with OSQP (dense matrices stored with a full sparsity pattern).

    Args:
        **settings: OSQP 1.x settings overriding ``eps_abs=eps_rel=1e-7``,
            ``polishing=True``, ``warm_starting=True``, ``max_iter=10000``.
            ``polishing=True`` polishes only solutions with an active set (see
            :class:`_OSQPPolishOnDemand`; keeps OSQP silent).
    """

    name = "osqp_dense"

    def __init__(self, **settings) -> None:
        import osqp

        self._osqp = osqp
        self._setup_settings = self._init_polish(settings)
        self._solver = None

    def solve(self, H, f, A, lo, hi) -> QPOutput:
        """``lo <= (v, A v) <= hi`` (identity rows for the simple bounds)."""
        n = H.shape[0]
        m = A.shape[0]
        iu, ju = np.triu_indices(n) if self._solver is None else (self._iu, self._ju)
        Px = H[iu, ju]
        Ax = np.concatenate([np.ones(n), A.T.reshape(-1)]) if m else np.ones(n)
        try:
            if self._solver is None:
                self._iu, self._ju = iu, ju
                P = sp.csc_matrix((Px, (iu, ju)), shape=(n, n))
                rows = (
                    np.concatenate([np.arange(n), np.tile(np.arange(n, n + m), n)])
                    if m
                    else np.arange(n)
                )
                cols = (
                    np.concatenate([np.arange(n), np.repeat(np.arange(n), m)])
                    if m
                    else np.arange(n)
                )
                Acsc = sp.csc_matrix(
                    (np.arange(1, Ax.size + 1, dtype=float), (rows, cols)), shape=(n + m, n)
                )
                self._perm = Acsc.data.astype(np.int64) - 1
                Pcsc = sp.csc_matrix(
                    (np.arange(1, Px.size + 1, dtype=float), (iu, ju)), shape=(n, n)
                )
                self._pperm = Pcsc.data.astype(np.int64) - 1
                Acsc.data = Ax[self._perm]
                P.data = Px[self._pperm]
                self._solver = self._osqp.OSQP()
                self._solver.setup(P=P, q=f, A=Acsc, l=lo, u=hi, **self._setup_settings)
            else:
                self._solver.update(q=f, l=lo, u=hi, Px=Px[self._pperm], Ax=Ax[self._perm])
            res, iters = self._solve_polished(
                self._solver, lambda x: np.concatenate([x, A @ x]) if m else x, lo, hi
            )
        except Exception:
            self._solver = None
            return QPOutput("failed", None, 0)
        status = _osqp_status(res)
        ok = status == "success" and np.all(np.isfinite(res.x))
        return QPOutput(
            status if ok or status != "success" else "failed", res.x.copy() if ok else None, iters
        )


class OSQPSparse(_OSQPPolishOnDemand):
    """Sparse multiple-shooting QP (2.58) with OSQP, in ``(dx_0, du_0, ..., dx_N, sl, su)``.

    The sparsity pattern (dense blocks ``A_k, B_k, C_k, H_k``) is built once; every
    RTI only updates the values (``update(q=, l=, u=, Px=, Ax=)``).

    Args:
        N, nx, nu: dimensions.
        rows: ``(stage, row)`` pairs of the general constraint rows that are in the QP
            (stage ``N`` uses the terminal rows).
        ng, ng_e: number of stage / terminal rows of the stage functions.
        soft: indices into ``rows`` of the soft rows; ``Hs_l, Hs_u`` the quadratic
            slack weights (regularised), added to ``P``.
        **settings: OSQP settings (see :class:`OSQPDense`).
    """

    name = "osqp_sparse"

    def __init__(self, N, nx, nu, rows, ng, ng_e, soft, Hs_l, Hs_u, **settings) -> None:
        import osqp

        self._osqp = osqp
        self._setup_settings = self._init_polish(settings)
        self.N, self.nx, self.nu = N, nx, nu
        nw = nx + nu
        self.nw = nw
        ns = len(soft)
        self.ns = ns
        self.nvar = nvar = N * nw + nx + 2 * ns
        nr = len(rows)
        self.nr = nr
        xi = lambda k: k * nw  # noqa: E731
        ui = lambda k: k * nw + nx  # noqa: E731
        sl0, su0 = N * nw + nx, N * nw + nx + ns
        r_list, c_list = [], []
        # constant entries: x0 identity, +I of dx_{k+1}, u-bound identity, slacks
        r_list.append(np.arange(nx))
        c_list.append(np.arange(nx))
        for k in range(N):
            r_list.append(nx + k * nx + np.arange(nx))
            c_list.append(xi(k + 1) + np.arange(nx))
        row_u0 = nx + N * nx
        for k in range(N):
            r_list.append(row_u0 + k * nu + np.arange(nu))
            c_list.append(ui(k) + np.arange(nu))
        row_g0 = row_u0 + N * nu
        soft = np.asarray(soft, dtype=int)
        r_list.append(row_g0 + soft)
        c_list.append(sl0 + np.arange(ns))
        r_list.append(row_g0 + soft)
        c_list.append(su0 + np.arange(ns))
        row_s0 = row_g0 + nr
        r_list.append(row_s0 + np.arange(2 * ns))
        c_list.append(sl0 + np.arange(2 * ns))
        self._const = np.concatenate(
            [np.ones(nx + N * nx + N * nu), np.ones(ns), -np.ones(ns), np.ones(2 * ns)]
        )
        n_const = self._const.size
        # dynamics blocks -A_k (nx x nx) and -B_k (nx x nu), C order per stage
        kk, ii, jj = np.meshgrid(np.arange(N), np.arange(nx), np.arange(nw), indexing="ij")
        r_list.append((nx + kk * nx + ii).ravel())
        c_list.append((kk * nw + jj).ravel())
        # constraint rows: C_k (row, all nw columns) or C_e (row, nx columns)
        self._rows = rows
        self._cst = np.array([k for k, _ in rows], dtype=int)
        self._crow = np.array([j for _, j in rows], dtype=int)
        stage_rows = np.nonzero(self._cst < N)[0]
        term_rows = np.nonzero(self._cst == N)[0]
        self._stage_rows, self._term_rows = stage_rows, term_rows
        for sel, width in ((stage_rows, nw), (term_rows, nx)):
            rr, cc = np.meshgrid(sel, np.arange(width), indexing="ij")
            r_list.append((row_g0 + rr).ravel())
            c_list.append((xi(self._cst[sel])[:, None] + cc).ravel() if sel.size else cc.ravel())
        rows_all = np.concatenate(r_list)
        cols_all = np.concatenate(c_list)
        self.nrows = row_s0 + 2 * ns
        A = sp.csc_matrix(
            (np.arange(1, rows_all.size + 1, dtype=float), (rows_all, cols_all)),
            shape=(self.nrows, nvar),
        )
        self._aperm = A.data.astype(np.int64) - 1
        self._A = A
        self._avals = np.zeros(rows_all.size)
        self._avals[:n_const] = self._const
        self._a_dyn = slice(n_const, n_const + N * nx * nw)
        self._a_con = slice(self._a_dyn.stop, rows_all.size)
        # Hessian: upper triangles of H_k, H_e, slack diagonals
        iu, ju = np.triu_indices(nw)
        ie, je = np.triu_indices(nx)
        self._hiu, self._hju, self._hie, self._hje = iu, ju, ie, je
        pr = [(k * nw + iu) for k in range(N)] + [N * nw + ie, sl0 + np.arange(2 * ns)]
        pc = [(k * nw + ju) for k in range(N)] + [N * nw + je, sl0 + np.arange(2 * ns)]
        pr, pc = np.concatenate(pr), np.concatenate(pc)
        P = sp.csc_matrix((np.arange(1, pr.size + 1, dtype=float), (pr, pc)), shape=(nvar, nvar))
        self._pperm = P.data.astype(np.int64) - 1
        self._P = P
        self._pvals = np.zeros(pr.size)
        self._pvals[pr.size - 2 * ns :] = np.concatenate([Hs_l, Hs_u])
        self._p_stage = slice(0, N * iu.size)
        self._p_term = slice(N * iu.size, N * iu.size + ie.size)
        self._solver = None
        self.l = np.zeros(self.nrows)
        self.u = np.zeros(self.nrows)
        self.q = np.zeros(nvar)
        self.row_g0 = row_g0
        self._x = None

    def solve(self, M, H, g, C, v, He, ge, Ce, ve, dx0, lbdu, ubdu, lg, ug, zl, zu) -> QPOutput:
        """Solve the sparse QP for the stage blocks (see :mod:`nmpc_gym.nmpc.stages`).

        ``lbdu/ubdu`` are ``(N, nu)`` step bounds, ``lg/ug`` the row bounds of ``rows``
        (already relative: ``lb - v``), ``zl/zu`` the L1 slack weights.
        """
        N, nx, nu, nw = self.N, self.nx, self.nu, self.nw
        av = self._avals
        av[self._a_dyn] = -M[:, :, :nw].reshape(-1)
        sr, tr = self._stage_rows, self._term_rows
        cs = C[self._cst[sr], self._crow[sr], :].reshape(-1) if sr.size else np.zeros(0)
        ce = Ce[self._crow[tr], :].reshape(-1) if tr.size else np.zeros(0)
        av[self._a_con] = np.concatenate([cs, ce])
        pv = self._pvals
        pv[self._p_stage] = H[:, self._hiu, self._hju].reshape(-1)
        pv[self._p_term] = He[self._hie, self._hje]
        q = self.q
        q[: N * nw] = g.reshape(-1)
        q[N * nw : N * nw + nx] = ge
        q[N * nw + nx :] = np.concatenate([zl, zu])
        lo, hi = self.l, self.u
        lo[:nx] = hi[:nx] = dx0
        lo[nx : nx + N * nx] = hi[nx : nx + N * nx] = M[:, :, nw].reshape(-1)
        r0 = nx + N * nx
        lo[r0 : r0 + N * nu] = lbdu.reshape(-1)
        hi[r0 : r0 + N * nu] = ubdu.reshape(-1)
        g0 = self.row_g0
        lo[g0 : g0 + self.nr] = lg
        hi[g0 : g0 + self.nr] = ug
        lo[g0 + self.nr :] = 0.0
        hi[g0 + self.nr :] = np.inf
        Ax = av[self._aperm]
        Px = pv[self._pperm]
        try:
            if self._solver is None:
                self._A.data = Ax
                self._P.data = Px
                self._solver = self._osqp.OSQP()
                self._solver.setup(P=self._P, q=q, A=self._A, l=lo, u=hi, **self._setup_settings)
            else:
                self._solver.update(q=q, l=lo, u=hi, Px=Px, Ax=Ax)
            self._A.data = Ax  # current values (pattern fixed): for the active-set test
            res, iters = self._solve_polished(self._solver, self._A.__matmul__, lo, hi)
        except Exception:
            self._solver = None
            return QPOutput("failed", None, 0)
        status = _osqp_status(res)
        if status != "success" or not np.all(np.isfinite(res.x)):
            return QPOutput(status if status != "success" else "failed", None, iters)
        x = res.x
        W = x[: N * nw].reshape(N, nw)
        dx = np.vstack([W[:, :nx], x[N * nw : N * nw + nx][None, :]])
        vout = np.concatenate([W[:, nx:].reshape(-1), x[N * nw + nx :]])
        return QPOutput("success", vout, iters, dx=dx)
