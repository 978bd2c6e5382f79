"""Tests of the Gymnasium environments: raw dynamics, API conventions, rendering."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env

import nmpc_gym
from nmpc_gym.envs.pendubot import PendubotEnv
from nmpc_gym.envs.quadrotor import CrazyflieEnv, MikroKopterEnv, helix_reference
from nmpc_gym.models import (
    CrazyflieParams,
    MikroKopterParams,
    Model,
    Pendubot,
    PendubotParams,
    euler_to_quat,
)
from nmpc_gym.models.quadrotor import rotation_matrix_euler, rotation_matrix_quat

gym.register_envs(nmpc_gym)

ENV_IDS = ["nmpc_gym/Pendubot-v0", "nmpc_gym/Crazyflie-v0", "nmpc_gym/MikroKopter-v0"]
QUAD_IDS = ENV_IDS[1:]
NAMES = {
    "nmpc_gym/Pendubot-v0": "PendubotEnv",
    "nmpc_gym/Crazyflie-v0": "CrazyflieEnv",
    "nmpc_gym/MikroKopter-v0": "MikroKopterEnv",
}
BIG_ARENA = ((-1e6, 1e6), (-1e6, 1e6), (-1e6, 1e6))


def _in_bounds_action(env, rng):
    base = env.unwrapped
    return rng.uniform(base.model.u_min, base.model.u_max)


# ----------------------------------------------------------------------------- raw dynamics
@pytest.mark.parametrize(("dt", "substeps"), [(0.002, 1), (0.02, 10)])
def test_pendubot_energy_conserved_through_env(dt, substeps):
    env = gym.make("nmpc_gym/Pendubot-v0", dt=dt, substeps=substeps)
    x0 = np.array([-np.pi + 0.8, 0.5, 1.0, -2.0])
    env.reset(seed=0, options={"state": x0})
    energy = env.unwrapped.model.energy
    E0 = float(energy(x0))
    drift = 0.0
    for _ in range(round(2.0 / dt)):
        env.step(np.zeros(1, dtype=np.float32))
        drift = max(drift, abs(float(energy(env.unwrapped.state)) - E0))
    assert env.unwrapped.time == pytest.approx(2.0)
    assert drift / abs(E0) < 1e-6


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_env_step_equals_model_erk4_map(env_id):
    env = gym.make(env_id)
    base = env.unwrapped
    rng = np.random.default_rng(0)
    env.reset(seed=1)
    F = base.model.discretize(base.dt, base.substeps)
    F_sub = base.model.discretize(base.dt / base.substeps, 1)
    for _ in range(20):
        x = base.state
        u = _in_bounds_action(env, rng)
        _, _, terminated, _, info = env.step(u)
        expected = np.array(F(x, u)).ravel()
        np.testing.assert_array_equal(base.state, expected)  # exactly, not approximately
        np.testing.assert_array_equal(info["state"], expected)
        y = x
        for _ in range(base.substeps):
            y = np.array(F_sub(y, u)).ravel()
        np.testing.assert_array_equal(base.state, y)
        assert not info["action_saturated"]
        if terminated:
            break


@pytest.mark.parametrize("env_id", QUAD_IDS)
def test_quadrotor_hover_holds_still(env_id):
    env = gym.make(env_id, reference=(0.0, 0.0, 1.0))
    base = env.unwrapped
    x_hover, u_hover = base.model.hover((0.0, 0.0, 1.0))
    env.reset(seed=0, options={"state": x_hover})
    n = round(5.0 / base.dt)
    for _ in range(n):
        _, reward, terminated, _, info = env.step(u_hover)
        assert not terminated
    assert base.time == pytest.approx(5.0, abs=base.dt)
    assert np.abs(base.state[0:3] - x_hover[0:3]).max() < 1e-9  # m
    assert np.abs(base.state - x_hover).max() < 1e-9
    assert info["position_error"] < 1e-9
    assert reward == pytest.approx(0.0, abs=1e-8)


def test_quaternion_norm_stays_one_through_env():
    env = gym.make("nmpc_gym/Crazyflie-v0", arena=BIG_ARENA, max_tilt=np.pi)
    base = env.unwrapped
    x, u = base.model.hover((0.0, 0.0, 1.0))
    x[3:7] = euler_to_quat(0.3, -0.2, 1.0)
    x[10:13] = (2.0, -1.0, 3.0)
    env.reset(seed=0, options={"state": x})
    rng = np.random.default_rng(0)
    worst = 0.0
    for _ in range(2000):  # 30 s, tumbling with random small rotor-speed differences
        _, _, terminated, _, _ = env.step(u + rng.uniform(-0.05, 0.05, 4))
        assert not terminated
        worst = max(worst, abs(np.linalg.norm(base.state[3:7]) - 1.0))
    assert worst < 1e-9


# ----------------------------------------------------------------------------- actions
@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize(
    "bad",
    [
        np.zeros(7),
        np.zeros((2, 3)),
        np.nan,
        np.inf,
        -np.inf,
        "abc",
        "0.1",
        None,
        [[0.1], [0.2, 0.3]],
        {"u": 1},
    ],
    ids=["len7", "2x3", "nan", "inf", "-inf", "str", "numeric-str", "None", "ragged", "dict"],
)
def test_bad_actions_raise(env_id, bad):
    env = gym.make(env_id)
    env.reset(seed=0)
    nu = env.unwrapped.model.nu
    if isinstance(bad, float):
        bad = np.full(nu, bad)
    # a wrong type is a TypeError, a wrong value (shape, NaN) a ValueError
    kind = TypeError if bad is None or isinstance(bad, str | dict) else ValueError
    with pytest.raises(kind, match=NAMES[env_id]) as exc:
        env.step(bad)
    assert f"({nu},)" in str(exc.value)
    assert "action" in str(exc.value)
    # the rejected step changed nothing: the env still steps
    x = env.unwrapped.state
    env.step(np.asarray(env.unwrapped.model.u_max * 0.5, dtype=np.float32))
    assert np.all(np.isfinite(env.unwrapped.state)) and env.unwrapped.time > 0
    assert not np.array_equal(env.unwrapped.state, x) or nu == 4


@pytest.mark.parametrize("env_id", QUAD_IDS)
def test_wrong_shape_for_quadrotor_raises(env_id):
    env = gym.make(env_id)
    env.reset(seed=0)
    for bad in (np.zeros(3), np.zeros((2, 2)), 0.5):
        with pytest.raises(ValueError, match=r"expected action of shape \(4,\)"):
            env.step(bad)


def test_accepted_action_forms():
    env = gym.make("nmpc_gym/Pendubot-v0")
    env.reset(seed=0)
    for a in (0.1, [0.1], np.array([[0.1]]), np.float32(0.1), np.array([0.1], dtype=np.float32), 0):
        _, _, _, _, info = env.step(a)
        assert info["applied_action"].shape == (1,)


_TAU32 = float(np.float32(0.1285))


@pytest.mark.parametrize(
    ("env_id", "action", "applied"),
    [
        ("nmpc_gym/Pendubot-v0", [1.0], [0.4]),
        ("nmpc_gym/Pendubot-v0", [-2.0], [-0.4]),
        ("nmpc_gym/Crazyflie-v0", [30.0, -1.0, 10.0, 22.0], [22.0, 0.0, 10.0, 22.0]),
        # float32(0.1285) = 0.12849999964 < 0.1285: the declared space's bound is the saturation
        ("nmpc_gym/MikroKopter-v0", [0.2, -0.2, 0.05, 0.1285], [_TAU32, -_TAU32, 0.05, _TAU32]),
    ],
)
def test_saturation_is_applied_and_reported(env_id, action, applied):
    env = gym.make(env_id)
    base = env.unwrapped
    env.reset(seed=0)
    x = base.state
    _, _, _, _, info = env.step(np.array(action))
    assert info["action_saturated"] is True
    np.testing.assert_array_equal(info["applied_action"], applied)
    F = base.model.discretize(base.dt, base.substeps)
    np.testing.assert_array_equal(base.state, np.array(F(x, applied)).ravel())
    _, _, _, _, info = env.step(np.array(applied) * 0.5 + base.model.u_max * 0.25)
    assert info["action_saturated"] is False


# ----------------------------------------------------------------------------- reset
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_reset_state_option_validated(env_id):
    env = gym.make(env_id)
    base = env.unwrapped
    nx = base.model.nx
    x0 = base.model.hover((0.0, 0.0, 1.5))[0] if nx > 4 else np.array([0.1, -0.2, 0.3, 0.4])
    env.reset(seed=0, options={"state": x0})
    np.testing.assert_array_equal(base.state, x0)
    assert base.time == 0.0
    with pytest.raises(ValueError, match="shape"):
        env.reset(options={"state": np.zeros(nx + 1)})
    bad = x0.copy()
    bad[1] = np.nan
    with pytest.raises(ValueError, match="finite"):
        env.reset(options={"state": bad})
    with pytest.raises(ValueError, match="unknown option"):
        env.reset(options={"sate": x0})
    # `state` is a copy: mutating it does not touch the env.
    s = base.state
    s[:] = 123.0
    assert not np.array_equal(base.state, s)


def test_mikrokopter_reset_rejects_rotor_speeds_unstable_for_erk4():
    env = gym.make("nmpc_gym/MikroKopter-v0", substeps=1)
    x = env.unwrapped.model.hover((0.0, 0.0, 1.0))[0]
    x[12] = 0.9  # kHz: rotor eigenvalue ~ -231 /s, beyond ERK4's limit at 15 ms
    with pytest.raises(ValueError, match="unstable"):
        env.reset(options={"state": x})
    x[12] = 5.0  # outside the model's valid range (1 kHz) whatever the step
    with pytest.raises(ValueError, match=r"Omega1 \[kHz\] = 5 is outside its valid range"):
        env.reset(options={"state": x})


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_seeding_is_reproducible(env_id):
    def rollout(seed):
        env = gym.make(env_id)
        obs, _ = env.reset(seed=seed)
        env.action_space.seed(seed)
        out = [obs]
        for _ in range(10):
            obs, reward, terminated, _, _ = env.step(env.action_space.sample())
            out.append(np.append(obs, reward))
            if terminated:
                break
        return out

    a, b, c = rollout(3), rollout(3), rollout(4)
    assert all(np.array_equal(p, q) for p, q in zip(a, b, strict=True))
    assert not np.array_equal(a[0], c[0])


# ----------------------------------------------------------------------------- API checkers
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_gymnasium_check_env(env_id):
    env = gym.make(env_id).unwrapped
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gym_check_env(env, skip_render_check=True)
    env_r = gym.make(env_id, render_mode="rgb_array").unwrapped
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gym_check_env(env_r, skip_render_check=False)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_sb3_check_env(env_id):
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make(env_id).unwrapped
    with warnings.catch_warnings():
        warnings.simplefilter(
            "ignore"
        )  # e.g. "action space not symmetric": physical units by design
        sb3_check_env(env, warn=True)


@pytest.mark.parametrize("vector_cls", [gym.vector.SyncVectorEnv, gym.vector.AsyncVectorEnv])
def test_vector_envs(vector_cls):
    fns = [(lambda env_id=env_id: gym.make(env_id)) for env_id in ENV_IDS[:1]] * 2
    quad = [(lambda: gym.make("nmpc_gym/Crazyflie-v0"))] * 2
    for env_fns in (fns, quad):
        venv = vector_cls(env_fns)
        try:
            obs, infos = venv.reset(seed=[0, 1])
            assert obs.shape == (2, *venv.single_observation_space.shape)
            assert not np.array_equal(obs[0], obs[1])
            for _ in range(5):
                obs, rewards, _, _, infos = venv.step(venv.action_space.sample())
            assert obs.shape[0] == 2 and rewards.shape == (2,)
            assert "state" in infos
        finally:
            venv.close()


# ----------------------------------------------------------------------------- mismatch / noise
def test_model_plant_mismatch():
    env = gym.make(
        "nmpc_gym/Crazyflie-v0", plant_params=CrazyflieParams(m=0.04), reference=(0, 0, 1)
    )
    base = env.unwrapped
    assert base.model.params.m == 0.033 and base.plant.params.m == 0.04
    x, u = base.model.hover((0.0, 0.0, 1.0))
    env.reset(seed=0, options={"state": x})
    for _ in range(20):
        env.step(u)  # the nominal hover input cannot carry the heavier plant
    assert base.state[2] < 1.0 - 1e-3
    F_plant = base.plant.discretize(base.dt, base.substeps)
    x = base.state
    env.step(u)
    np.testing.assert_array_equal(base.state, np.array(F_plant(x, u)).ravel())


def test_seeded_domain_randomisation():
    def plant_mass(seed):
        env = gym.make("nmpc_gym/Pendubot-v0", randomize={"m2": 0.2, "J1": 0.1})
        env.reset(seed=seed)
        base = env.unwrapped
        assert base.model.params.m2 == PendubotParams().m2  # the nominal model is untouched
        return base.plant.params.m2, base.plant.params.J1

    a, b, c = plant_mass(5), plant_mass(5), plant_mass(6)
    assert a == b
    assert a != c
    assert a[0] != PendubotParams().m2
    with pytest.raises(ValueError, match="unknown"):
        gym.make("nmpc_gym/Pendubot-v0", randomize={"mass": 0.1})
    env = gym.make("nmpc_gym/MikroKopter-v0", randomize={"m": 0.1, "C_T": 0.05})
    env.reset(seed=0)
    assert env.unwrapped.plant.params.m != MikroKopterParams().m
    assert env.unwrapped.plant_params is env.unwrapped.plant.params


@pytest.mark.parametrize(
    ("env_id", "randomize"),
    [
        ("nmpc_gym/Pendubot-v0", {"m1": 0.1, "J2": 0.2, "a2": 0.3}),
        ("nmpc_gym/Crazyflie-v0", {"m": 0.1, "Jzz": 0.1, "omega_max": 0.05}),
        ("nmpc_gym/MikroKopter-v0", {"m": 0.1, "C_D": 0.1, "J_m": 0.1}),
    ],
)
def test_randomised_reset_only_changes_p(env_id, randomize, monkeypatch):
    """A randomised reset builds no Model (and no CasADi function): it writes the plant's
    parameter vector, and the env then steps exactly like a model built from it."""
    env = gym.make(env_id, randomize=randomize)
    base = env.unwrapped
    sim = base._sim
    built = []
    init = Model.__init__

    def counting_init(self, *args, **kwargs):
        built.append(type(self).__name__)
        init(self, *args, **kwargs)

    monkeypatch.setattr(Model, "__init__", counting_init)
    rng = np.random.default_rng(0)
    runs = []
    for seed in range(6):
        env.reset(seed=seed)
        x, us, xs = base.state, [], []
        for _ in range(5):
            us.append(_in_bounds_action(env, rng) if seed % 2 else base.model.equilibrium()[1])
            env.step(us[-1])
            xs.append(base.state)
        runs.append((base.plant_params, base.plant_p, x, us, xs))
    assert built == [] and base._sim is sim
    ps = np.array([r[1] for r in runs])
    names = base.model.param_names
    for j, n in enumerate(names):  # exactly the randomised dynamics parameters change
        assert (len(set(ps[:, j])) > 1) == (n in randomize), n
    monkeypatch.setattr(Model, "__init__", init)
    for params, p, x, us, xs in runs:
        np.testing.assert_array_equal(p, [getattr(params, n) for n in names])
        F = type(base.model)(params).discretize(base.dt, base.substeps)
        for u, x_next in zip(us, xs, strict=True):
            np.testing.assert_array_equal(x_next, np.array(F(x, u)).ravel())
            x = x_next
    # `plant` is built on demand, from the current parameters
    assert base.plant.params is base.plant_params and base.plant is base.plant


def test_plant_friction_absent_from_the_model_is_simulated():
    """Parameters that are 0 are built as 0 (cheaper); a plant where one is not gets it."""
    env = gym.make("nmpc_gym/Pendubot-v0", plant_params={"fc1": 0.01, "b2": 0.001})
    base = env.unwrapped
    assert base.model.params.fc1 == 0 and base.plant_params.fc1 == 0.01
    x = np.array([-np.pi + 0.8, 0.5, 1.0, -2.0])
    env.reset(seed=0, options={"state": x})
    env.step(np.zeros(1, dtype=np.float32))
    F = base.plant.discretize(base.dt, base.substeps)
    np.testing.assert_array_equal(base.state, np.array(F(x, [0.0])).ravel())
    # a parameter set that turns a built-in zero on rebuilds the simulator
    frictionless = gym.make("nmpc_gym/Pendubot-v0").unwrapped
    frictionless.reset(seed=0, options={"state": x})
    frictionless._build_plant(base.plant_params)
    frictionless.step(np.zeros(1, dtype=np.float32))
    np.testing.assert_array_equal(frictionless.state, base.state)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_observation_noise(env_id):
    clean = gym.make(env_id)
    noisy = gym.make(env_id, obs_noise_std=0.01)
    noisy2 = gym.make(env_id, obs_noise_std=0.01)
    o_clean, _ = clean.reset(seed=0)
    o_noisy, _ = noisy.reset(seed=0)
    o_noisy2, _ = noisy2.reset(seed=0)
    u = clean.unwrapped.model.u_max * 0.5
    for _ in range(3):
        o_clean = clean.step(u)[0]
        o_noisy = noisy.step(u)[0]
        o_noisy2 = noisy2.step(u)[0]
    np.testing.assert_array_equal(o_noisy, o_noisy2)  # same seed, same noise
    assert np.abs(o_noisy - o_clean).max() > 1e-4
    if env_id in QUAD_IDS:  # position error [m]: noise of 0.01 m std
        assert 1e-4 < np.abs(o_noisy[0:3] - o_clean[0:3]).max() < 0.1
    np.testing.assert_array_equal(
        clean.unwrapped.state, noisy.unwrapped.state
    )  # raw state noise-free
    with pytest.raises(ValueError):
        gym.make(env_id, obs_noise_std=-1.0)


# ----------------------------------------------------------------------------- quadrotor task
def test_quadrotor_observation_layout_and_reference():
    env = gym.make("nmpc_gym/Crazyflie-v0", reference=(1.0, -1.0, 1.0), init_noise=0.0)
    obs, info = env.reset(seed=0)
    np.testing.assert_allclose(obs[0:3], [-1.0, 1.0, 0.0])
    np.testing.assert_allclose(obs[3:7], [1, 0, 0, 0])
    np.testing.assert_allclose(info["reference"], [1.0, -1.0, 1.0])
    assert info["position_error"] == pytest.approx(np.sqrt(2))
    env = gym.make("nmpc_gym/MikroKopter-v0", reference=(0.0, 0.0, 2.0), init_noise=0.0)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (19,)
    np.testing.assert_allclose(obs[0:3], [0, 0, -1.0])
    np.testing.assert_allclose(obs[3:6], 0.0)
    np.testing.assert_allclose(obs[6:9], 1.0)
    np.testing.assert_allclose(obs[15:19], 0.0, atol=1e-7)  # rotors at hover


def test_time_varying_references():
    ref = helix_reference()
    start = tuple(ref(0.0))  # hover where the helix starts: zero error at reset
    env = gym.make("nmpc_gym/Crazyflie-v0", reference=ref, start=start, init_noise=0.0)
    base = env.unwrapped
    obs, _ = env.reset(seed=0)
    np.testing.assert_allclose(obs[0:3], 0.0, atol=1e-7)
    u = base.model.hover()[1]
    for _ in range(10):
        obs, *_, info = env.step(u)
    np.testing.assert_allclose(info["reference"], ref(10 * base.dt))
    np.testing.assert_allclose(obs[0:3], base.state[0:3] - ref(10 * base.dt), atol=1e-6)
    # Sampled reference with its own time base: linear interpolation, held at the end.
    samples = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 2.0]])
    env = gym.make("nmpc_gym/MikroKopter-v0", reference=samples, reference_dt=0.03, init_noise=0.0)
    env.reset(seed=0)
    _, *_, info = env.step(env.unwrapped.model.hover()[1])
    np.testing.assert_allclose(info["reference"], [0.0, 0.0, 1.5])
    np.testing.assert_allclose(env.unwrapped.reference_at(10.0), [0.0, 0.0, 2.0])
    # Per-episode reference through reset options.
    env.reset(seed=0, options={"reference": (0.5, 0.5, 0.5)})
    np.testing.assert_allclose(env.unwrapped.reference, [0.5, 0.5, 0.5])
    for bad in ((1.0, 2.0), np.zeros((3, 2)), (0.0, np.nan, 1.0), lambda t: (0.0, 1.0)):
        with pytest.raises(ValueError, match="reference"):
            gym.make("nmpc_gym/Crazyflie-v0", reference=bad)


def _run_until_done(env, u, n=2000):
    for _ in range(n):
        _, reward, terminated, _, info = env.step(u)
        if terminated:
            return reward, info
    raise AssertionError("episode did not terminate")


@pytest.mark.parametrize("env_id", QUAD_IDS)
def test_quadrotor_termination(env_id):
    env = gym.make(env_id, crash_penalty=100.0)
    base = env.unwrapped
    # Rotors off: falls to the ground.
    env.reset(seed=0)
    reward, info = _run_until_done(
        env, base.model.u_min if env_id.endswith("Crazyflie-v0") else np.zeros(4)
    )
    assert info["crash"] in ("ground", "rotor-stall")
    assert reward < -100.0
    assert info["state"][2] < 0.0 or info["crash"] == "rotor-stall"
    # Full thrust: leaves the arena through the ceiling.
    env.reset(seed=0, options={"state": base.model.hover((0.0, 0.0, 1.0))[0]})
    _, info = _run_until_done(env, base.model.u_max)
    assert info["crash"] == "arena"
    # Flipped: start upside down.
    x = base.model.hover((0.0, 0.0, 1.5))[0]
    if base.model.nx == 13:
        x[3:7] = euler_to_quat(np.pi - 0.1, 0.0, 0.0)
    else:
        x[3] = np.pi - 0.1
    env.reset(seed=0, options={"state": x})
    _, _, terminated, _, info = env.step(base.model.hover()[1])
    assert terminated and info["crash"] == "flipped"


def test_mikrokopter_rotor_stall_and_speed_limit_report():
    env = gym.make("nmpc_gym/MikroKopter-v0")
    base = env.unwrapped
    env.reset(seed=0)
    _, info = _run_until_done(env, base.model.u_min)
    assert info["crash"] == "rotor-stall"
    assert info["rotor_limit_exceeded"]
    env.reset(seed=0)
    for _ in range(40):  # 0.6 s at full torque: rotors settle above the 0.09 kHz bound
        _, _, terminated, _, info = env.step(base.model.u_max)
        if terminated:
            break
    assert info["rotor_limit_exceeded"]
    assert np.all(info["rotor_speed_violation"] > 0)
    assert np.all(info["state"][12:16] > base.model.params.omega_max)


def test_env_of_a_robot_with_the_older_build():
    """A model whose ``_build(x, u)`` reads ``self.params`` (no parametric form) still runs
    in a ModelEnv: a model and a simulator per parameter set, as before."""

    class Legacy(Pendubot):
        def _build(self, x, u):
            return Pendubot._build(self, x, u, self.params)

    env = PendubotEnv(randomize={"m2": 0.2})
    legacy = Legacy()
    env.model = legacy  # swap the model in and rebuild the plant from its parameters
    env._sim = None
    env._build_plant(legacy.params)
    for seed in range(3):
        x = env.reset(seed=seed)[1]["state"]
        assert env.plant.params is env.plant_params and env.plant_p.size == 0
        env.step(np.array([0.1]))
        F = Pendubot(env.plant_params).discretize(env.dt, env.substeps)
        np.testing.assert_array_equal(env.state, np.array(F(x, [0.1])).ravel())


@pytest.mark.parametrize("env_id", QUAD_IDS)
def test_quadrotor_attitude_comes_from_the_model(env_id):
    """``env.body_to_inertial`` and the flip test use the model's own rotation (its CasADi
    matrices ``rotation_matrix_*``), the tilt computed in the step's CasADi call."""
    env = gym.make(env_id, arena=BIG_ARENA, max_tilt=np.pi)
    base = env.unwrapped
    model = base.model
    rng = np.random.default_rng(4)
    for _ in range(20):
        x = base.state
        if model.nx == 13:
            x[3:7] = euler_to_quat(*rng.uniform(-1.2, 1.2, 3))
            R = np.array(rotation_matrix_quat(x[3:7])).T
        else:
            x[3:6] = rng.uniform(-1.2, 1.2, 3)
            R = np.array(rotation_matrix_euler(x[3:6]))
        env.reset(options={"state": x})
        np.testing.assert_allclose(base.body_to_inertial(), R, rtol=0, atol=1e-15)
        np.testing.assert_allclose(base.body_to_inertial(x), R, rtol=0, atol=1e-15)
        env.step(_in_bounds_action(env, rng))
        assert base._up_z_next.item() == model.up_z_numpy(base.state)
        assert base._up_z_next.item() == pytest.approx(base.body_to_inertial()[2, 2], abs=1e-15)


