"""Pendubot model extensions (issue 11, item 5) and the swing-up library parts (item 3)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from nmpc_gym.models import Pendubot

# ------------------------------------------------------------------ item 5: model parameters
ROTORS = {"Jr1": 2.0e-6, "n1": 14.0, "Jr2": 1.5e-6, "n2": 9.0}
FRICTION = {"b1": 2e-3, "b2": 1e-3, "fc1": 4e-3, "fa1": 6e-3, "fa2": 3e-3, "fs1": 2e-3,
            "fs2": 5e-3, "fc_eps": 0.2}  # fmt: skip


def _kinetic_energy(p, q, dq):
    """T from the bodies' velocities (not from eq. (3.3)): link COMs, link inertias,
    the thesis' reflected Jm, a shoulder rotor at n1 dq1, an elbow rotor at dq1 + n2 dq2."""
    q1, q2 = q
    w1, w2 = dq[0], dq[0] + dq[1]
    # COM positions: link 1 at a1 along its axis, link 2 at l1 + a2 (angles from vertical)
    v1 = p.a1 * w1 * np.array([-math.cos(q1), -math.sin(q1)])
    v2 = p.l1 * w1 * np.array([-math.cos(q1), -math.sin(q1)]) + p.a2 * w2 * np.array(
        [-math.cos(q1 + q2), -math.sin(q1 + q2)]
    )
    T = 0.5 * p.m1 * v1 @ v1 + 0.5 * p.J1 * w1**2 + 0.5 * p.m2 * v2 @ v2 + 0.5 * p.J2 * w2**2
    T += 0.5 * p.Jm * w1**2 + 0.5 * p.Jr1 * (p.n1 * w1) ** 2
    return T + 0.5 * p.Jr2 * (w1 + p.n2 * dq[1]) ** 2


def _mass_from_energy(p, q):
    """M(q) by polarisation of the quadratic form T(dq) (exact up to rounding)."""
    e = np.eye(2)
    T = lambda v: _kinetic_energy(p, q, v)  # noqa: E731
    M = np.empty((2, 2))
    for i in range(2):
        for j in range(2):
            M[i, j] = T(e[i] + e[j]) - T(e[i]) - T(e[j])  # T = dq' M dq / 2
    return M


def _xdot_by_hand(p, x, u):
    """The dynamics written out by hand in numpy: M from :func:`_mass_from_energy`,
    C by Christoffel symbols of that M (finite differences in q2), G of (3.5), friction."""
    q, dq = np.asarray(x[:2]), np.asarray(x[2:])
    M = _mass_from_energy(p, q)
    h = 1e-6
    e2 = np.array([0.0, h])
    dM = (_mass_from_energy(p, q + e2) - _mass_from_energy(p, q - e2)) / (2 * h)
    # C = dM/dt dq - 0.5 d(dq' M dq)/dq, only q2 enters M
    C = dM @ dq * dq[1] - 0.5 * np.array([0.0, dq @ dM @ dq])
    s1, s12 = math.sin(q[0]), math.sin(q[0] + q[1])
    G = np.array(
        [
            -(p.m1 * p.a1 + p.m2 * p.l1) * p.g * s1 - p.m2 * p.a2 * p.g * s12,
            -p.m2 * p.a2 * p.g * s12,
        ]
    )
    fr = []
    for i in range(2):
        b, fc, fa, fs = (getattr(p, f"{n}{i + 1}") for n in ("b", "fc", "fa", "fs"))
        v, eps = dq[i], p.fc_eps
        fr.append(b * v + fc * math.tanh(v / eps) + fa * 2 / math.pi * math.atan(v / eps)
                  + fs * v / math.sqrt(v * v + eps * eps))  # fmt: skip
    ddq = np.linalg.solve(M, np.array([u, 0.0]) - np.array(fr) - C - G)
    return np.concatenate([dq, ddq])


