"""Engine tests of issue 9: soft constraints without slack variables (the Riccati
active set and DAQP's slack / row working sets), exact against full QPs and IPOPT;
bit-identical replays after reset(); Levenberg-Marquardt, SQP iterations per step and
the deadline rule."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from nmpc_gym.models import Pendubot
from nmpc_gym.nmpc import OCP, RTISolver, solve_ocp_ipopt
from nmpc_gym.nmpc.condensing import CCondenser, NumpyCondenser
from nmpc_gym.nmpc.qp import DAQPDense, SoftRows
from nmpc_gym.presets.pendubot import pendubot_ocp

X0_PENDUBOT = np.array([0.1, 0.0, 20.0, -9.0])  # joint speeds beyond (7.8, 5): slacks active


def _kernel_or_skip(nx, nu, ng, ng_e):
    lib, _ = CCondenser.compile(nx, nu, ng, ng_e)
    if lib is None:
        pytest.skip("no C compiler")
    return lib


def _random_stages(rng, N, nx, nu, ng, ng_e):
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
    return M, H, g, C, v, He, ge, Ce, ve


def test_penalised_and_fixed_riccati_equal_the_dense_equality_qp():
    """riccati(penalised, fixed) + forward_mu == the dense condensed QP with the row
    penalties added and the fixed inputs eliminated; mu is its gradient."""
    rng = np.random.default_rng(3)
    N, nx, nu, ng, ng_e, skip = 6, 3, 2, 2, 1, 0
    blocks = _random_stages(rng, N, nx, nu, ng, ng_e)
    ref = NumpyCondenser(N, nx, nu, ng, ng_e)(*blocks)
    F = np.asfortranarray
    M, H, g, C, v, He, ge, Ce, ve = blocks
    stage = [F(np.hstack(list(M))), F(np.hstack(list(H))), F(g.T), F(np.hstack(list(C))),
             F(v.T), F(He), ge.copy(), F(Ce), ve.copy()]  # fmt: skip
    nU, nr = N * nu, N * ng + ng_e
    cc = CCondenser(
        N, nx, nu, ng, ng_e, stage, np.zeros((nU, nU)), np.zeros((nr, nU)), skip,
        _kernel_or_skip(nx, nu, ng, ng_e),
    )  # fmt: skip
    pen = rng.random(nr) < 0.5
    # some penalties purely linear (w = 0, q != 0: an eliminated L1 slack)
    cc.wr[:] = np.where(pen & (rng.random(nr) < 0.6), rng.uniform(1, 10, nr), 0.0)
    cc.qr[:] = np.where(pen, rng.normal(size=nr), 0.0)
    cc.br[:] = rng.normal(size=nr)
    fixed = rng.random(nU) < 0.3
    cc.ufix[:] = np.where(fixed, rng.normal(size=nU), np.nan)
    assert cc.riccati(penalised=True, fixed=True)
    dx0 = rng.normal(size=nx)
    dx, du, rows = np.zeros((N + 1) * nx), np.zeros(nU), np.zeros(nr)
    cc.forward_mu(cc.forward_pointers(dx0, dx, du, rows))
    # dense: rows r = G zt with zt = (dx0, 1, du); cost 0.5 du'Huu du + (gu + Hux dx0)'du
    # + sum 0.5 w (r - b)^2 + q (r - b)
    G = np.hstack([ref["Gx"], ref["gc"][:, None], ref["Gu"]])
    Gu, c0 = ref["Gu"], G[:, : nx + 1] @ np.concatenate([dx0, [1.0]])
    w, q, b = cc.wr, cc.qr, cc.br
    Hd = ref["Huu"] + Gu.T @ (w[:, None] * Gu)
    fd = ref["gu"] + ref["Hux"] @ dx0 + Gu.T @ (w * (c0 - b) + q)
    fr = ~fixed
    du_ref = np.where(fixed, cc.ufix, 0.0)
    du_ref[fr] = np.linalg.solve(
        Hd[np.ix_(fr, fr)], -(fd[fr] + Hd[np.ix_(fr, fixed)] @ du_ref[fixed])
    )
    np.testing.assert_allclose(du, du_ref, atol=1e-10)
    np.testing.assert_allclose(rows, G @ np.concatenate([dx0, [1.0], du_ref]), atol=1e-10)
    grad = Hd @ du_ref + fd
    np.testing.assert_allclose(cc.mu[fixed], grad[fixed], atol=1e-9)
    np.testing.assert_allclose(cc.mu[fr], 0.0, atol=1e-9)
    # without penalties and fixed inputs: the plain unconstrained solution again
    assert cc.riccati()
    cc.forward(cc.forward_pointers(dx0, dx, du, rows), True)
    du_unc = -np.linalg.solve(ref["Huu"], ref["gu"] + ref["Hux"] @ dx0)
    np.testing.assert_allclose(du, du_unc, atol=1e-10)


def _full_slack_qp(H, f, A, lo, hi, soft: SoftRows):
    """The condensed QP (2.58) with both slack variables of every soft row (reference)."""
    nU, nr, ns = H.shape[0], A.shape[0], soft.n
    nv = nU + 2 * ns
    Hf = np.zeros((nv, nv))
    Hf[:nU, :nU] = H
    d = np.arange(nU, nv)
    Hf[d, d] = np.concatenate([soft.Zl, soft.Zu]) + soft.reg
    ff = np.concatenate([f, soft.zl, soft.zu])
    Af = np.zeros((nr, nv))
    Af[:, :nU] = A
    Af[soft.rows, nU + np.arange(ns)] = 1.0
    Af[soft.rows, nU + ns + np.arange(ns)] = -1.0
    lof = np.concatenate([lo[:nU], np.zeros(2 * ns), lo[nU:]])
    hif = np.concatenate([hi[:nU], np.full(2 * ns, np.inf), hi[nU:]])
    out = DAQPDense(screen=False).solve(Hf, ff, Af, lof, hif)
    return out


@pytest.mark.parametrize("screen", [True, False])
@pytest.mark.parametrize("kind", ["l2", "l1", "mixed"])
@pytest.mark.parametrize("seed", range(6))
def test_daqp_working_sets_equal_the_full_slack_qp(kind, seed, screen):
    """Slack elimination / slack columns on demand / row screening give the full
    slack QP's solution, cold and warm (a perturbed second QP), in 1..max_rounds rounds."""
    rng = np.random.default_rng(seed)
    nU, nr, ns = 12, 30, 18
    L = rng.normal(size=(nU, nU))
    H = L @ L.T + 0.5 * np.eye(nU)
    A = rng.normal(size=(nr, nU))
    soft_rows = np.sort(rng.choice(nr, ns, replace=False))
    one = np.ones(ns)
    Z = {"l2": 50.0 * one, "l1": 0.0 * one, "mixed": np.where(rng.random(ns) < 0.5, 20.0, 0.0)}[
        kind
    ]
    z = {"l2": 0.0 * one, "l1": 5.0 * one, "mixed": np.where(Z == 0, 3.0, rng.uniform(0, 2, ns))}[
        kind
    ]
    soft = SoftRows(soft_rows, Z, Z * 1.5, z, z * 0.5, reg=1e-6)
    solver = DAQPDense(soft=soft, screen=screen)
    for trial in range(2):
        f = rng.normal(size=nU) * 8
        lo = np.concatenate([np.full(nU, -3.0), -rng.uniform(0.5, 2, nr)])
        hi = np.concatenate([np.full(nU, 3.0), rng.uniform(0.5, 2, nr)])
        lo[nU + rng.choice(nr, 5)] = -np.inf  # one-sided rows
        ref = _full_slack_qp(H, f, A, lo, hi, soft)
        out = solver.solve(H, f, A, lo, hi, guess=np.zeros(nU))
        assert ref.status == out.status == "success", (trial, solver.rounds)
        np.testing.assert_allclose(out.v, ref.v, atol=1e-6, err_msg=f"trial {trial}")
        assert 1 <= solver.rounds <= solver.max_rounds


