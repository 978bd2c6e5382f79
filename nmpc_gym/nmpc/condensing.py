"""Full condensing of the multiple-shooting QP (thesis sec. 2.4.1), O(N^2).

The states are eliminated through the linearised continuity constraints (2.36c),
``dx_{k+1} = A_k dx_k + B_k du_k + c_k``. Appending the constant 1 to the state,
``xt_k = (dx_k, 1)``, turns them into the homogeneous recursion
``xt_{k+1} = At_k xt_k + Bt_k du_k`` with ``At_k = [[A_k, c_k], [0, 1]]``,
``Bt_k = [B_k; 0]``, and the Gauss-Newton stage cost (2.57) into the quadratic form
``Qt_k = [[Q_k, q_k], [q_k^T, 0]]``, ``St_k = [S_k, r_k]``, ``R_k``. In the condensed
variables ``zt = (dx_0, 1, du_0, ..., du_{N-1})`` the state is ``xt_k = T_k zt`` with
``T_0 = I`` (on the first ``nx + 1`` columns) and ``T_{k+1} = At_k T_k + Bt_k E_k``.

With the backward Lyapunov recursion ``P_N = Qt_N``, ``P_k = Qt_k + At_k^T P_{k+1} At_k``
the condensed Hessian rows are (derived from ``sum_k T_k^T Qt_k T_k`` by telescoping)::

    H[u_k, u_k]         = R_k + Bt_k^T P_{k+1} Bt_k
    H[u_k, (xt_0, u_<k)] = (Bt_k^T P_{k+1} At_k + St_k) T_k

so the work is ``O(N^2 nx^2 nu)`` (forward ``T`` recursion) plus ``O(N nx^3)``. The
column of the constant gives the gradient, the ``dx_0`` columns the dependence on the
initial state, which only enters in the feedback phase (initial value embedding).

Three implementations with identical arithmetic: :func:`condense_sx` builds a CasADi SX
function (structural zeros keep it ``O(N^2)``; fused with the stage functions and
compiled it runs in microseconds for small problems, but its C code and compile time
grow as ``O(N^2)``), :class:`NumpyCondenser` works on preallocated arrays, and
:class:`CCondenser` runs the same recursions in a small hand-written C kernel
(``condense_kernel.c``, compiled once per problem dimension, horizon at run time)
that writes the condensed QP straight into the solver's arrays. The C kernel also
holds an unconstrained Riccati sweep (:meth:`CCondenser.riccati`) used by the solver
as an exact shortcut when no inequality is active.
"""

from __future__ import annotations

import ctypes
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

__all__ = [
    "CONDENSED_OUTPUTS",
    "CCondenser",
    "CasadiEntry",
    "NumpyCondenser",
    "condense_sx",
    "sx_condensing_ops",
]

KERNEL_SOURCE = Path(__file__).with_name("condense_kernel.c")

CONDENSED_OUTPUTS = ("Huu", "Hux", "gu", "Gu", "Gx", "gc", "T")


def sx_condensing_ops(N: int, nx: int, nu: int, ng: int, ng_e: int) -> int:
    """Rough number of scalar multiply-adds of the condensing (to choose SX vs numpy)."""
    a = nx + 1
    forward = sum(a * a * (a + k * nu) for k in range(N))
    backward = N * 2 * a**3
    rows = sum(nu * a * (a + k * nu) for k in range(N))
    cons = sum(ng * nx * (a + k * nu) for k in range(N)) + ng_e * nx * (a + N * nu)
    return forward + backward + rows + cons