def test_quadrotor_flips_at_the_tilt_threshold():
    for env_id, tilt in (("nmpc_gym/Crazyflie-v0", 0.6), ("nmpc_gym/MikroKopter-v0", 0.6)):
        env = gym.make(env_id, arena=BIG_ARENA, max_tilt=tilt)
        base = env.unwrapped
        for roll, crash in ((tilt - 0.01, ""), (tilt + 0.01, "flipped")):
            x, u = base.model.hover((0.0, 0.0, 1.0))
            if base.model.nx == 13:
                x[3:7] = euler_to_quat(roll, 0.0, 0.0)
            else:
                x[3] = roll
            env.reset(options={"state": x})
            assert base._crash == crash
            *_, terminated, _, info = env.step(u)
            assert info["crash"] == crash and terminated == bool(crash)


def test_unstable_substep_rejected():
    with pytest.raises(ValueError, match="unstable"):
        MikroKopterEnv(dt=0.2, substeps=1)
    MikroKopterEnv(dt=0.2, substeps=4)  # 50 ms < 97 ms: fine
    with pytest.raises(ValueError, match="unstable"):
        CrazyflieEnv(params=CrazyflieParams(quat_gain=1000.0))
    with pytest.raises(ValueError, match="substeps"):
        CrazyflieEnv(substeps=0)


