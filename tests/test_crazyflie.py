"""Thesis ch. 5: state predictor, LQR baseline, references, NMPC position control, experiments."""

from __future__ import annotations

import csv
import json

import gymnasium as gym
import numpy as np
import pytest

import nmpc_gym  # noqa: F401
from nmpc_gym.control import (
    DelayCompensated,
    RTTEstimator,
    StatePredictor,
    Trajectory,
    helix,
    step_reference,
)
from nmpc_gym.envs.quadrotor import CrazyflieEnv, helix_reference
from nmpc_gym.experiments.crazyflie import EXPERIMENTS
from nmpc_gym.experiments.crazyflie.harness import NMPC_CLAMP, lqr, nmpc, simulate
from nmpc_gym.models import Crazyflie
from nmpc_gym.models.quadrotor import CrazyflieParams
from nmpc_gym.presets.crazyflie import (
    LQR_Q,
    PositionLQR,
    PositionNMPC,
    crazyflie_lqr,
    smooth_step,
)
from nmpc_gym.references import Helix, position_reference
from nmpc_gym.wrappers import CommunicationDelay

DT = CrazyflieEnv.DEFAULT_DT  # the env's control period (the thesis' 15 ms)
U_HOVER = Crazyflie().hover_speed


# ------------------------------------------------------------------ state predictor
@pytest.mark.parametrize("meas,act", [(0.03, 0.03), (0.034, 0.03), (0.0, 0.045), (0.001, 0.0)])
def test_predictor_recovers_the_undelayed_state(meas, act):
    env = CommunicationDelay(gym.make("nmpc_gym/Crazyflie-v0", init_noise=0.05), meas, act)
    pred = StatePredictor(env.unwrapped.model, DT, rtt=env.rtt, substeps=env.unwrapped.substeps)
    rng = np.random.default_rng(0)
    _, info = env.reset(seed=2)
    X, P = [info["true_state"]], []
    for _ in range(20):
        u = U_HOVER + rng.uniform(-1, 1, 4)
        pred.push(u)
        _, _, term, _, info = env.step(u)
        assert not term
        X.append(info["true_state"])
        P.append(pred.predict(info["state"]))
    a = env.actuation_steps
    # prediction after step n is the state at step n + a, when the next input starts acting
    P, X = np.array(P), np.array(X)
    err = np.abs(P[6 : len(P) - a] - X[7 + a :]).max()
    assert err < 1e-8


def test_predictor_validation_and_estimator():
    cf = Crazyflie()
    pred = StatePredictor(cf, DT, rtt=0.06)
    x, _ = cf.hover((0, 0, 1))
    assert np.allclose(pred.predict(x), x, atol=1e-12)
    with pytest.raises(ValueError, match="max_rtt"):
        pred.predict(x, rtt=10.0)
    with pytest.raises(ValueError, match="rtt"):
        StatePredictor(cf, DT, rtt=-1.0)
    est = RTTEstimator(initial=0.06, window=5)
    assert est.value == 0.06
    for v in (0.05, 0.07, 0.2, 0.06, 0.065):
        est.update(v)
    assert est.value == pytest.approx(0.065)
    ema = RTTEstimator(method="ema", alpha=0.5)
    ema.update(0.1)
    assert ema.update(0.2) == pytest.approx(0.15)


def test_delay_compensated_calls_controller_with_predicted_state_and_time():
    cf = Crazyflie()
    seen = []

    def ctrl(x, t):
        seen.append((x.copy(), t))
        return cf.hover()[1]

    comp = DelayCompensated(ctrl, StatePredictor(cf, DT, rtt=0.045))
    x, _ = cf.hover((0, 0, 1))
    x[7] = 0.2  # moving forward at 0.2 m/s
    comp(x, 1.0)
    assert seen[0][1] == pytest.approx(1.045)
    assert seen[0][0][0] == pytest.approx(0.2 * 0.045, rel=1e-3)


