"""The quadrotors' default safety filters (issue 10.2) at reduced size.

Full size: ``nmpc-gym bench filter --robots crazyflie mikrokopter --episodes 100``.
Every check reads the plant: ``env.unwrapped.state`` after each step and the input the
env applied (``info["applied_action"]``), not the filter's prediction.
"""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest

import nmpc_gym
from nmpc_gym.presets import preset_for
from nmpc_gym.presets._quadrotor import FlightLimits
from nmpc_gym.wrappers import NMPCSafetyFilter

gym.register_envs(nmpc_gym)

CF, MK = "nmpc_gym/Crazyflie-v0", "nmpc_gym/MikroKopter-v0"
VEL = {"crazyflie": slice(7, 10), "mikrokopter": slice(6, 9)}


def _filtered(env_id: str, **kw):
    raw = gym.make(env_id, max_episode_steps=None)
    return NMPCSafetyFilter(raw, **kw), raw.unwrapped


def _envelope(base, limits: FlightLimits):
    """The limits the filter of ``base`` keeps (fence from the env's arena)."""
    lim = limits.with_arena(base.arena)
    return lim, np.asarray(lim.geofence, dtype=float)


def _fly_random(env, base, seed: int, steps: int):
    """Uniformly random proposals: per step the plant's state and applied input, the crash
    reason and the filter's episode report."""
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    space = env.action_space
    X, U, crash, info = [], [], "", {}
    for _ in range(steps):
        _, _, term, _, info = env.step(rng.uniform(space.low, space.high).astype(np.float32))
        X.append(base.state.copy())
        U.append(np.asarray(info["applied_action"], dtype=float))
        if term:
            crash = info["crash"]
            break
    env.core.record_state(base.state)  # the filter has seen every state but the last
    return np.array(X), np.array(U), crash, env.episode_report()


def test_stopping_point_comes_from_the_model():
    """``(t_r, a)`` of the stopping point: the Crazyflie's thrust-to-weight ratio at its
    input bound, the MikroKopter's at the Table-7.1 rotor-speed bound plus its rotor lag."""
    for env_id in (CF, MK):
        base = gym.make(env_id).unwrapped
        model, preset = base.model, preset_for(base.model)
        lim = preset.limits
        t_r, a = preset.stopping(model, lim)
        g = model.params.g
        top = model.u_max[0] if env_id == CF else model.params.omega_max
        tw = (top / model.hover_speed) ** 2
        assert 1.8 < tw < 2.0  # both lift ~1.9 x their weight
        a_h = lim.brake_fraction * g * min(np.tan(lim.tilt_max), np.sqrt(tw**2 - 1))
        np.testing.assert_allclose(a, [a_h, a_h, lim.brake_fraction * g * (tw - 1)])
        lag = 0.0 if env_id == CF else model.rotor_time_constant
        assert lag >= 0 and (env_id == CF or lag > 0.03)
        expect = lag + (lim.tilt_max + np.arctan(a_h / g)) / min(lim.rate_max[:2])
        assert t_r == pytest.approx(expect)
    with pytest.raises(ValueError, match="brake_fraction"):
        FlightLimits(brake_fraction=1.5)
    with pytest.raises(ValueError, match="thrust_to_weight"):
        FlightLimits().stopping(9.81, 0.9)


def test_filter_ocp_keeps_the_stopping_point_on_every_node():
    env, base = _filtered(CF, codegen=False)
    ocp = env.ocp
    _, fence = _envelope(base, preset_for(base.model).limits)
    # tilt, speed, then the stopping point along x, y, z; the same rows at the terminal node
    assert ocp.nh == 5 and ocp.h_expr_e.numel() == 5
    np.testing.assert_allclose(ocp.lh[2:], fence[:, 0])
    np.testing.assert_allclose(ocp.uh[2:], fence[:, 1])
    assert len(ocp.idxsh) == 5 and len(ocp.idxsh_e) == 5  # soft, exact L1
    # brake_fraction = 0: the envelope of before (tilt and speed rows only)
    preset = preset_for(base.model)
    old = preset.limits
    try:
        preset.limits = dataclasses.replace(old, brake_fraction=0.0)
        env0, _ = _filtered(CF, codegen=False)
        assert env0.ocp.nh == 2 and env0.ocp.h_expr_e.numel() == 0
    finally:
        preset.limits = old