def _cartpole_f():
    x, u = ca.SX.sym("x", 4), ca.SX.sym("u", 1)
    M, m, l, g = 1.0, 0.1, 0.5, 9.81
    s, c = ca.sin(x[1]), ca.cos(x[1])
    den = M + m * s**2
    ddp = (u[0] - m * s * (l * x[3] ** 2 - g * c)) / den
    ddphi = (u[0] * c - m * l * x[3] ** 2 * s * c + (M + m) * g * s) / (l * den)
    return ca.Function("cartpole", [x, u], [ca.vertcat(x[2], x[3], ddp, ddphi)])


def cartpole_soft_ocp(N=20, slack="l2", u_max=4.0):
    """A cart-pole whose reference lies beyond its soft track and speed limits."""
    w, z = ([1e3, 1e3], [0.0, 0.0]) if slack == "l2" else ([0.0, 0.0], [1e2, 1e2])
    return OCP(
        _cartpole_f(), N=N, dt=0.02, W=[10, 10, 1, 1, 0.1], W_e=[10, 10, 1, 1],
        lbu=[-u_max], ubu=[u_max], idxbx=[0, 2], lbx=[-1.0, -1.5], ubx=[1.0, 1.5],
        idxsbx=[0, 1], Zl=w, Zu=w, zl=z, zu=z,
        yref=[1.5, 0, 0, 0, 0], yref_e=[1.5, 0, 0, 0],
    )  # fmt: skip