# ------------------------------------------------------------------ LQR baseline
def test_lqr_stabilises_the_linearisation_and_hover():
    lqr = crazyflie_lqr()
    assert lqr.K.shape == (4, 12)
    assert lqr.closed_loop_spectral_radius() < 1
    # the thesis weights the quaternion vector part; the reduced state is 2 q_v
    assert lqr.Q[3, 3] == pytest.approx(LQR_Q[3] / 4) and lqr.Q[0, 0] == LQR_Q[0]
    ctrl = PositionLQR((0.0, 0.0, 1.0))
    env = gym.make("nmpc_gym/Crazyflie-v0", start=(0.02, -0.02, 0.98), init_noise=0.02)
    _, info = env.reset(seed=0)
    for k in range(300):
        u = ctrl(info["state"], k * DT)
        assert np.all((u >= ctrl.lqr.u_min) & (u <= ctrl.lqr.u_max))
        _, _, term, _, info = env.step(u)
        assert not term
    assert np.linalg.norm(info["state"][0:3] - [0, 0, 1]) < 2e-3
    assert np.abs(info["state"][7:13]).max() < 1e-2


def test_lqr_and_nmpc_read_limits_and_period_from_model_and_env():
    """No restated 22 krpm or 15 ms: a retargeted Crazyflie and another period flow through."""
    slow = Crazyflie(CrazyflieParams(omega_max=20.0))
    lq = crazyflie_lqr(model=slow)
    assert np.all(lq.u_max == 20.0) and lq.dt == DT
    assert lq.steps == CrazyflieEnv.DEFAULT_SUBSTEPS
    ctrl = PositionNMPC((0, 0, 1), N=5, model=slow, codegen=False)
    assert np.all(ctrl.ocp.ubu == 20.0) and ctrl.dt == DT
    env = gym.make("nmpc_gym/Crazyflie-v0", dt=0.01, substeps=2)
    assert PositionNMPC.for_env(env, (0, 0, 1), N=5, codegen=False).dt == 0.01
    lq = PositionLQR.for_env(env, (0, 0, 1)).lqr
    assert (lq.dt, lq.steps) == (0.01, 2)
    with pytest.raises(TypeError, match="Crazyflie env"):
        PositionNMPC.for_env(gym.make("nmpc_gym/Pendubot-v0"), (0, 0, 1))


# ------------------------------------------------------------------ references
def test_one_helix_for_envs_and_controllers():
    """The env's helix_reference and control.helix are the same curve, the thesis' one."""
    h = helix(duration=15.0, dt=DT)
    assert h.duration == pytest.approx(15.0)
    np.testing.assert_allclose(np.diff(h.p[:, 2]), 0.002, rtol=1e-9)  # +2 mm per 15 ms
    np.testing.assert_allclose(np.hypot(h.p[:, 0], h.p[:, 1]), 0.3)
    np.testing.assert_allclose(h.p[0], (0.0, -0.3, 0.38), atol=1e-12)
    one_turn = h.p[0] + (0, 0, 5.0 * 0.002 / 0.015)  # 5 s per turn
    np.testing.assert_allclose(Helix()(5.0), one_turn, atol=1e-12)
    env_ref = helix_reference()
    assert env_ref == Helix()
    np.testing.assert_allclose([env_ref(t) for t in h.t[:50]], h.p[:50], atol=1e-12)
    np.testing.assert_allclose(Helix()(h.t), h.p, atol=1e-12)  # vectorised == scalar
    assert h.meta["radius"] == 0.3 and h.meta["dt"] == DT
    # the sample spacing is the caller's period, the curve does not change with it
    np.testing.assert_allclose(helix(duration=1.0, dt=0.01).position(0.5), Helix()(0.5))
    with pytest.raises(ValueError, match="period"):
        Helix(period=0.0)