def condense_sx(N: int, nx: int, nu: int, ng: int, ng_e: int) -> ca.Function:
    """SX condensing function of the stage blocks (see module docstring).

    Inputs: ``M (nx, N*(nx+nu+1))``, ``H (nw, N*nw)``, ``g (nw, N)``, ``C (ng, N*nw)``,
    ``v (ng, N)``, ``H_e (nx, nx)``, ``g_e (nx,)``, ``C_e (ng_e, nx)``, ``v_e (ng_e,)``.
    Outputs: ``Huu (N nu, N nu)``, ``Hux (N nu, nx)``, ``gu (N nu,)``, ``Gu (nr, N nu)``,
    ``Gx (nr, nx)``, ``gc (nr,)`` with ``nr = N ng + ng_e`` (constraint rows
    ``v + Gx dx_0 + Gu du``), and ``T ((N+1) nx, nx+1+N nu)`` (``dx_k`` from ``zt``).
    """
    nw = nx + nu
    nzt = nx + 1 + N * nu
    M = ca.SX.sym("M", nx, N * (nw + 1))
    H = ca.SX.sym("H", nw, N * nw)
    g = ca.SX.sym("g", nw, N)
    C = ca.SX.sym("C", ng, N * nw)
    v = ca.SX.sym("v", ng, N)
    He = ca.SX.sym("H_e", nx, nx)
    ge = ca.SX.sym("g_e", nx)
    Ce = ca.SX.sym("C_e", ng_e, nx)
    ve = ca.SX.sym("v_e", ng_e)

    def pk(k: int) -> int:
        return nx + 1 + k * nu

    At, Bt = [], []
    T = [ca.SX(nx + 1, nzt)]
    T[0][:, : nx + 1] = ca.SX.eye(nx + 1)
    for k in range(N):
        Mk = M[:, k * (nw + 1) : (k + 1) * (nw + 1)]
        A_aug = ca.SX(nx + 1, nx + 1)
        A_aug[:nx, :nx] = Mk[:, :nx]
        A_aug[:nx, nx] = Mk[:, nw]
        A_aug[nx, nx] = 1
        B_aug = ca.vertcat(Mk[:, nx:nw], ca.SX(1, nu))
        At.append(A_aug)
        Bt.append(B_aug)
        Tn = A_aug @ T[k]
        Tn[:, pk(k) : pk(k) + nu] = B_aug
        T.append(Tn)

    P = ca.blockcat([[He, ge], [ge.T, ca.SX(1, 1)]])
    rows: list[ca.SX] = [None] * N  # type: ignore[list-item]
    diag: list[ca.SX] = [None] * N  # type: ignore[list-item]
    for k in reversed(range(N)):
        Hk = H[:, k * nw : (k + 1) * nw]
        gk = g[:, k]
        Q, S, R = Hk[:nx, :nx], Hk[nx:, :nx], Hk[nx:, nx:]
        q, r = gk[:nx], gk[nx:]
        BtP = Bt[k].T @ P
        K = BtP @ At[k] + ca.horzcat(S, r)
        D = R + BtP @ Bt[k]
        row = K @ T[k]
        row[:, pk(k) : pk(k) + nu] = D
        rows[k], diag[k] = row, D
        P = ca.blockcat([[Q, q], [q.T, ca.SX(1, 1)]]) + At[k].T @ P @ At[k]
    Hrows = ca.vertcat(*rows)
    L = Hrows[:, nx + 1 :]
    Huu = L + L.T - ca.diagcat(*diag)

    grows = []
    for k in range(N):
        Ck = C[:, k * nw : (k + 1) * nw]
        rk = Ck[:, :nx] @ T[k][:nx, :]
        rk[:, pk(k) : pk(k) + nu] = Ck[:, nx:]
        rk[:, nx] = rk[:, nx] + v[:, k]
        grows.append(rk)
    re = Ce @ T[N][:nx, :]
    re[:, nx] = re[:, nx] + ve
    grows.append(re)
    G = ca.vertcat(*grows)
    Tout = ca.vertcat(*[Tk[:nx, :] for Tk in T])
    outs = [Huu, Hrows[:, :nx], Hrows[:, nx], G[:, nx + 1 :], G[:, :nx], G[:, nx], Tout]
    return ca.Function(
        "condense",
        [M, H, g, C, v, He, ge, Ce, ve],
        [ca.densify(o) for o in outs],
        ["M", "H", "g", "C", "v", "H_e", "g_e", "C_e", "v_e"],
        list(CONDENSED_OUTPUTS),
    )


