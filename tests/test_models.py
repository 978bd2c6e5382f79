"""Numerical tests of the robot models (thesis ch. 3): equilibria, derivatives, integration."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from nmpc_gym.models import (
    Crazyflie,
    CrazyflieParams,
    MikroKopter,
    MikroKopterParams,
    Pendubot,
    PendubotParams,
    euler_to_quat,
    quat_to_euler,
)
from nmpc_gym.models.quadrotor import rotation_matrix_euler, rotation_matrix_quat

MODELS = [Pendubot, Crazyflie, MikroKopter]


def _f(model, x, u):
    return np.array(model.f(x, u)).ravel()


def _random_point(model, rng):
    """A state / input pair in the model's operating region."""
    if isinstance(model, Pendubot):
        x = rng.uniform([-np.pi, -np.pi, -5, -5], [np.pi, np.pi, 5, 5])
        u = rng.uniform(model.u_min, model.u_max)
    elif isinstance(model, Crazyflie):
        x = np.concatenate([rng.normal(size=3), euler_to_quat(*rng.uniform(-1, 1, 3)),
                            rng.normal(size=3), rng.normal(size=3)])  # fmt: skip
        u = rng.uniform(model.u_min, model.u_max)
    else:
        x = np.concatenate([rng.normal(size=3), rng.uniform(-1, 1, 3), rng.normal(size=3),
                            rng.normal(size=3), rng.uniform(0.02, 0.09, 4)])  # fmt: skip
        u = rng.uniform(model.u_min, model.u_max)
    return x, u


# ----------------------------------------------------------------------------- equilibria
@pytest.mark.parametrize("which", ["up-up", "down-down"])
def test_pendubot_equilibria(which):
    m = Pendubot()
    x, u = m.equilibrium(which)
    np.testing.assert_allclose(_f(m, x, u), 0.0, atol=1e-12)
    expected = np.zeros(4) if which == "up-up" else np.array([-np.pi, 0, 0, 0])
    np.testing.assert_allclose(x, expected)
    with pytest.raises(ValueError, match="unknown"):
        m.equilibrium("sideways")


def test_crazyflie_hover_inside_bounds():
    m = Crazyflie()
    x, u = m.hover((0.5, -0.2, 1.0))
    assert u == pytest.approx(np.full(4, 15.78), abs=5e-3)
    assert np.all(u > m.u_min) and np.all(u < m.u_max)
    np.testing.assert_array_equal(m.u_max, 22.0)
    np.testing.assert_allclose(_f(m, x, u), 0.0, atol=1e-12)
    # The Table 3.2 mass (0.33 kg) cannot hover within 22 krpm.
    heavy = Crazyflie(m=0.33)
    assert heavy.hover_speed > heavy.params.omega_max


def test_mikrokopter_hover_and_rotor_dynamics():
    m = MikroKopter()
    p = m.params
    x, u = m.hover((0.0, 0.0, 1.0))
    assert m.hover_speed == pytest.approx(0.0655, abs=5e-5)  # kHz
    assert m.hover_torque == pytest.approx(0.0756, abs=5e-5)  # N m
    assert np.all(np.abs(u) < p.tau_max)
    np.testing.assert_allclose(_f(m, x, u), 0.0, atol=1e-12)
    # Largest sustainable speed at the torque limit: C_D w^2 + D w = tau_max.
    w_max = (-p.D + np.sqrt(p.D**2 + 4 * p.C_D * p.tau_max)) / (2 * p.C_D)
    assert w_max == pytest.approx(0.091, abs=5e-4)
    xs = x.copy()
    xs[12:16] = w_max
    assert _f(m, xs, np.full(4, p.tau_max))[12:16] == pytest.approx(np.zeros(4), abs=1e-12)
    # Rotor time constant at hover: from the closed form and from the Jacobian.
    assert m.rotor_time_constant == pytest.approx(0.044, abs=1e-3)
    A, _ = m.linearize(x, u)
    np.testing.assert_allclose(np.diag(A)[12:16], -1.0 / m.rotor_time_constant, rtol=1e-12)
    # ERK4 at the 15 ms period is stable for the rotor mode (lambda dt ~ -0.34).
    z = -0.015 / m.rotor_time_constant
    assert z == pytest.approx(-0.34, abs=0.01)
    R = 1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24
    assert abs(R) < 1
    assert m.max_stable_step() > 0.015
    # ... and the step response of the rotor decays with that time constant.
    F = m.discretize(0.001, 1)
    xr = xs.copy()
    xr[12:16] = m.hover_speed + 1e-5
    for _ in range(44):
        xr = np.array(F(xr, u)).ravel()
    ratio = (xr[12] - m.hover_speed) / 1e-5
    assert ratio == pytest.approx(np.exp(-0.044 / m.rotor_time_constant), rel=1e-3)