def test_position_reference_normaliser():
    """One normaliser for envs and controllers: point, callable, Trajectory, samples."""
    p = position_reference((1.0, 2.0, 3.0))
    assert p.is_constant and p(7.0) is p(0.0) and not p(0.0).flags.writeable
    tr = step_reference([(0, 0, 0.4), (1, -1, 1)], hold=1.0, dt=DT)
    r = position_reference(tr)
    np.testing.assert_allclose(r(1.5), (1, -1, 1))
    s = position_reference(np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 2.0]]), dt=0.03)
    np.testing.assert_allclose(s(0.015), (0, 0, 1.5))
    np.testing.assert_allclose(s(10.0), (0, 0, 2.0))
    assert position_reference(s) is s
    for bad, match in (
        ((1.0, 2.0), "reference"),
        ((0.0, np.nan, 1.0), "finite"),
        (lambda t: (0.0, 1.0), "reference"),
        (np.zeros((3, 3)), "spacing dt"),  # samples without dt
    ):
        with pytest.raises(ValueError, match=match):
            position_reference(bad)
    fn = position_reference(lambda t: (0.0, 0.0, 1.0) if t < 1 else (0.0, 1.0))
    with pytest.raises(ValueError, match="shape"):
        fn(2.0)
    # the env takes a Trajectory (a callable) directly
    env = gym.make("nmpc_gym/Crazyflie-v0", reference=tr, start=(0, 0, 0.4), init_noise=0.0)
    env.reset(seed=0)
    np.testing.assert_allclose(env.unwrapped.reference_at(1.5), (1, -1, 1))


@pytest.mark.slow
def test_smooth_step_satisfies_dynamics_and_bounds():
    res = smooth_step()
    assert res.success, res.status
    cf = Crazyflie()
    F = cf.discretize(6.0 / 400, 1)  # the NLP's intervals T / N
    defects = [
        np.abs(np.array(F(res.x[k], res.u[k])).ravel() - res.x[k + 1]).max() for k in range(400)
    ]
    assert max(defects) < 1e-8
    assert res.u.min() >= cf.u_min.min() - 1e-8 and res.u.max() <= cf.u_max.max() + 1e-8
    assert np.allclose(res.x[0], cf.hover((0, 0, 0.4))[0], atol=1e-10)
    assert np.linalg.norm(res.x[-1, 0:3] - [1, -1, 1]) < 0.02
    tr = res.trajectory
    assert tr.t[-1] == pytest.approx(6.0) and tr.p.shape == (401, 3)
    assert tr.q_index == 3


def test_trajectory_io_and_builders(tmp_path):
    h = helix(duration=2.0, dt=DT)
    for suffix in (".npz", ".csv"):
        back = Trajectory.load(h.save(tmp_path / f"h{suffix}"))
        assert np.allclose(back.t, h.t) and np.allclose(back.p, h.p)
    s = step_reference([(0, 0, 0.4), (1, -1, 1)], hold=1.5, dt=DT)
    assert np.allclose(s.position(0.5), (0, 0, 0.4)) and np.allclose(s.position(2.0), (1, -1, 1))
    with pytest.raises(ValueError):
        Trajectory([0.0, 0.0], np.zeros((2, 3)))
    with pytest.raises(ValueError, match="dt"):
        step_reference([(0, 0, 1)], dt=0.0)


def test_trajectory_renormalises_only_its_quaternion(tmp_path):
    """The quaternion to renormalise is data (q_index), not a guess from the state size."""
    x0, _ = Crazyflie().hover((0, 0, 1))
    x1 = x0.copy()
    x1[3:7] = (0.0, 1.0, 0.0, 0.0)
    X = np.stack([x0, x1])
    plain = Trajectory([0.0, 1.0], X[:, :3], X)
    quat = Trajectory([0.0, 1.0], X[:, :3], X, q_index=3)
    assert np.linalg.norm(plain.state(0.5)[3:7]) == pytest.approx(np.sqrt(0.5))
    assert np.linalg.norm(quat.state(0.5)[3:7]) == pytest.approx(1.0)
    assert Trajectory.load(quat.save(tmp_path / "q.npz")).q_index == 3
    with pytest.raises(ValueError, match="q_index"):
        Trajectory([0.0, 1.0], X[:, :3], X, q_index=11)