@pytest.mark.parametrize("slack", ["l2", "l1"])
def test_closed_loop_paths_agree_step_by_step(slack):
    """Cart-pole against its soft limits, inputs saturating: the RTI steps of the
    Riccati active set, of the dense DAQP QP with working sets and of condensed OSQP
    with every slack variable are the same QP solutions (synchronised iterates)."""
    ocp = cartpole_soft_ocp(slack=slack)
    _kernel_or_skip(ocp.nx, ocp.nu, ocp.nbx + ocp.nh, ocp.nbx + ocp.nh_e)
    a = RTISolver(ocp, condensing="c", codegen=False)
    b = RTISolver(ocp, condensing="c", codegen=False, riccati_iters=0, ipm_iters=0)
    c = RTISolver(ocp, qp_solver="osqp_condensed", codegen=False)
    F = ocp.discrete_dynamics()
    x = np.zeros(4)
    paths = []
    osqp_ok = 0
    for k in range(60):
        for s in (b, c):
            s.init_trajectory(a.X, a.U)
        ra, rb, rc = a.step(x), b.step(x), c.step(x)
        assert ra.status == rb.status == "success", k
        paths.append(a.last_path)
        # the dense QP regularises its slack columns (SLACK_REG): exact up to ~1e-8 on L1
        tol = 1e-8 if slack == "l2" else 1e-7
        np.testing.assert_allclose(ra.u, rb.u, atol=tol, err_msg=f"step {k}")
        np.testing.assert_allclose(ra.sl, rb.sl, atol=tol)
        np.testing.assert_allclose(ra.su, rb.su, atol=tol)
        # OSQP (ADMM) sometimes stops at max_iter on the L1 slacks' tiny curvature
        osqp_ok += rc.status == "success"
        if rc.status == "success":
            np.testing.assert_allclose(ra.u, rc.u, atol=1e-4, err_msg=f"step {k}")
        x = np.asarray(F(x, ra.u0, np.zeros(0), 0.02)).ravel()
    assert max(np.max(ra.su), np.max(ra.sl)) > 1e-3  # soft limits active at the end
    if slack == "l2":
        assert "riccati_active_set" in paths
    assert b.last_path == "qp"
    assert osqp_ok >= 50


