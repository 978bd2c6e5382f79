"""The same multiple-shooting NLP (2.17) solved to convergence with CasADi + IPOPT.

Reference solution for the tests, baseline of ``nmpc-gym bench rti`` and a tool for
offline references (e.g. the smooth step of thesis sec. 5.5, N = 400). It uses the
same ERK4 map (:meth:`OCP.discrete_dynamics`), the same cost and the same soft
constraints, with the slacks as explicit variables (2.58).

The NLP is one small SX function per shooting interval (ERK4 step, stage cost,
constraint values), ``Function.map``-ped over the N nodes inside a short MX graph,
whose size does not grow with N. Crazyflie OCP at N = 400 (shared 2-core machine):
build 10.7 s -> 0.4 s, IPOPT 1.35 s -> 3.3 s (the exact Hessian is evaluated through
the mapped MX derivatives instead of one flat SX graph), same solution (1e-14);
``IpoptResult.time_build`` reports the build.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from nmpc_gym.nmpc.ocp import OCP

__all__ = ["IpoptResult", "solve_ocp_ipopt"]


@dataclass
class IpoptResult:
    """Converged NLP solution.

    Attributes:
        x: states ``(N+1, nx)``; u: inputs ``(N, nu)``.
        sl, su: lower / upper slacks ``(N+1, ns_max)``, the layout of
            :class:`~nmpc_gym.nmpc.RTIResult` (:meth:`OCP.soft_slots`).
        cost: objective including slack penalties. status: IPOPT return status.
        success: whether IPOPT converged. iterations: IPOPT iterations.
        time_solve: wall time of the solve [s] (without building the NLP).
        time_build: wall time of building the NLP and the IPOPT instance [s].

    Offline solves report seconds (``time_build``, ``time_solve``, as
    ``TrajoptResult``); the real-time results (``RTIResult``, the safety filter's
    report) report microseconds.
    """

    x: np.ndarray
    u: np.ndarray
    sl: np.ndarray
    su: np.ndarray
    cost: float
    status: str
    success: bool
    iterations: int
    time_solve: float
    time_build: float = 0.0


def solve_ocp_ipopt(
    ocp: OCP,
    x0: Any,
    X0: Any = None,
    U0: Any = None,
    yref: Any = None,
    yref_e: Any = None,
    p: Any = None,
    tol: float = 1e-12,
    max_iter: int = 3000,
    ipopt_options: dict[str, Any] | None = None,
) -> IpoptResult:
    """Solve the OCP for the initial state ``x0`` with IPOPT.

    Args:
        ocp: the problem (its ``yref``, ``yref_e``, ``p`` unless overridden).
        x0: initial state ``(nx,)``.
        X0, U0: initial guess ``(N+1, nx)``, ``(N, nu)`` (default: ``x0`` held, the
            input reference clipped to the bounds).
        yref, yref_e, p: override the OCP's references / parameters.
        tol: IPOPT ``tol``. max_iter: IPOPT ``max_iter``.
        ipopt_options: further ``ipopt.*`` options.
    """
    N, nx, nu = ocp.N, ocp.nx, ocp.nu
    x0 = np.asarray(x0, dtype=float).reshape(-1)
    if x0.size != nx or not np.all(np.isfinite(x0)):
        raise ValueError(f"solve_ocp_ipopt: x0 must be {nx} finite numbers")
    yref = ocp.yref if yref is None else np.asarray(yref, dtype=float).reshape(N, ocp.ny)
    yref_e = ocp.yref_e if yref_e is None else np.asarray(yref_e, dtype=float).reshape(ocp.ny_e)
    P = ocp.p if p is None else np.asarray(p, dtype=float).reshape(N + 1, ocp.n_p)
    t_build = time.perf_counter()
    F = ocp.discrete_dynamics()
    rows = ocp.constraint_rows()
    ns = sum(w is not None for _, _, w in rows)
    nbx = ocp.nbx
    ng, ng_e = nbx + ocp.nh, nbx + ocp.nh_e

    # One shooting interval as a small SX function - next state, stage cost, constraint
    # values (x[idxbx], h) - mapped over the N nodes; the NLP itself is a short MX graph
    # whose size does not grow with N (building the NLP stage by stage in SX took ~20 s
    # at N = 400, see the module docstring).
    yr = ca.SX.sym("yref", ocp.ny)
    dts = ca.SX.sym("dt")
    Wm = ca.DM(ocp.W)
    ib = ocp.idxbx.tolist()
    r = ocp.y_expr - yr
    stage = ca.Function(
        "stage",
        [ocp.x, ocp.u, ocp.pp, yr, dts],
        [F(ocp.x, ocp.u, ocp.pp, dts), 0.5 * ca.dot(r, Wm @ r), ca.vertcat(ocp.x[ib], ocp.h_expr)],
    )
    re = ocp.y_expr_e - ca.DM(yref_e)
    term = ca.Function(
        "terminal",
        [ocp.x, ocp.pp],
        [0.5 * ca.dot(re, ca.DM(ocp.W_e) @ re), ca.vertcat(ocp.x[ib], ocp.h_expr_e)],
    )
    X = ca.MX.sym("X", nx, N + 1)
    U = ca.MX.sym("U", nu, N)
    SL = ca.MX.sym("SL", ns)
    SU = ca.MX.sym("SU", ns)
    Xn, Js, V = stage.map(N)(X[:, :N], U, ca.DM(P[:N].T), ca.DM(yref.T), ca.DM(ocp.dt).T)
    Je, Ve = term(X[:, N], ca.DM(P[N]))
    J = ca.sum2(Js) + Je
    # constraint rows in OCP.constraint_rows() order: all rows of all stages, stage-major,
    # except the state-bound rows of stage 0 (a contiguous block of the stacked values)
    G = ca.vertcat(ca.vec(V), Ve)[nbx:] if N * ng + ng_e > nbx else ca.MX(0, 1)
    n_rows = len(rows)
    assert G.numel() == n_rows
    lg = np.concatenate([ocp.lbx, ocp.lh])
    ug = np.concatenate([ocp.ubx, ocp.uh])
    lg_e = np.concatenate([ocp.lbx, ocp.lh_e])
    ug_e = np.concatenate([ocp.ubx, ocp.uh_e])
    lo_rows = np.array([(lg_e[j] if k == N else lg[j]) for k, j, _ in rows], dtype=float)
    hi_rows = np.array([(ug_e[j] if k == N else ug[j]) for k, j, _ in rows], dtype=float)
    if ns:
        soft_idx = [i for i, (_, _, w) in enumerate(rows) if w is not None]
        Wsoft = np.array([w for _, _, w in rows if w is not None], dtype=float).reshape(ns, 4)
        Zl, Zu, zl, zu = (ca.DM(Wsoft[:, i]) for i in range(4))
        Ssel = ca.DM(ca.Sparsity.triplet(n_rows, ns, soft_idx, list(range(ns))), 1.0)
        G = G + ca.mtimes(Ssel, SL - SU)
        J += 0.5 * ca.dot(Zl, SL**2) + ca.dot(zl, SL) + 0.5 * ca.dot(Zu, SU**2) + ca.dot(zu, SU)
    g_all = ca.vertcat(X[:, 0] - x0, ca.vec(X[:, 1:] - Xn), G)
    lbg_all = np.concatenate([np.zeros(nx * (N + 1)), lo_rows])
    ubg_all = np.concatenate([np.zeros(nx * (N + 1)), hi_rows])
    w_all = ca.vertcat(ca.vec(X), ca.vec(U), SL, SU)
    lbw = np.concatenate([np.full(nx * (N + 1), -np.inf), np.tile(ocp.lbu, N), np.zeros(2 * ns)])
    ubw = np.concatenate(
        [np.full(nx * (N + 1), np.inf), np.tile(ocp.ubu, N), np.full(2 * ns, np.inf)]
    )
    opts = {
        "ipopt.tol": tol,
        "ipopt.max_iter": max_iter,
        "ipopt.print_level": 0,
        "ipopt.sb": "yes",
        "print_time": False,
    }
    extra = ipopt_options or {}
    opts.update({(k if k.startswith("ipopt.") else "ipopt." + k): v for k, v in extra.items()})
    solver = ca.nlpsol("ipopt_" + ocp.name, "ipopt", {"x": w_all, "f": J, "g": g_all}, opts)
    t_build = time.perf_counter() - t_build
    if X0 is None:
        X0 = np.tile(x0, (N + 1, 1))
    if U0 is None:
        u_ref = yref[0, nx:] if ocp.cost_y_expr is None else np.zeros(nu)
        U0 = np.tile(np.clip(u_ref, ocp.lbu, ocp.ubu), (N, 1))
    w0 = np.concatenate(
        [
            np.asarray(X0, float).T.reshape(-1, order="F"),
            np.asarray(U0, float).T.reshape(-1, order="F"),
            np.zeros(2 * ns),
        ]
    )
    t0 = time.perf_counter()
    sol = solver(x0=w0, lbx=lbw, ubx=ubw, lbg=lbg_all, ubg=ubg_all)
    elapsed = time.perf_counter() - t0
    stats = solver.stats()
    w_opt = np.asarray(sol["x"]).reshape(-1)
    nX = nx * (N + 1)
    stage, col, ns_max = ocp.soft_slots()
    sl, su = np.zeros((N + 1, ns_max)), np.zeros((N + 1, ns_max))
    sl[stage, col] = w_opt[nX + nu * N : nX + nu * N + ns]
    su[stage, col] = w_opt[nX + nu * N + ns :]
    return IpoptResult(
        x=w_opt[:nX].reshape(N + 1, nx),
        u=w_opt[nX : nX + nu * N].reshape(N, nu),
        sl=sl,
        su=su,
        cost=float(sol["f"]),
        status=str(stats.get("return_status")),
        success=bool(stats.get("success")),
        iterations=int(stats.get("iter_count", -1)),
        time_solve=elapsed,
        time_build=t_build,
    )