# ------------------------------------------------------------------ NMPC
def test_nmpc_reaches_a_1m_step_within_bounds():
    target = (1.0, -1.0, 1.0)
    env = gym.make("nmpc_gym/Crazyflie-v0", start=(0, 0, 0.4), init_noise=0.0, reference=target)
    ctrl = PositionNMPC.for_env(env, target, N=50, codegen=False)
    _, info = env.reset(seed=0)
    for k in range(260):
        u = ctrl(info["state"], k * DT)
        assert np.all((u >= ctrl.model.u_min) & (u <= ctrl.model.u_max))
        assert not ctrl.last.fallback
        _, _, term, _, info = env.step(u)
        assert not term and not info["action_saturated"]
    assert np.linalg.norm(info["state"][0:3] - target) < 0.02


def test_nmpc_with_predictor_is_stable_at_rtt_60ms():
    from nmpc_gym.evaluation.tracking import step_metrics

    tgt = (0.3, -0.3, 0.58)
    run = simulate(nmpc(tgt, N=20, codegen=False), tgt, 3.0, rtt_periods=4, compensate=True)
    assert run.rtt_s == pytest.approx(4 * DT) and run.dt == DT
    m = step_metrics(run, (0, 0, 0.4), tgt)
    assert m["stable"] and m["bound_violation_steps"] == 0


def test_clamped_reference_holds_the_steep_step_at_short_horizon():
    """Plain RTI at N = 10 flips on the 1.4 m step; the 0.3 m clamp flies it, no overshoot."""
    from nmpc_gym.evaluation.tracking import step_metrics

    tgt = (1.0, -1.0, 1.0)
    plain = simulate(nmpc(tgt, N=10, codegen=False), tgt, 1.0)
    assert plain.crashed  # the documented RTI limitation (see PositionNMPC.max_position_error)
    assert "crashed (flipped) at" in plain.end
    run = simulate(nmpc(tgt, N=10, codegen=False, max_position_error=NMPC_CLAMP), tgt, 3.0)
    m = step_metrics(run, (0, 0, 0.4), tgt)
    assert not run.crashed and m["stable"] and m["bound_violation_steps"] == 0
    assert m["max_overshoot_pct"] < 5.0
    assert np.linalg.norm(run.p[-1] - tgt) < 0.02


def test_saturated_lqr_violation_is_measured_against_the_model_bounds():
    tgt = (0.3, -0.3, 0.58)
    run = simulate(lqr(tgt), tgt, 1.0)
    assert run.crashed  # the plain saturated LQR loses the 0.5 m step (Fig. 5.5)
    u_max = run.controller.lqr.u_max
    assert np.all(run.u <= u_max) and run.bound_violation.max() > 0  # commanded > applied
    assert isinstance(run.controller, PositionLQR)


def test_clamped_reference_window():
    ctrl = PositionNMPC((1.0, -1.0, 1.0), N=5, codegen=False, max_position_error=0.3)
    x, _ = ctrl.model.hover((0.0, 0.0, 0.4))
    yref, _ = ctrl.reference_window(0.0, x)
    e = yref[:, 0:3] - x[0:3]
    np.testing.assert_allclose(np.linalg.norm(e, axis=1), 0.3)
    d = np.array([1.0, -1.0, 0.6])
    np.testing.assert_allclose(e[0] / 0.3, d / np.linalg.norm(d))
    np.testing.assert_allclose(yref[:, 3:], ctrl.reference_window(0.0)[0][:, 3:])  # rest untouched
    near, _ = ctrl.model.hover((0.9, -0.95, 0.9))
    np.testing.assert_allclose(ctrl.reference_window(0.0, near)[0][:, 0:3], [[1.0, -1.0, 1.0]] * 5)
    with pytest.raises(ValueError, match="max_position_error"):
        PositionNMPC(N=5, codegen=False, max_position_error=0.0)


# ------------------------------------------------------------------ experiments
def _strict_json(path):
    def no_nan(name):
        raise AssertionError(f"{path}: non-standard JSON constant {name}")

    return json.loads(path.read_text(), parse_constant=no_nan)