@pytest.mark.parametrize("slack", ["l2", "l1", "hard"])
def test_riccati_interior_point_equals_the_dense_qp_step_by_step(slack):
    """The Riccati interior-point path alone (no active set) solves the same QPs as the
    dense DAQP QP: cart-pole against its soft (L1 / L2) or hard state limits with
    saturating inputs, synchronised iterates; the IPM path is the one taken."""
    if slack == "hard":
        ocp = OCP(
            _cartpole_f(), N=20, dt=0.02, W=[10, 10, 1, 1, 0.1], W_e=[10, 10, 1, 1],
            lbu=[-4.0], ubu=[4.0], idxbx=[0, 2], lbx=[-1.0, -1.5], ubx=[1.0, 1.5],
            yref=[1.5, 0, 0, 0, 0], yref_e=[1.5, 0, 0, 0],
        )  # fmt: skip
    else:
        ocp = cartpole_soft_ocp(slack=slack)
    _kernel_or_skip(ocp.nx, ocp.nu, ocp.nbx + ocp.nh, ocp.nbx + ocp.nh_e)
    a = RTISolver(ocp, condensing="c", codegen=False, riccati_iters=0, ipm_iters=50)
    b = RTISolver(ocp, condensing="c", codegen=False, riccati_iters=0, ipm_iters=0)
    c = RTISolver(ocp, condensing="c", codegen=False)  # active set, IPM, polish
    F = ocp.discrete_dynamics()
    x = np.zeros(4)
    paths, iters = [], []
    for k in range(60):
        b.init_trajectory(a.X, a.U)
        c.init_trajectory(a.X, a.U)
        U0 = a.U.copy()
        ra, rb, rc = a.step(x), b.step(x), c.step(x)
        if slack == "hard":  # the same QP objective (b's dense QP: inputs only)
            H, f = b._Hqp, b._fqp
            va, vb = (ra.u - U0).ravel(), (rb.u - U0).ravel()
            Ja, Jb = 0.5 * va @ H @ va + f @ va, 0.5 * vb @ H @ vb + f @ vb
            assert Ja <= Jb + 1e-7 * (1.0 + abs(Jb)), (k, Ja, Jb)
        assert ra.status == rb.status == rc.status == "success", k
        paths.append(a.last_path)
        if a.last_path == "riccati_ipm":
            iters.append(ra.qp_iter)
        # the interior point stops at IPM_TOL: a weakly active row (tiny multiplier)
        # keeps a small distance mu / lambda from its bound
        # (hard rows: a nearly flat last input moves by ~1e-4 at the same objective)
        tol = 1e-3 if slack == "hard" else 1e-5
        np.testing.assert_allclose(ra.u, rb.u, atol=tol, err_msg=f"step {k}")
        np.testing.assert_allclose(ra.su, rb.su, atol=1e-5)
        np.testing.assert_allclose(ra.sl, rb.sl, atol=1e-5)
        # default: active set, else the interior point polished by the active set on its
        # sets (exact where the active set applies; active hard rows keep the IPM's)
        np.testing.assert_allclose(rc.u, rb.u, atol=tol, err_msg=f"step {k}")
        x = np.asarray(F(x, ra.u0, np.zeros(0), 0.02)).ravel()
    assert paths.count("riccati_ipm") >= 10, paths  # the limits were active
    assert "qp" not in paths
    assert 0 < max(iters) <= 50
    if slack != "hard":
        assert max(np.max(ra.su), np.max(ra.sl)) > 1e-3