def test_pendubot_info_reports_velocity_limits():
    env = gym.make("nmpc_gym/Pendubot-v0")
    _, info = env.reset(seed=0, options={"state": [0.0, 0.0, 9.0, 0.0]})
    assert info["velocity_limit_exceeded"]
    np.testing.assert_allclose(info["velocity_violation"], [1.2, 0.0])
    np.testing.assert_allclose(info["dq_max"], [7.8, 5.0])
    _, info = env.reset(seed=0, options={"state": [0.0, 0.0, 0.0, 0.0]})
    assert not info["velocity_limit_exceeded"] and info["upright"]


def test_pendubot_reward_is_tip_height_minus_penalties():
    env = gym.make("nmpc_gym/Pendubot-v0", velocity_penalty=0.0, torque_penalty=0.0)
    env.reset(seed=0, options={"state": [0.0, 0.0, 0.0, 0.0]})
    assert env.step([0.0])[1] == pytest.approx(2.0)
    env.reset(seed=0, options={"state": [-np.pi, 0.0, 0.0, 0.0]})
    assert env.step([0.0])[1] == pytest.approx(-2.0)


# ----------------------------------------------------------------------------- rendering
@pytest.mark.parametrize(
    ("env_id", "shape"),
    [
        ("nmpc_gym/Pendubot-v0", (500, 500, 3)),
        ("nmpc_gym/Crazyflie-v0", (400, 800, 3)),
        ("nmpc_gym/MikroKopter-v0", (400, 800, 3)),
    ],
)
def test_render_rgb_array(env_id, shape):
    env = gym.make(env_id, render_mode="rgb_array")
    env.reset(seed=0)
    frame0 = env.render()
    u = env.unwrapped.model.u_max * (0.9 if env_id.endswith("Pendubot-v0") else 0.72)
    for _ in range(10):
        env.step(u)
    frame = env.render()
    assert isinstance(frame, np.ndarray) and frame.dtype == np.uint8 and frame.shape == shape
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 4  # something is drawn
    assert not np.array_equal(frame0, frame)  # and it moves
    env.close()


