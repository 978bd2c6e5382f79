"""``normalize_actions=True`` on every env: ``Box(-1, 1)`` mapped affinely onto the physical box.

The default (``False``) changes nothing; both pass Gymnasium's ``check_env``; a normalised
env steps exactly as the physical one given the mapped action; the safety filter over a
normalised env takes normalised proposals and filters exactly as over the physical one.
"""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from hypothesis import given, settings
from hypothesis import strategies as st

import nmpc_gym
from nmpc_gym.wrappers import NMPCSafetyFilter

gym.register_envs(nmpc_gym)

RAW_IDS = [
    "nmpc_gym/Pendubot-v0",
    "nmpc_gym/Crazyflie-v0",
    "nmpc_gym/MikroKopter-v0",
    "nmpc_gym/CrazyflieBalls-v0",
    "nmpc_gym/CrazyflieClutter-v0",
]


@pytest.mark.parametrize("env_id", RAW_IDS)
@pytest.mark.parametrize("normalize", [False, True])
def test_check_env_passes_both_ways(env_id, normalize):
    env = gym.make(env_id, normalize_actions=normalize)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    space = env.action_space
    if normalize:
        assert (space.low == -1).all() and (space.high == 1).all(), space
        # Gymnasium's advice to use a symmetric, normalised box no longer applies
        assert not [w for w in caught if "symmetric and normalized" in str(w.message)]
    else:
        assert space == env.unwrapped.physical_action_space


@pytest.mark.parametrize("env_id", RAW_IDS[:3])
def test_mapping_endpoints_middle_and_info(env_id):
    env = gym.make(env_id, normalize_actions=True).unwrapped
    phys = env.physical_action_space
    env.reset(seed=0)
    *_, info = env.step(np.zeros(env.model.nu, dtype=np.float32))
    # the applied bounds: the model's limits, inside the float32 physical box
    lo, hi = info["action_low"], info["action_high"]
    np.testing.assert_allclose(lo, phys.low, rtol=1e-7)
    np.testing.assert_allclose(hi, phys.high, rtol=1e-7)
    assert np.all(lo >= env.model.u_min) and np.all(hi <= env.model.u_max)
    nu = env.model.nu
    for a, expected in [(-1.0, lo), (1.0, hi), (0.0, (lo + hi) / 2), (0.5, lo + 0.75 * (hi - lo))]:
        env.reset(seed=0)
        *_, info = env.step(np.full(nu, a, dtype=np.float32))
        np.testing.assert_allclose(info["applied_action"], expected, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(info["action_low"], lo)
        np.testing.assert_array_equal(info["action_high"], hi)
        assert info["action_saturated"] is False
    np.testing.assert_array_equal(env.to_physical(np.ones(nu)), hi)  # exactly the bounds
    np.testing.assert_array_equal(env.to_normalized(lo), -np.ones(nu))
    env.reset(seed=0)
    *_, info = env.step(np.full(nu, 3.0))  # beyond +1: the actuator saturates at hi
    np.testing.assert_array_equal(info["applied_action"], hi)
    assert info["action_saturated"] is True


def test_default_is_physical_and_unchanged():
    env = gym.make("nmpc_gym/Crazyflie-v0").unwrapped
    assert env.normalize_actions is False
    assert float(env.action_space.high[0]) == 22.0  # krpm
    env.reset(seed=0)
    *_, info = env.step(np.full(4, 15.0))
    assert "action_low" not in info
    np.testing.assert_array_equal(info["applied_action"], np.full(4, 15.0))


@pytest.mark.parametrize("bad", ["yes", 1, None])
def test_normalize_actions_must_be_a_bool(bad):
    with pytest.raises(TypeError, match="normalize_actions must be True or False"):
        gym.make("nmpc_gym/Pendubot-v0", normalize_actions=bad)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-1.0, 1.0, allow_nan=False, width=32), min_size=4, max_size=4))
def test_normalized_step_equals_physical_step_of_the_mapped_action(a):
    """Property: the normalised env is the physical env composed with the affine map."""
    a = np.asarray(a, dtype=np.float32)
    phys = gym.make("nmpc_gym/MikroKopter-v0").unwrapped
    norm = gym.make("nmpc_gym/MikroKopter-v0", normalize_actions=True).unwrapped
    obs_p, _ = phys.reset(seed=3)
    obs_n, _ = norm.reset(seed=3)
    np.testing.assert_array_equal(obs_p, obs_n)
    u = norm.to_physical(a)
    assert np.all(u >= phys.physical_action_space.low) and np.all(u <= phys.action_space.high)
    op, rp, *_ = phys.step(u)
    on, rn, *_ = norm.step(a)
    np.testing.assert_array_equal(op, on)
    assert rp == rn
    np.testing.assert_allclose(norm.to_normalized(u), a, atol=1e-12)


def test_safety_filter_over_a_normalized_env_filters_the_same():
    """Proposals in [-1, 1] over the normalised env == physical proposals over the physical env."""
    traj = {}
    for normalize in (False, True):
        raw = gym.make("nmpc_gym/Pendubot-v0", dt=0.002, substeps=1, normalize_actions=normalize)
        env = NMPCSafetyFilter(raw)
        assert float(env.ocp.ubu[0]) == pytest.approx(0.4)  # physical bounds, not +-1
        env.reset(seed=0)
        scale = 1.0 if normalize else 0.4
        states = []
        for k in range(300):  # bang-bang at full torque, 0.2 s dwell
            *_, info = env.step([scale * (1.0 if (k // 100) % 2 == 0 else -1.0)])
            states.append(info["state"])
            assert abs(info["safety_filter"]["proposed"][0]) == pytest.approx(0.4)
        traj[normalize] = np.array(states)
    # equal up to the QP's accuracy (the interior-point path stops at IPM_TOL)
    np.testing.assert_allclose(traj[True], traj[False], rtol=0, atol=1e-7)
    assert np.max(np.abs(traj[True][:, 2])) > 3.0  # the bang-bang really moved it


def test_filtered_id_takes_normalize_actions():
    env = gym.make("nmpc_gym/PendubotFiltered-v0", normalize_actions=True)
    assert float(env.action_space.high[0]) == 1.0
    env.reset(seed=0)
    *_, info = env.step(np.array([1.0], dtype=np.float32))
    assert abs(info["applied_action"][0]) <= 0.4