@pytest.mark.parametrize("riccati_iters, ipm_iters", [(10, 50), (0, 0), (0, 50)])
@pytest.mark.parametrize("slack", ["l2", "l1"])
def test_c_kernel_sqp_matches_ipopt_on_every_path(slack, riccati_iters, ipm_iters):
    """SQP to convergence on the Pendubot's soft limits matches IPOPT with the QPs solved
    by the Riccati active set (+ interior point), the dense QP, or the interior point."""
    ocp = pendubot_ocp(slack=slack)
    _kernel_or_skip(ocp.nx, ocp.nu, ocp.nbx + ocp.nh, ocp.nbx + ocp.nh_e)
    ref = solve_ocp_ipopt(ocp, X0_PENDUBOT)
    assert ref.success and ref.su.max() > 0.1
    s = RTISolver(
        ocp, condensing="c", codegen=False, riccati_iters=riccati_iters, ipm_iters=ipm_iters
    )
    res = s.solve(X0_PENDUBOT, tol=1e-11)
    assert res.status == "success"
    np.testing.assert_allclose(res.u, ref.u, atol=1e-6)
    np.testing.assert_allclose(res.x, ref.x, atol=1e-6)
    np.testing.assert_allclose(res.su, ref.su, atol=1e-5)
    np.testing.assert_allclose(res.sl, ref.sl, atol=1e-5)


def test_cartpole_sqp_with_saturated_inputs_and_soft_limits_matches_ipopt():
    ocp = cartpole_soft_ocp(N=15, u_max=2.0)
    x0 = np.array([0.6, 0.1, 1.2, 0.0])
    ref = solve_ocp_ipopt(ocp, x0)
    assert ref.success
    for iters in (10, 0):
        solver = RTISolver(ocp, codegen=False, riccati_iters=iters, ipm_iters=iters and 50)
        res = solver.solve(x0, tol=1e-11)
        assert res.status == "success"
        np.testing.assert_allclose(res.u, ref.u, atol=1e-6)
        np.testing.assert_allclose(res.su, ref.su, atol=1e-5)


BACKENDS = ["daqp_condensed", "osqp_condensed", "osqp_sparse"]


def _replay(solver, x0, steps, sim):
    us = []
    x = x0.copy()
    for _ in range(steps):
        r = solver.step(x)
        us.append(r.u.copy())
        x = sim(x, r.u0)
    return np.array(us)


@pytest.mark.parametrize("qp_solver", BACKENDS)
@pytest.mark.parametrize("problem", ["pendubot_soft", "crazyflie_step"])
def test_reset_replays_bit_identical(qp_solver, problem):
    """reset() forgets every warm start (DAQP active / working sets, OSQP iterates, the
    shortcut's state): the same closed loop after reset() gives the same bits."""
    if problem == "pendubot_soft":
        ocp = pendubot_ocp()
        model = Pendubot()
        F = model.simulator(0.002)
        x0, u0 = X0_PENDUBOT * 0.5, np.zeros(1)
        yref = None
    else:
        from nmpc_gym.models import Crazyflie
        from nmpc_gym.presets.crazyflie import crazyflie_ocp

        model = Crazyflie()
        ocp = crazyflie_ocp(N=12, model=model)
        F = model.simulator(0.015)
        x0, u0 = model.hover()
        xg, _ = model.hover((0.3, -0.3, 0.2))
        yref = (np.tile(np.concatenate([xg, u0]), (12, 1)), xg)
    s = RTISolver(ocp, qp_solver=qp_solver, codegen=False)

    def sim(x, u):
        return F(x, u)[0].copy()

    runs = []
    for _ in range(2):
        s.reset(x0, u0)
        if yref is not None:
            s.set_reference(*yref)
        runs.append(_replay(s, x0, 25, sim))
    np.testing.assert_array_equal(runs[0], runs[1])