def test_render_without_mode_warns_and_returns_none():
    env = PendubotEnv()
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_render_human_headless(env_id, monkeypatch):
    pytest.importorskip("pygame")
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    env = gym.make(env_id, render_mode="human")
    env.unwrapped.metadata["render_fps"] = 1000  # do not sleep in tests
    env.reset(seed=0)
    env.step(env.unwrapped.model.u_max * 0.5)
    assert env.render() is None
    env.close()


# ----------------------------------------------------------------------------- reliability
# (issue 14; the properties over arbitrary inputs are in tests/test_properties.py)
def _snapshot(env):
    base = env.unwrapped
    ref = base.reference if hasattr(base, "reference") else None
    return base.state, base.time, ref, base.plant_p


@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize(
    "options",
    [
        "state",
        {"bogus": 1},
        {"state": [0.0, 1.0]},
        {"state": "abc"},
        {"reference": (0, 0)},
        {"reference": (np.nan, 0, 1)},
        {"reference": lambda t: (0.0, 0.0)},
    ],
    ids=["str", "unknown", "short-state", "str-state", "short-ref", "nan-ref", "bad-callable"],
)
def test_a_rejected_reset_changes_nothing(env_id, options):
    env = gym.make(env_id, randomize={"g": 0.1})
    env.reset(seed=3)
    env.step(env.action_space.sample() * 0 + np.asarray(env.unwrapped.model.u_max * 0.5, "f4"))
    before = _snapshot(env)
    with pytest.raises((ValueError, TypeError)) as exc:
        env.reset(seed=5, options=options)
    assert "reset" in str(exc.value) or "state" in str(exc.value) or "reference" in str(exc.value)
    for a, b in zip(_snapshot(env), before, strict=True):
        np.testing.assert_array_equal(a, b)
    obs, _ = env.reset(seed=1)  # and it is still usable
    assert np.all(np.isfinite(obs))


