"""Native vector envs (nmpc_gym.envs.vector): identical to SyncVectorEnv, seeded, autoreset."""

from __future__ import annotations

import inspect

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

import nmpc_gym
from nmpc_gym.envs.pendubot import PendubotEnv
from nmpc_gym.envs.quadrotor import CrazyflieEnv, helix_reference
from nmpc_gym.envs.vector import PendubotVectorEnv

gym.register_envs(nmpc_gym)

IDS = ["nmpc_gym/Pendubot-v0", "nmpc_gym/Crazyflie-v0", "nmpc_gym/MikroKopter-v0"]
N = 3


def _pair(env_id: str, **kwargs):
    native = gym.make_vec(env_id, num_envs=N, vectorization_mode="vector_entry_point", **kwargs)
    sync = gym.make_vec(env_id, num_envs=N, vectorization_mode="sync", **kwargs)
    return native, sync


def _same_info(a: dict, b: dict, where: str) -> None:
    assert set(a) == set(b), (where, sorted(set(a) ^ set(b)))
    for key in a:
        x, y = np.asarray(a[key]), np.asarray(b[key])
        assert x.dtype == y.dtype and x.shape == y.shape, (where, key, x.dtype, y.dtype)
        assert np.array_equal(x, y), (where, key, x, y)


def _actions(env: gym.vector.VectorEnv, steps: int, spread: float, seed: int = 0) -> np.ndarray:
    space = env.single_action_space
    rng = np.random.default_rng(seed)
    lo, hi = space.low.astype(np.float64), space.high.astype(np.float64)
    model = env.unwrapped.envs[0].unwrapped.model
    centre = model.hover()[1] if hasattr(model, "hover") else (lo + hi) / 2
    if getattr(env.unwrapped.envs[0].unwrapped, "normalize_actions", False):
        centre = np.zeros_like(lo)
    u = centre + spread * (hi - lo) * rng.uniform(-0.5, 0.5, (steps, env.num_envs, lo.size))
    # a little beyond the box now and then: saturation must agree too
    return u.astype(np.float32) * np.float32(1.05)


def _compare(native, sync, steps: int, spread: float, seed: int = 7, options=None) -> int:
    """Step both with the same actions; assert bit-identical outputs; return #episode ends."""
    oa, ia = native.reset(seed=seed, options=options)
    ob, ib = sync.reset(seed=seed, options=options)
    assert np.array_equal(oa, ob)
    _same_info(ia, ib, "reset")
    ends = 0
    for t, u in enumerate(_actions(sync, steps, spread)):
        ra, rb = native.step(u), sync.step(u)
        for k, name in enumerate(("obs", "reward", "terminated", "truncated")):
            assert ra[k].dtype == rb[k].dtype, (t, name)
            assert np.array_equal(ra[k], rb[k]), (t, name, ra[k], rb[k])
        _same_info(ra[4], rb[4], f"step {t}")
        ends += int(ra[2].sum() + ra[3].sum())
    return ends


@pytest.mark.parametrize("env_id", IDS)
def test_identical_to_sync_vector_env_with_autoreset(env_id: str) -> None:
    # short episodes and wide actions: truncations, crashes and NEXT_STEP resets happen
    native, sync = _pair(env_id, max_episode_steps=40)
    assert native.unwrapped.batched
    assert native.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    spread = 1.0 if "Pendubot" in env_id else 0.4
    ends = _compare(native, sync, 130, spread)
    assert ends >= N * 3  # every env ended at least three times
    native.close()
    sync.close()


def test_pendubot_variants_identical() -> None:
    """Noise, randomisation, limit penalty and (if present) the other reward form."""
    kwargs = {
        "obs_noise_std": 0.01,
        "randomize": {"m1": 0.1, "m2": 0.1},
        "limit_penalty": 0.5,
        "max_episode_steps": 25,
    }
    params = inspect.signature(PendubotEnv).parameters
    if "reward" in params:
        kwargs["reward"] = "normalized"
    if "normalize_actions" in params:
        kwargs["normalize_actions"] = True
    native, sync = _pair("nmpc_gym/Pendubot-v0", **kwargs)
    assert native.unwrapped.batched
    assert _compare(native, sync, 60, 1.0) >= N * 2
    # the plants were randomised per env, and the batch simulates each one's parameters
    p = native.unwrapped._sim_p
    assert not np.array_equal(p[:, 0], p[:, 1])
    assert np.array_equal(p[:, 1], native.unwrapped.envs[1].plant_p)


def test_crazyflie_moving_reference_and_reset_options() -> None:
    ref = helix_reference(radius=0.5, period=4.0)
    native, sync = _pair("nmpc_gym/Crazyflie-v0", reference=ref, max_episode_steps=30)
    _compare(native, sync, 70, 0.1)
    # reset options reach every sub-env; a reset_mask resets only the chosen ones
    x0 = native.unwrapped.envs[0].model.hover((0.2, 0.1, 1.5))[0]
    _compare(native, sync, 20, 0.1, options={"state": x0, "reference": (0.5, 0.5, 1.0)})
    mask = np.array([False, True, False])
    oa, ia = native.reset(seed=[5, 6, 7], options={"reset_mask": mask})
    ob, ib = sync.reset(seed=[5, 6, 7], options={"reset_mask": mask})
    assert np.array_equal(oa, ob)
    _same_info(ia, ib, "masked reset")
    for u in _actions(sync, 10, 0.1):
        ra, rb = native.step(u), sync.step(u)
        assert all(np.array_equal(a, b) for a, b in zip(ra[:4], rb[:4], strict=True))


