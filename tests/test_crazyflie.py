"""Thesis ch. 5: state predictor, LQR baseline, references, NMPC position control, experiments."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

import nmpc_gym  # noqa: F401
from nmpc_gym.control import (
    LQR_Q,
    DelayCompensated,
    PositionLQR,
    PositionNMPC,
    RTTEstimator,
    StatePredictor,
    Trajectory,
    crazyflie_lqr,
    helix,
    smooth_step,
    step_reference,
)
from nmpc_gym.experiments import CRAZYFLIE_EXPERIMENTS
from nmpc_gym.models import Crazyflie
from nmpc_gym.wrappers import CommunicationDelay

DT = 0.015


# ------------------------------------------------------------------ state predictor
@pytest.mark.parametrize("meas,act", [(0.03, 0.03), (0.034, 0.03), (0.0, 0.045), (0.001, 0.0)])
def test_predictor_recovers_the_undelayed_state(meas, act):
    env = CommunicationDelay(gym.make("nmpc_gym/Crazyflie-v0", init_noise=0.05), meas, act)
    pred = StatePredictor(env.unwrapped.model, DT, rtt=env.rtt, substeps=env.unwrapped.substeps)
    rng = np.random.default_rng(0)
    _, info = env.reset(seed=2)
    X, P = [info["true_state"]], []
    for _ in range(20):
        u = 15.78 + rng.uniform(-1, 1, 4)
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
        assert np.all((u >= 0) & (u <= 22))
        _, _, term, _, info = env.step(u)
        assert not term
    assert np.linalg.norm(info["state"][0:3] - [0, 0, 1]) < 2e-3
    assert np.abs(info["state"][7:13]).max() < 1e-2


# ------------------------------------------------------------------ references
def test_smooth_step_satisfies_dynamics_and_bounds():
    res = smooth_step()
    assert res.success, res.status
    cf = Crazyflie()
    F = cf.discretize(DT, 1)
    defects = [
        np.abs(np.array(F(res.x[k], res.u[k])).ravel() - res.x[k + 1]).max() for k in range(400)
    ]
    assert max(defects) < 1e-8
    assert res.u.min() >= -1e-8 and res.u.max() <= 22 + 1e-8
    assert np.allclose(res.x[0], cf.hover((0, 0, 0.4))[0], atol=1e-10)
    assert np.linalg.norm(res.x[-1, 0:3] - [1, -1, 1]) < 0.02
    tr = res.trajectory
    assert tr.t[-1] == pytest.approx(6.0) and tr.p.shape == (401, 3)


def test_trajectory_io_and_builders(tmp_path):
    h = helix()
    assert h.duration == pytest.approx(15.0)
    assert np.allclose(np.diff(h.p[:, 2]), 0.002)
    assert np.allclose(np.hypot(h.p[:, 0], h.p[:, 1]), 0.3)
    assert h.p[0, 2] == pytest.approx(0.38)
    for suffix in (".npz", ".csv"):
        back = Trajectory.load(h.save(tmp_path / f"h{suffix}"))
        assert np.allclose(back.t, h.t) and np.allclose(back.p, h.p)
    s = step_reference([(0, 0, 0.4), (1, -1, 1)], hold=1.5)
    assert np.allclose(s.position(0.5), (0, 0, 0.4)) and np.allclose(s.position(2.0), (1, -1, 1))
    with pytest.raises(ValueError):
        Trajectory([0.0, 0.0], np.zeros((2, 3)))


# ------------------------------------------------------------------ NMPC
def test_nmpc_reaches_a_1m_step_within_bounds():
    target = (1.0, -1.0, 1.0)
    nmpc = PositionNMPC(target, N=50, codegen=False)
    env = gym.make("nmpc_gym/Crazyflie-v0", start=(0, 0, 0.4), init_noise=0.0, reference=target)
    _, info = env.reset(seed=0)
    for k in range(260):
        u = nmpc(info["state"], k * DT)
        assert np.all((u >= 0) & (u <= 22)) and not nmpc.last.fallback
        _, _, term, _, info = env.step(u)
        assert not term and not info["action_saturated"]
    assert np.linalg.norm(info["state"][0:3] - target) < 0.02


def test_nmpc_with_predictor_is_stable_at_rtt_60ms():
    from nmpc_gym.experiments.crazyflie import simulate, step_metrics

    tgt = (0.3, -0.3, 0.58)
    run = simulate(PositionNMPC(tgt, N=20, codegen=False), tgt, 3.0, rtt_periods=4, compensate=True)
    m = step_metrics(run, (0, 0, 0.4), tgt)
    assert m["stable"] and m["bound_violation_steps"] == 0


def test_clamped_reference_holds_the_steep_step_at_short_horizon():
    """Plain RTI at N = 10 flips on the 1.4 m step; the 0.3 m clamp flies it, no overshoot."""
    from nmpc_gym.experiments.crazyflie import NMPC_CLAMP, simulate, step_metrics

    tgt = (1.0, -1.0, 1.0)
    plain = simulate(PositionNMPC(tgt, N=10, codegen=False), tgt, 1.0)
    assert plain.crashed  # the documented RTI limitation (see PositionNMPC.max_position_error)
    nmpc = PositionNMPC(tgt, N=10, codegen=False, max_position_error=NMPC_CLAMP)
    run = simulate(nmpc, tgt, 3.0)
    m = step_metrics(run, (0, 0, 0.4), tgt)
    assert not run.crashed and m["stable"] and m["bound_violation_steps"] == 0
    assert m["max_overshoot_pct"] < 5.0
    assert np.linalg.norm(run.p[-1] - tgt) < 0.02


def test_clamped_reference_window():
    nmpc = PositionNMPC((1.0, -1.0, 1.0), N=5, codegen=False, max_position_error=0.3)
    x, _ = nmpc.model.hover((0.0, 0.0, 0.4))
    yref, _ = nmpc.reference_window(0.0, x)
    e = yref[:, 0:3] - x[0:3]
    np.testing.assert_allclose(np.linalg.norm(e, axis=1), 0.3)
    d = np.array([1.0, -1.0, 0.6])
    np.testing.assert_allclose(e[0] / 0.3, d / np.linalg.norm(d))
    np.testing.assert_allclose(yref[:, 3:], nmpc.reference_window(0.0)[0][:, 3:])  # rest untouched
    near, _ = nmpc.model.hover((0.9, -0.95, 0.9))
    np.testing.assert_allclose(nmpc.reference_window(0.0, near)[0][:, 0:3], [[1.0, -1.0, 1.0]] * 5)
    with pytest.raises(ValueError, match="max_position_error"):
        PositionNMPC(N=5, codegen=False, max_position_error=0.0)


# ------------------------------------------------------------------ experiments
@pytest.mark.parametrize("name", CRAZYFLIE_EXPERIMENTS)
def test_quick_experiment_writes_its_files(name, tmp_path, capsys):
    from nmpc_gym.cli import main

    assert (
        main(
            ["crazyflie", name, "--out", str(tmp_path), "--quick", "--no-codegen", "--no-progress"]
        )
        == 0
    )
    for ext in ("png", "json", "csv"):
        f = tmp_path / f"{name}.{ext}"
        assert f.exists() and f.stat().st_size > 0
    data = json.loads((tmp_path / f"{name}.json").read_text())
    assert data["experiment"] == name and data["quick"] is True
    assert f"crazyflie {name}" in capsys.readouterr().out