# ----------------------------------------------------------------------------- derivatives
@pytest.mark.parametrize("cls", MODELS)
def test_jacobians_match_central_differences(cls):
    m = cls()
    rng = np.random.default_rng(42)
    for _ in range(5):
        x, u = _random_point(m, rng)
        A, B = m.linearize(x, u)
        h = 1e-6
        A_fd = np.column_stack(
            [(_f(m, x + h * e, u) - _f(m, x - h * e, u)) / (2 * h) for e in np.eye(m.nx)]
        )
        B_fd = np.column_stack(
            [(_f(m, x, u + h * e) - _f(m, x, u - h * e)) / (2 * h) for e in np.eye(m.nu)]
        )
        np.testing.assert_allclose(A, A_fd, rtol=1e-6, atol=1e-6 * max(1.0, np.abs(A).max()))
        np.testing.assert_allclose(B, B_fd, rtol=1e-6, atol=1e-6 * max(1.0, np.abs(B).max()))


@pytest.mark.parametrize("cls", MODELS)
def test_discrete_jacobians_match_finite_differences(cls):
    m = cls()
    x, u = _random_point(m, np.random.default_rng(3))
    dF = m.discrete_jacobians(0.015, 3)
    xn, A, B = (np.array(v) for v in dF(x, u))
    F = m.discretize(0.015, 3)
    h = 1e-6
    A_fd = np.column_stack(
        [
            (np.array(F(x + h * e, u)) - np.array(F(x - h * e, u))).ravel() / (2 * h)
            for e in np.eye(m.nx)
        ]
    )
    np.testing.assert_allclose(xn.ravel(), np.array(F(x, u)).ravel(), rtol=0, atol=0)
    np.testing.assert_allclose(A, A_fd, rtol=1e-6, atol=1e-6)
    assert B.shape == (m.nx, m.nu)