def test_rotor_inertia_enters_m11_m12_m22_as_derived():
    p = Pendubot.make_params(ROTORS)
    base = Pendubot.make_params()
    for q2 in (-2.0, 0.0, 0.7):
        d = _mass_from_energy(p, (0.3, q2)) - _mass_from_energy(base, (0.3, q2))
        n1, n2, J1, J2 = p.n1, p.n2, p.Jr1, p.Jr2
        np.testing.assert_allclose(d, [[n1**2 * J1 + J2, n2 * J2], [n2 * J2, n2**2 * J2]],
                                   rtol=1e-9, atol=1e-15)  # fmt: skip
        np.testing.assert_allclose(Pendubot.rotor_terms(p), (d[0, 0], d[0, 1], d[1, 1]),
                                   rtol=1e-9)  # fmt: skip


@pytest.mark.parametrize("extra", [{}, ROTORS, FRICTION, {**ROTORS, **FRICTION}])
def test_dynamics_match_a_hand_derived_transcription(extra):
    p = Pendubot.make_params(extra)
    m = Pendubot(p)
    rng = np.random.default_rng(3)
    for _ in range(20):
        x = rng.uniform([-4, -4, -9, -9], [4, 4, 9, 9])
        u = rng.uniform(-0.4, 0.4)
        np.testing.assert_allclose(m.xdot(x, [u]), _xdot_by_hand(p, x, u), rtol=1e-6, atol=1e-6)


def test_defaults_reproduce_the_thesis_model_bit_for_bit():
    """Zero rotors and zero new friction give exactly the expressions of (3.3)-(3.8)."""
    m = Pendubot()
    p = m.params
    assert (p.Jr1, p.Jr2, p.n1, p.n2, p.fa1, p.fa2, p.fs1, p.fs2) == (0, 0, 1, 1, 0, 0, 0, 0)
    rng = np.random.default_rng(0)
    for _ in range(20):
        x = rng.uniform(-6, 6, 4)
        u = float(rng.uniform(-0.4, 0.4))
        q1, q2, dq1, dq2 = x
        c2, s2 = math.cos(q2), math.sin(q2)
        m11 = p.m1 * p.a1**2 + p.m2 * (p.l1**2 + p.a2**2 + 2 * p.l1 * p.a2 * c2)
        m11 += p.J1 + p.J2 + p.Jm
        m12 = p.m2 * (p.a2**2 + p.l1 * p.a2 * c2) + p.J2
        m22 = p.m2 * p.a2**2 + p.J2
        h = p.m2 * p.l1 * p.a2 * s2
        g2 = -p.m2 * p.a2 * p.g * math.sin(q1 + q2)
        g1 = -(p.m1 * p.a1 + p.m2 * p.l1) * p.g * math.sin(q1) + g2
        r1 = u - (-h * dq2**2 - 2 * h * dq1 * dq2) - g1
        r2 = -(h * dq1**2) - g2
        det = m11 * m22 - m12 * m12
        want = [dq1, dq2, (m22 * r1 - m12 * r2) / det, (-m12 * r1 + m11 * r2) / det]
        got = m.xdot(x, [u])
        np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-12)
    # the parametric form still equals a fresh model with the new parameters
    q = Pendubot.make_params({**ROTORS, **FRICTION})
    x, u = np.array([0.3, -1.0, 2.0, -3.0]), np.array([0.2])
    np.testing.assert_allclose(
        np.array(m.f_p(x, u, m.param_vector(q))).ravel(), Pendubot(q).xdot(x, u), rtol=1e-14
    )


def _simulate(m, x, n, dt=0.004):
    sim = m.simulator(dt, 1)
    for _ in range(n):
        x = np.array(sim(x, [0.0])[0])
    return x


def test_energy_conserved_with_rotors_and_zero_friction():
    m = Pendubot(**ROTORS)
    x = np.array([-np.pi + 0.8, 0.5, 1.0, -2.0])
    E0 = float(m.energy(x))
    sim = m.simulator(0.002, 1)
    drift = 0.0
    E = m.energy
    for k in range(1000):
        x = sim(x, [0.0])[0].copy()
        if k % 10 == 0:
            drift = max(drift, abs(float(E(x)) - E0))
    assert drift / abs(E0) < 1e-6
    assert abs(x[2]) + abs(x[3]) > 0.1
    # the rotors change the motion (they are not a no-op)
    x_nom, x_rot = _simulate(Pendubot(), x, 500), _simulate(m, x, 500)
    assert np.max(np.abs(x_nom - x_rot)) > 1e-2