@pytest.mark.parametrize(
    ("kwargs", "kind", "match"),
    [
        ({"dt": "0.02"}, TypeError, "dt must be a real number"),
        ({"dt": np.inf}, ValueError, r"dt must be a finite number in \[1e-06, 10\]"),
        ({"substeps": np.inf}, ValueError, r"substeps must be an integer in \[1, 1000\]"),
        ({"substeps": 10**5}, ValueError, "substeps"),
        ({"init_noise": 1e300}, ValueError, "init_noise"),
        ({"dq_max": (np.nan, 5.0)}, ValueError, "dq_max must be finite"),
        ({"dq_max": "7.8"}, TypeError, "dq_max"),
        ({"u_max": []}, TypeError, "u_max"),
        ({"obs_noise_std": [0.1, 0.1, 0.1]}, ValueError, r"obs_noise_std must have shape \(4,\)"),
        ({"randomize": "m1"}, TypeError, "randomize must be a mapping"),
        ({"randomize": {"dq_max": 0.1}}, ValueError, "only scalar numeric"),
        ({"plant_params": "m"}, TypeError, "params"),
        ({"velocity_penalty": 1e300}, ValueError, "velocity_penalty"),
    ],
)
def test_bad_pendubot_arguments_raise_the_right_error(kwargs, kind, match):
    with pytest.raises(kind, match=match):
        gym.make("nmpc_gym/Pendubot-v0", **kwargs)