class NumpyCondenser:
    """The same condensing on preallocated numpy arrays (for long horizons).

    Args:
        N, nx, nu, ng, ng_e: dimensions (horizon, state, input, stage / terminal rows).

    :meth:`__call__` takes the stage blocks as stacked arrays ``M (N, nx, nw+1)``,
    ``H (N, nw, nw)``, ``g (N, nw)``, ``C (N, ng, nw)``, ``v (N, ng)`` and the terminal
    ``H_e, g_e, C_e, v_e`` and returns a dict with the :data:`CONDENSED_OUTPUTS`.
    Two Python-level loops of ``N`` iterations remain (forward ``T``, backward ``P``);
    everything else is batched.
    """

    def __init__(self, N: int, nx: int, nu: int, ng: int, ng_e: int) -> None:
        self.N, self.nx, self.nu, self.ng, self.ng_e = N, nx, nu, ng, ng_e
        a = nx + 1
        self.nzt = nzt = nx + 1 + N * nu
        self.p = [nx + 1 + k * nu for k in range(N)]
        self.T = np.zeros((N + 1, a, nzt))
        self.T[0, :, :a] = np.eye(a)
        self.T[:, nx, nx] = 1.0
        self.At = np.zeros((N, a, a))
        self.At[:, nx, nx] = 1.0
        self.P = np.zeros((N + 1, a, a))
        self.Qt = np.zeros((N, a, a))
        self.St = np.zeros((N, nu, a))
        self.Y = np.zeros((a, a))
        k = np.arange(N)[:, None, None]
        self._bk = np.broadcast_to(k, (N, nx, nu))
        self._bi = np.broadcast_to(np.arange(nx)[None, :, None], (N, nx, nu))
        self._bj = np.asarray(self.p)[:, None, None] + np.arange(nu)[None, None, :]
        self._bj = np.broadcast_to(self._bj, (N, nx, nu))
        self._ri = np.broadcast_to(np.arange(nu)[None, :, None], (N, nu, nu))
        self._rj = np.broadcast_to(self._bj[:, :1, :], (N, nu, nu))
        self._rk = np.broadcast_to(k, (N, nu, nu))
        self._ci = np.broadcast_to(np.arange(ng)[None, :, None], (N, ng, nu))
        self._cj = np.broadcast_to(self._bj[:, :1, :], (N, ng, nu))
        self._ck = np.broadcast_to(k, (N, ng, nu))
        blk = np.arange(N * nu).reshape(N, nu)
        self._di = np.broadcast_to(blk[:, :, None], (N, nu, nu))
        self._dj = np.broadcast_to(blk[:, None, :], (N, nu, nu))
        self.Ge = np.zeros((ng_e, nzt))

    def __call__(
        self,
        M: np.ndarray,
        H: np.ndarray,
        g: np.ndarray,
        C: np.ndarray,
        v: np.ndarray,
        He: np.ndarray,
        ge: np.ndarray,
        Ce: np.ndarray,
        ve: np.ndarray,
    ) -> dict[str, np.ndarray]:
        N, nx, nu = self.N, self.nx, self.nu
        nw = nx + nu
        At, T, P = self.At, self.T, self.P
        At[:, :nx, :nx] = M[:, :, :nx]
        At[:, :nx, nx] = M[:, :, nw]
        T[self._bk + 1, self._bi, self._bj] = M[:, :, nx:nw]
        for k, pk in enumerate(self.p):  # forward: T_{k+1} = At_k T_k (+ Bt_k E_k, set above)
            np.matmul(At[k], T[k, :, :pk], out=T[k + 1, :, :pk])
        Qt, St = self.Qt, self.St
        Qt[:, :nx, :nx] = H[:, :nx, :nx]
        Qt[:, :nx, nx] = g[:, :nx]
        Qt[:, nx, :nx] = g[:, :nx]
        St[:, :, :nx] = H[:, nx:, :nx]
        St[:, :, nx] = g[:, nx:]
        P[N, :nx, :nx] = He
        P[N, :nx, nx] = ge
        P[N, nx, :nx] = ge
        Y = self.Y
        for k in range(N - 1, -1, -1):  # backward Lyapunov recursion
            np.matmul(P[k + 1], At[k], out=Y)
            np.matmul(At[k].T, Y, out=P[k])
            P[k] += Qt[k]
        B = M[:, :, nx:nw]
        BtP = np.matmul(B.transpose(0, 2, 1), P[1:, :nx, :])
        K = np.matmul(BtP, At) + St
        D = H[:, nx:, nx:] + np.matmul(BtP[:, :, :nx], B)
        rows = np.matmul(K, T[:N])
        rows[self._rk, self._ri, self._rj] = D
        Hrows = rows.reshape(N * nu, self.nzt)
        L = Hrows[:, nx + 1 :]
        Huu = L + L.T
        Huu[self._di, self._dj] -= D
        Gs = np.matmul(C[:, :, :nx], T[:N, :nx, :])
        Gs[self._ck, self._ci, self._cj] = C[:, :, nx:]
        Gs[:, :, nx] += v
        Ge = self.Ge
        np.matmul(Ce, T[N, :nx, :], out=Ge)
        Ge[:, nx] += ve
        G = np.concatenate([Gs.reshape(N * self.ng, self.nzt), Ge])
        return {
            "Huu": Huu,
            "Hux": Hrows[:, :nx],
            "gu": Hrows[:, nx],
            "Gu": G[:, nx + 1 :],
            "Gx": G[:, :nx],
            "gc": G[:, nx],
            "T": T[:, :nx, :].reshape((N + 1) * nx, self.nzt),
        }


class _CondArgs(ctypes.Structure):
    _fields_ = [
        (n, ctypes.c_void_p)
        for n in (
            "M",
            "H",
            "g",
            "C",
            "v",
            "He",
            "ge",
            "Ce",
            "ve",
            "Hqp",
            "Hux",
            "gu",
            "Aqp",
            "Gx",
            "gc",
            "K",
            "kff",
            "work",
        )
    ] + [(n, ctypes.c_long) for n in ("N", "ldh", "lda", "skip")]
    _fields_ += [(n, ctypes.c_void_p) for n in ("wr", "qr", "br", "ufix", "gop", "mu")]
    _fields_ += [(n, ctypes.c_void_p) for n in ("wu", "qu", "Ps", "Ls")]