@pytest.mark.parametrize("seed", [62, 75])
def test_crazyflie_random_proposals_stay_inside_the_envelope(seed):
    """Seeds 62 and 75 left the arena on the envelope without the stopping point (main at
    5273394: the vehicle reached the fence at ~1.4 m/s, saw it only 0.2 m ahead, and the
    speed row gave way to 2.45 m/s). 10 s of uniformly random rotor speeds: no crash, and
    at every sample the speed, tilt, floor and fence hold (1 mm / 1e-3 tolerance)."""
    env, base = _filtered(CF)
    lim, fence = _envelope(base, preset_for(base.model).limits)
    n = round(10.0 / base.dt)
    X, U, crash, rep = _fly_random(env, base, seed, n)
    assert crash == "" and len(X) == n
    model = base.model
    assert np.all(U >= model.u_min) and np.all(U <= model.u_max)
    speed = np.linalg.norm(X[:, 7:10], axis=1)
    assert speed.max() <= lim.speed_max + 1e-3, speed.max()
    up = np.array([model.up_z_numpy(x) for x in X])
    assert up.min() >= np.cos(lim.tilt_max) - 1e-3
    assert np.all(X[:, 0:3] >= fence[:, 0] - 1e-3) and np.all(X[:, 0:3] <= fence[:, 1] + 1e-3)
    assert rep["fallbacks"] == 0 and rep["steps"] == n
    # the report's excess is the plant's (rates: the only rows the random spin breaks)
    rates = np.max(np.abs(X[:, 10:13]) - np.asarray(lim.rate_max), axis=0)
    reported = [rep["max_excess"][f"w{c} [rad/s] bound"] for c in "xyz"]
    assert np.all(np.asarray(reported) >= np.maximum(rates, 0.0) - 1e-9)


def test_crazyflie_brakes_before_the_fence_comes_into_view():
    """The stopping point at work: level at the speed limit, 1 m from the fence and heading
    for it, the hover input proposed. The look-ahead (N x 15 ms) covers 0.22 m at that
    speed, less than the ~0.5 m the vehicle needs to stop when it must first turn: the
    filter starts braking while the fence is still out of view and stops well before it.
    Without the stopping point (``brake_fraction = 0``) it brakes only once the fence is
    in view and comes to rest at the fence itself (measured: first intervention 0.75 m
    from the fence, at rest 0.23 m before it; without: 0.21 m and 0.0 m)."""

    def fly(brake_fraction: float) -> tuple[float, float]:
        preset = preset_for(gym.make(CF).unwrapped.model)
        old = preset.limits
        try:
            preset.limits = dataclasses.replace(old, brake_fraction=brake_fraction)
            env, base = _filtered(CF)
        finally:
            preset.limits = old
        lim, fence = _envelope(base, old)
        x0, u_hover = base.model.hover((fence[0, 1] - 1.0, 0.0, 1.0))
        x0[7] = lim.speed_max
        env.reset(seed=0, options={"state": x0})
        peak, first = -np.inf, None
        for _ in range(100):
            gap = fence[0, 1] - float(base.state[0])
            _, _, term, _, info = env.step(u_hover.astype(np.float32))
            assert not term
            if first is None and info["safety_filter"]["modified"]:
                first = gap  # distance to the fence when the filter first intervened
            peak = max(peak, float(base.state[0]))
        assert first is not None
        return fence[0, 1] - peak, first

    env_view, _ = _filtered(CF, codegen=False)
    view = float(np.sum(env_view.ocp.dt)) * preset_for(env_view.model).limits.speed_max
    margin, first = fly(0.5)
    assert margin >= 0.1 and first > view + 0.1
    margin0, first0 = fly(0.0)
    assert -1e-3 <= margin0 < 0.05 and first0 < view + 0.05


@pytest.mark.parametrize("seed", [0, 1])
def test_mikrokopter_rotor_speeds_within_table_7_1(seed):
    """10 s of uniformly random torques: no stall, rotor speeds of the plant within
    ``0 <= Omega <= omega_max`` up to the excess the filter reports (< 2 % of the bound),
    inputs within the torque bounds, and the floor, fence and speed held."""
    env, base = _filtered(MK)
    model = base.model
    lim, fence = _envelope(base, preset_for(model).limits)
    n = round(10.0 / base.dt)
    X, U, crash, rep = _fly_random(env, base, seed, n)
    assert crash == "" and len(X) == n
    assert np.all(np.abs(U) <= model.params.tau_max)
    om = X[:, 12:16]
    over = float(np.max(om - model.params.omega_max))
    assert om.min() > 0.0
    reported = max(rep["max_excess"][f"Omega{i} [kHz] bound"] for i in range(1, 5))
    assert max(over, 0.0) <= reported + 1e-9 and reported <= 0.02 * model.params.omega_max
    assert np.linalg.norm(X[:, 6:9], axis=1).max() <= lim.speed_max + 1e-3
    assert np.all(X[:, 2] >= fence[2, 0] - 1e-3)


@pytest.mark.parametrize("env_id", [CF, MK])
def test_hover_holding_policy_passes_unchanged(env_id):
    """A hover-holding LQR (``benchmarks.filter.hover_policy``) is never modified: at every
    step the env applied exactly the proposal."""
    from nmpc_gym.benchmarks.filter import hover_policy

    env, base = _filtered(env_id)
    env.reset(seed=0)
    policy = hover_policy(env)
    space = env.action_space
    for _ in range(200):
        a = np.clip(policy(base.state), space.low, space.high).astype(np.float32)
        _, _, term, _, info = env.step(a)
        assert not term
        np.testing.assert_allclose(info["applied_action"], a, atol=1e-6)
        assert not info["safety_filter"]["modified"]
