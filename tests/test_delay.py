"""CommunicationDelay: exactly delayed measurements and actuation (thesis sec. 5.3.1)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import nmpc_gym  # noqa: F401
from nmpc_gym.envs.quadrotor import CrazyflieEnv
from nmpc_gym.models import Crazyflie
from nmpc_gym.wrappers import CommunicationDelay

DT = CrazyflieEnv.DEFAULT_DT  # the env's control period (the thesis' 15 ms)
U_HOVER = Crazyflie().hover_speed


def _env(**kw):
    return gym.make("nmpc_gym/Crazyflie-v0", init_noise=0.05, **kw)


def _fly(env, n=12, seed=1):
    rng = np.random.default_rng(0)
    obs, info = env.reset(seed=seed)
    X, M, O, A, S = [info["true_state"]], [info["state"]], [], [], []
    for _ in range(n):
        a = U_HOVER + rng.uniform(-1, 1, 4)
        obs, _, term, _, info = env.step(a)
        assert not term
        X.append(info["true_state"])
        M.append(info["state"])
        O.append(obs)
        A.append(a)
        S.append(info["delay"]["applied_action"])
    return np.array(X), np.array(M), np.array(O), np.array(A), np.array(S), info


@pytest.mark.parametrize("m,a", [(0, 0), (2, 0), (0, 3), (2, 1), (4, 2)])
def test_whole_period_delays_are_exact(m, a):
    env = CommunicationDelay(_env(), m * DT, a * DT)
    X, M, _, A, S, info = _fly(env)
    # measurement after step n is the state of step n - m (the initial state before t = 0)
    for n in range(len(M)):
        assert np.array_equal(M[n], X[max(n - m, 0)])
    # the plant applies the action sent a periods earlier, the initial action before
    for n in range(len(S)):
        expect = A[n - a] if n >= a else env.initial_action
        assert np.allclose(S[n], expect, atol=0)
    assert info["delay"]["rtt"] == pytest.approx((m + a) * DT)
    assert info["delay"]["measurement_time"] == pytest.approx(len(S) * DT - m * DT)


def test_observation_is_the_delayed_observation():
    ref = _env()
    d = CommunicationDelay(_env(), 3 * DT, 0.0)
    rng = np.random.default_rng(3)
    o_ref, _ = ref.reset(seed=4)
    o_del, _ = d.reset(seed=4)
    hist = [o_ref]
    for _ in range(8):
        a = U_HOVER + rng.uniform(-0.5, 0.5, 4)
        o_ref = ref.step(a)[0]
        o_del = d.step(a)[0]
        hist.append(o_ref)
        assert np.array_equal(o_del, hist[max(len(hist) - 1 - 3, 0)])


def test_fractional_measurement_delay_uses_the_model():
    env = CommunicationDelay(_env(), 1.5 * DT, 0.0)
    X, M, _, _, S, _ = _fly(env, n=10)
    plant = env.unwrapped.plant
    half = plant.discretize(DT / 2, 2)  # same sub-step length as the env (3 per period)
    for n in range(3, len(M)):
        # measured: x(t_n - 1.5 dt) = half a period after x_{n-2} under its input
        x_mid = np.array(half(X[n - 2], S[n - 2])).ravel()
        assert np.allclose(M[n], x_mid, atol=1e-6)
        # and it lies on the trajectory: half a period more reaches x_{n-1}
        x_next = np.array(half(M[n], S[n - 2])).ravel()
        assert np.allclose(x_next, X[n - 1], atol=1e-7)


def test_from_rtt_split_and_validation():
    env = CommunicationDelay.from_rtt(_env(), 4 * DT)
    assert env.actuation_delay == pytest.approx(2 * DT)
    assert env.measurement_delay == pytest.approx(2 * DT)
    env = CommunicationDelay.from_rtt(_env(), 2.5, unit="periods")
    assert env.rtt == pytest.approx(2.5 * DT) and env.actuation_steps == 1
    env = CommunicationDelay.from_rtt(_env(), 4 * DT, actuation_steps=0)
    assert env.measurement_delay == pytest.approx(4 * DT)
    with pytest.raises(ValueError, match="whole number"):
        CommunicationDelay(_env(), 0.0, 0.5 * DT)
    with pytest.raises(ValueError, match="measurement_delay"):
        CommunicationDelay(_env(), -1.0)
    with pytest.raises(TypeError, match="ModelEnv"):
        CommunicationDelay(gym.make("CartPole-v1"))


def test_jitter_is_seeded_and_bounded():
    def delays(seed):
        env = CommunicationDelay(_env(), 2 * DT, DT, jitter=0.01)
        env.reset(seed=seed)
        return [env.step(env.initial_action)[4]["delay"]["measurement_delay"] for _ in range(20)]

    a, b, c = delays(5), delays(5), delays(6)
    assert a == b and a != c
    assert all(2 * DT <= v < 2 * DT + 0.01 for v in a)


def test_bad_arguments_are_rejected_at_the_call_that_brings_them():
    with pytest.raises(ValueError, match="measurement_delay"):
        CommunicationDelay(_env(), measurement_delay=1e300)  # was OverflowError
    with pytest.raises(ValueError, match="actuation_delay"):
        CommunicationDelay(_env(), actuation_delay=1e300)  # was MemoryError / SystemError
    with pytest.raises(TypeError, match="jitter"):
        CommunicationDelay(_env(), jitter="0.01")
    with pytest.raises(ValueError, match="initial_action must be finite"):
        CommunicationDelay(_env(), initial_action=[np.nan] * 4)
    env = CommunicationDelay(_env(), 0.0, 2 * DT)
    env.reset(seed=0)
    env.step(env.initial_action)
    n = env._n
    with pytest.raises(ValueError, match="action must be finite"):
        env.step([np.nan] * 4)  # rejected now, not two periods later at the plant
    assert env._n == n and len(env._queue) == env.actuation_steps  # nothing queued
    for _ in range(4):
        obs, r, *_ = env.step(env.initial_action)
        assert np.all(np.isfinite(obs)) and np.isfinite(r)


def test_predictor_and_estimator_validate_their_arguments():
    from nmpc_gym.control import RTTEstimator, StatePredictor
    from nmpc_gym.models import Crazyflie

    cf = Crazyflie()
    with pytest.raises(ValueError, match="initial"):
        RTTEstimator(initial=np.nan)  # was a NaN estimate
    with pytest.raises(ValueError, match="rtt"):
        RTTEstimator().update(1e300)
    with pytest.raises(ValueError, match="max_rtt"):
        StatePredictor(cf, DT, rtt=0.1, max_rtt=0.05)  # was rejected only at predict()
    pred = StatePredictor(cf, DT, rtt=4 * DT)
    x = cf.hover((0.0, 0.0, 1.0))[0]
    bad = x.copy()
    bad[2] = 1e300
    with pytest.raises(ValueError, match="outside its valid range"):
        pred.predict(bad)  # was a 1e300 prediction
    pred.push(np.full(4, 1e300))  # clipped at the actuator, as the plant does
    assert np.all(np.isfinite(pred.predict(x)))
    raw = StatePredictor(cf, DT, rtt=4 * DT, clip=False)
    with pytest.raises(ValueError, match="ten actuator ranges"):
        raw.push(np.full(4, 1e300))