def test_plant_params_as_a_mapping_and_render_mode_type():
    env = gym.make("nmpc_gym/Crazyflie-v0", plant_params={})  # was AttributeError
    assert env.unwrapped.plant_params == env.unwrapped.model.params
    env = gym.make("nmpc_gym/Crazyflie-v0", plant_params={"m": 0.04})
    assert env.unwrapped.plant_params.m == 0.04
    with pytest.raises(TypeError, match="render_mode"):
        CrazyflieEnv(render_mode=1)  # (gym.make itself calls render_mode.endswith first)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_reset_state_outside_the_valid_range_is_rejected(env_id):
    env = gym.make(env_id)
    m = env.unwrapped.model
    _, hi = m.state_range
    x = m.equilibrium()[0].copy()
    i = int(np.argmax(np.isfinite(hi) & (hi < 1e6)))  # a velocity-like component
    x[i] = hi[i] * 1.01
    with pytest.raises(ValueError, match=r"outside its valid range"):
        env.reset(options={"state": x})
    x[i] = 1e300
    with pytest.raises(ValueError, match=m.state_names[i].split()[0]):
        env.reset(options={"state": x})


def test_a_diverging_integration_terminates_with_the_last_valid_state():
    # a single 20 ms ERK4 step at 150 rad/s is unstable: the state runs away within steps
    env = gym.make("nmpc_gym/Pendubot-v0", dt=0.02, substeps=1)
    env.reset(seed=0, options={"state": [-np.pi, 0.0, 150.0, -150.0]})
    m = env.unwrapped.model
    with pytest.warns(UserWarning, match="the episode is terminated"):
        for _ in range(200):
            x_prev = env.unwrapped.state
            obs, r, term, _, info = env.step(np.zeros(1, dtype=np.float32))
            assert np.all(np.isfinite(obs)) and np.isfinite(r)
            if term:
                break
    assert term
    assert info["nonfinite_state"] or info["state_out_of_range"]
    np.testing.assert_array_equal(info["state"], x_prev)  # the last valid state is kept
    assert m.in_state_range(env.unwrapped.state)


