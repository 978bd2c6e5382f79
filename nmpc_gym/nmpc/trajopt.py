"""The same multiple-shooting NLP (2.17) solved to convergence with CasADi + IPOPT.

Reference solution for the tests, baseline of ``benchmarks/rti.py`` and a tool for
offline references (e.g. the smooth step of thesis sec. 5.5, N = 400). It uses the
same ERK4 map (:meth:`OCP.discrete_dynamics`), the same cost and the same soft
constraints, with the slacks as explicit variables (2.58).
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
        sl, su: slacks of the soft rows ``(n_soft,)`` in :meth:`OCP.constraint_rows` order.
        cost: objective including slack penalties. status: IPOPT return status.
        success: whether IPOPT converged. iterations: IPOPT iterations.
        time: wall time of the solve [s] (without building the NLP).
    """

    x: np.ndarray
    u: np.ndarray
    sl: np.ndarray
    su: np.ndarray
    cost: float
    status: str
    success: bool
    iterations: int
    time: float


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
    F = ocp.discrete_dynamics()
    yf = ca.Function("y", [ocp.x, ocp.u, ocp.pp], [ocp.y_expr])
    yfe = ca.Function("y_e", [ocp.x, ocp.pp], [ocp.y_expr_e])
    vf = ca.Function("v", [ocp.x, ocp.u, ocp.pp], [ca.vertcat(ocp.x[ocp.idxbx.tolist()], ocp.h_expr)])
    vfe = ca.Function("v_e", [ocp.x, ocp.pp], [ca.vertcat(ocp.x[ocp.idxbx.tolist()], ocp.h_expr_e)])
    lg = np.concatenate([ocp.lbx, ocp.lh])
    ug = np.concatenate([ocp.ubx, ocp.uh])
    lg_e = np.concatenate([ocp.lbx, ocp.lh_e])
    ug_e = np.concatenate([ocp.ubx, ocp.uh_e])

    X = ca.SX.sym("X", nx, N + 1)
    U = ca.SX.sym("U", nu, N)
    rows = ocp.constraint_rows()
    ns = sum(w is not None for _, _, w in rows)
    SL = ca.SX.sym("SL", ns)
    SU = ca.SX.sym("SU", ns)
    J = 0
    g, lbg, ubg = [X[:, 0] - x0], [np.zeros(nx)], [np.zeros(nx)]
    for k in range(N):
        r = yf(X[:, k], U[:, k], P[k]) - yref[k]
        J += 0.5 * ca.dot(r, ocp.W @ r)
        g.append(X[:, k + 1] - F(X[:, k], U[:, k], P[k], ocp.dt[k]))
        lbg.append(np.zeros(nx))
        ubg.append(np.zeros(nx))
    r = yfe(X[:, N], P[N]) - yref_e
    J += 0.5 * ca.dot(r, ocp.W_e @ r)
    vals = [vf(X[:, k], U[:, k], P[k]) for k in range(N)] + [vfe(X[:, N], P[N])]
    s = 0
    for k, j, w in rows:
        lo, hi = (lg_e[j], ug_e[j]) if k == N else (lg[j], ug[j])
        expr = vals[k][j]
        if w is not None:
            Zl, Zu, zl, zu = w
            expr = expr + SL[s] - SU[s]
            J += 0.5 * Zl * SL[s] ** 2 + zl * SL[s] + 0.5 * Zu * SU[s] ** 2 + zu * SU[s]
            s += 1
        g.append(expr)
        lbg.append(np.array([lo]))
        ubg.append(np.array([hi]))
    w_all = ca.vertcat(ca.vec(X), ca.vec(U), SL, SU)
    lbw = np.concatenate([np.full(nx * (N + 1), -np.inf), np.tile(ocp.lbu, N), np.zeros(2 * ns)])
    ubw = np.concatenate([np.full(nx * (N + 1), np.inf), np.tile(ocp.ubu, N), np.full(2 * ns, np.inf)])
    opts = {
        "ipopt.tol": tol,
        "ipopt.max_iter": max_iter,
        "ipopt.print_level": 0,
        "ipopt.sb": "yes",
        "print_time": False,
    }
    opts.update({("ipopt." + k if not k.startswith("ipopt.") else k): v for k, v in (ipopt_options or {}).items()})
    solver = ca.nlpsol("ipopt_" + ocp.name, "ipopt", {"x": w_all, "f": J, "g": ca.vertcat(*g)}, opts)
    if X0 is None:
        X0 = np.tile(x0, (N + 1, 1))
    if U0 is None:
        u_ref = yref[0, nx:] if ocp.cost_y_expr is None else np.zeros(nu)
        U0 = np.tile(np.clip(u_ref, ocp.lbu, ocp.ubu), (N, 1))
    w0 = np.concatenate([np.asarray(X0, float).T.reshape(-1, order="F"),
                         np.asarray(U0, float).T.reshape(-1, order="F"), np.zeros(2 * ns)])
    t0 = time.perf_counter()
    sol = solver(x0=w0, lbx=lbw, ubx=ubw, lbg=np.concatenate(lbg), ubg=np.concatenate(ubg))
    elapsed = time.perf_counter() - t0
    stats = solver.stats()
    w_opt = np.asarray(sol["x"]).reshape(-1)
    nX = nx * (N + 1)
    return IpoptResult(
        x=w_opt[:nX].reshape(N + 1, nx),
        u=w_opt[nX : nX + nu * N].reshape(N, nu),
        sl=w_opt[nX + nu * N : nX + nu * N + ns],
        su=w_opt[nX + nu * N + ns :],
        cost=float(sol["f"]),
        status=str(stats.get("return_status")),
        success=bool(stats.get("success")),
        iterations=int(stats.get("iter_count", -1)),
        time=elapsed,
    )
