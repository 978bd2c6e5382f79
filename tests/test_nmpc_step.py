"""Engine tests of issue 9, item 2: one compiled call per RTI step.

The one-call step (``RTISolver(compiled_step=True)``, the default with the compiled
preparation and the C kernel) must reproduce the Python-glue step bit for bit on every
path (shortcut, Riccati active set, dense QP), hand out results that later steps do not
overwrite, keep the never-crash rules, and the lazy DAQP warm-start shift must equal
shifting one step at a time.
"""

from __future__ import annotations

import numpy as np
import pytest

from nmpc_gym.benchmarks.rti import cartpole_ocp
from nmpc_gym.models import Pendubot
from nmpc_gym.nmpc import RTISolver
from nmpc_gym.nmpc.qp import DAQPDense, SoftRows, daqp_available
from nmpc_gym.presets.pendubot import pendubot_ocp

pytestmark = pytest.mark.skipif(not daqp_available(), reason="needs daqp")


def _solver(ocp, **kw):
    s = RTISolver(ocp, qp_solver="daqp_condensed", **kw)
    if kw.get("compiled_step", True) and s._sref is None:
        pytest.skip("no C compiler: the one-call step is not built")
    return s


def _loop(solver, x, sim, steps, reset=None):
    if reset is not None:
        solver.reset(*reset)
    out = []
    for _ in range(steps):
        r = solver.step(x)
        out.append((r, solver.last_path))
        x = np.asarray(sim(x, r.u0)[0], dtype=float).reshape(-1)
    return out


def _same(a, b):
    for (ra, pa), (rb, pb) in zip(a, b, strict=True):
        assert pa == pb
        assert ra.status == rb.status and ra.fallback == rb.fallback
        for key in ("u0", "x", "u", "sl", "su"):
            np.testing.assert_array_equal(getattr(ra, key), getattr(rb, key), err_msg=key)
        assert ra.cost == rb.cost


def test_one_call_step_is_bit_identical_to_the_python_glue_pendubot():
    model = Pendubot()
    ocp = pendubot_ocp(model)
    sim = model.simulator(0.002)
    x0 = np.array([0.3, -0.3, 3.0, -2.0])  # a bound is active on the first steps
    new = _loop(_solver(ocp), x0, sim, 200)
    old = _loop(_solver(ocp, compiled_step=False), x0, sim, 200)
    paths = {p for _, p in new}
    assert {"shortcut", "riccati_active_set"} <= paths
    _same(new, old)


@pytest.mark.parametrize("soft", [None, "l2"])
def test_one_call_step_is_bit_identical_on_the_qp_and_active_set_paths(soft):
    ocp = cartpole_ocp(10, soft)
    F = ocp.discrete_dynamics()

    def sim(x, u):
        return (np.asarray(F(x, u, np.zeros(0), 0.02)).reshape(-1),)

    x0, reset = np.zeros(4), (np.zeros(4), np.zeros(1))
    new = _loop(_solver(ocp), x0, sim, 120, reset)
    old = _loop(_solver(ocp, compiled_step=False), x0, sim, 120, reset)
    paths = {p for _, p in new}
    assert "shortcut" in paths and paths & {"qp", "riccati_active_set"}
    _same(new, old)


def test_results_of_the_one_call_step_are_not_overwritten_by_later_steps():
    model = Pendubot()
    s = _solver(pendubot_ocp(model))
    x = np.array([0.05, 0.0, 0.0, 0.0])
    s.step(x)
    r1 = s.step(x)
    assert s.last_path == "shortcut"
    kept = (r1.u0.copy(), r1.x.copy(), r1.u.copy())
    s.step(np.array([0.1, -0.05, 0.3, 0.2]))
    np.testing.assert_array_equal(r1.u0, kept[0])
    np.testing.assert_array_equal(r1.x, kept[1])
    np.testing.assert_array_equal(r1.u, kept[2])
    assert r1.x.shape == (s.N + 1, s.nx) and r1.u.shape == (s.N, s.nu)
    # the stage-0 state of the returned plan is the embedded x0, exactly
    np.testing.assert_array_equal(r1.x[0], x)
    # the shared zero slacks cannot be written through
    assert not np.any(r1.sl) and not np.any(r1.su)
    with pytest.raises(ValueError):
        r1.sl[...] = 1.0


def test_one_call_step_never_crashes_on_a_nan_state():
    s = _solver(pendubot_ocp(Pendubot()))
    x = np.array([0.05, 0.0, 0.0, 0.0])
    for _ in range(3):
        s.step(x)
    r = s.step(np.array([np.nan, 0.0, 0.0, 0.0]))
    assert r.fallback and r.status == "nan_input"
    assert np.all(np.isfinite(r.u0)) and abs(r.u0[0]) <= 0.4
    r = s.step(x)  # and recovers
    assert r.status == "success" and not r.fallback


def test_compiled_step_must_be_a_bool():
    with pytest.raises(TypeError, match="compiled_step"):
        RTISolver(pendubot_ocp(Pendubot()), compiled_step="yes", codegen=False)