class _IpmArgs(ctypes.Structure):
    """``ipm_args`` of ``ipm`` in ``condense_kernel.c``."""

    _fields_ = (
        [("nsd", ctypes.c_long)]
        + [(n, ctypes.c_void_p) for n in ("row", "up", "soft", "Z", "z", "lbd", "ubd", "lg", "ug")]
        + [(n, ctypes.c_void_p) for n in ("wu", "qu", "work", "slack")]
        + [("max_iter", ctypes.c_long), ("tol", ctypes.c_double), ("mu_out", ctypes.c_double)]
        + [("start_zero", ctypes.c_long)]
        + [(n, ctypes.c_void_p) for n in ("fix", "act")]
        + [("nact", ctypes.c_long)]
        + [(n, ctypes.c_void_p) for n in ("Ps", "Ls")]
        + [("inexact", ctypes.c_long)]
    )


class _StepArgs(ctypes.Structure):
    """``step_args`` of ``rti_step`` in ``condense_kernel.c``."""

    _ptrs = "x0 X U dx0 dx du rows lbu ubu lg ug cost cost_e out times".split()
    _fields_ = (
        [(n, ctypes.c_void_p) for n in ("prep", "arg", "res", "iw", "w")]
        + [("mem", ctypes.c_long)]
        + [(n, ctypes.c_void_p) for n in _ptrs]
        + [("tol", ctypes.c_double), ("shift", ctypes.c_long)]
    )


class CasadiEntry:
    """The C entry point of a CasADi-generated, compiled function, bound to numpy buffers.

    ``casadi.CodeGenerator`` writes ``int name(const double** arg, double** res,
    casadi_int* iw, double* w, int mem)`` and ``name_work`` (the work sizes); this
    loads the library with ``ctypes``, allocates the work arrays once and binds the
    argument / result pointers to ``args`` / ``res`` (the buffers of a
    :class:`~nmpc_gym._casadi.BufferedFunction` of the same function, so the C kernel
    evaluates into exactly the arrays the Python path reads).

    Raises:
        OSError / AttributeError / ValueError: the library or its symbols cannot be
        used (the caller keeps the Python path).
    """

    def __init__(self, lib: Path, name: str, args: list[np.ndarray], res: list[np.ndarray]):
        self._lib = ctypes.CDLL(str(lib))
        size = getattr(self._lib, f"{name}_casadi_int_size", None)
        if size is not None:
            size.restype = ctypes.c_int
            if int(size()) != 8:
                raise ValueError("CasadiEntry: casadi_int is not 64-bit")
        work = getattr(self._lib, f"{name}_work")
        sz = [ctypes.c_longlong() for _ in range(4)]
        work.argtypes = [ctypes.c_void_p] * 4
        work.restype = ctypes.c_int
        if work(*(ctypes.byref(x) for x in sz)) != 0:
            raise ValueError(f"CasadiEntry: {name}_work failed")
        n_arg, n_res, n_iw, n_w = (int(x.value) for x in sz)
        if n_arg < len(args) or n_res < len(res):
            raise ValueError("CasadiEntry: argument counts do not match")
        for a in (*args, *res):
            if a.dtype != np.float64 or not (a.flags.f_contiguous or a.flags.c_contiguous):
                raise ValueError("CasadiEntry: buffers must be contiguous float64")
        self._keep = (args, res)
        self.arg = (ctypes.c_void_p * max(n_arg, 1))(*(a.ctypes.data for a in args))
        self.res = (ctypes.c_void_p * max(n_res, 1))(*(r.ctypes.data for r in res))
        self.iw = np.zeros(max(n_iw, 1), dtype=np.int64)
        self.w = np.zeros(max(n_w, 1))
        self.mem = 0
        checkout = getattr(self._lib, f"{name}_checkout", None)
        if checkout is not None:
            checkout.restype = ctypes.c_int
            self.mem = int(checkout())
        self.fn = ctypes.cast(getattr(self._lib, name), ctypes.c_void_p).value


def _ptr(a: np.ndarray) -> int:
    if not (a.flags.c_contiguous or a.flags.f_contiguous):
        raise ValueError("CCondenser: arrays must be contiguous")
    if a.dtype != np.float64:
        raise ValueError("CCondenser: arrays must be float64")
    return a.ctypes.data