def test_levenberg_marquardt_keeps_the_sqp_fixed_point():
    ocp = pendubot_ocp()
    ref = solve_ocp_ipopt(ocp, X0_PENDUBOT)
    res = RTISolver(ocp, codegen=False, levenberg_marquardt=0.5).solve(
        X0_PENDUBOT, tol=1e-11, max_iter=500
    )
    assert res.status == "success"
    np.testing.assert_allclose(res.u, ref.u, atol=1e-6)
    # and it damps the first RTI step (smaller than the Gauss-Newton step)
    a = RTISolver(ocp, codegen=False, shift=False)
    b = RTISolver(ocp, codegen=False, shift=False, levenberg_marquardt=10.0)
    ra, rb = a.step(X0_PENDUBOT), b.step(X0_PENDUBOT)
    assert np.abs(rb.u).max() < np.abs(ra.u).max()


def test_sqp_iterations_per_step_converge_to_the_nlp_solution():
    ocp = pendubot_ocp()
    ref = solve_ocp_ipopt(ocp, X0_PENDUBOT)
    s = RTISolver(ocp, codegen=False, shift=False, sqp_iters=30)
    r = s.step(X0_PENDUBOT)
    assert r.status == "success" and r.sqp_iter == 30
    np.testing.assert_allclose(r.u, ref.u, atol=1e-6)


def test_time_budget_stops_iterations_and_deadline_applies_previous_input():
    ocp = pendubot_ocp()
    # a generous budget: all iterations fit, nothing late
    s = RTISolver(ocp, codegen=False, sqp_iters=3, time_budget_us=1e7)
    r = s.step(X0_PENDUBOT)
    assert r.status == "success" and r.sqp_iter == 3 and not r.fallback
    # a budget no step can meet: one iteration, then the deadline rule applies the
    # previous solution's stage-1 input (here: the shifted plan of the step before)
    s = RTISolver(ocp, codegen=False, sqp_iters=5, time_budget_us=1e-3)
    s.step(X0_PENDUBOT)
    u_prev = s.U[0].copy()  # the shifted plan's first input = old stage-1 input
    r = s.step(X0_PENDUBOT)
    assert r.status == "deadline" and r.fallback and r.sqp_iter == 1
    np.testing.assert_array_equal(r.u0, np.clip(u_prev, ocp.lbu, ocp.ubu))
    assert np.all(np.isfinite(r.u)) and r.u0.shape == (1,)


def test_merit_line_search_in_rti_gives_a_bounded_successful_step():
    ocp = pendubot_ocp()
    s = RTISolver(ocp, codegen=False, line_search=True)
    r = s.step(X0_PENDUBOT)
    assert r.status == "success" and abs(r.u0[0]) <= 0.4
    assert 0 < r.info.get("step_length", 1.0) <= 1.0


@pytest.mark.parametrize(
    "kw",
    [
        {"levenberg_marquardt": -1.0},
        {"levenberg_marquardt": float("nan")},
        {"sqp_iters": 0},
        {"sqp_iters": 1.5},
        {"time_budget_us": 0.0},
        {"time_budget_us": float("inf")},
    ],
)
def test_robustness_options_are_validated(kw):
    with pytest.raises(ValueError, match=next(iter(kw))):
        RTISolver(pendubot_ocp(), codegen=False, **kw)


def test_interior_point_survives_large_barrier_weights_on_the_obstacle_filter():
    """The obstacle filter (N = 50, Crazyflie, balls thrown at a hovering policy): barrier
    weights ~1e12 on an almost active side cancel a Cholesky pivot of ``R + B^T P B``; the
    interior point regularises it instead of failing to the dense 200-input QP (before:
    66 of 400 steps there, up to 4.8 s each)."""
    import gymnasium as gym

    import nmpc_gym.experiments.obstacles.filtering as OF
    from nmpc_gym.presets.crazyflie import obstacle_filter
    from nmpc_gym.wrappers import NMPCSafetyFilter

    env = gym.make("nmpc_gym/CrazyflieBalls-v0", reference=OF.START, start=OF.START)
    ocp, sp = obstacle_filter(env, "lcl")
    _kernel_or_skip(ocp.nx, ocp.nu, ocp.nbx + ocp.nh, ocp.nbx + ocp.nh_e)
    f = NMPCSafetyFilter(
        env, policy=OF.HoverPolicy(env, OF.START), ocp=ocp, stage_params=sp,
        warm_start=OF.WARM_START,
    )  # fmt: skip
    f.reset(seed=1)
    paths = []
    for _ in range(200):
        *_, term, trunc, info = f.step(None)
        paths.append(f.solver.last_path)
        assert not info["safety_filter"]["fallback"]
        if term or trunc:
            break
    assert paths.count("riccati_ipm") >= 20
    assert "qp" not in paths


