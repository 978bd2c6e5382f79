"""Symbolic stage functions of the RTI preparation phase (Algorithm 1, steps 1-3).

For every shooting interval ``i`` one SX function evaluates, at the linearisation
point ``(x_i, u_i)`` and the next node ``x_{i+1}``:

* ``M_i = [A_i, B_i, c_i]``: ERK4 sensitivities and the defect
  ``c_i = F(x_i, u_i) - x_{i+1}`` of the linearised continuity constraint (2.36c);
* ``H_i = J_i^T W J_i`` and ``g_i = J_i^T W (y_i - yref_i)``: Gauss-Newton Hessian and
  exact gradient of the least-squares cost, eqs. (2.56)-(2.57), with
  ``J_i = d y / d (x, u)``;
* ``C_i``, ``v_i``: Jacobian and value of the constraint rows
  ``(x[idxbx], h(x, u, p))`` (2.36d, f) — the state-bound rows are identity rows.

The function is mapped over the horizon with ``Function.map(N)`` (one call for all
stages) and glued with the terminal stage into one MX function ``prep``.
"""

from __future__ import annotations

import casadi as ca

from nmpc_gym.nmpc.ocp import OCP

__all__ = ["build_prep"]


def stage_function(ocp: OCP) -> ca.Function:
    """The SX stage function ``(x, u, p, xn, yref, W, dt) -> (M, H, g, C, v, cost)``."""
    x, u, p = ocp.x, ocp.u, ocp.pp
    xn = ca.SX.sym("xn", ocp.nx)
    yref = ca.SX.sym("yref", ocp.ny)
    W = ca.SX.sym("W", ocp.ny, ocp.ny)
    dt = ca.SX.sym("dt")
    F = ocp.discrete_dynamics()
    x_next = F(x, u, p, dt)
    w = ca.vertcat(x, u)
    M = ca.horzcat(ca.jacobian(x_next, x), ca.jacobian(x_next, u), x_next - xn)
    r = ocp.y_expr - yref
    J = ca.jacobian(ocp.y_expr, w)
    H = J.T @ W @ J
    g = J.T @ (W @ r)
    v = ca.vertcat(x[ocp.idxbx.tolist()], ocp.h_expr)
    C = ca.jacobian(v, w)
    cost = 0.5 * ca.dot(r, W @ r)
    return ca.Function(
        "stage_" + ocp.name,
        [x, u, p, xn, yref, W, dt],
        [ca.densify(e) for e in (M, H, g, C, v, cost)],
        ["x", "u", "p", "xn", "yref", "W", "dt"],
        ["M", "H", "g", "C", "v", "cost"],
    )


def terminal_function(ocp: OCP) -> ca.Function:
    """The SX terminal function ``(x, p, yref_e, W_e) -> (H_e, g_e, C_e, v_e, cost_e)``."""
    x, p = ocp.x, ocp.pp
    yref = ca.SX.sym("yref_e", ocp.ny_e)
    W = ca.SX.sym("W_e", ocp.ny_e, ocp.ny_e)
    r = ocp.y_expr_e - yref
    J = ca.jacobian(ocp.y_expr_e, x)
    v = ca.vertcat(x[ocp.idxbx.tolist()], ocp.h_expr_e)
    outs = [J.T @ W @ J, J.T @ (W @ r), ca.jacobian(v, x), v, 0.5 * ca.dot(r, W @ r)]
    return ca.Function(
        "terminal_" + ocp.name,
        [x, p, yref, W],
        [ca.densify(e) for e in outs],
        ["x", "p", "yref_e", "W_e"],
        ["H_e", "g_e", "C_e", "v_e", "cost_e"],
    )


PREP_INPUTS = ("X", "U", "P", "Yref", "Yref_e", "W", "W_e", "DT")
PREP_OUTPUTS = ("M", "H", "g", "C", "v", "cost", "H_e", "g_e", "C_e", "v_e", "cost_e")


def build_prep(ocp: OCP, condenser: ca.Function | None = None) -> ca.Function:
    """All-stage preparation function (one call): mapped stages + terminal (+ condensing).

    Inputs (column-major, stage ``i`` is column ``i``): ``X (nx, N+1)``, ``U (nu, N)``,
    ``P (n_p, N+1)``, ``Yref (ny, N)``, ``Yref_e (ny_e,)``, ``W (ny, N*ny)``,
    ``W_e (ny_e, ny_e)``, ``DT (1, N)``. Outputs: the horizontally stacked stage
    blocks of :func:`stage_function`, the terminal blocks, and — if ``condenser`` is
    given — its outputs appended (full condensing inside the same compiled call).
    """
    N = ocp.N
    fs = stage_function(ocp).map(N)
    fe = terminal_function(ocp)
    X = ca.MX.sym("X", ocp.nx, N + 1)
    U = ca.MX.sym("U", ocp.nu, N)
    P = ca.MX.sym("P", ocp.n_p, N + 1)
    Yref = ca.MX.sym("Yref", ocp.ny, N)
    Yref_e = ca.MX.sym("Yref_e", ocp.ny_e)
    W = ca.MX.sym("W", ocp.ny, N * ocp.ny)
    W_e = ca.MX.sym("W_e", ocp.ny_e, ocp.ny_e)
    DT = ca.MX.sym("DT", 1, N)
    stage = fs(X[:, :N], U, P[:, :N], X[:, 1:], Yref, W, DT)
    term = fe(X[:, N], P[:, N], Yref_e, W_e)
    outs = list(stage) + list(term)
    names = list(PREP_OUTPUTS)
    if condenser is not None:
        cond = condenser(*stage[:5], *term[:4])
        outs += list(cond)
        names += condenser.name_out()
    return ca.Function(
        "prep_" + ocp.name, [X, U, P, Yref, Yref_e, W, W_e, DT], outs, list(PREP_INPUTS), names
    )