class CCondenser:
    """Full condensing (and an unconstrained Riccati sweep) in compiled C.

    Args:
        N, nx, nu, ng, ng_e: dimensions.
        stage: the stage blocks as the (column-major) CasADi buffers hold them:
            ``M (nx, N(nw+1))``, ``H (nw, N nw)``, ``g (nw, N)``, ``C (ng, N nw)``,
            ``v (ng, N)``, ``H_e``, ``g_e``, ``C_e (ng_e, nx)``, ``v_e``.
        Hqp: C-ordered ``(nv, nv)`` array; ``Huu`` is written to its leading block.
        Aqp: C-ordered ``(nrA, nv)`` array; ``Gu`` of the rows after the first
            ``skip`` stacked constraint rows is written to its first ``N nu`` columns.
        skip: number of leading constraint rows left out (stage-0 state bounds).
        lib: path of the compiled kernel (:meth:`compile`).

    The arrays are bound once (pointers); every call recomputes from their contents.
    Outputs besides ``Hqp``/``Aqp``: :attr:`Hux` ``(N nu, nx)``, :attr:`gu`,
    :attr:`Gx` ``(nrA, nx)``, :attr:`gc`.
    """

    def __init__(self, N, nx, nu, ng, ng_e, stage, Hqp, Aqp, skip, lib):
        self.N, self.nx, self.nu, self.ng, self.ng_e = N, nx, nu, ng, ng_e
        self._lib = ctypes.CDLL(str(lib))
        d = (ctypes.c_long * 4)()
        self._lib.dims(d)
        if tuple(d) != (nx, nu, ng, ng_e):
            raise ValueError(f"CCondenser: kernel built for {tuple(d)}, need {(nx, nu, ng, ng_e)}")
        nU = N * nu
        nrA = N * ng + ng_e - skip
        if (
            Hqp.shape[0] < nU
            or not Hqp.flags.c_contiguous
            or Aqp.shape[0] != nrA
            or not Aqp.flags.c_contiguous
        ):
            raise ValueError("CCondenser: Hqp / Aqp have the wrong shape or layout")
        self.stage = stage  # keep the buffers alive
        self.Hqp, self.Aqp = Hqp, Aqp
        self.Hux = np.zeros((nU, nx))
        self.gu = np.zeros(nU)
        self.Gx = np.zeros((nrA, nx))
        self.gc = np.zeros(nrA)
        self.K = np.zeros((N, nu, nx))
        self.kff = np.zeros((N, nu))
        self._lib.work_size.restype = ctypes.c_long
        self._lib.work_size.argtypes = [ctypes.c_long]
        self.work = np.zeros(int(self._lib.work_size(N)))
        a = _CondArgs()
        for name, arr in zip(("M", "H", "g", "C", "v", "He", "ge", "Ce", "ve"), stage, strict=True):
            arr = np.asarray(arr)
            setattr(a, name, _ptr(arr) if arr.size else None)
        for name in ("Hux", "gu", "Gx", "gc", "K", "kff", "work"):
            arr = getattr(self, name)
            setattr(a, name, _ptr(arr) if arr.size else None)
        nrow = N * ng + ng_e
        #: row penalties of :meth:`riccati` (``penalised=True``): ``0.5 wr (r - br)^2 +
        #: qr (r - br)`` on each linearised row ``r`` (all ``N ng + ng_e`` rows)
        self.wr, self.qr, self.br = np.zeros(nrow), np.zeros(nrow), np.zeros(nrow)
        #: fixed input steps of :meth:`riccati` (``fixed=True``): NaN = free; and the
        #: cost-to-go gradient w.r.t. each input written by :meth:`forward` (``mu=True``)
        self.ufix = np.full(nU, np.nan)
        self.mu = np.zeros(nU)
        self._gop = np.zeros(N * nu * (nx + nu + 1))
        a.Hqp = _ptr(Hqp)
        a.Aqp = _ptr(Aqp) if Aqp.size else None
        a.N, a.ldh, a.lda, a.skip = N, Hqp.shape[1], max(Aqp.shape[1], 1), skip
        self._args = a
        self._ref = ctypes.byref(a)
        for fn in ("condense", "riccati"):
            getattr(self._lib, fn).argtypes = [ctypes.c_void_p]
            getattr(self._lib, fn).restype = ctypes.c_int
        self._condense = self._lib.condense
        self._riccati = self._lib.riccati
        self._forward = self._lib.forward
        self._forward.argtypes = [ctypes.c_void_p] * 5 + [ctypes.c_int]
        self._forward.restype = ctypes.c_int

    @staticmethod
    def compile(nx: int, nu: int, ng: int, ng_e: int) -> tuple[Path | None, float]:
        """Compile (or find in the cache) the kernel for these dimensions."""
        from nmpc_gym._codegen import compile_c_source

        return compile_c_source(KERNEL_SOURCE, {"NX": nx, "NU": nu, "NG": ng, "NGE": ng_e})

    def condense(self) -> bool:
        """Condense the bound stage blocks; False if an output is not finite."""
        return self._condense(self._ref) == 0

    def riccati(self, penalised: bool = False, fixed: bool = False) -> bool:
        """Unconstrained Riccati backward sweep into :attr:`K`, :attr:`kff`; False if
        a reduced Hessian ``R + B^T P B`` is not positive definite.

        ``penalised``: add the row penalties :attr:`wr`, :attr:`qr`, :attr:`br` to the
        stage costs (eliminated soft-constraint slacks, ``H += C^T W C``,
        ``g += C^T (W (v - b) + q)``). ``fixed``: the inputs with a finite
        :attr:`ufix` are fixed to it (active input bounds: zero gain, the value as
        feed-forward; the free inputs minimise given them), and the gradient operator
        of :attr:`mu` is stored for :meth:`forward`."""
        a = self._args
        if penalised:
            a.wr, a.qr, a.br = _ptr(self.wr), _ptr(self.qr), _ptr(self.br)
        else:
            a.wr = a.qr = a.br = None
        if fixed:
            a.ufix, a.gop = _ptr(self.ufix), _ptr(self._gop)
        else:
            a.ufix = a.gop = None
        a.mu = None
        return self._riccati(self._ref) == 0

    def forward_mu(self, ptrs: tuple) -> None:
        """:meth:`forward` with the Riccati gains that also writes :attr:`mu`, the
        gradient of the cost-to-go w.r.t. each input step (after ``riccati(fixed=True)``)."""
        a = self._args
        a.mu = _ptr(self.mu)
        try:
            self._forward(*ptrs, 1)
        finally:
            a.mu = None

    def forward_pointers(
        self, dx0: np.ndarray, dx: np.ndarray, du: np.ndarray, rows: np.ndarray | None = None
    ) -> tuple:
        """Bind the arrays of :meth:`forward` once: returns an opaque argument tuple.

        ``rows`` (optional, ``N ng + ng_e``) receives the linearised constraint rows.
        """
        nr = self.N * self.ng + self.ng_e
        if dx0.size != self.nx or dx.size != (self.N + 1) * self.nx or du.size != self.N * self.nu:
            raise ValueError("CCondenser.forward: wrong sizes")
        if rows is not None and rows.size != nr:
            raise ValueError("CCondenser.forward: rows must have N ng + ng_e entries")
        rp = _ptr(rows) if rows is not None and rows.size else None
        return (self._ref, _ptr(dx0), _ptr(dx), _ptr(du), rp)

    def shortcut_pointers(
        self,
        ptrs: tuple,
        lbu: np.ndarray,
        ubu: np.ndarray,
        U: np.ndarray,
        lg: np.ndarray,
        ug: np.ndarray,
        tol: float,
    ) -> tuple:
        """Bind the arrays of :meth:`shortcut` once (``ptrs`` from :meth:`forward_pointers`).

        ``lbu, ubu, U`` are the ``N nu`` input bounds and inputs, ``lg, ug`` the bounds
        of all ``N ng + ng_e`` rows (the first ``skip`` are not checked). The arrays
        are read at every call (bound by address: keep them alive and in place).
        """
        nU, nr = self.N * self.nu, self.N * self.ng + self.ng_e
        for arr, n in ((lbu, nU), (ubu, nU), (U, nU), (lg, nr), (ug, nr)):
            if arr.size != n:
                raise ValueError("CCondenser.shortcut: wrong sizes")
        if not hasattr(self, "_shortcut"):
            self._shortcut = self._lib.shortcut
            self._shortcut.argtypes = [ctypes.c_void_p] * 10 + [ctypes.c_double]
            self._shortcut.restype = ctypes.c_int
        extra = tuple(_ptr(x) if x.size else None for x in (lbu, ubu, U, lg, ug))
        return (*ptrs, *extra, float(tol))

    def shortcut(self, sptrs: tuple) -> bool:
        """Riccati forward sweep + bound/row/finiteness checks in one call: True if the
        unconstrained step meets every bound and row (it is then the QP's solution)."""
        return self._shortcut(*sptrs) == 0

    def active_set_pointers(
        self,
        ptrs: tuple,
        side_row: np.ndarray,
        side_up: np.ndarray,
        side_Z: np.ndarray,
        side_z: np.ndarray,
        lbd: np.ndarray,
        ubd: np.ndarray,
        lg: np.ndarray,
        ug: np.ndarray,
        hard: np.ndarray,
        slacks: np.ndarray,
        fix: np.ndarray,
        act: np.ndarray,
        warm: np.ndarray,
        max_iter: int,
        tol: float,
    ) -> tuple:
        """Bind the arrays of :meth:`active_set` once (``ptrs`` from :meth:`forward_pointers`).

        ``side_*`` describe the ``ns2`` soft sides (absolute row, upper?, ``Z``, ``z``),
        ``lbd, ubd`` the ``N nu`` step bounds, ``lg, ug`` the bounds of all rows, ``hard``
        the rows without slack; ``slacks`` (``ns2``) receives the slacks. ``fix``
        (``N nu`` int32), ``act`` (``max(ns2, 1)`` int32) hold the active sets (in: the
        guess if ``warm[0]``, out: the final sets); ``warm``: one int32.
        """
        for name, arr, n in (("fix", fix, self.N * self.nu), ("act", act, max(side_row.size, 1)),
                             ("warm", warm, 1)):  # fmt: skip
            if arr.dtype != np.int32 or arr.shape != (n,) or not arr.flags.c_contiguous:
                raise ValueError(f"active_set_pointers: {name} must be a contiguous int32 ({n},)")
        self._as_keep = (
            np.ascontiguousarray(side_row, dtype=np.int64),
            np.ascontiguousarray(side_up, dtype=np.int32),
            np.ascontiguousarray(side_Z, dtype=float),
            np.ascontiguousarray(side_z, dtype=float),
            np.ascontiguousarray(hard, dtype=np.int64),
            fix,
            act,
            warm,
        )
        row, up, Z, z, hd, fix, act, warm = self._as_keep
        if not hasattr(self, "_active_set"):
            self._active_set = self._lib.active_set
            vp, lg_, ci = ctypes.c_void_p, ctypes.c_long, ctypes.c_int
            self._active_set.argtypes = (
                [vp] * 5 + [lg_] + [vp] * 8 + [lg_] + [vp] * 5 + [ci, ctypes.c_double]
            )
            self._active_set.restype = ctypes.c_int

        def p(x: np.ndarray) -> int | None:
            return x.ctypes.data if x.size else None

        return (
            *ptrs[:5],
            int(row.size),
            p(row), p(up), p(Z), p(z), _ptr(lbd), _ptr(ubd), _ptr(lg), _ptr(ug),
            int(hd.size), p(hd), p(fix), p(act), p(slacks) if slacks.size else None, p(warm),
            int(max_iter), float(tol),
        )  # fmt: skip

    def active_set(self, aptrs: tuple) -> int:
        """The Riccati active-set solve (see ``active_set`` in ``condense_kernel.c``):
        sweeps used, 0 if it does not apply (then solve the dense QP)."""
        a = self._args
        a.wr, a.qr, a.br = _ptr(self.wr), _ptr(self.qr), _ptr(self.br)
        a.ufix, a.gop, a.mu = _ptr(self.ufix), _ptr(self._gop), _ptr(self.mu)
        try:
            return int(self._active_set(*aptrs))
        finally:
            a.wr = a.qr = a.br = a.ufix = a.gop = a.mu = None

    def ipm_setup(
        self,
        side_row: np.ndarray,
        side_up: np.ndarray,
        side_soft: np.ndarray,
        side_Z: np.ndarray,
        side_z: np.ndarray,
        lbd: np.ndarray,
        ubd: np.ndarray,
        lg: np.ndarray,
        ug: np.ndarray,
        slacks: np.ndarray,
        max_iter: int,
        tol: float,
        fix: np.ndarray | None = None,
        act: np.ndarray | None = None,
        nact: int = 0,
    ) -> None:
        """Bind the arrays of :meth:`ipm` once: the ``nsd`` row sides (absolute row,
        upper?, soft?, ``Z``, ``z``), the ``N nu`` step bounds ``lbd, ubd``, the bounds
        ``lg, ug`` of all rows (read at every call) and ``slacks`` (``nsd``, out).
        ``fix`` (``N nu``), ``act`` (the first ``nact`` sides), int32, receive the
        solution's active sets in the layout of :meth:`active_set_pointers`."""
        nsd = int(side_row.size)
        if slacks.size != nsd:
            raise ValueError("CCondenser.ipm_setup: slacks must have one entry per side")
        self._ipm_keep = keep = (
            np.ascontiguousarray(side_row, dtype=np.int64),
            np.ascontiguousarray(side_up, dtype=np.int32),
            np.ascontiguousarray(side_soft, dtype=np.int32),
            np.ascontiguousarray(side_Z, dtype=float),
            np.ascontiguousarray(side_z, dtype=float),
            np.zeros(self.N * self.nu),
            np.zeros(self.N * self.nu),
        )
        self._lib.ipm_work_size.restype = ctypes.c_long
        self._lib.ipm_work_size.argtypes = [ctypes.c_long, ctypes.c_long]
        self._ipm_work = np.zeros(int(self._lib.ipm_work_size(self.N, nsd)))
        p = _IpmArgs()
        p.nsd = nsd
        for name, arr in zip(("row", "up", "soft", "Z", "z"), keep[:5], strict=True):
            setattr(p, name, arr.ctypes.data if arr.size else None)
        p.lbd, p.ubd, p.lg, p.ug = _ptr(lbd), _ptr(ubd), _ptr(lg), _ptr(ug)
        p.wu, p.qu = _ptr(keep[5]), _ptr(keep[6])
        p.work = _ptr(self._ipm_work)
        p.slack = _ptr(slacks) if slacks.size else None
        p.max_iter, p.tol = int(max_iter), float(tol)
        p.start_zero = 1
        for name, arr in (("fix", fix), ("act", act)):
            if arr is not None and arr.dtype != np.int32:
                raise ValueError(f"CCondenser.ipm_setup: {name} must be int32")
            setattr(p, name, arr.ctypes.data if arr is not None and arr.size else None)
        p.nact = int(nact)
        self._ipm_P = np.zeros(self.N * self.nx * self.nx)
        self._ipm_L = np.zeros(self.N * self.nu * self.nu)
        p.Ps, p.Ls = _ptr(self._ipm_P), _ptr(self._ipm_L)
        self._ipm_args = p
        self._ipm_ref = ctypes.byref(p)
        self._ipm = self._lib.ipm
        self._ipm.argtypes = [ctypes.c_void_p] * 6
        self._ipm.restype = ctypes.c_int

    def ipm(self, ptrs: tuple) -> int:
        """The interior-point solve of the QP with Riccati sweeps (``ipm`` in
        ``condense_kernel.c``) from the iterate in the forward buffers ``ptrs``
        (:meth:`forward_pointers`): iterations used, 0 if it did not converge."""
        a = self._args
        a.wr, a.qr, a.br = _ptr(self.wr), _ptr(self.qr), _ptr(self.br)
        a.ufix = a.gop = a.mu = None
        try:
            return int(self._ipm(ptrs[0], self._ipm_ref, *ptrs[1:5]))
        finally:
            a.wr = a.qr = a.br = a.wu = a.qu = None

    def step_pointers(
        self,
        entry: CasadiEntry,
        ptrs: tuple,
        x0: np.ndarray,
        X: np.ndarray,
        U: np.ndarray,
        lbu: np.ndarray,
        ubu: np.ndarray,
        lg: np.ndarray,
        ug: np.ndarray,
        cost: np.ndarray,
        cost_e: np.ndarray,
        out: np.ndarray,
        times: np.ndarray,
        tol: float,
        shift: bool,
    ) -> Any:
        """Bind the arrays of :meth:`rti_step` once (``ptrs`` from :meth:`forward_pointers`).

        ``entry`` is the compiled preparation function writing the bound stage blocks;
        ``x0`` the state buffer read at each call; ``X`` ``((N+1) nx)`` and ``U`` the
        iterate (stage after stage); ``out`` receives ``(N+1) nx`` states, ``N nu``
        inputs, ``u0`` (``nu``) and the cost; ``times`` the preparation and shortcut
        times [us].
        """
        N, nx, nu = self.N, self.nx, self.nu
        nr = N * self.ng + self.ng_e
        sizes = ((x0, nx), (X, (N + 1) * nx), (U, N * nu), (lbu, N * nu), (ubu, N * nu),
                 (lg, nr), (ug, nr), (cost, N), (cost_e, 1),
                 (out, (N + 1) * nx + N * nu + nu + 1), (times, 2))  # fmt: skip
        for arr, n in sizes:
            if arr.size != n:
                raise ValueError("CCondenser.rti_step: wrong sizes")
        s = _StepArgs()
        s.prep, s.arg, s.res = entry.fn, ctypes.addressof(entry.arg), ctypes.addressof(entry.res)
        s.iw, s.w, s.mem = entry.iw.ctypes.data, entry.w.ctypes.data, entry.mem
        _, s.dx0, s.dx, s.du, s.rows = ptrs
        for name, arr in (("x0", x0), ("X", X), ("U", U), ("lbu", lbu), ("ubu", ubu),
                          ("lg", lg), ("ug", ug), ("cost", cost), ("cost_e", cost_e),
                          ("out", out), ("times", times)):  # fmt: skip
            setattr(s, name, _ptr(arr) if arr.size else None)
        s.tol, s.shift = float(tol), 1 if shift else 0
        if not hasattr(self, "_rti_step"):
            self._rti_step = self._lib.rti_step
            self._rti_step.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
            self._rti_step.restype = ctypes.c_int
        self._step_keep = (entry, s, x0, X, U, lbu, ubu, lg, ug, cost, cost_e, out, times)
        return ctypes.byref(s)

    def rti_step(self, sref: Any) -> int:
        """One RTI step in one call (``rti_step`` in ``condense_kernel.c``): 0 done,
        1 ``x0`` not finite, 2 prepared but a reduced Hessian not positive definite,
        3 prepared, the unconstrained step violates a bound or row, 4 preparation failed."""
        return int(self._rti_step(self._ref, sref))

    def forward(self, ptrs: tuple, use_gain: bool) -> None:
        """``dx_{k+1} = A dx_k + B du_k + c_k``; ``use_gain``: ``du = K dx + kff`` (written)."""
        self._forward(*ptrs, 1 if use_gain else 0)