def test_interior_point_returns_a_nearly_converged_iterate_instead_of_the_dense_qp():
    """A step of the obstacle filter (N = 50; captured by the obstacles experiment,
    ``tests/data/obstacle_filter_ipm_stall.npz``) on which the interior point stalls at
    mu ~ 1e-7, short of IPM_TOL: it returns that iterate (flagged inexact, it meets
    IPM_ACCEPT) instead of leaving the step to the dense 200-input QP (43-150 ms here,
    seconds inside the loop)."""
    from pathlib import Path

    import gymnasium as gym

    from nmpc_gym.presets.crazyflie import obstacle_filter

    cap = np.load(Path(__file__).parent / "data" / "obstacle_filter_ipm_stall.npz")
    env = gym.make("nmpc_gym/CrazyflieBalls-v0", reference=(0, 0, 0.4), start=(0, 0, 0.4))
    ocp, _ = obstacle_filter(env, "lcl", N=50)
    _kernel_or_skip(ocp.nx, ocp.nu, ocp.nbx + ocp.nh, ocp.nbx + ocp.nh_e)
    s = RTISolver(ocp, shift=False)
    s.set_params(cap["P"])
    s.set_reference(np.hstack([cap["Xr"][:-1], cap["Ur"]]), cap["Xr"][-1])
    s.init_trajectory(cap["X"], cap["U"])
    r = s.step(cap["x0"])
    assert r.status == "success" and not r.fallback
    assert s.last_path == "riccati_ipm"
    assert s._cc._ipm_args.inexact == 1
    assert (
        np.all(np.isfinite(r.u))
        and np.all(r.u0 >= ocp.lbu - 1e-9)
        and np.all(r.u0 <= ocp.ubu + 1e-9)
    )


def test_dense_qp_off_falls_back_instead_of_solving_the_dense_qp():
    """``dense_qp=False``: a step no Riccati path solves (here: both disabled, limits
    active) falls back (bounded time) with a finite input inside its bounds; the
    default solves it."""
    ocp = cartpole_soft_ocp(slack="l1")
    _kernel_or_skip(ocp.nx, ocp.nu, ocp.nbx + ocp.nh, ocp.nbx + ocp.nh_e)
    kw = {"condensing": "c", "codegen": False, "riccati_iters": 0, "ipm_iters": 0}
    a = RTISolver(ocp, dense_qp=False, **kw)
    b = RTISolver(ocp, **kw)
    F = ocp.discrete_dynamics()
    x = np.zeros(4)
    for _ in range(60):  # the closed loop of b until a step needs the dense QP
        X, U = b.X.copy(), b.U.copy()
        rb = b.step(x)
        if b.last_path == "qp":
            break
        x = np.asarray(F(x, rb.u0, np.zeros(0), 0.02)).ravel()
    assert b.last_path == "qp" and rb.status == "success"
    a.init_trajectory(X, U)
    ra = a.step(x)
    assert ra.fallback and ra.status == "qp_failed" and a.last_path == "none"
    assert np.all(np.isfinite(ra.u0)) and abs(float(ra.u0[0])) <= 4.0
    with pytest.raises(TypeError, match="dense_qp"):
        RTISolver(ocp, dense_qp="no", **kw)