# ----------------------------------------------------------------------------- integration
@pytest.mark.parametrize("cls", MODELS)
def test_erk4_matches_solve_ivp(cls):
    m = cls()
    x0, u = _random_point(m, np.random.default_rng(7))
    T, steps = 0.1, 200
    xT = np.array(m.discretize(T, steps)(x0, u)).ravel()
    sol = solve_ivp(lambda t, x: _f(m, x, u), (0, T), x0, method="DOP853", rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(xT, sol.y[:, -1], rtol=1e-8, atol=1e-9)
    # ERK4 is 4th order: halving the step cuts the error by ~16.
    e1 = np.abs(np.array(m.discretize(T, 5)(x0, u)).ravel() - sol.y[:, -1]).max()
    e2 = np.abs(np.array(m.discretize(T, 10)(x0, u)).ravel() - sol.y[:, -1]).max()
    assert 10 < e1 / e2 < 22


def test_erk4_substeps_equal_repeated_single_steps():
    for m, dt, n in ((Pendubot(), 0.02, 10), (Crazyflie(), 0.015, 3), (MikroKopter(), 0.015, 3)):
        x, u = _random_point(m, np.random.default_rng(11))
        one = m.discretize(dt / n, 1)
        y = x
        for _ in range(n):
            y = np.array(one(y, u)).ravel()
        np.testing.assert_array_equal(np.array(m.discretize(dt, n)(x, u)).ravel(), y)


def test_pendubot_energy_conserved_without_torque():
    m = Pendubot()
    E = m.energy
    x = np.array([-np.pi + 0.8, 0.5, 1.0, -2.0])
    E0 = float(E(x))
    sim = m.simulator(0.002, 1)
    drift = 0.0
    for _ in range(1000):  # 2 s at the thesis rate
        x = sim(x, [0.0])[0].copy()
        drift = max(drift, abs(float(E(x)) - E0))
    assert drift / abs(E0) < 1e-6
    # The energy really moves between kinetic and potential (not a trivial state).
    assert abs(x[2]) + abs(x[3]) > 0.1


def test_pendubot_friction_dissipates_energy():
    m = Pendubot(b1=1e-3, b2=1e-3, fc1=1e-3)
    x = np.array([-np.pi + 0.8, 0.5, 1.0, -2.0])
    E0 = float(m.energy(x))
    x1 = np.array(m.discretize(2.0, 1000)(x, [0.0])).ravel()
    assert float(m.energy(x1)) < E0 - 1e-4


def test_euler_and_quaternion_attitudes_propagate_identically():
    """Same inertia, same body rates, zero moments: the MikroKopter (Euler, E matrix) and
    Crazyflie (quaternion, eq. 3.25) attitude kinematics must give the same rotation."""
    J = {"Jxx": 0.02, "Jyy": 0.03, "Jzz": 0.045}
    cf, mk = Crazyflie(**J), MikroKopter(**J)
    gamma0 = np.array([0.3, -0.2, 0.7])
    w0 = np.array([0.4, -0.3, 0.8])
    xq = np.zeros(13)
    xq[3:7] = euler_to_quat(*gamma0)
    xq[10:13] = w0
    xe, ue = mk.hover()
    xe[3:6] = gamma0
    xe[9:12] = w0
    uq = cf.hover()[1]  # equal rotor speeds: zero moments in both models
    S = lambda q: np.array(rotation_matrix_quat(q))  # inertial -> body  # noqa: E731
    R = lambda g: np.array(rotation_matrix_euler(g))  # body -> inertial  # noqa: E731
    np.testing.assert_allclose(S(xq[3:7]).T, R(gamma0), atol=1e-15)
    np.testing.assert_allclose(quat_to_euler(xq[3:7]), gamma0, atol=1e-14)
    Fq, Fe = cf.discretize(0.01, 4), mk.discretize(0.01, 4)
    for _ in range(150):  # 1.5 s
        xq = np.array(Fq(xq, uq)).ravel()
        xe = np.array(Fe(xe, ue)).ravel()
    np.testing.assert_allclose(xq[10:13], xe[9:12], atol=1e-12)  # same rigid-body rates
    np.testing.assert_allclose(S(xq[3:7]).T, R(xe[3:6]), atol=1e-9)
    np.testing.assert_allclose(quat_to_euler(xq[3:7]), xe[3:6], atol=1e-9)
    assert np.abs(xe[3:6] - gamma0).max() > 0.3  # the attitude moved substantially


def test_crazyflie_quaternion_norm_stays_one():
    m = Crazyflie()
    x, u = m.hover((0.0, 0.0, 1.0))
    x[3:7] = euler_to_quat(0.2, -0.1, 0.4)
    x[10:13] = (1.5, -0.7, 2.5)  # rad/s: a tumbling free rotation
    sim = m.simulator(0.005, 1)
    worst = 0.0
    for _ in range(12000):  # 60 s
        x = sim(x, u)[0].copy()
        worst = max(worst, abs(np.linalg.norm(x[3:7]) - 1.0))
    assert worst < 1e-9
    # A perturbed norm is pulled back by the correction term (rate 2 k).
    x[3:7] *= 1.01
    for _ in range(1000):  # 5 s
        x = sim(x, u)[0].copy()
    assert abs(np.linalg.norm(x[3:7]) - 1.0) < 1e-5


# ----------------------------------------------------------------------------- parameters
def test_parameter_overrides():
    assert Pendubot(m2=0.1).params.m2 == 0.1
    assert Pendubot(PendubotParams(), l1=0.2).params.l1 == 0.2
    cf = Crazyflie(m=0.05)
    assert cf.params.m == 0.05
    assert cf.hover_speed == pytest.approx(np.sqrt(0.05 * 9.81 / (4 * 3.25e-4)))
    mk = MikroKopter(MikroKopterParams(Jzz=0.018))
    assert mk.params.Jzz == 0.018
    assert MikroKopter().params.Jzz == 0.07  # thesis default kept


@pytest.mark.parametrize("cls", MODELS)
def test_unknown_parameter_raises(cls):
    with pytest.raises(ValueError, match="unknown parameter"):
        cls(not_a_parameter=1.0)


@pytest.mark.parametrize(
    ("cls", "kwargs"),
    [
        (PendubotParams, {"m1": -1.0}),
        (PendubotParams, {"l2": float("nan")}),
        (PendubotParams, {"b1": -0.1}),
        (CrazyflieParams, {"m": 0.0}),
        (CrazyflieParams, {"C_T": float("inf")}),
        (CrazyflieParams, {"quat_gain": -1.0}),
        (MikroKopterParams, {"J_m": -0.08}),
        (MikroKopterParams, {"tau_max": float("nan")}),
    ],
)
def test_invalid_parameter_values_raise(cls, kwargs):
    with pytest.raises(ValueError):
        cls(**kwargs)


def test_params_type_checked_and_inputs_validated():
    with pytest.raises(TypeError):
        Crazyflie(PendubotParams())
    m = Pendubot()
    with pytest.raises(ValueError, match="shape"):
        m.xdot([0.0, 0.0, 0.0], [0.0])
    with pytest.raises(ValueError, match="finite"):
        m.xdot([0.0, np.nan, 0.0, 0.0], [0.0])
    with pytest.raises(ValueError):
        m.discretize(-0.1)