def _csv(path):
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


def _check_horizons(data, rows):
    for r in data["results"]:
        assert not r["step"]["crashed"] and r["step"]["max_overshoot_pct"] < 5.0  # measured 3.3
        assert not r["helix"]["crashed"] and r["helix_after_1s"]["rmse"] < 0.05  # measured 0.031
    assert {"N", "step_rmse_x", "helix_rmse_after_1s", "plain_step_crash"} <= set(rows[0])
    assert [int(r["N"]) for r in rows] == [r["N"] for r in data["results"]]


def _check_solvers(data, rows):
    for b, per_N in data["results"].items():
        for N, r in per_N.items():
            assert r["fallbacks"] == 0 and not r["crashed"]
            # every backend solves the same QPs: the same closed loop
            assert r["rmse"] == pytest.approx(data["results"]["osqp_sparse"][N]["rmse"], abs=1e-4)
            assert (r["condensing"] == "none") == (b == "osqp_sparse")
    assert data["period_ms"] == pytest.approx(DT * 1e3)
    assert {"backend", "N", "median_ms", "p99_ms", "qp_iter_median"} <= set(rows[0])


def _check_lqr_vs_nmpc(data, rows):
    res = {(r["controller"], r["scale"]): r for r in data["results"]}
    big = max(r["scale"] for r in data["results"])
    # the thesis: the saturated LQR loses the large step, the NMPC flies it within the bounds
    assert res[("lqr", big)]["crashed"] and not res[("nmpc", big)]["crashed"]
    for r in data["results"]:
        if r["controller"].startswith("nmpc"):
            assert not r["crashed"] and r["bound_violation_steps"] == 0
    assert res[("lqr", 0.05)]["bound_violation_steps"] > 0  # even a 5 cm step saturates it
    assert all(w["nmpc_better_rmse"] for w in data["comparison"] if w["scale"] == big)
    assert {"controller", "scale", "rmse", "crashed", "max_bound_violation_krpm"} <= set(rows[0])


def _check_delay(data, rows):
    th = data["threshold"]["moderate/uncompensated"]
    assert th["first_unstable_rtt_periods"] is not None  # unstable by 4 periods without
    assert data["threshold"]["moderate/compensated"]["first_unstable_rtt_periods"] is None
    comp = [r for r in data["results"] if r["compensated"] and not r["variant"]]
    assert comp and all(r["stable"] for r in comp)
    assert max(r["rmse"] for r in comp) < 0.25  # measured 0.206 at 60 ms
    assert {"step", "rtt_ms", "compensated", "stable", "overshoot_x_pct", "variant"} <= set(rows[0])


def _check_tracking(limit):
    def check(data, rows):
        comp = next(r for r in data["results"] if r["compensated"])
        plain = next(r for r in data["results"] if not r["compensated"])
        assert not comp["crashed"] and comp["rmse_after_1s"] < limit
        assert plain["crashed"]  # RTT = 60 ms without the predictor
        assert {"run", "t", "x", "x_ref", "u1", "solve_us"} <= set(rows[0])
        assert {r["run"] for r in rows} == {"with predictor", "no compensation"}

    return check


def _check_smooth_step(data, rows):
    _check_tracking(0.01)(data, rows)  # measured 0.0054
    assert data["ipopt"]["success"] and data["ipopt"]["max_dynamics_defect"] < 1e-9
    comp = next(r for r in data["results"] if r["compensated"])
    assert comp["stable"] and comp["max_overshoot_pct"] < 5.0


def _check_delay_degradation(data, rows):
    """Quick run (tests/test_delay_degradation.py checks it in full): thesis weights
    crash at 2 periods, the larger input weight flies there."""
    res = {(r["input_scale"], r["rtt_periods"]): r for r in data["results"]}
    assert not res[(1.0, 0)]["crashed"] and res[(1.0, 2)]["crashed"]
    assert not res[(data["alternative_scale"], 2)]["crashed"]


