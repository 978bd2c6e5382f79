"""Numerical tests of the robot models (thesis ch. 3): equilibria, derivatives, integration."""

from __future__ import annotations

import dataclasses
import math
from fractions import Fraction

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.spatial.transform import Rotation

from nmpc_gym.models import (
    Crazyflie,
    CrazyflieParams,
    MikroKopter,
    MikroKopterParams,
    Pendubot,
    PendubotParams,
    erk4,
    euler_to_quat,
    quat_to_euler,
)
from nmpc_gym.models.base import ERK4_STABILITY_REAL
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


# ----------------------------------------------------------------------------- ERK4 stability
def test_erk4_real_stability_constant():
    """``ERK4_STABILITY_REAL``: the root of |R(z)| = 1 on the negative real axis."""
    c = ERK4_STABILITY_REAL
    R = np.polynomial.Polynomial([1, 1, 1 / 2, 1 / 6, 1 / 24])  # ERK4 stability function
    assert R(-c) == pytest.approx(1.0, abs=2e-15)
    roots = np.roots([1, 4, 12, 24])  # R(z) = 1, z != 0:  z^3 + 4 z^2 + 12 z + 24 = 0
    real = roots[np.abs(roots.imag) < 1e-12].real
    assert real.size == 1 and -real[0] == pytest.approx(c, rel=1e-15)

    # c is the root to the last bit: the cubic changes sign between c's float neighbours
    # (exact rational arithmetic).
    def cubic(z):
        z = Fraction(z)
        return z**3 + 4 * z**2 + 12 * z + 24

    lo, hi = math.nextafter(c, 0.0), math.nextafter(c, math.inf)
    assert cubic(-lo) > 0 > cubic(-hi)
    assert abs(cubic(-c)) <= min(abs(cubic(-lo)), abs(cubic(-hi)))
    # Stable just inside, unstable just outside, and the only boundary on the real axis
    # (R never reaches -1 there: its minimum is ~0.27).
    assert abs(R(-c * (1 - 1e-9))) < 1 < abs(R(-c * (1 + 1e-9)))
    z = np.linspace(-c, 0, 100001)[1:-1]
    assert np.all(np.abs(R(z)) < 1) and R(z).min() > 0.27
    # ... and ERK4 itself (models.base.erk4) on xdot = -x at h = 0.999 c / 1.001 c.
    x, u, h = ca.SX.sym("x"), ca.SX.sym("u"), ca.SX.sym("h")
    f = ca.Function("f", [x, u], [-x])
    step = ca.Function("F", [x, h], [erk4(f, x, u, h)])
    for scale, grows in ((0.999, False), (1.001, True)):
        y = 1.0
        for _ in range(2000):
            y = float(step(y, scale * c))
        assert (abs(y) > 1) == grows


# ----------------------------------------------------------------------------- parametric form
def _random_params(cls, rng, friction=True):
    """Every dynamics parameter scaled by U(0.5, 1.5); Pendubot friction on or off."""
    nom = cls.params_cls()
    ch = {n: getattr(nom, n) * rng.uniform(0.5, 1.5) for n in cls.param_names}
    if cls is Pendubot:
        ch.update(
            {n: rng.uniform(0.0, 0.02) if friction else 0.0 for n in ("b1", "b2", "fc1", "fc2")}
        )
    return dataclasses.replace(nom, **ch)


@pytest.mark.parametrize("cls", MODELS)
def test_parametric_form_equals_a_fresh_model_bit_for_bit(cls):
    nominal = cls()
    rng = np.random.default_rng(5)
    for trial in range(4):
        params = _random_params(cls, rng, friction=trial % 2 == 0)
        fresh = cls(params)  # a model built (numbers folded in) with these parameters
        p = nominal.param_vector(params)
        np.testing.assert_array_equal(p, [getattr(params, n) for n in cls.param_names])
        zeros = [n for n, v in zip(cls.param_names, p, strict=True) if v == 0]
        sims = [nominal.simulator_p(0.015, 3, params), nominal.simulator_p(0.015, 3, params, zeros)]
        for _ in range(10):
            x, u = _random_point(fresh, rng)
            np.testing.assert_array_equal(
                np.array(nominal.f_p(x, u, p)).ravel(), np.array(fresh.f(x, u)).ravel()
            )
            expected = np.array(fresh.discretize(0.015, 3)(x, u)).ravel()
            for sim in sims:  # p was preset from params; only x and u are passed
                sim.args[0][:] = x
                sim.args[1][:] = u
                np.testing.assert_array_equal(sim.eval()[0], expected)
    # one class-level build, shared by all instances
    assert cls(params).discretize_p(0.015, 3) is nominal.discretize_p(0.015, 3)


