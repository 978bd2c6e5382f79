"""Tests of nmpc_gym.policies: LQR, switching, the numpy reference policy, the registry."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import nmpc_gym
from nmpc_gym.envs import PendubotEnv
from nmpc_gym.evaluation import evaluate_swingup
from nmpc_gym.models import Crazyflie, Pendubot, euler_to_quat
from nmpc_gym.models.pendubot import PendubotObservation
from nmpc_gym.policies import (
    LQR,
    CallablePolicy,
    HysteresisSwitch,
    ReferencePolicy,
    SwitchingController,
    as_policy,
    available_policies,
    load_policy,
    policy_card,
)
from nmpc_gym.policies.lqr import quaternion_state_map
from nmpc_gym.presets.pendubot import pendubot_lqr, pendubot_switch

gym.register_envs(nmpc_gym)


@pytest.fixture(autouse=True)
def _one_thread():
    import torch

    torch.set_num_threads(1)


@pytest.fixture(scope="module")
def shipped() -> ReferencePolicy:
    return load_policy("pendubot-ddpg")


# ----------------------------------------------------------------------------- LQR
def test_lqr_saturates_at_the_models_own_limit():
    strong = Pendubot(u_max=6.0, m2=0.12)
    lqr = pendubot_lqr(dt=0.002, model=strong)
    far = np.array([0.8, -0.8, 4.0, -4.0])
    assert abs(lqr.unsaturated(far)[0]) > 6.0  # the linear law asks for more
    np.testing.assert_allclose(np.abs(lqr(far)), 6.0)
    weak = pendubot_lqr(dt=0.002, model=Pendubot(u_max=0.1))
    np.testing.assert_allclose(np.abs(weak(far)), 0.1)


def test_lqr_scalar_path_equals_the_matrix_law():
    lqr = pendubot_lqr(dt=0.002)
    rng = np.random.default_rng(1)
    for _ in range(50):
        x = rng.uniform(-4, 4, size=4)
        u = np.clip(lqr.unsaturated(x), lqr.u_min, lqr.u_max)
        np.testing.assert_allclose(lqr(x), u, atol=1e-12)


def test_lqr_stabilises_upright_on_model():
    model = Pendubot()
    lqr = pendubot_lqr(dt=0.002, model=model)
    sim = model.simulator(0.002, 1)
    rng = np.random.default_rng(0)
    half = np.array([0.05, 0.05, 0.5, 0.5])
    for _ in range(20):
        x = rng.uniform(-half, half)
        for _ in range(1500):  # 3 s
            x = sim(x, lqr(x))[0].copy()
        assert np.abs(x).max() < 1e-3


def test_lqr_stabilises_upright_in_env():
    env = gym.make("nmpc_gym/Pendubot-v0", dt=0.002, substeps=1, max_episode_steps=2000)
    lqr = pendubot_lqr(dt=0.002, model=env.unwrapped.model)
    for x0 in ([0.05, -0.04, 0.3, -0.2], [2 * np.pi - 0.05, 0.03, -0.4, 0.4]):  # 2nd: wrapped angle
        env.reset(options={"state": x0})
        for _ in range(1500):
            _, _, _, _, info = env.step(lqr(env.unwrapped.state))
            assert abs(info["applied_action"][0]) <= 0.4
        assert info["upright"]
        x = env.unwrapped.state
        assert np.abs(np.sin(x[:2])).max() < 1e-3 and np.abs(x[2:]).max() < 1e-3
    env.close()


def test_lqr_wraps_angles_and_saturates():
    lqr = pendubot_lqr()
    x = np.array([0.03, -0.02, 0.1, 0.0])
    np.testing.assert_allclose(lqr(x + np.array([2 * np.pi, -2 * np.pi, 0, 0])), lqr(x), atol=1e-9)
    assert abs(lqr([1.0, 1.0, 5.0, 5.0])[0]) == pytest.approx(0.4)
    np.testing.assert_allclose(lqr.unsaturated(x), -lqr.K @ x)


def test_lqr_matrix_state_map_equals_plain():
    m = Pendubot()
    a = LQR(m, 0.002, [10, 10, 1, 1], 1.0)
    b = LQR(m, 0.002, [10, 10, 1, 1], 1.0, state_map=np.eye(4))
    np.testing.assert_allclose(a.K, b.K)


def test_lqr_bad_input_errors():
    m = Pendubot()
    with pytest.raises(ValueError, match="wrong shape"):
        LQR(m, 0.002, np.eye(3), 1.0)
    with pytest.raises(ValueError, match="not an equilibrium"):
        LQR(m, 0.002, 1.0, 1.0, x_eq=[0.3, 0.0, 0.0, 0.0], u_eq=[0.0])
    with pytest.raises(ValueError, match="positive definite"):
        LQR(m, 0.002, 1.0, 0.0)


def test_lqr_quaternion_reduction_crazyflie():
    cf = Crazyflie()
    xe, ue = cf.hover()
    Q = np.r_[np.full(3, 10.0), np.ones(3), np.ones(3), np.full(3, 0.1)]
    lqr = LQR(cf, 0.015, Q, 0.01, xe, ue, state_map=quaternion_state_map(xe))
    assert lqr.nz == 12 and lqr.K.shape == (4, 12)
    assert lqr.closed_loop_spectral_radius() < 1
    sim = cf.simulator(0.015, 1)
    x = xe.copy()
    x[0:3] = [0.1, -0.1, 0.1]
    x[3:7] = euler_to_quat(0.1, -0.1, 0.2)
    for _ in range(600):
        u = lqr(x)
        assert np.all(u >= cf.u_min) and np.all(u <= cf.u_max)
        x = sim(x, u)[0].copy()
    assert np.abs(lqr.error(x)).max() < 1e-6


# ----------------------------------------------------------------------------- switching
def test_hysteresis_switch():
    sw = HysteresisSwitch([0.1, 1.0], [0.3, 2.0], [0.0, 0.0], angle_indices=(0,))
    assert not sw.update([0.2, 0.0])  # outside entry: stays off
    assert sw.update([0.05, 0.5])  # inside entry: on
    assert sw.update([0.25, 1.5])  # between entry and exit: stays on
    assert not sw.update([0.35, 0.0])  # beyond exit: off
    assert not sw.update([0.25, 0.0])  # between, but off: stays off
    assert sw.update([2 * np.pi + 0.05, 0.0])  # wrapped angle
    sw.reset()
    assert not sw.active
    with pytest.raises(ValueError):
        HysteresisSwitch([0.2, 1.0], [0.1, 2.0], [0.0, 0.0])


def test_switching_controller_uses_lqr_inside():
    lqr = pendubot_lqr()
    calls = []

    def primary(obs):
        calls.append(obs)
        return np.array([0.123])

    ctl = SwitchingController(primary, lqr, pendubot_switch(), observe=PendubotObservation())
    x_far = np.array([-np.pi, 0, 0, 0])
    assert ctl(x_far)[0] == pytest.approx(0.123) and not ctl.active
    np.testing.assert_allclose(calls[-1], PendubotObservation()(x_far))
    x_near = np.array([0.05, 0.0, 0.2, 0.0])
    np.testing.assert_allclose(ctl(x_near), lqr(x_near))
    assert ctl.active
    ctl.reset()
    assert not ctl.active


# ----------------------------------------------------------------------------- numpy policy
def _sb3_ddpg(seed=0, net=(16, 16), activation=None):
    from stable_baselines3 import DDPG

    from nmpc_gym.train import make_train_env

    kw = {"net_arch": list(net)}
    if activation is not None:
        kw["activation_fn"] = activation
    return DDPG(
        "MlpPolicy",
        make_train_env("nmpc_gym/Pendubot-v0"),
        policy_kwargs=kw,
        seed=seed,
        device="cpu",
        buffer_size=100,
    )


def _random_obs(n=200, seed=1):
    rng = np.random.default_rng(seed)
    q = rng.uniform(-np.pi, np.pi, (n, 2))
    dq = rng.normal(0, 8, (n, 2))
    return np.column_stack(
        [np.cos(q[:, 0]), np.sin(q[:, 0]), np.cos(q[:, 1]), np.sin(q[:, 1]), dq]
    ).astype(np.float32)


def test_numpy_actor_matches_sb3_predict_shipped(shipped):
    from stable_baselines3 import DDPG

    from nmpc_gym.policies import policy_path

    sb = DDPG.load(policy_path("pendubot-ddpg"), device="cpu")
    obs = _random_obs()
    lo, hi = np.array(shipped.action_low), np.array(shipped.action_high)
    for o in obs:
        a = sb.predict(o, deterministic=True)[0]  # normalised [-1, 1]
        phys = lo + (a + 1) / 2 * (hi - lo)
        np.testing.assert_allclose(shipped(o), phys, atol=1e-5)
    np.testing.assert_allclose(shipped(obs), np.array([shipped(o) for o in obs]), atol=1e-12)


@pytest.mark.parametrize("activation", [None, "tanh"])
def test_as_policy_on_live_sb3_model(activation):
    import torch

    act = None if activation is None else torch.nn.Tanh
    sb = _sb3_ddpg(activation=act)
    env = gym.make("nmpc_gym/Pendubot-v0")
    pi = as_policy(sb, env)
    assert isinstance(pi, ReferencePolicy)
    assert pi.activation == (activation or "relu")
    for o in _random_obs(50):
        np.testing.assert_allclose(pi(o), 0.4 * sb.predict(o, deterministic=True)[0], atol=1e-5)
    env.close()


def test_as_policy_callable_and_errors():
    pi = as_policy(
        lambda o: np.array([0.5]),
        action_low=[-0.4],
        action_high=[0.4],
        observe=PendubotObservation(),
        model=Pendubot(),
        dt=0.02,
    )
    assert isinstance(pi, CallablePolicy)
    assert pi(np.zeros(6))[0] == pytest.approx(0.4)  # clipped to the bounds
    X, U = pi.rollout(Pendubot().down_down, 3)
    assert X.shape == (4, 4) and np.all(U == 0.4)
    with pytest.raises(TypeError):
        as_policy(42)


def test_observe_equals_env_observation(shipped):
    env = gym.make("nmpc_gym/Pendubot-v0")
    rng = np.random.default_rng(3)
    for _ in range(20):
        x0 = rng.uniform([-4, -4, -20, -20], [4, 4, 20, 20])
        obs, _ = env.reset(options={"state": x0})
        assert obs.dtype == shipped.observe(x0).dtype == np.float32
        np.testing.assert_array_equal(shipped.observe(x0), obs)
        obs, *_ = env.step(np.array([0.1], dtype=np.float32))
        np.testing.assert_array_equal(shipped.observe(env.unwrapped.state), obs)
    obs, _ = env.reset(options={"state": [0.0, 0.0, 150.0, -150.0]})  # velocity clip
    np.testing.assert_array_equal(shipped.observe([0.0, 0.0, 150.0, -150.0]), obs)
    env.close()


@pytest.mark.parametrize("backend", ["numpy", "casadi", "auto"])
@pytest.mark.parametrize(("dt", "substeps"), [(0.002, 1), (0.02, 10)])
def test_rollout_equals_manual(shipped, backend, dt, substeps):
    model = shipped.model
    sim = model.simulator(dt, substeps)
    x0 = model.down_down + np.array([0.05, -0.03, 0.2, 0.1])
    X, U = shipped.rollout(x0, 10, dt, substeps, backend=backend)
    x = x0.copy()
    for k in range(10):
        np.testing.assert_allclose(X[k], x, atol=1e-10)
        u = shipped(shipped.observe(x, dtype=np.float64))
        np.testing.assert_allclose(U[k], u, atol=1e-10)
        x = sim(x, u)[0].copy()
    np.testing.assert_allclose(X[10], x, atol=1e-10)


def test_rollout_inputs_reproduce_env_trajectory(shipped):
    env = gym.make("nmpc_gym/Pendubot-v0")  # dt 20 ms, 10 ERK4 sub-steps
    env.reset(seed=5)
    x0 = env.unwrapped.state
    X, U = shipped.rollout(x0, 25)  # policy dt 0.02, 2 ms sub-steps
    for k in range(25):
        env.step(U[k])
        # same ERK4 sub-steps; the env chains 10 calls, the rollout one 10-step map:
        # rounding differs at 1e-15 and grows along the swing
        np.testing.assert_allclose(env.unwrapped.state, X[k + 1], atol=1e-6)
    env.close()


def test_rollout_preallocated_out(shipped):
    X, U = np.zeros((6, 4)), np.zeros((5, 1))
    Xr, Ur = shipped.rollout(shipped.model.down_down, 5, 0.002, out=(X, U))
    assert Xr is X and Ur is U and np.any(U != 0)
    with pytest.raises(ValueError, match="backend"):
        shipped.rollout(shipped.model.down_down, 5, backend="gpu")


# ----------------------------------------------------------------------------- registry
def test_load_policy_unknown_name_lists_available():
    with pytest.raises(
        ValueError, match=r"unknown policy 'pendubot-ddgp'.*pendubot-ddpg.*Did you mean"
    ):
        load_policy("pendubot-ddgp")


def _needs_lqr(card) -> bool:
    """Policies selected with the LQR switch (``select_on="lqr"``) are judged with it."""
    return card["hyperparameters"].get("select_on", "alone") == "lqr"


@pytest.mark.parametrize(
    "name", ["pendubot-ddpg", "pendubot-ddpg-unshaped", "pendubot-ddpg-filtered"]
)
def test_shipped_policy_card(name):
    assert name in available_policies()
    card = policy_card(name)
    for key in (
        "command",
        "seed",
        "steps",
        "hyperparameters",
        "final_evaluation",
        "selection_evaluation",
        "wall_time_s",
        "best_step",
    ):
        assert card[key] is not None, key
    assert card["command"].startswith("python -m nmpc_gym.train ddpg")
    final = card["final_evaluation_with_lqr" if _needs_lqr(card) else "final_evaluation"]
    assert final["success_rate"] >= 0.95 and final["n_episodes"] >= 20


def test_shipped_policy_swings_up(shipped):
    if _needs_lqr(shipped.card):
        ctl = SwitchingController(shipped, pendubot_lqr(dt=shipped.dt), pendubot_switch())
        ev = evaluate_swingup(
            ctl, "nmpc_gym/Pendubot-v0", n_episodes=2, seed=123, state_feedback=True
        )
    else:
        ev = evaluate_swingup(shipped, "nmpc_gym/Pendubot-v0", n_episodes=2, seed=123)
    assert ev.success_rate == 1.0, ev.summary()


def test_shipped_policy_with_lqr_switch_swings_up(shipped):
    env = gym.make("nmpc_gym/Pendubot-v0")
    ctl = SwitchingController(shipped, pendubot_lqr(dt=env.unwrapped.dt), pendubot_switch())
    for seed in (7, 8):
        env.reset(seed=seed)
        ctl.reset()
        used_lqr = False
        for _ in range(500):
            env.step(ctl(env.unwrapped.state))
            used_lqr |= ctl.active
        assert used_lqr and PendubotEnv.is_upright(env.unwrapped.state)
    env.close()


def test_policy_trained_through_the_filter_swings_up_through_it():
    pi = load_policy("pendubot-ddpg-filtered")
    ev = evaluate_swingup(pi, "nmpc_gym/PendubotFilteredShort-v0", n_episodes=2, seed=321)
    assert ev.success_rate == 1.0
    # The filter keeps the sampled velocities at the ch. 4 bounds (7.8, 5) rad/s.
    assert ev.summary()["peak_dq1"] < 7.8 + 0.05
    assert ev.summary()["peak_dq2"] < 5.0 + 0.1
