"""Optimal control problem description (multiple-shooting NLP (2.17), slacks (2.58)).

:class:`OCP` is a validated container with acados option names. It describes

.. math::

    \\min \\; \\sum_{i=0}^{N-1} \\tfrac12 \\|y(x_i,u_i,p_i) - \\tilde y_i\\|_W^2
          + \\tfrac12 \\|y_e(x_N,p_N) - \\tilde y_N\\|_{W_e}^2 + \\text{slack penalties (2.58c,d)}

subject to ``x_0 = x0`` (2.17b), ``x_{i+1} = F(x_i, u_i, p_i)`` with ERK4 (2.17c),
``lbu <= u_i <= ubu`` (2.17e), ``lbx <= x_i[idxbx] <= ubx`` on stages ``1..N`` (2.17d),
``lh <= h(x_i,u_i,p_i) <= uh`` on ``0..N-1`` (2.17f) and ``lh_e <= h_e(x_N,p_N) <= uh_e``
(2.17g). The subsets ``idxsbx`` (of ``idxbx``), ``idxsh`` (of ``h``) and ``idxsh_e``
(of ``h_e``) are soft: lower/upper slacks ``sl, su >= 0`` relax them and are penalised
with ``0.5 Zl sl^2 + zl sl + 0.5 Zu su^2 + zu su`` (thesis eq. (2.58)); ``Z`` is the L2,
``z`` the L1 (exact) penalty.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from typing import Any

import casadi as ca
import numpy as np

from nmpc_gym._rebuild import Rebuildable, _rebuild
from nmpc_gym._validate import as_int
from nmpc_gym.models.base import MAX_DT, MAX_SUBSTEPS, Model, erk4

__all__ = ["OCP"]

_OPTIONS = (
    "N", "dt", "steps", "W", "W_e", "yref", "yref_e", "cost_y_expr", "cost_y_expr_e",
    "n_p", "p", "lbu", "ubu", "lbx", "ubx", "idxbx", "con_h_expr", "lh", "uh",
    "con_h_expr_e", "lh_e", "uh_e", "idxsbx", "idxsh", "idxsh_e",
    "Zl", "Zu", "zl", "zu", "Zl_e", "Zu_e", "zl_e", "zu_e", "name",
)  # fmt: skip


#: Options that are sizes, with their upper bounds (issue 14: bounded work).
_SIZES = {"N": 10_000, "steps": MAX_SUBSTEPS, "n_p": 100_000}
#: Largest |finite entry| of a numeric option (weights, references, bounds, parameters):
#: the QP data stay far from overflow.
_MAX_ENTRY = 1e12


class OCP(Rebuildable):
    """A multiple-shooting OCP for a :class:`~nmpc_gym.models.Model` or a CasADi ``f``.

    Args:
        model: a :class:`nmpc_gym.models.Model`, or a :class:`casadi.Function`
            ``f(x, u)`` / ``f(x, u, p)`` returning ``xdot`` (continuous time).
        **options: acados-style options (all validated; an unknown name raises):

            * ``N`` (int, default 20), ``dt`` (float, or array of ``N`` interval
              lengths [s]; default 0.01), ``steps`` (ERK4 sub-steps per interval, 1).
            * ``W`` (ny x ny PSD, default identity), ``W_e`` (ny_e x ny_e PSD, default
              identity); a 1-D array means a diagonal.
            * ``yref`` ((N, ny) or (ny,) broadcast; default 0), ``yref_e`` ((ny_e,)).
            * ``cost_y_expr(x, u, p)`` / ``cost_y_expr_e(x, p)``: nonlinear LS outputs
              (CasADi SX expressions); default linear ``y = (x, u)`` and ``y_e = x``.
            * ``n_p`` (number of stage parameters), ``p`` ((N+1, n_p) or (n_p,)).
            * ``lbu``, ``ubu`` (default ``model.u_min`` / ``model.u_max``; for a bare
              CasADi ``f``: unbounded).
            * ``idxbx``, ``lbx``, ``ubx``: bounds on ``x[idxbx]`` on stages ``1..N``.
            * ``con_h_expr(x, u, p)``, ``lh``, ``uh``; ``con_h_expr_e(x, p)``,
              ``lh_e``, ``uh_e``.
            * ``idxsbx`` (indices into ``idxbx``), ``idxsh`` (into ``h``), ``idxsh_e``
              (into ``h_e``): soft constraints.
            * ``Zl, Zu, zl, zu``: penalties of the stage soft constraints, length
              ``ns = len(idxsbx) + len(idxsh)`` (a scalar broadcasts); ``Zl_e, ...``
              for the terminal ones (``len(idxsbx) + len(idxsh_e)``; default: the
              stage weights of the soft state bounds, required if ``idxsh_e``).
            * ``name`` (str), used for generated code.

    Raises:
        ValueError: naming the field and what was expected, for an unknown option, a
            wrong shape, a non-PSD weight, an index out of range, ``lb > ub``,
            negative slack weights or non-finite numbers.

    Example:
        >>> from nmpc_gym.models import Pendubot
        >>> ocp = OCP(Pendubot(), N=10, dt=0.002, W=[3, 3, 1, 1, 5], W_e=[3, 3, 1, 1])
        >>> ocp.nx, ocp.nu, ocp.ny, ocp.yref.shape
        (4, 1, 5, (10, 5))
    """

    #: Largest horizon accepted (the problem data grow with N, the condensed QP with N^2).
    MAX_N = 10_000

    def __init__(self, model: Model | ca.Function, **options: Any) -> None:
        unknown = sorted(set(options) - set(_OPTIONS))
        if unknown:
            raise ValueError(f"OCP: unknown option(s) {unknown}; known options: {list(_OPTIONS)}")
        # issue 14: types and sizes first (TypeError for non-numbers, bounded work)
        for key, val in options.items():
            if key != "name" and not key.endswith("_expr") and not key.endswith("_expr_e"):
                if isinstance(val, str | bytes | dict | set) or (val is None and key in _SIZES):
                    raise TypeError(f"OCP.{key}: expected numbers, got {val!r}")
        for key, hi in _SIZES.items():
            if key in options:
                as_int(f"OCP.{key}", options[key], 1 if key != "n_p" else 0, hi)
        for key, val in options.items():
            if key in _SIZES or key == "name" or "expr" in key or key.startswith("idx"):
                continue
            if isinstance(val, complex | np.complexfloating) or (
                isinstance(val, np.ndarray) and val.dtype.kind == "c"
            ):
                raise TypeError(f"OCP.{key}: expected real numbers, got {val!r}")
            try:
                arr = np.asarray(val, dtype=float)
            except OverflowError as exc:
                raise ValueError(f"OCP.{key}: an entry is too large for a float") from exc
            except (TypeError, ValueError):
                continue  # the field's own check below names what was expected
            big = np.abs(arr[np.isfinite(arr)])
            limit = MAX_DT if key == "dt" else _MAX_ENTRY
            if big.size and float(big.max()) > limit:
                raise ValueError(
                    f"OCP.{key}: finite entries must be within +-{limit:g} (inf for no bound), "
                    f"got {float(big.max()):g}"
                )
        if "name" in options and not isinstance(options["name"], str):
            raise TypeError(f"OCP.name: expected a string, got {options['name']!r}")
        if "name" in options and not re.fullmatch(r"[A-Za-z](?:_?[A-Za-z0-9])*", options["name"]):
            raise ValueError(
                "OCP.name: expected a C identifier (an ASCII letter, then letters, digits and "
                f"single underscores), got {options['name']!r}"
            )
        self.model = model
        default_name = model.name() if isinstance(model, ca.Function) else model.name
        self.name = str(options.get("name", default_name))
        if not self.name.isidentifier():
            raise ValueError(f"OCP.name: expected a C identifier, got {self.name!r}")
        self._build_symbols(model, options.get("n_p"))
        nx, nu = self.nx, self.nu

        # -- horizon ------------------------------------------------------------------
        N = options.get("N", 20)
        if not isinstance(N, (int, np.integer)) or isinstance(N, bool) or N < 1:
            raise ValueError(f"OCP.N: expected a positive integer, got {N!r}")
        self.N = int(N)
        dt = np.asarray(options.get("dt", 0.01), dtype=float)
        if dt.ndim == 0:
            dt = np.full(self.N, float(dt))
        if dt.shape != (self.N,) or not np.all(np.isfinite(dt)) or np.any(dt <= 0):
            raise ValueError(
                f"OCP.dt: expected a positive number or {self.N} positive interval lengths, "
                f"got {options.get('dt')!r}"
            )
        self.dt = dt
        steps = options.get("steps", 1)
        if not isinstance(steps, (int, np.integer)) or isinstance(steps, bool) or steps < 1:
            raise ValueError(f"OCP.steps: expected a positive integer, got {steps!r}")
        self.steps = int(steps)

        # -- cost ---------------------------------------------------------------------
        self.cost_y_expr = options.get("cost_y_expr")
        self.cost_y_expr_e = options.get("cost_y_expr_e")
        self.y_expr = self._expr("cost_y_expr", self.cost_y_expr, ca.vertcat(self.x, self.u))
        self.y_expr_e = self._expr("cost_y_expr_e", self.cost_y_expr_e, self.x, terminal=True)
        self.ny = self.y_expr.numel()
        self.ny_e = self.y_expr_e.numel()
        self.W = _weight("W", options.get("W"), self.ny)
        self.W_e = _weight("W_e", options.get("W_e"), self.ny_e)
        self.yref = _stagewise("yref", options.get("yref"), self.N, self.ny)
        self.yref_e = _vector("yref_e", options.get("yref_e", np.zeros(self.ny_e)), self.ny_e)

        # -- parameters -------------------------------------------------------------------
        self.p = _stagewise("p", options.get("p"), self.N + 1, self.n_p)

        # -- input bounds ---------------------------------------------------------------
        u_min = getattr(model, "u_min", np.full(nu, -np.inf))
        u_max = getattr(model, "u_max", np.full(nu, np.inf))
        self.lbu = _vector("lbu", options.get("lbu", u_min), nu, allow_inf=True)
        self.ubu = _vector("ubu", options.get("ubu", u_max), nu, allow_inf=True)
        _check_order("lbu", "ubu", self.lbu, self.ubu)

        # -- state bounds -------------------------------------------------------------------
        self.idxbx = _indices("idxbx", options.get("idxbx", []), nx, "nx")
        if len(set(self.idxbx.tolist())) != len(self.idxbx):
            raise ValueError(f"OCP.idxbx: indices must be distinct, got {self.idxbx.tolist()}")
        nbx = len(self.idxbx)
        self.lbx = _vector("lbx", options.get("lbx", np.full(nbx, -np.inf)), nbx, allow_inf=True)
        self.ubx = _vector("ubx", options.get("ubx", np.full(nbx, np.inf)), nbx, allow_inf=True)
        _check_order("lbx", "ubx", self.lbx, self.ubx)

        # -- nonlinear constraints ---------------------------------------------------------
        self.con_h_expr = options.get("con_h_expr")
        self.con_h_expr_e = options.get("con_h_expr_e")
        self.h_expr = self._expr("con_h_expr", self.con_h_expr, ca.SX(0, 1))
        self.h_expr_e = self._expr("con_h_expr_e", self.con_h_expr_e, ca.SX(0, 1), terminal=True)
        nh, nh_e = self.h_expr.numel(), self.h_expr_e.numel()
        self.lh = _vector("lh", options.get("lh", np.full(nh, -np.inf)), nh, allow_inf=True)
        self.uh = _vector("uh", options.get("uh", np.full(nh, np.inf)), nh, allow_inf=True)
        _check_order("lh", "uh", self.lh, self.uh)
        self.lh_e = _vector(
            "lh_e", options.get("lh_e", np.full(nh_e, -np.inf)), nh_e, allow_inf=True
        )
        self.uh_e = _vector(
            "uh_e", options.get("uh_e", np.full(nh_e, np.inf)), nh_e, allow_inf=True
        )
        _check_order("lh_e", "uh_e", self.lh_e, self.uh_e)

        # -- soft constraints (2.58) ---------------------------------------------------------
        self.idxsbx = _indices("idxsbx", options.get("idxsbx", []), nbx, "len(idxbx)")
        self.idxsh = _indices("idxsh", options.get("idxsh", []), nh, "nh")
        self.idxsh_e = _indices("idxsh_e", options.get("idxsh_e", []), nh_e, "nh_e")
        for name in ("idxsbx", "idxsh", "idxsh_e"):
            idx = getattr(self, name)
            if len(set(idx.tolist())) != len(idx):
                raise ValueError(f"OCP.{name}: indices must be distinct, got {idx.tolist()}")
        ns = len(self.idxsbx) + len(self.idxsh)
        ns_e = len(self.idxsbx) + len(self.idxsh_e)
        nsbx = len(self.idxsbx)
        for key in ("Zl", "Zu", "zl", "zu"):
            val = _slack_weight(key, options.get(key, np.zeros(ns) if ns == 0 else None), ns)
            setattr(self, key, val)
            key_e = key + "_e"
            if options.get(key_e) is None:
                if len(self.idxsh_e) and ns_e:
                    raise ValueError(
                        f"OCP.{key_e}: required ({ns_e} weights) because idxsh_e is given"
                    )
                default_e = val[:nsbx]
            else:
                default_e = options[key_e]
            setattr(self, key_e, _slack_weight(key_e, default_e, ns_e))
        for side in ("l", "u"):
            for suffix in ("", "_e"):
                Z, z = getattr(self, f"Z{side}{suffix}"), getattr(self, f"z{side}{suffix}")
                if np.any((Z == 0) & (z == 0)):
                    raise ValueError(
                        f"OCP.Z{side}{suffix}/z{side}{suffix}: each soft constraint needs a "
                        "positive L2 or L1 weight (both zero leaves the slack unbounded)"
                    )

    # ------------------------------------------------------------------------ helpers
    def _build_symbols(self, model: Any, n_p: Any) -> None:
        if isinstance(model, Model):
            self.x, self.u = model.x, model.u
            self.nx, self.nu = model.nx, model.nu
            f_in = 2
            self._f = model.f
        elif isinstance(model, ca.Function):
            if model.n_in() not in (2, 3) or model.n_out() != 1:
                raise ValueError(
                    "OCP.model: a CasADi Function must be f(x, u) or f(x, u, p) -> xdot, "
                    f"got {model.n_in()} inputs and {model.n_out()} outputs"
                )
            self.nx, self.nu = model.size1_in(0), model.size1_in(1)
            if model.size1_out(0) != self.nx:
                raise ValueError(
                    f"OCP.model: xdot has {model.size1_out(0)} rows, expected nx={self.nx}"
                )
            self.x, self.u = ca.SX.sym("x", self.nx), ca.SX.sym("u", self.nu)
            f_in = model.n_in()
            self._f = model
        else:
            raise ValueError(
                "OCP.model: expected an nmpc_gym Model or a casadi.Function, "
                f"got {type(model).__name__}"
            )
        n_f = model.size1_in(2) if f_in == 3 else 0
        if n_p is None:
            n_p = n_f
        if not isinstance(n_p, (int, np.integer)) or n_p < 0 or n_p < n_f:
            raise ValueError(
                f"OCP.n_p: expected an integer >= {n_f} (parameters of f), got {n_p!r}"
            )
        self.n_p = int(n_p)
        self.pp = ca.SX.sym("p", self.n_p)
        args = [self.x, self.u] + ([self.pp[:n_f]] if f_in == 3 else [])
        self.f_expl_expr = self._f(*args)

    def __reduce__(self) -> tuple:
        """Pickle as the constructor's options, with user callables (``cost_y_expr``,
        ``con_h_expr``, ... often lambdas) replaced by the CasADi functions of the
        expressions they produced (CasADi functions pickle; see :mod:`nmpc_gym._rebuild`)."""
        args, options = self.__dict__["_rebuild_args"]
        options = dict(options)
        stage, term = [self.x, self.u, self.pp], [self.x, self.pp]
        for key, expr, syms in (
            ("cost_y_expr", self.y_expr, stage),
            ("cost_y_expr_e", self.y_expr_e, term),
            ("con_h_expr", self.h_expr, stage),
            ("con_h_expr_e", self.h_expr_e, term),
        ):
            if options.get(key) is not None:
                options[key] = ca.Function(key, syms, [expr])
        return (_rebuild, (type(self), args, options), self._runtime_state())

    def _expr(
        self, name: str, fn: Callable | None, default: ca.SX, terminal: bool = False
    ) -> ca.SX:
        if fn is None:
            return default
        try:
            expr = fn(self.x, self.pp) if terminal else fn(self.x, self.u, self.pp)
            expr = ca.SX(expr) if not isinstance(expr, ca.SX) else expr
        except Exception as exc:  # user code: report which field failed
            raise ValueError(f"OCP.{name}: could not evaluate it on SX symbols: {exc}") from exc
        if expr.size2() != 1:
            expr = ca.vec(expr)
        syms = [self.x, self.pp] if terminal else [self.x, self.u, self.pp]
        free = ca.symvar(expr)
        allowed = {s.name() for v in syms for s in ca.symvar(v)}
        stray = [s.name() for s in free if s.name() not in allowed]
        if stray:
            raise ValueError(f"OCP.{name}: depends on unknown symbols {stray}")
        if terminal and ca.depends_on(expr, self.u):
            raise ValueError(f"OCP.{name}: a terminal expression must not depend on u")
        return expr

    @property
    def nbx(self) -> int:
        """Number of bounded state components."""
        return len(self.idxbx)

    @property
    def nh(self) -> int:
        """Number of nonlinear path constraints."""
        return self.h_expr.numel()

    @property
    def nh_e(self) -> int:
        """Number of nonlinear terminal constraints."""
        return self.h_expr_e.numel()

    def constraint_rows(self) -> list[tuple[int, int, tuple[float, float, float, float] | None]]:
        """The constraint rows of the NLP: ``(stage, row, soft weights or None)``.

        Row ``j`` of stage ``k < N`` is ``(x[idxbx], h(x, u, p))[j]``, of stage ``N``
        ``(x[idxbx], h_e(x, p))[j]``; stage 0 has no state-bound rows (``x_0`` is
        fixed, (2.17d)). Soft rows carry ``(Zl, Zu, zl, zu)`` (2.58).
        """
        nbx, nsbx = self.nbx, len(self.idxsbx)
        rows: list[tuple[int, int, tuple[float, float, float, float] | None]] = []
        for k in range(self.N + 1):
            terminal = k == self.N
            sfx = "_e" if terminal else ""
            soft: dict[int, int] = {}
            if k > 0:
                soft.update({int(j): s for s, j in enumerate(self.idxsbx)})
            idxsh = self.idxsh_e if terminal else self.idxsh
            soft.update({nbx + int(j): nsbx + s for s, j in enumerate(idxsh)})
            for j in range(nbx + (self.nh_e if terminal else self.nh)):
                if k == 0 and j < nbx:
                    continue
                w = None
                if j in soft:
                    s = soft[j]
                    w = tuple(float(getattr(self, n + sfx)[s]) for n in ("Zl", "Zu", "zl", "zu"))
                rows.append((k, j, w))  # type: ignore[arg-type]
        return rows

    def soft_slots(self) -> tuple[np.ndarray, np.ndarray, int]:
        """Where each soft row's slack goes in the stage layout of the results.

        Returns ``(stage, col, ns_max)``: soft row ``i`` (in :meth:`constraint_rows`
        order) is slack ``[stage[i], col[i]]`` of the ``(N+1, ns_max)`` arrays ``sl`` /
        ``su`` of :class:`~nmpc_gym.nmpc.RTIResult` and :class:`~nmpc_gym.nmpc.IpoptResult`
        (``col`` counts the stage's soft rows in order; zero-padded where a stage has
        fewer).
        """
        stage = np.array([k for k, _, w in self.constraint_rows() if w is not None], dtype=int)
        col = np.zeros(stage.size, dtype=int)
        for k in range(self.N + 1):
            sel = np.nonzero(stage == k)[0]
            col[sel] = np.arange(sel.size)
        ns_max = max(len(self.Zl), len(self.Zl_e), 1) if stage.size else 0
        return stage, col, ns_max

    def discrete_dynamics(self) -> ca.Function:
        """ERK4 map ``F(x, u, p, dt) -> x_next`` over one interval (2.17c), ``steps`` sub-steps."""
        dt = ca.SX.sym("dt")
        f = ca.Function("f", [self.x, self.u, self.pp], [self.f_expl_expr])
        x = erk4(f, self.x, self.u, dt, self.steps, p=self.pp)
        return ca.Function(
            "F_" + self.name, [self.x, self.u, self.pp, dt], [x], ["x", "u", "p", "dt"], ["x_next"]
        )

    def __repr__(self) -> str:
        return (
            f"OCP(name={self.name!r}, N={self.N}, nx={self.nx}, nu={self.nu}, ny={self.ny}, "
            f"nbx={self.nbx}, nh={self.nh}, nh_e={self.nh_e}, soft={len(self.Zl)}/{len(self.Zl_e)})"
        )


# ---------------------------------------------------------------------------- checks
def _as_float(name: str, value: Any) -> np.ndarray:
    try:
        return np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"OCP.{name}: expected numbers, got {value!r}") from exc


def _vector(name: str, value: Any, n: int, allow_inf: bool = False) -> np.ndarray:
    arr = _as_float(name, value)
    if arr.ndim == 0 and n >= 1:
        arr = np.full(n, float(arr))
    arr = arr.reshape(-1) if arr.ndim <= 1 or arr.squeeze().ndim <= 1 else arr
    if arr.shape != (n,):
        raise ValueError(f"OCP.{name}: expected shape ({n},), got shape {np.shape(value)}")
    bad = np.isnan(arr) if allow_inf else ~np.isfinite(arr)
    if np.any(bad):
        raise ValueError(
            f"OCP.{name}: must be {'not NaN' if allow_inf else 'finite'}, got {arr.tolist()}"
        )
    return arr


def _stagewise(name: str, value: Any, rows: int, n: int) -> np.ndarray:
    if value is None:
        return np.zeros((rows, n))
    arr = _as_float(name, value)
    if arr.ndim <= 1 and arr.size == n:
        arr = np.tile(arr.reshape(1, n), (rows, 1))
    if arr.shape != (rows, n):
        raise ValueError(
            f"OCP.{name}: expected shape ({rows}, {n}) or ({n},), got shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"OCP.{name}: must be finite")
    return arr


def _weight(name: str, value: Any, n: int) -> np.ndarray:
    if value is None:
        return np.eye(n)
    arr = _as_float(name, value)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.ndim == 1:
        if arr.shape != (n,):
            raise ValueError(
                f"OCP.{name}: expected {n} diagonal entries or ({n}, {n}), got shape {arr.shape}"
            )
        arr = np.diag(arr)
    if arr.shape != (n, n):
        raise ValueError(f"OCP.{name}: expected shape ({n}, {n}), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"OCP.{name}: must be finite")
    if not np.allclose(arr, arr.T, rtol=1e-10, atol=1e-12 * max(1.0, np.abs(arr).max())):
        raise ValueError(f"OCP.{name}: must be symmetric")
    lam_min = np.linalg.eigvalsh(arr).min() if n else 0.0
    if lam_min < -1e-10 * max(1.0, np.abs(arr).max()):
        raise ValueError(
            f"OCP.{name}: must be positive semidefinite, smallest eigenvalue {lam_min:.3g}"
        )
    return 0.5 * (arr + arr.T)


def _indices(name: str, value: Any, n: int, what: str) -> np.ndarray:
    arr = np.asarray(value)
    if arr.size == 0:
        return np.zeros(0, dtype=int)
    if arr.ndim != 1 or not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(f"OCP.{name}: expected a 1-D list of integers, got {value!r}")
    if np.any(arr < 0) or np.any(arr >= n):
        raise ValueError(f"OCP.{name}: indices must be in [0, {what}={n}), got {arr.tolist()}")
    return arr.astype(int)


def _check_order(lname: str, uname: str, lb: np.ndarray, ub: np.ndarray) -> None:
    bad = np.nonzero(lb > ub)[0]
    if bad.size:
        raise ValueError(
            f"OCP.{lname}/{uname}: infeasible bounds, {lname} > {uname} at index {bad.tolist()}"
        )


def _slack_weight(name: str, value: Any, n: int) -> np.ndarray:
    if value is None:
        raise ValueError(f"OCP.{name}: required ({n} weights) because soft constraints are given")
    arr = _vector(name, value, n)
    if np.any(arr < 0):
        raise ValueError(f"OCP.{name}: slack weights must be >= 0, got {arr.tolist()}")
    return arr
