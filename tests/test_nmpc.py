"""Correctness tests of the RTI NMPC engine (issue 3): real numbers, no timings."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from nmpc_gym.models import Crazyflie, Pendubot
from nmpc_gym.nmpc import OCP, RTISolver, RTIStatus, solve_ocp_ipopt
from nmpc_gym.nmpc.condensing import NumpyCondenser, condense_sx
from nmpc_gym.presets.crazyflie import crazyflie_ocp
from nmpc_gym.presets.pendubot import pendubot_ocp

BACKENDS = ["daqp_condensed", "osqp_condensed", "osqp_sparse"]
X0_PENDUBOT = np.array([0.1, 0.0, 20.0, -9.0])  # joint speeds beyond (7.8, 5): slacks active


@pytest.fixture(scope="module")
def pendubot_ref():
    ocp = pendubot_ocp()
    return ocp, solve_ocp_ipopt(ocp, X0_PENDUBOT)


def _crazyflie_guess(ocp, x0):
    """Rollout of the hover input from x0: a dynamically consistent initial guess."""
    _, u = ocp.model.hover()
    F = ocp.model.simulator(ocp.dt[0])
    X = [x0]
    for _ in range(ocp.N):
        X.append(F(X[-1], u)[0].copy())
    return np.array(X), np.tile(u, (ocp.N, 1))


# --------------------------------------------------------------------- SQP == IPOPT
@pytest.mark.parametrize("qp_solver", BACKENDS)
def test_pendubot_sqp_matches_ipopt_with_active_soft_constraints(pendubot_ref, qp_solver):
    ocp, ref = pendubot_ref
    assert ref.success
    assert ref.su.max() > 1.0  # the soft velocity bounds are active
    res = RTISolver(ocp, qp_solver=qp_solver, codegen=False).solve(X0_PENDUBOT, tol=1e-11)
    assert res.status == "success"
    np.testing.assert_allclose(res.u, ref.u, atol=1e-6)
    np.testing.assert_allclose(res.x, ref.x, atol=1e-6)
    # slacks of (dq1 upper, dq2 lower) on stages 1..N
    assert ref.su.shape == res.su.shape == (ocp.N + 1, 2)  # one slack layout for both
    np.testing.assert_allclose(res.su, ref.su, atol=1e-5)
    np.testing.assert_allclose(res.sl, ref.sl, atol=1e-5)


@pytest.mark.parametrize("qp_solver", ["daqp_condensed", "osqp_sparse"])
def test_crazyflie_sqp_matches_ipopt(qp_solver):
    ocp = crazyflie_ocp(N=20)
    x0, _ = ocp.model.hover((0.1, -0.1, 0.05))
    x0[7] = 0.3
    ref = solve_ocp_ipopt(ocp, x0)
    assert ref.success
    solver = RTISolver(ocp, qp_solver=qp_solver, codegen=False)
    solver.init_trajectory(*_crazyflie_guess(ocp, x0))
    res = solver.solve(x0, tol=1e-10, max_iter=300)
    assert res.status == "success"
    np.testing.assert_allclose(res.u, ref.u, atol=1e-6)


def test_nonlinear_cost_constraints_and_parameters_match_ipopt():
    """NLS output, a soft nonlinear path constraint with a stage parameter, L1 + L2."""
    model = Pendubot()
    ocp = OCP(
        model,
        N=8,
        dt=np.linspace(0.002, 0.004, 8),
        steps=2,
        n_p=1,
        cost_y_expr=lambda x, u, p: _nls(x, u),
        cost_y_expr_e=lambda x, p: x[:2],
        W=[3, 3, 1, 1, 5],
        W_e=[10, 10],
        lbu=[-0.4],
        ubu=[0.4],
        con_h_expr=lambda x, u, p: x[2] + p[0] * x[3],
        lh=[-6.0],
        uh=[6.0],
        idxsh=[0],
        Zl=[5.0],
        Zu=[5.0],
        zl=[1.0],
        zu=[1.0],
        p=[0.5],
    )
    x0 = np.array([0.2, -0.1, 9.0, 1.0])
    ref = solve_ocp_ipopt(ocp, x0)
    res = RTISolver(ocp, codegen=False).solve(x0, tol=1e-11)
    assert res.status == "success" and ref.success
    np.testing.assert_allclose(res.u, ref.u, atol=1e-6)
    assert res.su[:, 0].max() > 0.1


def _nls(x, u):
    import casadi as ca

    return ca.vertcat(ca.sin(x[0]), ca.sin(x[1]), x[2], x[3], u)


# --------------------------------------------------------------------- backends agree
def test_backends_and_condensers_agree_on_the_same_qps():
    ocp = crazyflie_ocp(N=12)
    x0, _ = ocp.model.hover((0.2, 0.0, -0.1))
    X, U = _crazyflie_guess(ocp, x0)
    steps = {}
    for qp, cond in [
        ("daqp_condensed", "casadi"),
        ("daqp_condensed", "numpy"),
        ("osqp_condensed", "numpy"),
        ("osqp_sparse", "auto"),
    ]:
        s = RTISolver(ocp, qp_solver=qp, condensing=cond, codegen=False, shift=False)
        s.init_trajectory(X, U)
        r = s.step(x0)
        assert r.status == "success"
        steps[(qp, cond)] = r.u
    base = steps[("daqp_condensed", "casadi")]
    for key, u in steps.items():
        np.testing.assert_allclose(u, base, atol=2e-5, err_msg=str(key))
    np.testing.assert_allclose(steps[("daqp_condensed", "numpy")], base, atol=1e-9)


def test_sx_and_numpy_condensing_identical():
    rng = np.random.default_rng(0)
    N, nx, nu, ng, ng_e = 5, 3, 2, 2, 1
    nw = nx + nu
    M = rng.normal(size=(N, nx, nw + 1))
    L = rng.normal(size=(N, nw, nw))
    H = L @ L.transpose(0, 2, 1)
    g = rng.normal(size=(N, nw))
    C = rng.normal(size=(N, ng, nw))
    v = rng.normal(size=(N, ng))
    He = np.eye(nx) * 2
    ge, Ce, ve = rng.normal(size=nx), rng.normal(size=(ng_e, nx)), rng.normal(size=ng_e)
    ref = NumpyCondenser(N, nx, nu, ng, ng_e)(M, H, g, C, v, He, ge, Ce, ve)
    f = condense_sx(N, nx, nu, ng, ng_e)
    args = [np.hstack(list(M)), np.hstack(list(H)), g.T, np.hstack(list(C)), v.T, He, ge, Ce, ve]
    out = f(*args)
    for name, val in zip(f.name_out(), out, strict=False):
        np.testing.assert_allclose(
            np.array(val).reshape(np.shape(ref[name])), ref[name], atol=1e-10
        )
    # brute force: dense lifted QP
    nz = nx + N * nu
    T = np.zeros((N + 1, nx, nz + 1))
    T[0, :, :nx] = np.eye(nx)
    for k in range(N):
        T[k + 1] = M[k, :, :nx] @ T[k]
        T[k + 1, :, nx + k * nu : nx + (k + 1) * nu] += M[k, :, nx:nw]
        T[k + 1, :, -1] += M[k, :, nw]
    Hz = np.zeros((nz + 1, nz + 1))
    for k in range(N + 1):
        if k < N:
            E = np.zeros((nw, nz + 1))
            E[:nx] = T[k]
            E[nx:, nx + k * nu : nx + (k + 1) * nu] = np.eye(nu)
            Hk = np.block([[H[k], g[k][:, None]], [g[k][None, :], np.zeros((1, 1))]])
            Ea = np.vstack([E, np.eye(nz + 1)[-1]])
        else:
            Hk = np.block([[He, ge[:, None]], [ge[None, :], np.zeros((1, 1))]])
            Ea = np.vstack([T[k], np.eye(nz + 1)[-1]])
        Ea[-1] = 0
        Ea[-1, -1] = 1
        Hz += Ea.T @ Hk @ Ea
    np.testing.assert_allclose(ref["Huu"], Hz[nx:nz, nx:nz], atol=1e-9)
    np.testing.assert_allclose(ref["gu"], Hz[nx:nz, -1], atol=1e-9)
    np.testing.assert_allclose(ref["Hux"], Hz[nx:nz, :nx], atol=1e-9)


# --------------------------------------------------------------------- tangential predictor
def test_rti_step_is_a_tangential_predictor():
    # zero-residual solution (upright, yref = 0): there the Gauss-Newton Hessian is the
    # exact Hessian of the Lagrangian, so the RTI step is the exact tangential predictor
    ocp = pendubot_ocp(N=10, dt=0.01)
    x0 = np.zeros(4)
    d = np.array([1.0, -1.0, 2.0, 1.0]) * 0.5
    base = RTISolver(ocp, codegen=False, shift=False)
    base.solve(x0, tol=1e-12)
    X, U = base.X, base.U
    errs = []
    for eps in (1e-2, 5e-3):
        exact = RTISolver(ocp, codegen=False)
        exact.init_trajectory(X, U)
        u_star = exact.solve(x0 + eps * d, tol=1e-12).u
        rti = RTISolver(ocp, codegen=False, shift=False)
        rti.init_trajectory(X, U)
        u_rti = rti.step(x0 + eps * d).u
        errs.append(np.abs(u_rti - u_star).max())
        assert np.abs(U - u_star).max() > 10 * errs[-1]  # the step does first-order work
    # second order: halving eps divides the error by about 4
    assert errs[0] / errs[1] > 3.5, errs  # halving eps: error / 4 (or better): 2nd order


# --------------------------------------------------------------------- slacks
def test_l1_slacks_exactly_zero_when_constraint_can_be_met():
    ocp = pendubot_ocp(slack="l1", rho=40.0)
    s = RTISolver(ocp, codegen=False)
    res = s.solve(np.array([0.1, 0.0, 3.0, -2.0]), tol=1e-11)
    assert res.status == "success"
    assert np.all(res.sl == 0.0) and np.all(res.su == 0.0)


def test_l1_slack_exact_penalty_equals_hard_constraint_when_feasible():
    x0 = np.array([0.1, 0.0, 7.0, -4.5])
    soft = RTISolver(pendubot_ocp(slack="l1", rho=1e3), codegen=False).solve(x0)
    ocp_hard = pendubot_ocp(idxsbx=[], Zl=[], Zu=[], zl=[], zu=[])
    hard = RTISolver(ocp_hard, codegen=False).solve(x0)
    assert soft.status == hard.status == "success"
    np.testing.assert_allclose(soft.u, hard.u, atol=1e-7)


def test_l2_slacks_scale_inversely_with_weight():
    x0 = np.array([0.0, 0.0, 7.8, 0.0])
    v = {}
    for rho in (1e3, 4e3, 1.6e4):
        ocp = pendubot_ocp(rho=rho, W=[3, 3, 1, 1, 5], yref=np.array([0, 0, 12.0, 0, 0]))
        res = RTISolver(ocp, codegen=False).solve(x0, tol=1e-11)
        assert res.status == "success"
        v[rho] = res.su[1:, 0].max()
    assert v[1e3] > 0
    # for large rho the violation ~ gradient / rho: ratio 4 per factor-4 weight
    np.testing.assert_allclose(v[1e3] / v[4e3], 4.0, rtol=0.05)
    np.testing.assert_allclose(v[4e3] / v[1.6e4], 4.0, rtol=0.02)


# --------------------------------------------------------------------- bad input
def test_ocp_validation_names_the_field():
    m = Pendubot()
    cases = [
        (dict(foo=1), "foo"),
        (dict(W=np.diag([1, 1, 1, -1, 1])), "OCP.W"),
        (dict(W=np.ones((3, 3))), "OCP.W"),
        (dict(W_e=[1, 2, 3]), "OCP.W_e"),
        (dict(N=10, yref=np.zeros((9, 5))), "OCP.yref"),
        (dict(idxbx=[4]), "OCP.idxbx"),
        (
            dict(idxbx=[2], lbx=[1], ubx=[2], idxsbx=[1], Zl=[1], Zu=[1], zl=[0], zu=[0]),
            "OCP.idxsbx",
        ),
        (dict(lbu=[1.0], ubu=[-1.0]), "OCP.lbu/ubu"),
        (dict(dt=-1.0), "OCP.dt"),
        (dict(idxbx=[2], lbx=[-1], ubx=[1], idxsbx=[0]), "OCP.Zl"),
        (dict(N=0), "OCP.N"),
    ]
    for opts, field in cases:
        with pytest.raises(ValueError, match=field.replace(".", r"\.").replace("/", "/")):
            OCP(m, **opts)


def test_solver_input_validation():
    s = RTISolver(pendubot_ocp(), codegen=False)
    with pytest.raises(ValueError, match="yref"):
        s.set_reference(np.zeros((9, 5)))
    with pytest.raises(ValueError, match="yref"):
        s.set(3, "yref", np.zeros(4))
    with pytest.raises(ValueError, match="unknown field"):
        s.set(0, "Q", 1.0)
    with pytest.raises(ValueError, match="stage"):
        s.set(0, "lbx", [-1, -1])
    with pytest.raises(ValueError, match="lbu"):
        s.set(0, "lbu", [1.0])  # above ubu = 0.4
    with pytest.raises(ValueError, match="x0"):
        s.step(np.zeros(3))
    with pytest.raises(ValueError, match="qp_solver"):
        RTISolver(pendubot_ocp(), qp_solver="hpipm")
    with pytest.raises(ValueError, match="X"):
        s.init_trajectory(np.zeros((10, 4)), np.zeros((10, 1)))


@pytest.mark.parametrize("qp_solver", BACKENDS)
def test_nan_x0_gives_fallback_not_exception(qp_solver):
    s = RTISolver(pendubot_ocp(), qp_solver=qp_solver, codegen=False)
    good = s.step(np.array([0.05, 0.0, 0.0, 0.0]))
    res = s.step(np.array([np.nan, 0.0, 0.0, 0.0]))
    assert res.status == RTIStatus.NAN_INPUT and res.fallback
    assert np.all(np.isfinite(res.u0)) and -0.4 <= res.u0[0] <= 0.4
    np.testing.assert_allclose(res.u0, good.u[1])  # the shifted previous solution
    assert s.step(np.array([0.05, 0.0, 0.0, 0.0])).status == "success"  # recovers


@pytest.mark.parametrize("qp_solver", BACKENDS)
def test_infeasible_hard_constraints_give_fallback(qp_solver):
    ocp = pendubot_ocp(idxsbx=[], Zl=[], Zu=[], zl=[], zu=[])  # hard |dq| bounds
    s = RTISolver(ocp, qp_solver=qp_solver, codegen=False)
    res = s.step(np.array([0.0, 0.0, 30.0, 0.0]))  # cannot brake to 7.8 rad/s in 2 ms
    assert res.fallback and res.status in ("infeasible", "qp_failed", "max_iter")
    assert np.all(np.isfinite(res.u0)) and -0.4 <= res.u0[0] <= 0.4


def test_forced_qp_failure_returns_bounded_shifted_input():
    s = RTISolver(pendubot_ocp(), qp_solver="osqp_sparse", codegen=False)
    first = s.step(np.array([0.2, -0.1, 1.0, 0.0]))
    assert first.status == "success"
    s._backend.settings["max_iter"] = 1  # OSQP can't converge in one ADMM iteration
    s._backend._solver.update_settings(max_iter=1)
    res = s.step(np.array([0.2, -0.1, 1.0, 0.0]))
    assert res.fallback and res.status == "max_iter"
    assert -0.4 <= res.u0[0] <= 0.4
    np.testing.assert_allclose(res.u0, np.clip(first.u[1], -0.4, 0.4))


def test_nan_linearization_is_caught():
    s = RTISolver(pendubot_ocp(), codegen=False)
    s.init_trajectory(np.full((11, 4), 1e300), np.zeros((10, 1)))
    res = s.step(np.array([0.0, 0.0, 0.0, 0.0]))
    assert res.fallback and np.all(np.isfinite(res.u0)) and abs(res.u0[0]) <= 0.4


# --------------------------------------------------------------------- codegen
def test_codegen_matches_vm(tmp_path, monkeypatch):
    monkeypatch.setenv("NMPC_GYM_CACHE", str(tmp_path))
    ocp = pendubot_ocp()
    x0 = np.array([0.1, -0.05, 2.0, -1.0])
    a = RTISolver(ocp, codegen=True)
    b = RTISolver(ocp, codegen=False)
    assert a.compiled and 0 < a.compile_time < 60
    for _ in range(5):
        ra, rb = a.step(x0), b.step(x0)
        np.testing.assert_allclose(ra.u, rb.u, atol=1e-12)
        np.testing.assert_allclose(ra.x, rb.x, atol=1e-12)
    c = RTISolver(ocp, codegen=True)  # cache hit
    assert c.compiled and c.compile_time < a.compile_time


def test_codegen_falls_back_without_compiler(tmp_path, monkeypatch):
    monkeypatch.setenv("NMPC_GYM_CACHE", str(tmp_path))
    from nmpc_gym.nmpc import codegen

    with pytest.warns(RuntimeWarning, match="no C compiler"):
        _fun, _secs, ok = codegen.compile_function(
            RTISolver(pendubot_ocp(), codegen=False)._prep.fun, compiler="no-such-cc"
        )
    assert not ok


# --------------------------------------------------------------------- closed loop
def test_closed_loop_crazyflie_step_and_warm_start():
    model = Crazyflie()
    ocp = crazyflie_ocp(N=10)
    s = RTISolver(ocp, codegen=False)
    x, u_h = model.hover()
    s.reset(x, u_h)
    xr, _ = model.hover((0.2, -0.1, 0.3))
    s.set_reference(np.tile(np.concatenate([xr, u_h]), (10, 1)), xr)
    F = model.simulator(0.015)
    for _ in range(150):
        r = s.step(x)
        assert r.status == "success" and np.all((r.u0 >= 0) & (r.u0 <= 22))
        x = F(x, r.u0)[0].copy()
    np.testing.assert_allclose(x[:3], xr[:3], atol=2e-2)


# --------------------------------------------------------------------- compiled C condensing
def _c_or_skip(nx, nu, ng, ng_e):
    from nmpc_gym.nmpc.condensing import CCondenser

    lib, _ = CCondenser.compile(nx, nu, ng, ng_e)
    if lib is None:
        pytest.skip("no C compiler")
    return lib


def test_c_condenser_matches_numpy_and_riccati_matches_dense_solve():
    from nmpc_gym.nmpc.condensing import CCondenser

    rng = np.random.default_rng(1)
    N, nx, nu, ng, ng_e, skip, nsl = 6, 3, 2, 2, 1, 1, 3
    nw = nx + nu
    M = rng.normal(size=(N, nx, nw + 1)) * 0.3
    M[:, :, :nx] += np.eye(nx)
    L = rng.normal(size=(N, nw, nw))
    H = L @ L.transpose(0, 2, 1) + 0.1 * np.eye(nw)
    g = rng.normal(size=(N, nw))
    C = rng.normal(size=(N, ng, nw))
    v = rng.normal(size=(N, ng))
    He = np.eye(nx) * 2
    ge, Ce, ve = rng.normal(size=nx), rng.normal(size=(ng_e, nx)), rng.normal(size=ng_e)
    ref = NumpyCondenser(N, nx, nu, ng, ng_e)(M, H, g, C, v, He, ge, Ce, ve)
    F = np.asfortranarray
    stage = [
        F(np.hstack(list(M))),
        F(np.hstack(list(H))),
        F(g.T),
        F(np.hstack(list(C))),
        F(v.T),
        F(He),
        ge.copy(),
        F(Ce),
        ve.copy(),
    ]
    nU, nr = N * nu, N * ng + ng_e
    Hqp = np.full((nU + nsl, nU + nsl), 7.0)
    Aqp = np.zeros((nr - skip, nU + nsl))
    cc = CCondenser(N, nx, nu, ng, ng_e, stage, Hqp, Aqp, skip, _c_or_skip(nx, nu, ng, ng_e))
    assert cc.condense()
    np.testing.assert_allclose(Hqp[:nU, :nU], ref["Huu"], atol=1e-12)
    np.testing.assert_array_equal(Hqp[nU:], 7.0)  # slack block untouched
    np.testing.assert_allclose(cc.Hux, ref["Hux"], atol=1e-12)
    np.testing.assert_allclose(cc.gu, ref["gu"], atol=1e-12)
    np.testing.assert_allclose(Aqp[:, :nU], ref["Gu"][skip:], atol=1e-12)
    np.testing.assert_allclose(cc.Gx, ref["Gx"][skip:], atol=1e-12)
    np.testing.assert_allclose(cc.gc, ref["gc"][skip:], atol=1e-12)
    # Riccati + forward sweep == dense solve of the condensed unconstrained QP
    assert cc.riccati()
    dx0 = rng.normal(size=nx)
    dx, du, rows = np.zeros((N + 1) * nx), np.zeros(nU), np.zeros(nr)
    ptrs = cc.forward_pointers(dx0, dx, du, rows)
    cc.forward(ptrs, True)
    du_ref = -np.linalg.solve(ref["Huu"], ref["gu"] + ref["Hux"] @ dx0)
    zt = np.concatenate([dx0, [1.0], du_ref])
    np.testing.assert_allclose(du, du_ref, atol=1e-10)
    np.testing.assert_allclose(dx, ref["T"] @ zt, atol=1e-10)
    G = np.hstack([ref["Gx"], ref["gc"][:, None], ref["Gu"]])
    np.testing.assert_allclose(rows, G @ zt, atol=1e-10)
    # non-finite stage data is reported (an R entry of stage 0)
    stage[1][nx, nx] = np.nan
    assert not cc.condense()


def test_c_condensing_sqp_matches_ipopt_with_active_soft_constraints(pendubot_ref):
    ocp, ref = pendubot_ref
    _c_or_skip(ocp.nx, ocp.nu, ocp.nbx + ocp.nh, ocp.nbx + ocp.nh_e)
    s = RTISolver(ocp, qp_solver="daqp_condensed", condensing="c", codegen=False)
    assert s.condensing == "c"
    res = s.solve(X0_PENDUBOT, tol=1e-11)
    assert res.status == "success"
    np.testing.assert_allclose(res.u, ref.u, atol=1e-6)
    np.testing.assert_allclose(res.su, ref.su, atol=1e-5)


@pytest.mark.parametrize(
    "qp_solver, riccati_iters",
    [("daqp_condensed", 10), ("daqp_condensed", 0), ("osqp_condensed", 10)],
)
def test_c_condensing_and_riccati_shortcut_equal_numpy_condensing(qp_solver, riccati_iters):
    # riccati_iters = 0 with the interior point off: the C kernel's dense QP path
    """Same RTI steps with the C kernel (Riccati shortcut when nothing is active, the
    Riccati active set on the saturated inputs, or the dense QP) and with numpy
    condensing, in a closed loop whose first steps saturate the inputs (``b`` is reset
    to ``a``'s iterate before every step: both solve the same QP)."""
    model = Crazyflie()
    ocp = crazyflie_ocp(N=15)
    _c_or_skip(ocp.nx, ocp.nu, 0, 0)
    x_h, u_h = model.hover()
    xr, _ = model.hover((0.2, -0.1, 0.3))
    yref = np.tile(np.concatenate([xr, u_h]), (15, 1))
    a = RTISolver(
        ocp, qp_solver=qp_solver, condensing="c", codegen=False, riccati_iters=riccati_iters,
        ipm_iters=50 if riccati_iters else 0,
    )  # fmt: skip
    b = RTISolver(ocp, qp_solver=qp_solver, condensing="numpy", codegen=False)
    F = model.simulator(0.015)
    x = x_h.copy()
    paths = []
    for s in (a, b):
        s.reset(x_h, u_h)
        s.set_reference(yref, xr)
    for _ in range(30):
        b.init_trajectory(a.X, a.U)
        ra, rb = a.step(x), b.step(x)
        assert ra.status == rb.status == "success"
        tol = 1e-9 if qp_solver == "daqp_condensed" else 1e-5
        np.testing.assert_allclose(ra.u, rb.u, atol=tol)
        np.testing.assert_allclose(ra.x, rb.x, atol=tol * 10)
        assert np.all((ra.u0 >= 0) & (ra.u0 <= 22))
        paths.append(a.last_path)
        x = F(x, ra.u0)[0].copy()
    if qp_solver == "daqp_condensed":  # both paths exercised
        active = "riccati_active_set" if riccati_iters else "qp"
        assert "shortcut" in paths and active in paths, paths


def test_c_condensing_nan_linearization_is_caught():
    ocp = pendubot_ocp()
    _c_or_skip(ocp.nx, ocp.nu, ocp.nbx + ocp.nh, ocp.nbx + ocp.nh_e)
    s = RTISolver(ocp, condensing="c", codegen=False)
    s.init_trajectory(np.full((11, 4), 1e300), np.zeros((10, 1)))
    res = s.step(np.array([0.0, 0.0, 0.0, 0.0]))
    assert res.fallback and res.status == "nan_linearization"
    assert np.all(np.isfinite(res.u0)) and abs(res.u0[0]) <= 0.4


@pytest.mark.parametrize("qp_solver", ["osqp_condensed", "osqp_sparse"])
def test_osqp_is_silent_and_polishes_when_useful(qp_solver, capfd):
    """OSQP 1.x prints "Polishing not needed ..." on stdout for inactive QPs; not here."""
    ocp = crazyflie_ocp(N=10)
    x0, _ = ocp.model.hover((0.05, 0.0, 0.0))  # tiny offset: no bound active
    s = RTISolver(ocp, qp_solver=qp_solver, codegen=False)
    ref = RTISolver(ocp, qp_solver="daqp_condensed", codegen=False)
    for _ in range(3):
        r, q = s.step(x0), ref.step(x0)
        np.testing.assert_allclose(r.u, q.u, atol=1e-5)
    x1, _ = ocp.model.hover((0.5, -0.5, 0.3))  # larger offset: input bounds active in the QP
    s.reset(x1)
    ref.reset(x1)
    r, q = s.step(x1), ref.step(x1)
    assert np.isclose(q.u, 0.0, atol=1e-9).any() or np.isclose(q.u, 22.0, atol=1e-9).any()
    # condensed: polished to active-set accuracy; sparse: OSQP's polish of the larger KKT
    # system fails here (status_polish -1, as with always-on polishing) -> ADMM accuracy
    np.testing.assert_allclose(r.u, q.u, atol=1e-6 if qp_solver == "osqp_condensed" else 5e-5)
    assert "Polishing" not in capfd.readouterr().out


def test_ipopt_soft_terminal_and_path_constraints_are_consistent():
    """The mapped NLP keeps the slack bookkeeping of soft state, path and terminal rows."""
    import casadi as ca

    ocp = pendubot_ocp(
        N=15,
        con_h_expr=lambda x, u, p: ca.vertcat(x[0] + x[1]),
        lh=[-0.05],
        uh=[0.05],
        con_h_expr_e=lambda x, p: ca.vertcat(x[0]),
        lh_e=[-0.01],
        uh_e=[0.01],
        idxsh=[0],
        idxsh_e=[0],
        Zl=[40.0, 40.0, 10.0],
        Zu=[40.0, 40.0, 10.0],
        zl=[0.0, 0.0, 1.0],
        zu=[0.0, 0.0, 1.0],
        Zl_e=[40.0, 40.0, 5.0],
        Zu_e=[40.0, 40.0, 5.0],
        zl_e=[0.0, 0.0, 0.0],
        zu_e=[0.0, 0.0, 0.0],
    )
    x0 = np.array([0.3, -0.1, 8.0, 0.0])
    ref = solve_ocp_ipopt(ocp, x0)
    assert ref.success and ref.time_build >= 0.0
    F = ocp.discrete_dynamics()
    for k in range(ocp.N):
        xn = np.asarray(F(ref.x[k], ref.u[k], [], ocp.dt[k])).ravel()
        np.testing.assert_allclose(xn, ref.x[k + 1], atol=1e-9)
    assert np.all(ref.u >= -0.4 - 1e-6) and np.all(ref.u <= 0.4 + 1e-6)  # IPOPT bound relaxation
    rows = [(k, j) for k, j, w in ocp.constraint_rows() if w is not None]
    stage, col, _ = ocp.soft_slots()
    sls, sus = ref.sl[stage, col], ref.su[stage, col]
    for (k, j), sl, su in zip(rows, sls, sus, strict=True):
        nbx = ocp.nbx
        if j < nbx:
            v, lo, hi = ref.x[k, ocp.idxbx[j]], ocp.lbx[j], ocp.ubx[j]
        elif k < ocp.N:
            v, lo, hi = ref.x[k, 0] + ref.x[k, 1], ocp.lh[j - nbx], ocp.uh[j - nbx]
        else:
            v, lo, hi = ref.x[k, 0], ocp.lh_e[j - nbx], ocp.uh_e[j - nbx]
        # the optimal slack is exactly the violation of its bound
        np.testing.assert_allclose(sl, max(lo - v, 0.0), atol=1e-6)
        np.testing.assert_allclose(su, max(v - hi, 0.0), atol=1e-6)
    assert ref.sl.max() + ref.su.max() > 1e-3  # some soft row is active


def test_set_params_changes_the_solution_of_a_parametric_ocp():
    """Stage parameters enter the dynamics: a double integrator pushed by a parameter force."""
    x, u, p = ca.SX.sym("x", 2), ca.SX.sym("u"), ca.SX.sym("p")
    f = ca.Function("f", [x, u, p], [ca.vertcat(x[1], u + p)])
    ocp = OCP(f, N=10, dt=0.05, n_p=1, W=[1.0, 1.0, 1e-2], W_e=[10.0, 10.0])
    s = RTISolver(ocp, codegen=False)
    x0 = np.array([0.0, 0.0])
    free = s.solve(x0, tol=1e-10).u.copy()
    np.testing.assert_allclose(free, 0.0, atol=1e-10)  # at rest and no force: nothing to do
    s.set_params([0.5])  # a constant disturbance on every stage
    pushed = s.solve(x0, tol=1e-10)
    assert pushed.status == "success"
    assert np.all(pushed.u[:3] < -0.1)  # the inputs lean against the force
    s.set_params(np.full((11, 1), -0.5))
    assert np.all(s.solve(x0, tol=1e-10).u[:3] > 0.1)
    with pytest.raises(ValueError, match="p"):
        s.set_params(np.zeros((3, 2)))


def test_filter_ocp_non_uniform_grid_sets_the_horizon():
    from nmpc_gym.models import Pendubot
    from nmpc_gym.safety import filter_ocp

    grid = [0.002] * 5 + [0.01] * 5 + [0.02] * 3
    ocp = filter_ocp(Pendubot(), 0.002, dt=np.array(grid))
    assert ocp.N == 13 and ocp.steps == 10  # each interval keeps the plant's 2 ms step
    np.testing.assert_allclose(ocp.dt, grid)