def test_quadrotor_nonfinite_step_is_a_crash_with_the_last_valid_state():
    env = gym.make("nmpc_gym/Crazyflie-v0", arena=BIG_ARENA, max_tilt=np.pi)
    base = env.unwrapped
    x = base.model.hover((0.0, 0.0, 1.0))[0]
    x[10:13] = (480.0, -480.0, 480.0)  # inside the range, leaves it within a step or two
    env.reset(seed=0, options={"state": x})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for _ in range(50):
            obs, r, term, _, info = env.step(np.full(4, 22.0, dtype=np.float32))
            assert np.all(np.isfinite(obs)) and np.isfinite(r)
            if term:
                break
    assert term
    if info["nonfinite_state"] or info["state_out_of_range"]:
        assert info["crash"] in ("non-finite", "out-of-range")
    assert base.model.in_state_range(base.state)


@pytest.mark.parametrize("env_id", QUAD_IDS)
def test_a_callable_reference_is_checked_at_every_evaluation(env_id):
    env = gym.make(env_id)
    base = env.unwrapped
    u = base.model.hover()[1]
    env.reset(
        seed=0, options={"reference": lambda t: (0.0, 0.0, 1.0) if t < 0.02 else (np.nan, 0, 1)}
    )
    env.step(u)  # t = 0.015: fine
    before = _snapshot(env)
    with pytest.raises(ValueError, match=r"reference\(0.03\) must be finite"):
        env.step(u)
    for a, b in zip(_snapshot(env), before, strict=True):  # the rejected step changed nothing
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="reference"):
        env.reset(options={"reference": (1e300, 0.0, 1.0)})  # was reward -inf
    obs, _ = env.reset(seed=1)
    assert np.all(np.isfinite(obs))


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_applied_action_is_exactly_inside_the_float32_space(env_id):
    env = gym.make(env_id)
    env.reset(seed=0)
    sp, m = env.action_space, env.unwrapped.model
    for a in (m.u_max * 2, m.u_min * 2 - 1, sp.high.astype(np.float64), m.u_max, m.u_min):
        info = env.step(np.asarray(a, dtype=np.float64))[4]
        ap = info["applied_action"]
        assert np.all(ap <= sp.high.astype(np.float64)) and np.all(ap >= sp.low.astype(np.float64))
        assert np.all(ap <= m.u_max) and np.all(ap >= m.u_min)
        assert sp.contains(ap.astype(np.float32))
