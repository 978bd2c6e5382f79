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

from nmpc_gym._rebuild import Rebuildable

__all__ = ["DAQPDense", "OSQPDense", "OSQPSparse", "QPOutput", "SoftRows", "daqp_available"]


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
_DAQP_CYCLING = -2


class DAQPDense(Rebuildable):
    """Condensed QP with DAQP (dual active-set, Arnström et al. 2022).

    Args:
        iter_limit: active-set iteration limit.
        primal_tol, dual_tol: DAQP tolerances.
        warm_start: seed each solve with the previous active set (and working sets).
        soft: slack structure of the condensed QP (:class:`SoftRows`); with it the
            backend solves the soft-constrained QP (2.58) in the inputs only and adds
            slack columns **on demand** (see :meth:`solve`).
        screen: solve with a working set of the constraint rows (exact, see
            :meth:`solve`); False hands every row to DAQP; ``"auto"`` screens when
            there are more than twice as many rows as inputs (measured: on the
            cart-pole with hard limits at N = 40, 80 rows and 40 inputs, screening
            needed a second round on 70 % of the QP steps and was 1.3x slower).
        max_rounds: cap on the working-set rounds of one call; the last round is
            the full QP.
        slacks: ``"auto"`` (modes as in :meth:`solve`) or ``"columns"``: every soft
            side a slack variable, the full QP of (2.58) as before issue 9 (with
            ``screen=False``: the same QP as the condensed OSQP backend; for
            comparisons).
    """

    name = "daqp"

    def __init__(
        self,
        iter_limit: int = 1000,
        primal_tol: float = 1e-9,
        dual_tol: float = 1e-12,
        warm_start: bool = True,
        soft: SoftRows | None = None,
        screen: bool | str = "auto",
        max_rounds: int = 20,
        slacks: str = "auto",
    ) -> None:
        import daqp

        self._daqp = daqp
        self._opts = {"iter_limit": iter_limit, "primal_tol": primal_tol, "dual_tol": dual_tol}
        self.primal_tol = float(primal_tol)
        self.warm_start = bool(warm_start)
        self.soft = soft if soft is not None else SoftRows.empty()
        if screen not in (True, False, "auto"):
            raise ValueError(f"DAQPDense.screen: expected True, False or 'auto', got {screen!r}")
        self.screen = screen
        self.max_rounds = max(int(max_rounds), 1)
        if slacks not in ("auto", "columns"):
            raise ValueError(f"DAQPDense.slacks: expected 'auto' or 'columns', got {slacks!r}")
        self.slacks = slacks
        self._sense_u: np.ndarray | None = None  # (nU,) sense of the input bounds
        self._sense_r: np.ndarray | None = None  # (nr,) sense of all rows
        self._rows_prev: np.ndarray | None = None  # (nr,) rows active at the last call
        self._mode = np.zeros(2 * self.soft.n, dtype=np.int8)  # soft-side modes kept
        self.rounds = 0  #: DAQP solves in the last call
        self.n_rows = 0  #: constraint rows in the last call's final QP
        self.n_slack = 0  #: slack columns in the last call's final QP

    def solve(self, H, f, A, lo, hi, guess: np.ndarray | None = None) -> QPOutput:
        """``lo <= (du, A du) <= hi`` plus the slacks of :attr:`soft`; returns ``(du, sl, su)``.

        ``H, f`` are the condensed QP (2.37) in the ``n = N nu`` inputs, ``A`` every
        constraint row, the first ``n`` entries of ``lo, hi`` the input bounds.

        **Slacks without slack variables.** The condensed form of (2.58) has two slack
        variables per soft row (``lo - sl <= a du <= hi + su``, ``sl, su >= 0``, cost
        ``0.5 Z s^2 + z s``): ``N nu + 2 ns`` variables, and DAQP's setup grows as the
        cube of that. At an RTI solution most soft rows hold, so every soft side
        (row, lower/upper) is in one of three modes:

        * *hard* (default): the row side is a plain constraint. Exact iff its
          multiplier stays within the L1 weight, ``|lambda| <= z`` (the slack's bound
          multiplier is then ``z - |lambda| >= 0`` at ``s = 0``); beyond it the side
          becomes *eliminated*;
        * *eliminated*: the side is known violated, ``s = a du - hi > 0``, so the
          slack is substituted: the side is dropped and ``0.5 Z (a du - hi)^2 +
          z (a du - hi)`` is added to the cost (``H += Z a^T a``, ``f += (z - Z hi) a``;
          for a pure L1 side only the linear term, ``H`` stays positive definite).
          Exact iff ``s >= 0`` at the solution; otherwise the side returns to *hard*,
          and a side that flips back a second time becomes a *slack column* (an L1
          solution often sits exactly at the kink ``s = 0``);
        * *slack column*: the original slack variable (bound ``s >= 0``).

        **Row screening.** DAQP forms ``A R^{-1}`` for every row it is given
        (``O(m n^2)``), so only a working set of rows goes in: the rows active at the
        previous call, those violated by ``guess`` (e.g. the unconstrained Riccati
        step) and the soft rows not in hard mode. A solution that satisfies every
        left-out row (to ``primal_tol``) is the full QP's; violated ones join.

        Each check that fails changes a mode or adds a row, a side changes mode at most
        three times, and the last of ``max_rounds`` rounds is the full slack QP, so a
        call ends; in RTI one or two DAQP solves. An infeasible reduced QP is re-solved
        in full. The modes and rows start from the previous call's (RTI warm start).
        """
        self._flush_shifts()
        sr = self.soft
        nU = H.shape[0]
        nr = A.shape[0]
        ns = sr.n
        if self._sense_r is None or self._sense_r.shape[0] != nr or self._sense_u.shape[0] != nU:
            self._sense_u = np.zeros(nU, dtype=np.int32)
            self._sense_r = np.zeros(nr, dtype=np.int32)
            self._rows_prev = np.zeros(nr, dtype=bool)
            self._mode = np.zeros(2 * ns, dtype=np.int8)
        lo_u, hi_u = lo[:nU], hi[:nU]
        lo_r, hi_r = lo[nU:], hi[nU:]
        tol = self.primal_tol
        val = A @ guess if guess is not None and nr else None
        screen = self.screen if self.screen != "auto" else nr > 2 * nU
        if screen and nr:
            rows = self._rows_prev.copy() if self.warm_start else np.zeros(nr, dtype=bool)
            if val is not None:
                rows |= (val > hi_r - tol) | (val < lo_r + tol)
        else:
            rows = np.ones(nr, dtype=bool)
        # mode per soft side (j < ns lower of soft row j, else upper of row j - ns):
        # 0 hard, 1 eliminated, 2 slack column
        mode = self._mode.copy() if self.warm_start else np.zeros(2 * ns, dtype=np.int8)
        if self.slacks == "columns":
            mode[:] = 2
        flips = np.zeros(2 * ns, dtype=np.int8)
        Zs = np.concatenate([sr.Zl, sr.Zu])
        zs = np.concatenate([sr.zl, sr.zu])
        can_elim = np.ones(2 * ns, dtype=bool)  # also pure L1: a linear penalty (see solve)
        srow2 = np.concatenate([sr.rows, sr.rows])
        upper2 = np.arange(2 * ns) >= ns
        tol_z = zs + 1e-9 * (1.0 + zs)
        if ns:
            bnd2 = np.where(upper2, hi_r[srow2], lo_r[srow2])
            if guess is not None and self.slacks == "auto":
                # sides the guess violates start with their slack (saves rounds)
                vg = np.where(upper2, val[srow2] - bnd2, bnd2 - val[srow2])
                new = (mode == 0) & (vg > tol)
                mode[new] = np.where(can_elim[new], 1, 2)
            mode[~np.isfinite(bnd2)] = 0  # a side without a finite bound: hard (inactive)
        iters = 0
        status, x, lam = "failed", None, None
        ridx = np.zeros(0, dtype=int)
        self.rounds = 0
        for rnd in range(self.max_rounds):
            if rnd == self.max_rounds - 1:  # safety net: the full slack QP
                rows[:] = True
                mode[:] = 2
            if ns:
                rows[srow2[mode != 0]] = True
            ridx = np.nonzero(rows)[0]
            self.rounds += 1
            status, x, it, lam, cols = self._solve_ws(
                ridx, mode, H, f, A, lo_u, hi_u, lo_r, hi_r, Zs, zs, srow2, upper2
            )
            iters += it
            if status != "success" and (ridx.size < nr or np.any(mode != 2)):
                # left-out rows / hard-treated soft sides may make it infeasible, and a
                # reduced QP can fail where the full one does not: the full QP once
                rows[:] = True
                mode[:] = 2
                continue
            if status != "success":
                break
            grow = False
            du = x[:nU]
            val = A @ du if (ridx.size < nr or ns) else None
            if ridx.size < nr:  # left-out rows violated?
                bad = ~rows & ((val > hi_r + tol) | (val < lo_r - tol))
                if bad.any():
                    rows |= bad
                    grow = True
            if ns:
                viol = np.where(upper2, val[srow2] - hi_r[srow2], lo_r[srow2] - val[srow2])
                # eliminated sides that hold at the solution: back to hard
                back = (mode == 1) & (viol < -tol)
                if back.any():
                    flips[back] += 1
                    mode[back] = np.where(flips[back] >= 2, 2, 0)
                    grow = True
                # hard-treated sides with multipliers beyond their L1 weight
                lam_r = np.zeros(nr)
                lam_r[ridx] = lam[cols:]
                ls = np.where(upper2, lam_r[srow2], -lam_r[srow2])
                need = (mode == 0) & (ls > tol_z) & ~back
                if need.any():
                    mode[need] = np.where(can_elim[need] & (flips[need] < 2), 1, 2)
                    grow = True
            if not grow:
                break
        self.n_rows = int(ridx.size)
        self.n_slack = int(np.count_nonzero(mode == 2)) if ns else 0
        if status != "success":
            self._sense_u[:] = 0
            self._sense_r[:] = 0
            self._rows_prev[:] = False
            self._mode[:] = 0
            return QPOutput(status, None, iters)
        v = np.zeros(nU + 2 * ns)
        v[:nU] = x[:nU]
        if ns:
            s_all = np.maximum(viol, 0.0)
            s_all[mode == 0] = 0.0
            sc = np.nonzero(mode == 2)[0]
            s_all[sc] = x[nU : nU + sc.size]
            v[nU:] = s_all
            keep = s_all > 1e-12
            self._mode[:] = np.where(keep, np.where(mode == 2, 2, 1), 0)
        lu, lr = lam[:nU], lam[cols:]
        su, srr = self._sense_u, self._sense_r
        su[:] = 0
        su[lu > 0] = 1
        su[lu < 0] = 3
        srr[:] = 0
        srr[ridx[lr > 0]] = 1
        srr[ridx[lr < 0]] = 3
        self._rows_prev[:] = srr != 0
        if ns:
            self._rows_prev[srow2[self._mode != 0]] = True
        return QPOutput("success", v, iters)

    def _solve_ws(self, ridx, mode, Hu, fu, Gu, lo_u, hi_u, lo_r, hi_r, Zs, zs, srow2, upper2):
        """DAQP on the rows ``ridx`` with the soft sides in ``mode`` (see :meth:`solve`).

        Returns ``(status, x, iters, lam, k)`` with ``k = N nu + #slack columns`` (the
        row multipliers are ``lam[k:]``, in the order of ``ridx``).
        """
        nU, nr = Hu.shape[0], Gu.shape[0]
        assert self._sense_u is not None and self._sense_r is not None
        full = ridx.size == nr
        Ar = Gu if full else Gu[ridx]
        lr, hr = (lo_r, hi_r) if full else (lo_r[ridx], hi_r[ridx])
        elim = np.nonzero(mode == 1)[0] if mode.size else mode
        sc = np.nonzero(mode == 2)[0] if mode.size else mode
        H, f = Hu, fu
        if elim.size:
            lr, hr = lr.copy(), hr.copy()
            pos = np.searchsorted(ridx, srow2[elim])
            up = upper2[elim]
            a = Ar[pos]  # (ne, nU)
            bnd = np.where(up, hr[pos], lr[pos])
            sgn = np.where(up, 1.0, -1.0)  # s = sgn (a du - bnd)
            Z = Zs[elim]
            H = Hu + (a.T * Z) @ a
            f = fu + a.T @ (sgn * zs[elim] - Z * bnd)
            hr[pos[up]] = np.inf
            lr[pos[~up]] = -np.inf
        k = sc.size
        if self.warm_start:
            sense = np.concatenate(
                [self._sense_u, np.zeros(k, dtype=np.int32), self._sense_r[ridx]]
            )
        else:
            sense = np.zeros(nU + k + ridx.size, dtype=np.int32)
        if k == 0:
            A = Ar
            lo = np.concatenate([lo_u, lr])
            hi = np.concatenate([hi_u, hr])
        else:
            n = nU + k
            H2 = np.zeros((n, n))
            H2[:nU, :nU] = H
            d = np.arange(nU, n)
            H2[d, d] = Zs[sc] + self.soft.reg
            H = H2
            f = np.concatenate([f, zs[sc]])
            A = np.zeros((ridx.size, n))
            A[:, :nU] = Ar
            pos = np.searchsorted(ridx, srow2[sc])
            A[pos, d] = np.where(upper2[sc], -1.0, 1.0)
            lo = np.concatenate([lo_u, np.zeros(k), lr])
            hi = np.concatenate([hi_u, np.full(k, np.inf), hr])
        # a warm start must not mark a side active that has no finite bound
        sense[((sense == 1) & ~np.isfinite(hi)) | ((sense == 3) & ~np.isfinite(lo))] = 0
        out = self._solve(H, f, A, lo, hi, sense)
        if out[0] != "success" and self.warm_start and np.any(sense):
            cold = self._solve(H, f, A, lo, hi, np.zeros_like(sense))
            out = (cold[0], cold[1], cold[2] + out[2], cold[3])
        return (*out, nU + k)

    def set_shift_map(self, u_src: np.ndarray, row_src: np.ndarray, soft_src: np.ndarray) -> None:
        """How the warm start moves with the RTI shift (thesis sec. 2.5).

        Each array gives, for every input / row / soft row of the QP, the index it
        takes its warm start from after a shift (the same quantity one stage later),
        or ``-1`` (no warm start).
        """
        self._shift_maps = (np.asarray(u_src), np.asarray(row_src), np.asarray(soft_src))
        self._map_cache: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self._pending_shifts = 0

    def shift(self) -> None:
        """Move the warm start one stage forward (call it when the iterate is shifted).

        Lazy: the shifts are counted and applied at the next :meth:`solve` as one
        composed index map (identical to shifting one by one), so the RTI steps that
        never reach the QP (the Riccati paths) pay nothing for it.
        """
        if getattr(self, "_shift_maps", None) is None or self._sense_r is None:
            return
        self._pending_shifts = getattr(self, "_pending_shifts", 0) + 1

    def _composed_maps(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The shift maps applied ``k`` times (``u``, rows, soft sides), memoised."""
        cache = self.__dict__.setdefault("_map_cache", {})
        if k in cache:
            return cache[k]
        u_src, r_src, s_src = self._shift_maps
        ns = self.soft.n
        s2 = np.concatenate([s_src, np.where(s_src >= 0, s_src + ns, -1)]) if ns else s_src
        one = (u_src, r_src, s2)
        j = max((i for i in cache if i < k), default=1)
        maps = cache.get(j, one)
        while j < k:
            maps = tuple(
                np.where(m >= 0, src[np.maximum(m, 0)], -1)
                for m, src in zip(maps, one, strict=True)
            )
            j += 1
            cache[j] = maps
            if all(np.all(m < 0) for m in maps):  # everything shifted out: a fixed point
                for i in range(j + 1, k + 1):
                    cache[i] = maps
                break
        cache.setdefault(1, one)
        return cache[k]

    def _flush_shifts(self) -> None:
        k = getattr(self, "_pending_shifts", 0)
        self._pending_shifts = 0
        if k == 0 or self._sense_r is None:
            return
        u_src, r_src, _ = self._shift_maps
        if u_src.size != self._sense_u.size or r_src.size != self._sense_r.size:
            return
        cu, cr, cs = self._composed_maps(k)
        for arr, src in ((self._sense_u, cu), (self._sense_r, cr), (self._rows_prev, cr)):
            new = np.where(src >= 0, arr[np.maximum(src, 0)], 0).astype(arr.dtype)
            arr[:] = new
        if self.soft.n:
            self._mode[:] = np.where(cs >= 0, self._mode[np.maximum(cs, 0)], 0)

    def reset(self) -> None:
        """Forget the warm start (active set, row and slack working sets)."""
        self._pending_shifts = 0
        if self._sense_r is not None:
            self._sense_u[:] = 0
            self._sense_r[:] = 0
            self._rows_prev[:] = False
        self._mode[:] = 0

    def _solve(self, H, f, A, lo, hi, sense):
        try:
            x, _, flag, info = self._daqp.solve(H, f, A, hi, lo, sense.copy(), **self._opts)
            if int(flag) == _DAQP_CYCLING:
                # near-singular H (the tiny curvature of pure-L1 slacks): DAQP's proximal
                # point iterations solve the same QP without cycling
                it = int(info["iterations"])
                x, _, flag, info = self._daqp.solve(
                    H, f, A, hi, lo, np.zeros_like(sense), eps_prox=1e-6, **self._opts
                )
                info = {**info, "iterations": int(info["iterations"]) + it}
        except Exception:  # never let a solver exception escape into a control loop
            return ("failed", None, 0, None)
        status = _DAQP_STATUS.get(int(flag), "failed")
        x = np.array(x)
        if status == "failed" and int(flag) > 0 and _kkt_ok(H, f, A, lo, hi, x, info):
            status = "success"  # other positive exit flags: accepted if the KKT point checks
        if status == "success" and not np.all(np.isfinite(x)):
            status = "failed"  # (seen after an inconsistent warm start: retried cold)
        if status != "success":
            return (status, None, int(info["iterations"]), None)
        return (status, x, int(info["iterations"]), np.array(info["lam"]))


def _kkt_ok(H, f, A, lo, hi, x, info, tol: float = 1e-6) -> bool:
    """KKT check of a DAQP result (stationarity, primal feasibility, multiplier signs)."""
    try:
        x = np.asarray(x, dtype=float)
        lam = np.asarray(info["lam"], dtype=float)
    except (KeyError, TypeError, ValueError):
        return False
    n = x.size
    if lam.size != hi.size or not (np.all(np.isfinite(x)) and np.all(np.isfinite(lam))):
        return False
    z = np.concatenate([x, A @ x]) if A.size else x
    scale = 1.0 + float(np.abs(z).max(initial=0.0))
    if np.any(z < lo - tol * scale) or np.any(z > hi + tol * scale):
        return False
    grad = H @ x + f + lam[:n] + (A.T @ lam[n:] if A.size else 0.0)
    gscale = 1.0 + float(np.abs(H @ x + f).max(initial=0.0))
    if np.abs(grad).max(initial=0.0) > tol * gscale:
        return False
    # an upper multiplier (> 0) needs an active upper side, a lower one an active lower side
    up_bad = (lam > tol) & (z < hi - tol * scale)
    lo_bad = (lam < -tol) & (z > lo + tol * scale)
    return not bool(np.any(up_bad | lo_bad))


@dataclass
class SoftRows:
    """Slack structure of a condensed QP: which rows are soft and their weights (2.58).

    Attributes:
        rows: index of each soft row among the QP's constraint rows.
        Zl, Zu, zl, zu: L2 / L1 weights of the lower / upper slack of each soft row.
        reg: quadratic regularisation added to every slack (pure L1 slacks).
    """

    rows: np.ndarray
    Zl: np.ndarray
    Zu: np.ndarray
    zl: np.ndarray
    zu: np.ndarray
    reg: float = 0.0

    @property
    def n(self) -> int:
        return int(self.rows.size)

    @classmethod
    def empty(cls) -> SoftRows:
        z = np.zeros(0)
        return cls(np.zeros(0, dtype=int), z, z, z, z)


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

    def reset(self) -> None:
        """Forget the warm start: the next solve sets OSQP up afresh (bit-identical replays)."""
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

    def reset(self) -> None:
        """Forget the warm start: the next solve sets OSQP up afresh (bit-identical replays)."""
        self._solver = None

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