def test_reference_validation_stays_exact_on_the_fast_path():
    s = RTISolver(pendubot_ocp(Pendubot()), codegen=False)
    N, ny = s.N, s.ocp.ny
    huge = np.full((N, ny), 1e308)  # finite, although its sum overflows
    s.set_reference(huge)
    np.testing.assert_array_equal(s._Yref.T, huge)
    bad = np.zeros((N, ny))
    bad[3, 2] = np.nan
    with pytest.raises(ValueError, match="finite"):
        s.set_reference(bad)
    with pytest.raises(ValueError, match="shape"):
        s.set_reference(np.zeros((N + 1, ny)))
    with pytest.raises(ValueError, match="finite"):
        s.init_trajectory(np.full((N + 1, s.nx), np.inf), np.zeros((N, s.nu)))
    with pytest.raises(ValueError, match="yref_e"):
        s.set_reference(np.zeros((N, ny)), np.array([0.0, np.nan, 0.0, 0.0]))


def _eager_shift(arrs, maps, ns):
    """The one-step warm-start shift of DAQPDense before it became lazy."""
    su, sr, rp, mode = arrs
    u_src, r_src, s_src = maps
    for arr, src in ((su, u_src), (sr, r_src), (rp, r_src)):
        arr[:] = np.where(src >= 0, arr[np.maximum(src, 0)], 0).astype(arr.dtype)
    if ns:
        src2 = np.concatenate([s_src, np.where(s_src >= 0, s_src + ns, -1)])
        mode[:] = np.where(src2 >= 0, mode[np.maximum(src2, 0)], 0)


@pytest.mark.parametrize("k", [1, 2, 3, 7, 12, 40])
def test_lazy_warm_start_shift_equals_shifting_step_by_step(k):
    rng = np.random.default_rng(k)
    N, nu, ng, ns = 6, 2, 3, 4
    nU, nr = N * nu, N * ng
    u_src = np.where(np.arange(nU) + nu < nU, np.arange(nU) + nu, -1)
    r_src = np.where(np.arange(nr) + ng < nr, np.arange(nr) + ng, -1)
    s_src = np.array([1, 2, 3, -1])
    soft = SoftRows(np.array([0, 3, 6, 9]), np.ones(ns), np.ones(ns), np.zeros(ns), np.zeros(ns))
    qp = DAQPDense(soft=soft)
    qp.set_shift_map(u_src, r_src, s_src)
    qp._sense_u = rng.integers(0, 4, nU).astype(np.int32)
    qp._sense_r = rng.integers(0, 4, nr).astype(np.int32)
    qp._rows_prev = rng.random(nr) < 0.5
    qp._mode = rng.integers(0, 3, 2 * ns).astype(np.int8)
    ref = [a.copy() for a in (qp._sense_u, qp._sense_r, qp._rows_prev, qp._mode)]
    for _ in range(k):
        qp.shift()
        _eager_shift(ref, (u_src, r_src, s_src), ns)
    assert qp._pending_shifts == k
    qp._flush_shifts()
    for got, want in zip((qp._sense_u, qp._sense_r, qp._rows_prev, qp._mode), ref, strict=True):
        np.testing.assert_array_equal(got, want)
        assert got.dtype == want.dtype
    assert qp._pending_shifts == 0


def test_a_deep_copy_continues_the_one_call_step_identically():
    import copy

    model = Pendubot()
    sim = model.simulator(0.002)
    s = _solver(pendubot_ocp(model))
    x = np.array([0.05, -0.02, 0.1, 0.0])
    for _ in range(5):
        x = np.asarray(sim(x, s.step(x).u0)[0]).reshape(-1)
    c = copy.deepcopy(s)
    assert c._sref is not None and c._sref is not s._sref
    xa = xb = x
    for _ in range(20):
        ra, rb = s.step(xa), c.step(xb)
        assert s.last_path == c.last_path == "shortcut"
        np.testing.assert_array_equal(ra.u0, rb.u0)
        np.testing.assert_array_equal(ra.x, rb.x)
        xa = np.asarray(sim(xa, ra.u0)[0]).reshape(-1)
        xb = np.asarray(sim(xb, rb.u0)[0]).reshape(-1)
    assert not rb.sl.flags.writeable


def test_local_feedback_is_the_kernels_riccati_gain_and_predicts_the_step():
    model = Pendubot()
    s = _solver(pendubot_ocp(model))
    x = np.array([0.02, -0.01, 0.05, 0.0])
    s.reset(np.zeros(4))
    K, k, A, B = s.local_feedback()
    assert K.shape == (1, 4) and A.shape == (4, 4) and B.shape == (4, 1)
    np.testing.assert_allclose(K, s._cc.K[0], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(k, s._cc.kff[0], rtol=1e-9, atol=1e-12)
    X0, U0 = s.X, s.U
    r = s.step(x)  # unconstrained near upright: the QP's first step is the linear law
    assert s.last_path == "shortcut"
    np.testing.assert_allclose(r.u[0], U0[0] + K @ (x - X0[0]) + k, rtol=1e-9, atol=1e-12)
    # A, B: the sensitivities of the first interval's discrete dynamics at the iterate
    F = s.ocp.discrete_dynamics()
    dt = float(np.asarray(s.ocp.dt).reshape(-1)[0])

    def f(xv, uv):
        return np.asarray(F(xv, uv, np.zeros(0), dt)).reshape(-1)

    h = 1e-6
    A_fd = np.column_stack([(f(X0[0] + h * e, U0[0]) - f(X0[0] - h * e, U0[0])) / (2 * h)
                            for e in np.eye(4)])  # fmt: skip
    B_fd = (f(X0[0], U0[0] + h) - f(X0[0], U0[0] - h)) / (2 * h)
    np.testing.assert_allclose(A, A_fd, atol=1e-6)
    np.testing.assert_allclose(B[:, 0], B_fd, atol=1e-6)