def test_invalid_state_terminates_like_the_single_env() -> None:
    # 0.3 s single ERK4 steps at full torque leave the valid states within a few steps
    kwargs = {"dt": 0.3, "substeps": 1, "max_episode_steps": 50}
    native, sync = _pair("nmpc_gym/Pendubot-v0", **kwargs)
    native.reset(seed=1)
    sync.reset(seed=1)
    flagged = False
    u = np.full((N, 1), 0.4, dtype=np.float32)
    with pytest.warns(UserWarning):  # gym.logger.warn, from both
        for _ in range(40):
            ra, rb = native.step(u), sync.step(u)
            for a, b in zip(ra[:4], rb[:4], strict=True):
                assert np.array_equal(a, b)
            _same_info(ra[4], rb[4], "invalid")
            flagged |= bool(ra[4]["nonfinite_state"].any() or ra[4]["state_out_of_range"].any())
    assert flagged
    assert np.all(np.isfinite(ra[0])) and np.all(np.isfinite(ra[1]))


def test_unbatched_fallback_and_vm_are_identical() -> None:
    class SlowerPendubot(PendubotEnv):  # a variant the batched code does not know
        def reward_and_done(self, x_prev, u, x):  # type: ignore[no-untyped-def]
            r, done = super().reward_and_done(x_prev, u, x)
            return r - 1.0, done

    class SlowerVector(PendubotVectorEnv):
        env_class = SlowerPendubot

    native = SlowerVector(N, max_episode_steps=20)
    assert not native.batched
    sync = gym.vector.SyncVectorEnv(
        [lambda: gym.wrappers.TimeLimit(SlowerPendubot(), 20) for _ in range(N)]
    )
    _compare(native, sync, 45, 1.0)
    vm = PendubotVectorEnv(N, max_episode_steps=20, compile=False)
    assert vm.batched and not vm.compiled
    _compare(vm, gym.make_vec("nmpc_gym/Pendubot-v0", N, "sync", max_episode_steps=20), 45, 1.0)


@pytest.mark.parametrize("env_id", IDS)
def test_spaces_and_seeding(env_id: str) -> None:
    env = gym.make_vec(env_id, num_envs=N, vectorization_mode="vector_entry_point")
    single = gym.make(env_id)
    assert env.single_observation_space == single.observation_space
    assert env.single_action_space == single.action_space
    assert env.observation_space == batch_space(single.observation_space, N)
    assert env.action_space == batch_space(single.action_space, N)
    obs, _ = env.reset(seed=11)
    assert obs in env.observation_space
    # env i is seeded with seed + i, exactly as the single env
    o1, _ = single.reset(seed=12)
    assert np.array_equal(obs[1], o1)
    again, _ = env.reset(seed=11)
    assert np.array_equal(obs, again)
    other, _ = env.reset(seed=12)
    assert not np.array_equal(obs, other)
    obs, *_ = env.step(np.repeat(single.action_space.sample()[None], N, axis=0))
    assert obs in env.observation_space


def test_bad_input_is_rejected_before_anything_changes() -> None:
    env = PendubotVectorEnv(N, compile=False)
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.zeros((N, 1)))
    env.reset(seed=0)
    x = env._x.copy()
    with pytest.raises(ValueError, match=r"shape \(3, 1\)"):
        env.step(np.zeros((N, 2)))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([[0.0], [np.nan], [0.0]]))
    with pytest.raises(TypeError, match="numeric array"):
        env.step("left")
    assert np.array_equal(env._x, x)
    with pytest.raises(ValueError, match="num_envs"):
        PendubotVectorEnv(0)
    with pytest.raises(ValueError, match="render_mode"):
        PendubotVectorEnv(2, render_mode="rgb_array")
    with pytest.raises(ValueError, match="NextStep"):
        PendubotVectorEnv(2, autoreset_mode="SameStep")
    with pytest.raises(ValueError, match="autoreset_mode must be one of"):
        PendubotVectorEnv(2, autoreset_mode="sometimes")
    with pytest.raises(ValueError, match="num_envs=3"):
        env.reset(seed=[1, 2])
    with pytest.raises(ValueError, match="u_max"):  # the single env validates its arguments
        PendubotVectorEnv(2, u_max=-1.0)


def test_make_vec_defaults_to_the_native_env() -> None:
    env = gym.make_vec("nmpc_gym/Crazyflie-v0", num_envs=2)
    assert type(env.unwrapped).__name__ == "CrazyflieVectorEnv"
    assert env.unwrapped.max_episode_steps == gym.spec("nmpc_gym/Crazyflie-v0").max_episode_steps
    assert isinstance(CrazyflieEnv(), gym.Env)