@pytest.mark.parametrize("shape", ["fc1", "fa1", "fs1"])
def test_each_coulomb_shape_dissipates_and_saturates(shape):
    m = Pendubot(**{shape: 0.01, "fc_eps": 0.1})
    x = np.array([-np.pi + 0.8, 0.5, 1.0, -2.0])
    x1 = _simulate(m, x, 500)
    assert float(m.energy(x1)) < float(m.energy(x)) - 1e-4
    coef = [0.01 * (n == shape) for n in ("fc1", "fa1", "fs1")]

    def f(v):
        return float(Pendubot.friction(v, 0.0, *coef, 0.1))

    assert f(0.0) == 0.0 and f(-1.0) == -f(1.0)
    assert 0.0099 < f(100.0) <= 0.01


@pytest.mark.parametrize("bad", [{"n1": 0.0}, {"Jr2": -1e-6}, {"fa2": -0.1}, {"n2": -2.0}])
def test_bad_rotor_and_friction_parameters_are_rejected(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        Pendubot.make_params(bad)


def test_new_fields_are_dataclass_fields():
    names = {f.name for f in dataclasses.fields(Pendubot.params_cls)}
    assert {"Jr1", "n1", "Jr2", "n2", "fa1", "fa2", "fs1", "fs2"} <= names


# ------------------------------------------------------------------ item 3: swing-up library
from nmpc_gym.control.tracking import TrajectoryTracker, tvlqr  # noqa: E402
from nmpc_gym.presets.pendubot_swingup import (  # noqa: E402
    SwingUp,
    SwingUpLibrary,
    library_tracker,
    min_time_swingup,
    shipped_library,
    swingup_trajectory,
    up_mask,
)

DOWN = np.array([-np.pi, 0.0, 0.0, 0.0])


@pytest.fixture(scope="module")
def fast_down():
    return min_time_swingup(Pendubot(), DOWN, N=40, steps=3, T_guess=1.5, tol=1e-6)


def test_min_time_swingup_reaches_up_up_inside_the_limits(fast_down):
    m = Pendubot()
    r = fast_down
    assert r.success and 0.4 < r.T < 1.2
    np.testing.assert_allclose(r.x[-1], [0, 0, 0, 0], atol=1e-6)
    np.testing.assert_allclose(r.x[0], DOWN, atol=1e-9)
    assert np.all(np.abs(r.u) <= m.params.u_max + 1e-7)
    assert r.t_up is not None and 0 < r.t_up <= r.T
    # the velocity limits cost time, and hold (node-wise) in the solution
    lim = min_time_swingup(m, DOWN, velocity_limits=True, N=40, steps=3, guess=r, tol=1e-6)
    assert lim.success and lim.T > r.T + 0.05
    assert np.all(np.abs(lim.x[:, 2:]) <= np.asarray(m.params.dq_max) + 1e-5)
    # a weaker motor takes longer: the limit is read from the parameters
    weak = min_time_swingup(Pendubot(u_max=0.3), DOWN, N=40, steps=3, guess=r, tol=1e-6)
    assert weak.success and weak.T > r.T


def test_smooth_swingup_penalises_the_torque_rate(fast_down):
    m = Pendubot()
    T = 1.2 * fast_down.T + 0.15
    tv = []
    for w in (1e-4, 1e-2):
        s = swingup_trajectory(m, DOWN, T, N=50, guess=fast_down, rate_weight=w, tol=1e-6)
        assert s.success
        np.testing.assert_allclose(s.x[-1], 0.0, atol=1e-6)
        assert np.all(np.abs(s.u) <= m.params.u_max + 1e-7) and abs(s.u[0]) < 1e-12
        tv.append(float(np.sum(np.abs(np.diff(s.u)))))
    assert tv[1] < 0.8 * tv[0]


def test_tvlqr_ends_in_the_goal_matrix_and_converges_to_the_dare():
    m = Pendubot()
    tr = TrajectoryTracker(m, 0.002, dt=0.01, Q=[10, 10, 1, 1], R=10.0, codegen=False,
                           x_goal=m.up_up, u_goal=[0.0])  # fmt: skip
    X = np.zeros((201, 4))
    U = np.zeros((200, 1))
    P = tvlqr(m, X, U, 0.01, tr.Q, tr.R, 10 * np.eye(4), steps=5)
    np.testing.assert_array_equal(P[-1], 10 * np.eye(4))
    np.testing.assert_allclose(P[0], tr.P_goal, rtol=1e-4)  # 2 s of recursion
    assert np.all(np.linalg.eigvalsh(P[0]) > 0)


def test_tracker_swings_up_from_a_perturbed_start_and_hands_over(fast_down):
    m = Pendubot()
    s = swingup_trajectory(m, DOWN, 1.2 * fast_down.T + 0.15, N=50, guess=fast_down, tol=1e-6)
    ctrl = library_tracker(SwingUpLibrary([s], {}), m, 0.002, codegen=False)
    sim = m.simulator(0.002, 1)
    x = DOWN + np.array([0.08, -0.08, 0.0, 0.0])
    X = [x]
    for _ in range(1000):
        u = ctrl(x)
        assert np.all(np.isfinite(u)) and abs(u[0]) <= m.params.u_max + 1e-9
        x = np.array(sim(x, u)[0])
        X.append(x)
    X = np.array(X)
    up = up_mask(m.params, X)
    assert up[-250:].all() and np.argmax(up) * 0.002 < s.T + 0.2
    assert ctrl.active  # the LQR holds it
    np.testing.assert_allclose(X[-1], 0.0, atol=2e-2)


def test_tracker_rejects_bad_arguments():
    with pytest.raises(TypeError, match="model"):
        TrajectoryTracker("pendubot", 0.002)
    with pytest.raises(ValueError, match="period"):
        TrajectoryTracker(Pendubot(), -1.0)
    with pytest.raises(ValueError, match="slack"):
        TrajectoryTracker(Pendubot(), 0.002, idxbx=[2], lbx=[-1], ubx=[1], slack="l3")
    tr = TrajectoryTracker(Pendubot(), 0.002, codegen=False)
    with pytest.raises(ValueError, match="t must increase"):
        tr.prepare([0.0, 0.0], np.zeros((2, 4)), np.zeros(2))


def test_library_save_load_mirror_and_nearest(tmp_path):
    t = np.linspace(0, 1, 11)
    x = np.column_stack([np.linspace(-3, 0, 11), np.linspace(1, 0, 11), np.zeros(11), np.zeros(11)])
    e = SwingUp(t, x, 0.1 * np.ones(11), 1.0, True, "ok", 0.5, 0.0, {"N": 10})
    from nmpc_gym.presets.pendubot_swingup import _mirror

    lib = SwingUpLibrary([e, _mirror(e)], {"what": "test", "params": {}})
    path = lib.save(tmp_path / "lib")
    back = SwingUpLibrary.load(path)
    assert len(back.entries) == 2 and back.provenance["what"] == "test"
    assert len(back.provenance["sha256_npz"]) == 64
    np.testing.assert_array_equal(back.entries[1].x, -x)
    k, tk, d = back.nearest([3.0, -1.0, 0.0, 0.0])  # the mirror's start
    assert (k, tk) == (1, 0.0) and d < 1e-9
    k, tk, _ = back.nearest([-1.5 + 2 * np.pi, 0.5, 0.0, 0.0])  # wrapped, mid-way
    assert k == 0 and abs(tk - 0.5) < 1e-9


def test_shipped_libraries_match_the_thesis_robot():
    for vl in (False, True):
        lib = shipped_library(vl)
        assert lib.matches(Pendubot()) and not lib.matches(Pendubot(u_max=1.0))
        # without limits every start has a swing-up; inside the chapter-4 velocity limits
        # (x 0.9) IPOPT found 42 of 64 (the others: see the provenance's failed_starts)
        assert len(lib.entries) >= (0.6 if vl else 1.0) * lib.provenance["n_starts"]
        assert len(lib.entries) + len(lib.provenance["failed_starts"]) == 64
        _, tk, d = lib.nearest(DOWN)
        assert tk == 0.0 and d < 1e-9
        m = Pendubot()
        for e in lib.entries:
            np.testing.assert_allclose(e.x[-1, 2:], 0.0, atol=1e-5)
            assert np.all(np.abs(e.u) <= m.params.u_max + 1e-6)
            if vl:
                assert np.all(np.abs(e.x[:, 2:]) <= 0.9 * np.asarray(m.params.dq_max) + 1e-5)