def test_parametric_friction_is_exactly_zero_when_absent():
    """The numeric build leaves Coulomb friction out for fc = 0; the parametric one keeps
    ``fc tanh(dq / eps)`` with fc a symbol, which is exactly 0 there."""
    m = Pendubot()
    p_sym = ca.SX.sym("p", m.n_params)
    assert "tanh" not in str(m.f_expl_expr) and "tanh" in str(m.f_p(m.x, m.u, p_sym))
    rng = np.random.default_rng(8)
    for _ in range(20):
        x, u = _random_point(m, rng)
        np.testing.assert_array_equal(np.array(m.f_p(x, u, m.param_vector())).ravel(), _f(m, x, u))


def test_param_names_must_cover_the_fields_build_reads():
    class Incomplete(Pendubot):
        param_names = tuple(n for n in Pendubot.param_names if n != "g")

    m = Incomplete()  # the numeric build reads numbers, fine
    with pytest.raises(AttributeError, match=r"'g'.*param_names"):
        m.f_p  # noqa: B018
    # limits and render-only fields are not dynamics parameters
    assert not {"u_max", "dq_max", "l2"} & set(Pendubot.param_names)
    assert "omega_max" not in Crazyflie.param_names
    assert not {"tau_max", "omega_max"} & set(MikroKopter.param_names)
    with pytest.raises(ValueError, match="not in param_names"):
        Pendubot().discretize_p(0.01, 1, zeros=["u_max"])


def test_a_robot_with_the_older_build_has_no_parametric_form():
    class Legacy(Pendubot):
        def _build(self, x, u):  # reads self.params
            return Pendubot._build(self, x, u, self.params)

    m = Legacy(m2=0.1)
    assert not m.has_parametric_form and Pendubot().has_parametric_form
    np.testing.assert_array_equal(
        _f(m, m.up_up + 0.1, [0.2]), _f(Pendubot(m2=0.1), m.up_up + 0.1, [0.2])
    )
    with pytest.raises(TypeError, match="no parametric form"):
        m.discretize_p(0.01)


# ----------------------------------------------------------------------------- attitude
def test_rotation_evaluators_equal_the_casadi_matrices():
    """The models' numpy evaluators vs ``rotation_matrix_*`` (the matrices of the dynamics)
    and an independent construction (scipy), at random attitudes."""
    rng = np.random.default_rng(21)
    cf, mk = Crazyflie(), MikroKopter()
    for _ in range(50):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        x = np.zeros(13)
        x[3:7] = q
        S = np.array(rotation_matrix_quat(q))  # inertial -> body, eq. (3.12)
        R = cf.body_to_inertial_numpy(x)
        np.testing.assert_allclose(R, S.T, rtol=0, atol=1e-15)
        np.testing.assert_allclose(R, np.array(cf.body_to_inertial(x)), rtol=0, atol=0)
        np.testing.assert_allclose(R, Rotation.from_quat(q[[1, 2, 3, 0]]).as_matrix(), atol=1e-15)
        assert cf.up_z_numpy(x) == pytest.approx(S[2, 2], abs=1e-15)
        x[3:7] *= 1.3  # the attitude of a non-unit quaternion is that of q / |q|
        np.testing.assert_allclose(cf.body_to_inertial_numpy(x), S.T, atol=1e-15)

        gamma = rng.uniform([-np.pi, -1.5, -np.pi], [np.pi, 1.5, np.pi])
        x = np.zeros(16)
        x[3:6] = gamma
        R = mk.body_to_inertial_numpy(x)
        np.testing.assert_array_equal(R, np.array(rotation_matrix_euler(gamma)))
        scipy_R = Rotation.from_euler("ZYX", gamma[::-1]).as_matrix()  # R_z(psi) R_y R_x(phi)
        np.testing.assert_allclose(R, scipy_R, atol=1e-15)
        assert mk.up_z_numpy(x) == R[2, 2] == pytest.approx(np.cos(gamma[0]) * np.cos(gamma[1]))
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-15)


