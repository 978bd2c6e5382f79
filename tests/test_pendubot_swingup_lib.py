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


def test_energy_conserved_with_rotors_and_zero_friction():
    m = Pendubot(**ROTORS)
    x = np.array([-np.pi + 0.8, 0.5, 1.0, -2.0])
    E0 = float(m.energy(x))
    sim = m.simulator(0.002, 1)
    drift = 0.0
    for _ in range(1000):
        x = sim(x, [0.0])[0].copy()
        drift = max(drift, abs(float(m.energy(x)) - E0))
    assert drift / abs(E0) < 1e-6
    assert abs(x[2]) + abs(x[3]) > 0.1
    # the rotors change the motion (they are not a no-op)
    x_nom = np.array(Pendubot().discretize(2.0, 1000)(x, [0.0])).ravel()
    x_rot = np.array(m.discretize(2.0, 1000)(x, [0.0])).ravel()
    assert np.max(np.abs(x_nom - x_rot)) > 1e-2


@pytest.mark.parametrize("shape", ["fc1", "fa1", "fs1"])
def test_each_coulomb_shape_dissipates_and_saturates(shape):
    m = Pendubot(**{shape: 0.01, "fc_eps": 0.1})
    x = np.array([-np.pi + 0.8, 0.5, 1.0, -2.0])
    x1 = np.array(m.discretize(2.0, 1000)(x, [0.0])).ravel()
    assert float(m.energy(x1)) < float(m.energy(x)) - 1e-4
    f = lambda v: float(
        Pendubot.friction(v, 0.0, *(0.01 * (n == shape) for n in ("fc1", "fa1", "fs1")), 0.1)
    )  # noqa: E731, E501
    assert f(0.0) == 0.0 and f(-1.0) == -f(1.0)
    assert 0.0099 < f(100.0) <= 0.01


@pytest.mark.parametrize("bad", [{"n1": 0.0}, {"Jr2": -1e-6}, {"fa2": -0.1}, {"n2": -2.0}])
def test_bad_rotor_and_friction_parameters_are_rejected(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        Pendubot.make_params(bad)


def test_new_fields_are_dataclass_fields():
    names = {f.name for f in dataclasses.fields(Pendubot.params_cls)}
    assert {"Jr1", "n1", "Jr2", "n2", "fa1", "fa2", "fs1", "fs2"} <= names
