"""Thesis ch. 7: blending mechanism (7.5)-(7.8), the MI OCP (7.2), controller, env, pilots."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nmpc_gym.control.blending import (
    LAMBDA_MAX,
    PHIndex,
    largest_residual,
    ph_index,
    richards_log_ratio,
    saturated_distance,
)

mpmath = pytest.importorskip("mpmath")  # via torch -> sympy: the high-precision reference


# ----------------------------------------------------------------------------- blending
def _dsat_mp(d: float, r: float, mu1: float, mu2: float, theta2: float, zeta: float) -> float:
    """(7.7) in 60-digit arithmetic, written exactly as printed."""
    with mpmath.workdps(60):
        d, r, mu1, mu2, theta2, zeta = map(mpmath.mpf, (d, r, mu1, mu2, theta2, zeta))
        base = 1 + zeta * mpmath.exp(-theta2 * (d - mu2 * r))
        return float(mu1 * r / base ** (1 / zeta))


@pytest.mark.parametrize("zeta", [1e-13, 1e-8, 1e-3, 0.1, 1.0])
@pytest.mark.parametrize("d", [0.0, 1e-4, 0.01, 0.0525, 0.08, 0.1, 0.15, 0.175])
def test_richards_matches_high_precision(d: float, zeta: float) -> None:
    r, mu1, mu2, theta2 = 0.175, 0.99, 0.3, 55.0
    ref = _dsat_mp(d, r, mu1, mu2, theta2, zeta)
    got = saturated_distance(d, r, mu1, mu2, theta2, zeta)
    assert got == pytest.approx(ref, rel=1e-12, abs=0.0)


def test_naive_formula_is_wrong_at_thesis_zeta() -> None:
    # the printed formula in doubles: (1 + 1e-13 e^a)^(1e13) loses ~3 digits or more
    r, mu1, mu2, theta2, zeta = 0.175, 0.99, 0.3, 55.0, 1e-13
    d = 0.08
    naive = mu1 * r / (1 + zeta * math.exp(-theta2 * (d - mu2 * r))) ** (1 / zeta)
    ref = _dsat_mp(d, r, mu1, mu2, theta2, zeta)
    assert abs(naive - ref) / ref > 1e-6
    assert saturated_distance(d, r, mu1, mu2, theta2, zeta) == pytest.approx(ref, rel=1e-12)


def test_gompertz_limit() -> None:
    r, mu1, mu2, theta2 = 0.175, 0.99, 0.3, 55.0
    for d in (0.0, 0.05, 0.1, 0.175):
        gompertz = mu1 * r * math.exp(-math.exp(-theta2 * (d - mu2 * r)))
        assert saturated_distance(d, r, zeta=1e-13) == pytest.approx(gompertz, rel=1e-11)


def test_logistic_case() -> None:
    r, mu1, mu2, theta2 = 0.175, 0.99, 0.3, 55.0
    d = 0.07
    logistic = mu1 * r / (1 + math.exp(-theta2 * (d - mu2 * r)))
    assert saturated_distance(d, r, zeta=1.0) == pytest.approx(logistic, rel=1e-14)


def test_ph_index_thesis_values() -> None:
    ph = PHIndex()
    assert ph.r == 0.175 and ph.n_b == 10 and ph.zeta == 1e-13 and ph.lambda0 == 0.5
    # deep inside B: full authority to the pilot (but strictly below 1)
    lam0 = ph.from_distance(0.0)
    assert lam0 < 1.0 and lam0 == pytest.approx(1.0, abs=3e-16)
    assert ph_index(0.0, 0.175) == LAMBDA_MAX  # d_sat = 0 is clipped into the open interval
    # on the boundary and beyond (7.6): sqrt(1 - (mu1 exp(-exp(-theta2 (1 - mu2) r)))^2)
    q = 0.99 * math.exp(-math.exp(-55.0 * 0.7 * 0.175))
    assert ph.from_distance(0.175) == pytest.approx(math.sqrt(1 - q * q), rel=1e-12)
    assert ph.from_distance(5.0) == ph.from_distance(0.175)
    assert 0.14 < ph.lambda_min < 0.15
    lams = [ph.from_distance(d) for d in np.linspace(0.0, 0.2, 41)]
    assert np.all(np.diff(lams) <= 0.0)  # non-increasing


def test_largest_residual_uses_nb_plus_one_nodes() -> None:
    eta = np.zeros((51, 3))
    ref = np.zeros((51, 3))
    eta[11] = (0.3, 0.0, 0.4)  # 0.5 m off at node 11
    eta[10] = (0.0, 0.1, 0.0)
    assert largest_residual(eta, ref, 10) == pytest.approx(0.1)
    assert largest_residual(eta, ref, 11) == pytest.approx(0.5)
    ph = PHIndex(n_b=10)
    assert ph(eta, ref) == ph.from_distance(0.1)


@given(
    d=st.floats(0.0, 10.0),
    zeta=st.floats(1e-300, 1.0, exclude_min=False),
    theta2=st.floats(1e-3, 1e6),
    mu1=st.floats(0.01, 0.999),
    mu2=st.floats(0.01, 0.99),
    r=st.floats(1e-3, 10.0),
)
@settings(max_examples=300, deadline=None)
def test_ph_index_in_open_interval(d, zeta, theta2, mu1, mu2, r) -> None:
    ph = PHIndex(r=r, mu1=mu1, mu2=mu2, theta2=theta2, zeta=zeta)
    lam = ph.from_distance(d)
    assert 0.0 < lam < 1.0 and math.isfinite(lam)
    assert lam >= math.sqrt(1 - mu1 * mu1) * (1 - 1e-12)
    dsat = saturated_distance(min(d, r), r, mu1, mu2, theta2, zeta)
    assert 0.0 <= dsat < mu1 * r * (1 + 1e-15)


@given(a=st.floats(-1e6, 1e6), zeta=st.floats(1e-300, 1.0))
@settings(max_examples=200, deadline=None)
def test_richards_log_ratio_never_raises(a, zeta) -> None:
    v = richards_log_ratio(a, zeta)
    assert v <= 0.0 and not math.isnan(v)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"r": 0.0}, "r must be"),
        ({"r": -1.0}, "r must be"),
        ({"mu1": 1.0}, "mu1 must be"),
        ({"mu2": 0.0}, "mu2 must be"),
        ({"theta2": 0.0}, "theta2 must be"),
        ({"zeta": 0.0}, "zeta must be"),
        ({"zeta": 1.5}, "zeta must be"),
        ({"n_b": -1}, "n_b must be"),
        ({"lambda0": 1.0}, "lambda0 must be"),
    ],
)
def test_ph_parameters_validated(kwargs, match) -> None:
    with pytest.raises(ValueError, match=match):
        PHIndex(**kwargs)


def test_blending_bad_inputs() -> None:
    with pytest.raises(ValueError, match="d_max"):
        saturated_distance(0.2, 0.175)
    with pytest.raises(ValueError, match="d_max"):
        saturated_distance(float("nan"), 0.175)
    with pytest.raises(TypeError, match="d_max"):
        saturated_distance("0.1", 0.175)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="d_sat"):
        ph_index(0.175, 0.175)
    with pytest.raises(ValueError, match="d_res"):
        PHIndex().from_distance(-0.1)
    with pytest.raises(ValueError, match="same shape"):
        largest_residual(np.zeros((5, 3)), np.zeros((4, 3)), 2)
    with pytest.raises(ValueError, match="n_b"):
        largest_residual(np.zeros((5, 3)), np.zeros((5, 3)), 5)
    with pytest.raises(ValueError, match="finite"):
        largest_residual(np.full((5, 3), np.nan), np.zeros((5, 3)), 2)


# ----------------------------------------------------------------------------- MI OCP (7.2)
import casadi as ca  # noqa: E402
import gymnasium as gym  # noqa: E402

import nmpc_gym  # noqa: E402, F401
from nmpc_gym.envs.arena import MikroKopterArenaEnv, build_arena_scene, load_arena_scene  # noqa: E402
from nmpc_gym.models.quadrotor import MikroKopter, MikroKopterParams  # noqa: E402
from nmpc_gym.presets.mixed_initiative import (  # noqa: E402
    NU_IDX,
    PILOTS,
    MixedInitiative,
    MixedInitiativeParams,
    SimulatedPilot,
    mi_ocp,
    pilot_reference,
)


def test_table_7_1_defaults() -> None:
    p = MixedInitiativeParams()
    assert (p.r, p.n_b, p.mu1, p.mu2, p.theta2, p.zeta) == (0.175, 10, 0.99, 0.3, 55.0, 1e-13)
    assert (p.t_N, p.N, p.dt) == (0.75, 50, pytest.approx(0.015))
    assert p.Q_eta == (100.0, 100.0, 200.0) and p.Q_nu == (800.0,) * 6
    assert p.Q_e == (10.0, 3.0, 3.0, 3.0, 3.0, 3.0, 10.0) and p.R == (70.0,) * 4
    m = MikroKopter()
    ocp = mi_ocp(m, p)
    np.testing.assert_array_equal(ocp.lbu, -m.params.tau_max)  # |u| <= 0.1285 from the model
    np.testing.assert_array_equal(ocp.ubu, m.params.tau_max)
    assert ocp.idxbx.tolist() == [12, 13, 14, 15]
    np.testing.assert_allclose(ocp.ubx, m.params.omega_max - p.rotor_margin)
    np.testing.assert_allclose(ocp.lbx, 0.0 + p.rotor_margin)
    # limits follow the model's parameters (not retyped)
    m2 = MikroKopter(MikroKopterParams(tau_max=0.2, omega_max=0.1))
    ocp2 = mi_ocp(m2, p)
    assert ocp2.ubu[0] == 0.2 and ocp2.ubx[0] == pytest.approx(0.1 - p.rotor_margin)


def test_blended_cost_is_7_2() -> None:
    m = MikroKopter()
    p = MixedInitiativeParams()
    ocp = mi_ocp(m, p)
    cost = ca.Function(
        "c", [ocp.x, ocp.u, ocp.pp], [0.5 * ca.bilin(ca.DM(ocp.W), ocp.y_expr, ocp.y_expr)]
    )
    cost_e = ca.Function(
        "ce", [ocp.x, ocp.pp], [0.5 * ca.bilin(ca.DM(ocp.W_e), ocp.y_expr_e, ocp.y_expr_e)]
    )
    rng = np.random.default_rng(1)
    for lam in (1e-6, 0.3, 0.5, 0.97):
        x = rng.normal(size=16) * 0.3
        u = rng.normal(size=4) * 0.05
        eta_r, nu_r = rng.normal(size=3), rng.normal(size=6) * 0.1
        par = np.concatenate([[lam], eta_r, nu_r])
        de, dn, e = x[0:3] - eta_r, x[list(NU_IDX)] - nu_r, x[[5, 6, 7, 8, 9, 10, 11]]
        Qe, Qn, Qh, R = map(np.diag, (p.Q_eta, p.Q_nu, p.Q_e, p.R))
        L = 0.5 * ((1 - lam) * de @ Qe @ de + lam * dn @ Qn @ dn + (1 - lam) * e @ Qh @ e
                   + (1 - lam) * u @ R @ u)  # fmt: skip
        M = L - 0.5 * (1 - lam) * u @ R @ u
        assert float(cost(x, u, par)) == pytest.approx(L, rel=1e-12)
        assert float(cost_e(x, par)) == pytest.approx(M, rel=1e-12)


def test_pilot_reference_remark_3() -> None:
    m = MikroKopter()
    nu = pilot_reference([0.1, -0.2, m.params.m * m.params.g], m)
    np.testing.assert_allclose(nu, [0.1, -0.2, *[m.hover_speed] * 4])
    with pytest.raises(ValueError, match="thrust"):
        pilot_reference([0.0, 0.0, -1.0], m)
    with pytest.raises(ValueError, match="command"):
        pilot_reference([0.0, 0.0], m)


def _mi(lambda0: float = 0.5, N: int = 10, **kw):
    params = MixedInitiativeParams(N=N, t_N=0.015 * N, lambda0=lambda0, n_b=min(10, N))
    return MixedInitiative((0.0, 0.0, 1.0), period=0.015, params=params, codegen=False, **kw)


def test_lambda_is_a_stage_parameter() -> None:
    # the same solver object; lambda decides whether the pilot's roll is followed
    rolls = {}
    for lam0 in (0.02, 0.98):
        mi = _mi(lam0, deadline=False)
        x, _ = mi.model.hover((0.0, 0.0, 1.0))
        mi.reset(x)
        nu = pilot_reference([0.2, 0.0, mi.model.params.m * mi.model.params.g], mi.model)
        step = mi.step(x, 0.0, nu)
        assert step.lam == lam0 and step.status == "success"
        assert np.all(mi.solver._P[0] == lam0)  # all stages
        rolls[lam0] = float(step.result.x[3:, 3].max())
    assert rolls[0.98] > 0.1 and rolls[0.02] < 0.25 * rolls[0.98]


def test_lambda_updates_from_previous_prediction() -> None:
    mi = _mi(deadline=False)
    x, _ = mi.model.hover((0.0, 0.0, 1.0))
    mi.reset(x)
    hover = pilot_reference(mi.hover_command(), mi.model)
    s0 = mi.step(x, 0.0, hover)
    assert s0.lam == 0.5 and s0.d_res != s0.d_res  # nan: no previous solution
    s1 = mi.step(x, 0.015, hover)
    # at lambda0 = 0.5 the torque weight R u^T u of (7.2) lets the prediction sag ~1.5 cm
    assert s1.d_res < 0.03 and s1.lam == mi.blend.from_distance(s1.d_res) and s1.lam > 0.99
    # off the reference by 0.15 m: the index drops to the PH of that residual
    x_off = x.copy()
    x_off[0] += 0.15
    mi.step(x_off, 0.03, hover)
    s3 = mi.step(x_off, 0.045, hover)
    assert s3.d_res >= 0.15 - 1e-9
    assert s3.lam <= mi.blend.from_distance(0.15) + 1e-12


def test_controller_never_returns_nan() -> None:
    mi = _mi()
    x, _ = mi.model.hover((0.0, 0.0, 1.0))
    mi.reset(x)
    s = mi.step(np.full(16, np.nan), 0.0, pilot_reference(mi.hover_command(), mi.model))
    assert s.fallback and np.all(np.isfinite(s.u))
    assert np.all(np.abs(s.u) <= mi.model.params.tau_max)
    with pytest.raises(ValueError, match="nu_ref"):
        mi.step(x, 0.0, [0.0] * 5)
    with pytest.raises(ValueError, match="nu_ref"):
        mi.step(x, 0.0, [np.nan] * 6)


def test_deadline_rule_returns_previous_stage_1_input() -> None:
    mi = _mi(deadline=True)
    mi.solver.time_budget_us = 1e-3  # every step is late
    x, _ = mi.model.hover((0.0, 0.0, 1.0))
    mi.reset(x)
    hover = pilot_reference(mi.hover_command(), mi.model)
    u_prev_stage1 = mi.solver.U[1].copy()  # the previous solution's stage-1 input
    s = mi.step(x, 0.0, hover)
    assert s.status == "deadline" and s.fallback
    np.testing.assert_allclose(s.u, u_prev_stage1)


@pytest.mark.parametrize(
    "kwargs, match",
    [({"N": 0}, "N must be"), ({"n_b": 60}, "n_b must be <= N"), ({"Q_nu": (1.0,) * 5}, "Q_nu"),
     ({"R": (-1.0,) * 4}, "R"), ({"rotor_margin": 0.5}, "rotor_margin"), ({"t_N": 0.0}, "t_N")],
)  # fmt: skip
def test_mi_params_validated(kwargs, match) -> None:
    with pytest.raises(ValueError, match=match):
        MixedInitiativeParams(**kwargs)


# ----------------------------------------------------------------------------- arena env
def test_arena_scene_is_the_documented_one_and_collision_free() -> None:
    scene = load_arena_scene()
    built = build_arena_scene()
    ref, dt, centres, radii, arena, vr = scene["_arrays"]
    np.testing.assert_allclose(ref, np.asarray(built["reference"]["p"]), atol=1e-12)
    np.testing.assert_allclose(centres, np.asarray(built["spheres"]["centres"]))
    assert dt == 0.015 and vr == 0.35 and len(centres) == 8
    gap = np.linalg.norm(ref[:, None, :] - centres[None], axis=2) - radii[None] - vr
    r = MixedInitiativeParams().r
    assert gap.min() > r  # leaving the reference by r cannot collide
    assert gap.min() == pytest.approx(0.25, abs=1e-6)
    assert np.all(np.abs(ref[:, :2]) < arena[:2, 1] - 1.0) and np.all(ref[:, 2] > 0.5)
    speed = np.linalg.norm(np.diff(ref, axis=0), axis=1) / dt
    assert speed[0] < 0.01 and speed.max() == pytest.approx(0.475, abs=0.01)


def test_arena_env_collision_detected_between_samples() -> None:
    env = MikroKopterArenaEnv()
    _, info = env.reset(seed=0)
    assert not info["collision"] and info["min_clearance"] > 0.3
    c, rad = env.obstacles.centre[0], env.obstacles.radius[0]
    gap = rad + env.vehicle_radius + 0.05
    x0 = env.state
    x0[0:3] = c - np.array([gap, 0.0, 0.0])
    # hovering next to the sphere: no collision
    env.reset(options={"state": x0})
    _, _, term, _, info = env.step(env.u_hover.astype(np.float32))
    assert not term and info["min_clearance"] > 0.0
    # flying through it within one period: both samples clear, the segment is not
    x1 = x0.copy()
    x1[6] = 2 * gap / env.dt  # body x = inertial x at level attitude, yaw 0
    env.reset(options={"state": x1})
    _, _, term, _, info = env.step(env.u_hover.astype(np.float32))
    assert term and info["crash"] == "collision" and info["collision"]
    assert info["min_clearance"] > 0.0 and info["step_min_clearance"] < 0.0
    with pytest.raises(ValueError, match="scene"):
        MikroKopterArenaEnv(reference=(0.0, 0.0, 1.0))


# ----------------------------------------------------------------------------- wrapper
def test_mixed_initiative_env_check_env_and_info() -> None:
    from gymnasium.utils.env_checker import check_env

    # deadline off: with it a step is only as deterministic as the machine's timing
    env = gym.make("nmpc_gym/MikroKopterMixedInitiative-v0", codegen=False, deadline=False,
                   params={"N": 10, "t_N": 0.15})  # fmt: skip
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(env, skip_render_check=True)
    _, info = env.reset(seed=0)
    assert info["lambda"] == 0.5 and info["ball_violation"] == 0.0
    mi = env.get_wrapper_attr("mi")
    _, _, term, _, info = env.step(mi.hover_command().astype(np.float32))
    for key in ("lambda", "distance_to_reference", "ball_violation", "mi_status", "nu_ref",
                "nu_cmd", "collision", "rotor_speed_violation"):  # fmt: skip
        assert key in info
    assert info["mi_status"] == "success" and not term
    with pytest.raises(ValueError, match="command"):
        env.step(np.zeros(4, np.float32))
    with pytest.raises(TypeError, match="MikroKopter"):
        from nmpc_gym.wrappers.mixed_initiative import MixedInitiativeWrapper

        MixedInitiativeWrapper(gym.make("nmpc_gym/Crazyflie-v0").unwrapped)


# ----------------------------------------------------------------------------- pilots
def test_simulated_pilot_seeded_and_skill_levels() -> None:
    ref = (0.0, 0.0, 1.0)
    m = MikroKopter()
    x, _ = m.hover(ref)
    cmds = {}
    for seed in (0, 0, 1):
        pilot = SimulatedPilot(ref, "novice", dt=0.015, seed=seed, codegen=False)
        pilot.reset(x, seed=seed)
        cmds.setdefault(seed, []).append(np.array([pilot.command(x, 0.015 * k) for k in range(5)]))
    np.testing.assert_array_equal(cmds[0][0], cmds[0][1])
    assert not np.array_equal(cmds[0][0], cmds[1][0])
    assert PILOTS["novice"].noise_std > 5 * PILOTS["experienced"].noise_std
    assert all(a < b for a, b in zip(PILOTS["novice"].Q1, PILOTS["experienced"].Q1, strict=True))
    with pytest.raises(ValueError, match="skill"):
        SimulatedPilot(ref, "expert", dt=0.015)


# ----------------------------------------------------------------------------- experiment
def test_experiment_novice_quick(tmp_path) -> None:
    import json

    from nmpc_gym.experiments.mixed_initiative import run_experiment

    # deadline off: the run is then reproducible (no timing-dependent fallback)
    data = run_experiment(
        "novice", tmp_path, quick=True, show_progress=False, runs=1, deadline=False
    )
    s = data["summary"]
    assert s["runs"] == 1 and s["steps"] == 200 and s["collisions"] == 0
    assert s["rotor_speed_violation"] == 0.0 and s["torque_violation"] == 0.0
    assert 0.0 < s["mean_lambda"] < 1.0 and s["max_distance"] < 0.175
    for f in (
        "novice.json",
        "novice.csv",
        "fig7_6_inputs_novice.png",
        "fig7_8_rotor_speeds_novice.png",
    ):
        assert (tmp_path / f).stat().st_size > 0
    json.loads((tmp_path / "novice.json").read_text())  # strict JSON
    with pytest.raises(ValueError, match="runs"):
        run_experiment("novice", tmp_path, quick=True, runs=0)


@pytest.mark.slow
def test_experiment_all_quick(tmp_path) -> None:
    from nmpc_gym.cli import main

    assert (
        main(["mixed-initiative", "all", "--quick", "--out", str(tmp_path), "--no-progress"]) == 0
    )
    for f in ("fig7_5_trajectories.png", "fig7_7_distance_lambda.png", "fig7_9_solve_time_nb.png",
              "table.json", "table.md", "nb-sweep.csv"):  # fmt: skip
        assert (tmp_path / f).stat().st_size > 0


@pytest.mark.slow
@pytest.mark.parametrize("pilot", ["novice", "experienced"])
def test_closed_loop_stays_in_ball(pilot) -> None:
    from nmpc_gym.experiments.mixed_initiative.harness import make_env, run_episode

    env = make_env(deadline=False)  # reproducible
    run = run_episode(env, pilot, seed=7)
    m = run.metrics
    assert m["completed"] and not m["collision"]
    assert m["max_distance"] < 0.175 + 0.02  # r plus the soft constraint's slack
    assert m["rotor_speed_violation"] == 0.0 and m["torque_violation"] == 0.0


# ----------------------------------------------------------------------------- input contracts
_MI_SMALL: list[MixedInitiative] = []


def _small_mi() -> MixedInitiative:
    if not _MI_SMALL:
        _MI_SMALL.append(_mi(deadline=False))
    return _MI_SMALL[0]


@given(
    dx=st.lists(st.floats(-0.3, 0.3), min_size=12, max_size=12),
    om=st.lists(st.floats(0.0, 0.09), min_size=4, max_size=4),
    nu=st.lists(st.floats(-0.5, 0.5), min_size=2, max_size=2),
    thrust=st.floats(0.0, 19.0),
)
@settings(max_examples=25, deadline=None)
def test_mi_step_always_finite_and_in_bounds(dx, om, nu, thrust) -> None:
    mi = _small_mi()
    x, _ = mi.model.hover((0.0, 0.0, 1.0))
    x[0:12] += np.asarray(dx)
    x[12:16] = om
    mi.reset(x)
    s = mi.step(x, 0.0, pilot_reference([nu[0], nu[1], thrust], mi.model))
    assert np.all(np.isfinite(s.u)) and np.all(np.abs(s.u) <= mi.model.params.tau_max)
    assert 0.0 < s.lam < 1.0


@given(thrust=st.floats(0.0, 1e3), att=st.floats(-1.0, 1.0))
@settings(max_examples=50, deadline=None)
def test_pilot_reference_inverts_3_20(thrust, att) -> None:
    m = MikroKopter()
    nu = pilot_reference([att, -att, thrust], m)
    assert nu[0] == att and nu[1] == -att and np.all(nu[2:] == nu[2])
    assert 4 * m.params.C_T * nu[2] ** 2 == pytest.approx(thrust, rel=1e-12, abs=1e-300)