CHECKS = {
    "horizons": _check_horizons,
    "solvers": _check_solvers,
    "lqr-vs-nmpc": _check_lqr_vs_nmpc,
    "delay": _check_delay,
    "helix": _check_tracking(0.04),  # measured 0.026 after the 0.3 m entry
    "smooth-step": _check_smooth_step,
    "delay-degradation": _check_delay_degradation,
}


def test_every_experiment_is_checked():
    assert set(CHECKS) == set(EXPERIMENTS)


@pytest.mark.parametrize("name", list(EXPERIMENTS))
def test_quick_experiment_numbers(name, tmp_path, capsys):
    from nmpc_gym.cli import main

    argv = ["crazyflie", name, "--out", str(tmp_path), "--quick", "--no-codegen", "--no-progress"]
    assert main(argv) == 0
    for ext in ("png", "json", "csv"):
        f = tmp_path / f"{name}.{ext}"
        assert f.exists() and f.stat().st_size > 0
    data = _strict_json(tmp_path / f"{name}.json")
    assert data["experiment"] == name and data["quick"] is True
    assert data["period_s"] == DT
    rows = _csv(tmp_path / f"{name}.csv")
    assert rows
    CHECKS[name](data, rows)
    out = capsys.readouterr().out
    assert f"crazyflie {name}" in out and "[(" not in out  # a table, not a Python list


def test_cli_help_names_every_experiment_and_flag(capsys):
    from nmpc_gym.cli import main

    with pytest.raises(SystemExit):
        main(["crazyflie", "--help"])
    out = capsys.readouterr().out
    for name in EXPERIMENTS:
        assert f"  {name} " in out
    for flag in ("--out", "--quick", "--dt", "--no-codegen", "--no-progress"):
        assert flag in out
    with pytest.raises(SystemExit):
        main(["crazyflie", "nope"])


def test_experiment_period_follows_dt(tmp_path):
    """--dt reaches the env, the controllers and the report (nothing assumes 15 ms)."""
    from nmpc_gym.experiments.crazyflie import run_experiment

    data = run_experiment(
        "lqr-vs-nmpc", tmp_path, quick=True, codegen=False, show_progress=False, dt=0.01
    )
    assert data["period_s"] == 0.01
    res = {(r["controller"], r["scale"]): r for r in data["results"]}
    assert not res[("nmpc", 1.0)]["crashed"]
    with pytest.raises(ValueError, match="dt"):
        run_experiment("helix", tmp_path, dt=0.0)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["lqr-vs-nmpc", "delay"])
def test_full_experiment_reproduces_the_thesis_claims(name, tmp_path):
    """The full-size runs: the NMPC beats the saturated LQR from 10 cm steps on (Fig. 5.5);
    with the predictor the steep step stays stable up to 300 ms RTT, without it not at 15 ms
    (Fig. 5.6)."""
    from nmpc_gym.experiments.crazyflie import run_experiment

    data = run_experiment(name, tmp_path, show_progress=False)
    if name == "lqr-vs-nmpc":
        res = {(r["controller"], r["scale"]): r for r in data["results"]}
        for s in (0.1, 0.2, 0.5, 1.0):
            assert res[("lqr", s)]["crashed"] and not res[("nmpc", s)]["crashed"]
            assert res[("nmpc", s)]["rmse"] < res[("lqr-clamped", s)]["rmse"]
        assert res[("nmpc", 1.0)]["max_overshoot_pct"] < 5.0  # measured 3.1
        assert res[("nmpc-clamped", 1.0)]["max_overshoot_pct"] < 1.0  # measured 0.14
    else:
        th = data["threshold"]
        assert th["large/uncompensated"]["first_unstable_rtt_ms"] == pytest.approx(1e3 * DT)
        assert th["large/compensated"]["first_unstable_rtt_periods"] is None
        assert th["large/compensated"]["largest_stable_rtt_periods"] == 20  # 300 ms
        goal = data["goal_rtt_max_compensated"]
        assert goal["stable"] and goal["rmse"] < 0.40  # measured 0.388 (0.373 without delay)