# ----------------------------------------------------------------------------- stiff modes
def test_rotor_eigenvalues_match_a_numerical_jacobian():
    rng = np.random.default_rng(13)
    for params in (MikroKopterParams(), _random_params(MikroKopter, rng)):
        m = MikroKopter(params)
        x, u = _random_point(m, rng)
        omega = x[12:16]
        h = 1e-7
        A = np.column_stack(
            [(_f(m, x + h * e, u) - _f(m, x - h * e, u)) / (2 * h) for e in np.eye(m.nx)]
        )
        # the rotor rows couple to nothing but their own speed: block-triangular A, so the
        # diagonal of the rotor block are eigenvalues of A
        np.testing.assert_array_equal(A[12:16, :12], 0.0)
        np.testing.assert_allclose(A[12:16, 12:16], np.diag(np.diag(A)[12:16]), atol=1e-6)
        lam = m.rotor_eigenvalues(omega)
        np.testing.assert_allclose(lam, np.diag(A)[12:16], rtol=1e-7)
        np.testing.assert_allclose(
            lam, MikroKopter().rotor_eigenvalues(omega, params), rtol=0, atol=0
        )
        # closed form of (3.31) with drag C_D Omega |Omega|
        p = m.params
        np.testing.assert_allclose(lam, -(2 * p.C_D * np.abs(omega) + p.D) / p.J_m, rtol=1e-14)
        # the largest stable ERK4 step is set by the fastest rotor mode
        lam_max = m.rotor_eigenvalues(p.omega_max)[0]
        assert m.max_stable_step() == pytest.approx(ERK4_STABILITY_REAL / -lam_max, rel=1e-15)
        assert m.max_stable_step(omega=omega) == pytest.approx(
            ERK4_STABILITY_REAL / np.abs(lam).max(), rel=1e-15
        )
        assert m.rotor_time_constant == pytest.approx(
            -1 / m.rotor_eigenvalues(m.hover_speed)[0], rel=1e-15
        )


def test_crazyflie_max_stable_step_from_the_norm_correction_eigenvalue():
    for k in (1.0, 40.0):
        m = Crazyflie(quat_gain=k)
        x, u = m.hover()
        x[3:7] = euler_to_quat(0.3, -0.2, 0.5)
        h = 1e-7
        A = np.column_stack(
            [(_f(m, x + h * e, u) - _f(m, x - h * e, u)) / (2 * h) for e in np.eye(m.nx)]
        )
        lam = np.linalg.eigvals(A[3:7, 3:7]).real  # zero rates: only the correction term
        assert lam.min() == pytest.approx(-2 * k, rel=1e-6)
        assert m.max_stable_step() == pytest.approx(ERK4_STABILITY_REAL / (2 * k), rel=1e-15)
    assert Crazyflie(quat_gain=0.0).max_stable_step() == np.inf


# ----------------------------------------------------------------------------- reliability
def test_check_state_enforces_the_valid_range_and_types():
    m = Pendubot()
    np.testing.assert_array_equal(m.check_state([0, 0, 499.0, -499.0]), [0, 0, 499.0, -499.0])
    with pytest.raises(ValueError, match=r"dq1 \[rad/s\] = 1000 is outside its valid range"):
        m.check_state([0, 0, 1e3, 0])
    with pytest.raises(TypeError, match="state"):
        m.check_state("abcd")
    with pytest.raises(ValueError, match="too large for a float"):
        m.check_state(np.array([0, 0, 0, 10**400], dtype=object))
    assert m.check_state([0, 0, 1e3, 0], in_range=False)[2] == 1e3
    cf = Crazyflie()
    with pytest.raises(ValueError, match="quaternion"):
        cf.check_state(np.zeros(13))
    for model in (m, cf, MikroKopter()):
        x = model.equilibrium()[0]
        assert model.in_state_range(x) and float(model.state_valid(x)) == 1.0
        assert float(model.state_valid(x + np.nan)) == 0.0
        lo, hi = model.state_range
        assert np.all(lo < x) and np.all(x < hi)


@pytest.mark.parametrize(
    ("cls", "kwargs", "kind", "match"),
    [
        (PendubotParams, {"dq_max": (np.nan, 5.0)}, ValueError, "dq_max must be finite"),
        (PendubotParams, {"dq_max": "7.8"}, TypeError, "dq_max"),
        (PendubotParams, {"m1": "0.2"}, TypeError, "m1 must be a real number"),
        (PendubotParams, {"g": 1e300}, ValueError, r"g must be a finite number in \[1e-12"),
        (CrazyflieParams, {"m": 1e-300}, ValueError, "m must be"),
        (CrazyflieParams, {"quat_gain": np.inf}, ValueError, "quat_gain"),
        (MikroKopterParams, {"m": 1e6}, ValueError, "hover speed"),
        (MikroKopterParams, {"J_m": None}, TypeError, "J_m"),
    ],
)
def test_parameters_are_validated(cls, kwargs, kind, match):
    with pytest.raises(kind, match=match):
        cls(**kwargs)


def test_substeps_and_dt_are_bounded():
    m = Pendubot()
    with pytest.raises(ValueError, match=r"steps must be an integer in \[1, 1000\]"):
        m.discretize(0.01, 10**5)
    with pytest.raises(ValueError, match="dt"):
        m.discretize(1e300, 1)
    with pytest.raises(TypeError, match="dt"):
        m.discretize("0.01", 1)
