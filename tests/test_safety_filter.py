"""NMPCSafetyFilter: constraint enforcement over any policy (thesis ch. 4)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import nmpc_gym  # noqa: F401  (registers the envs)
from nmpc_gym.models import Pendubot
from nmpc_gym.wrappers import NMPCSafetyFilter

DQ_MAX = np.array(Pendubot().params.dq_max)
U_MAX = Pendubot().params.u_max
# The "long horizon" configuration: 10 intervals of 10 ms, a stiff L2 slack penalty, the
# proposal held over the horizon as the reference (with a 0.1 s look-ahead the filter
# needs that much foresight; the default action filter looks 0.6 s ahead).
LONG = {
    "N": 10, "dt": 0.01, "slack": "l2", "rho": 1e4, "warm_start": "shift",
    "proposal_reference": "held",
}  # fmt: skip


def make(**kw) -> NMPCSafetyFilter:
    env = gym.make("nmpc_gym/Pendubot-v0", dt=0.002, substeps=1)
    kw.setdefault("codegen", False)
    return NMPCSafetyFilter(env, **kw)


def bang_bang(k: int) -> list[float]:
    """A deliberately violent policy: full torque, switching every 0.3 s."""
    return [0.4 if (k // 150) % 2 == 0 else -0.4]


def test_violent_policy_is_kept_inside_the_velocity_bounds():
    # Unfiltered, the bang-bang policy breaks the dq2 bound by far.
    raw = gym.make("nmpc_gym/Pendubot-v0", dt=0.002, substeps=1)
    raw.reset(seed=0)
    peak_raw = np.zeros(2)
    for k in range(1000):
        _, _, _, _, info = raw.step(bang_bang(k))
        peak_raw = np.maximum(peak_raw, np.abs(info["state"][2:]))
    assert peak_raw[1] > DQ_MAX[1] + 1.0

    f = make(**LONG)
    f.reset(seed=0)
    peak = np.zeros(2)
    reported = 0.0
    for k in range(1000):
        _, _, _, _, info = f.step(bang_bang(k))
        sf = info["safety_filter"]
        assert not info["action_saturated"]  # the filter's input needed no actuator clipping
        assert abs(info["applied_action"][0]) <= U_MAX
        assert not sf["fallback"]
        reported = max(reported, sf["max_slack"])
        peak = np.maximum(peak, np.abs(info["state"][2:]))
    excess = np.maximum(peak - DQ_MAX, 0.0)
    # Inside the bounds within the soft tolerance the filter reports (+ model-plant
    # discretisation: the plant integrates at 2 ms, the NMPC at 10 ms).
    assert np.all(excess <= reported + 0.05), (peak, reported)
    assert np.all(excess <= 0.1), peak


def test_benign_policy_passes_unchanged():
    """A proposal whose held rollout respects the limits over the whole look-ahead (here
    0.6 s) passes exactly: the filter starts the RTI at that feasible rollout."""
    f = make()
    f.reset(seed=1)
    for k in range(300):
        a = [0.03 * np.sin(2 * np.pi * k * 0.002)]
        _, _, _, _, info = f.step(a)
        sf = info["safety_filter"]
        assert sf["qp_status"] == "success"
        np.testing.assert_allclose(info["applied_action"], a, atol=1e-9)
        assert sf["max_slack"] < 1e-8 and not sf["modified"]


def test_a_proposal_that_would_break_a_limit_later_is_changed_now():
    """0.05 N m held over the look-ahead would take dq2 past its limit: the action filter
    (0.6 s look-ahead) already trims the input, by a little, long before the limit is
    reached."""
    f = make()
    f.reset(seed=1)
    changed = []
    for k in range(300):
        _, _, _, _, info = f.step([0.05 * np.sin(2 * np.pi * k * 0.002)])
        changed.append(info["safety_filter"]["modified"])
        assert abs(info["state"][3]) <= DQ_MAX[1]
    assert any(changed)


def test_hold_reference_equals_manual_rollout():
    f = make()
    f.reset(seed=2)
    x0 = f.unwrapped.state
    f.step([0.3])
    x = x0
    X, U = f.core.reference
    np.testing.assert_allclose(U, 0.3, atol=0)
    for k in range(f.ocp.N + 1):
        np.testing.assert_allclose(X[k], x, atol=1e-12)
        if k < f.ocp.N:  # the action filter's grid is non-uniform
            x = np.array(f.model.discretize(float(f.ocp.dt[k]), f.ocp.steps)(x, 0.3)).ravel()


class LinearStatePolicy:
    """A state-feedback reference policy (the filter's ``act_state`` protocol)."""

    def __init__(self) -> None:
        self.K = np.array([[0.2, -0.1, 0.05, 0.01]])

    def act_state(self, x):
        return np.clip(-self.K @ np.asarray(x), -0.4, 0.4)


def test_policy_reference_equals_manual_rollout():
    pol = LinearStatePolicy()
    f = make(policy=pol, N=8, dt=0.004)
    f.reset(seed=3)
    x0 = f.unwrapped.state
    f.step()
    assert f.ocp.steps == 2  # dt = 4 ms keeps the env's 2 ms integration step
    F = f.model.discretize(0.004, 2)
    X, U = f.core.reference
    x = x0
    for k in range(8):
        u = pol.act_state(x)
        np.testing.assert_allclose(X[k], x, atol=1e-12)
        np.testing.assert_allclose(U[k], u, atol=1e-12)
        x = np.array(F(x, u)).ravel()
    np.testing.assert_allclose(X[8], x, atol=1e-12)


def test_observation_policy_callable_is_adapted():
    # A plain callable obs -> action (like an SB3 predict) works as reference policy.
    f = make(policy=lambda obs: np.array([0.1 * obs[4] + 0.2 * obs[1]]))
    obs, _ = f.reset(seed=4)
    obs, _, _, _, info = f.step(None)
    assert obs.shape == (6,)
    assert info["safety_filter"]["qp_status"] == "success"
    # the rollout observes each predicted state through the env's own observation map
    X, U = f.core.reference
    obs_map = f.unwrapped.observation_map
    for k in range(f.ocp.N):
        o = obs_map(X[k], dtype=np.float64)
        np.testing.assert_allclose(U[k], [0.1 * o[4] + 0.2 * o[1]], atol=1e-6)
    assert np.ptp(U) > 0  # a state-dependent reference, not a held constant


def test_qp_failure_falls_back_inside_the_bounds():
    f = make(qp_solver="osqp_sparse", qp_options={"max_iter": 1, "polishing": False})
    f.reset(seed=5)
    seen = False
    for k in range(20):
        _, _, _, _, info = f.step(bang_bang(k))
        sf = info["safety_filter"]
        assert np.all(np.isfinite(info["applied_action"]))
        assert not info["action_saturated"]
        seen |= sf["fallback"]
        if sf["fallback"]:
            assert sf["qp_status"] != "success"
    assert seen


def test_applied_action_always_within_hard_bounds():
    raw = gym.make("nmpc_gym/Pendubot-v0", dt=0.002, substeps=1)
    raw.reset(seed=6)
    _, _, _, _, info = raw.step([5.0])
    assert info["action_saturated"]  # without the filter the actuator clips
    f = make()
    f.reset(seed=6)
    _, _, _, _, info = f.step([5.0])
    assert info["safety_filter"]["modified"]
    assert not info["action_saturated"]  # with it, the plant gets an admissible input
    assert abs(info["applied_action"][0]) <= U_MAX


@pytest.mark.parametrize(
    "bad", [[np.nan], [np.inf], [0.1, 0.2], "torque", np.zeros((2, 2))], ids=str
)
def test_bad_actions_raise(bad):
    f = make()
    f.reset(seed=0)
    x = f.unwrapped.state
    with pytest.raises((ValueError, TypeError), match="proposal"):
        f.step(bad)
    np.testing.assert_array_equal(f.unwrapped.state, x)  # rejected before anything moved
    f.step([0.0])  # and the filter is still usable


def test_none_action_without_policy_raises():
    f = make()
    f.reset(seed=0)
    with pytest.raises(ValueError, match="no reference policy"):
        f.step(None)


def test_rejects_envs_without_a_model():
    with pytest.raises(TypeError, match="model"):
        NMPCSafetyFilter(gym.make("Pendulum-v1"))


def test_rejects_unknown_options():
    env = gym.make("nmpc_gym/Pendubot-v0", dt=0.002, substeps=1)
    with pytest.raises(ValueError, match="warm_start"):
        NMPCSafetyFilter(env, warm_start="magic", codegen=False)
    with pytest.raises(ValueError, match="slack"):
        NMPCSafetyFilter(env, slack="l3", codegen=False)


def test_reset_reinitialises_and_is_reproducible():
    def run():
        f = make(**LONG)
        out = []
        for _ep in range(2):
            f.reset(seed=7)
            assert f.last_result is None
            for k in range(50):
                _, _, _, _, info = f.step(bang_bang(k + 140))
                out.append(info["safety_filter"]["applied"][0])
        return np.array(out)

    a, b = run(), run()
    np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(a[:50], a[50:], atol=1e-12)  # reset restores the warm start


def test_gymnasium_vector_env():
    envs = gym.vector.SyncVectorEnv([lambda: make() for _ in range(2)])
    obs, _ = envs.reset(seed=0)
    obs, rew, _term, _trunc, _info = envs.step(np.array([[0.1], [-0.1]]))
    assert obs.shape == (2, 6)
    assert np.all(np.isfinite(rew))
    envs.close()


def test_sb3_trains_through_the_filter():
    from stable_baselines3 import DDPG
    from stable_baselines3.common.vec_env import DummyVecEnv

    def factory():
        return gym.wrappers.RescaleAction(make(), -1.0, 1.0)

    import torch

    venv = DummyVecEnv([factory])
    model = DDPG("MlpPolicy", venv, buffer_size=250, learning_starts=50, seed=0,
                 policy_kwargs={"net_arch": [16, 16]}, verbose=0)  # fmt: skip
    before = [p.detach().clone() for p in model.actor.parameters()]
    model.learn(total_timesteps=200)
    # the agent was trained on transitions that went through the filter
    assert model.num_timesteps == 200
    after = list(model.actor.parameters())
    assert any(not torch.equal(a, b) for a, b in zip(before, after, strict=True))
    rewards = model.replay_buffer.rewards[: model.replay_buffer.pos]
    assert rewards.size == 200 and np.all(np.isfinite(rewards))
    filt = venv.envs[0].env
    assert isinstance(filt, NMPCSafetyFilter) and filt.last_result is not None
    venv.close()


def test_compiled_and_vm_filters_agree():
    a = make(codegen=True)
    b = make(codegen=False)
    a.reset(seed=8)
    b.reset(seed=8)
    for k in range(30):
        _, _, _, _, ia = a.step(bang_bang(k))
        _, _, _, _, ib = b.step(bang_bang(k))
        np.testing.assert_allclose(
            ia["safety_filter"]["applied"], ib["safety_filter"]["applied"], atol=1e-9
        )


def _filtered_env():
    return make()


def test_gymnasium_async_vector_env():
    envs = gym.vector.AsyncVectorEnv([_filtered_env, _filtered_env])
    obs, _ = envs.reset(seed=0)
    obs, rew, _, _, _ = envs.step(np.array([[1.0], [-1.0]]))  # beyond the actuator
    assert obs.shape == (2, 6)
    assert np.all(np.isfinite(rew))
    envs.close()


def test_close_releases_the_solver():
    f = make()
    f.reset(seed=0)
    f.step([0.0])
    f.close()
    assert f.solver is None


@pytest.mark.parametrize(
    ("env_id", "proposal"),
    [
        ("nmpc_gym/Crazyflie-v0", [30.0, 30.0, 10.0, 10.0]),  # krpm, beyond 22
        ("nmpc_gym/MikroKopter-v0", [0.2, 0.0756, 0.0756, 0.0756]),  # N m, beyond 0.1285
    ],
)
def test_quadrotor_filters_respect_the_input_bounds(env_id, proposal):
    f = NMPCSafetyFilter(gym.make(env_id), codegen=False)
    f.reset(seed=0)
    lo, hi = f.model.u_min, f.model.u_max
    for _ in range(10):
        _, _, terminated, _, info = f.step(proposal)
        sf = info["safety_filter"]
        assert sf["qp_status"] == "success"
        assert not info["action_saturated"]
        u = info["applied_action"]
        assert np.all(u >= lo) and np.all(u <= hi)
        assert sf["modified"]
        if terminated:  # only input bounds are enforced: a full-thrust roll may still crash
            break


def test_hover_proposal_passes_unchanged_on_the_crazyflie():
    f = NMPCSafetyFilter(gym.make("nmpc_gym/Crazyflie-v0"), codegen=False)
    f.reset(seed=0)
    u_hover = f.model.hover()[1]
    _, _, _, _, info = f.step(u_hover)
    np.testing.assert_allclose(info["safety_filter"]["applied"], u_hover, atol=1e-6)


def test_non_finite_state_estimate_falls_back():
    calls = {"n": 0}

    def estimator(env):
        calls["n"] += 1
        x = env.unwrapped.state
        return x * np.nan if calls["n"] == 3 else x

    f = make(state_fn=estimator)
    f.reset(seed=0)
    for k in range(5):
        _, _, _, _, info = f.step([0.1])
        sf = info["safety_filter"]
        if k == 2:
            assert sf["fallback"] and sf["qp_status"] == "nan_input"
        else:
            assert sf["qp_status"] == "success"
        assert np.all(np.isfinite(info["applied_action"])) and not info["action_saturated"]


class DivergingPolicy:
    """A reference policy whose rollout blows up to inf/NaN."""

    def act_state(self, x):
        return np.array([np.inf])


def test_diverging_reference_is_repaired_not_fatal():
    f = make(policy=DivergingPolicy())
    f.reset(seed=0)
    _, _, _, _, info = f.step()
    sf = info["safety_filter"]
    assert sf["reference_repaired"]
    assert np.all(np.isfinite(info["applied_action"])) and not info["action_saturated"]


# ---------------------------------------------------------------- the env's own limits
RETARGETED = {"u_max": 0.3, "dq_max": (6.0, 4.0), "dt": 0.002, "substeps": 1,
              "params": {"m1": 0.25, "l1": 0.16, "J2": 2.4e-4}}  # fmt: skip


def test_filter_enforces_exactly_the_envs_limits():
    """A retargeted Pendubot (other masses, a weaker motor, other velocity limits) gets its
    own limits enforced, not the thesis robot's (issue 8: before, the OCP had 0.4 / (7.8, 5))."""
    env = gym.make("nmpc_gym/Pendubot-v0", **RETARGETED)
    f = NMPCSafetyFilter(env, codegen=False, N=10, dt=0.01, rho=1e4, warm_start="shift")
    model = env.unwrapped.model
    assert f.model.params == model.params and f.model.params.m1 == 0.25
    np.testing.assert_array_equal(f.ocp.ubu, [0.3])
    np.testing.assert_array_equal(f.ocp.lbu, [-0.3])
    np.testing.assert_array_equal(f.ocp.ubx, [6.0, 4.0])
    np.testing.assert_array_equal(f.ocp.lbx, [-6.0, -4.0])
    f.reset(seed=0)
    peak = np.zeros(2)
    for k in range(1500):
        _, _, _, _, info = f.step([1.0 if (k // 150) % 2 == 0 else -1.0])  # beyond 0.3
        assert not info["action_saturated"]  # the filter, not the actuator, bounded it
        assert abs(info["applied_action"][0]) <= 0.3
        peak = np.maximum(peak, np.abs(info["state"][2:]))
    assert np.all(peak - np.array([6.0, 4.0]) <= 0.1), peak
    # the same proposals without the filter break the 4 rad/s limit
    raw = gym.make("nmpc_gym/Pendubot-v0", **RETARGETED)
    raw.reset(seed=0)
    peak_raw = np.zeros(2)
    for k in range(1500):
        _, _, _, _, info = raw.step([1.0 if (k // 150) % 2 == 0 else -1.0])
        peak_raw = np.maximum(peak_raw, np.abs(info["state"][2:]))
    assert peak_raw[1] > 4.0 + 1.0, peak_raw


@pytest.mark.parametrize(("dt", "substeps"), [(0.02, 10), (0.002, 1), (0.01, 5)])
def test_default_shooting_interval_is_the_envs_period(dt, substeps):
    env = gym.make("nmpc_gym/Pendubot-v0", dt=dt, substeps=substeps)
    # reference-policy mode (thesis ch. 4): one shooting interval per env period
    f = NMPCSafetyFilter(env, policy=LinearStatePolicy(), codegen=False)
    np.testing.assert_allclose(f.ocp.dt, dt)
    assert f.ocp.steps == substeps and f.ocp.N == 10 and f.warm_start == "reference"
    # action filter: a first interval of one period (a node on the next sample), then
    # the smallest multiple of the period >= 10 ms, one ERK4 step each (a uniform grid
    # of the period itself keeps the plant's own step)
    a = NMPCSafetyFilter(env, codegen=False)
    k = max(1, round(0.01 / dt))
    np.testing.assert_allclose(a.ocp.dt[0], dt)
    np.testing.assert_allclose(a.ocp.dt[1:], k * dt)
    assert a.ocp.steps == (1 if k > 1 else substeps) and a.warm_start == "auto"
    assert a.core.proposal_reference == "first" and f.core.proposal_reference == "held"
    # the OCP's ERK4 map is the env's step map
    x = env.unwrapped.model.down_down + 0.1
    env.reset(options={"state": x})
    _, _, _, _, info = env.step([0.2])
    F = f.ocp.discrete_dynamics()
    x_next = np.array(F(x, 0.2, np.zeros(F.size1_in(2)), dt)).ravel()
    np.testing.assert_allclose(x_next, info["state"], atol=1e-12)


def test_core_runs_outside_gymnasium_and_matches_the_wrapper():
    from nmpc_gym.safety import SafetyFilter, filter_ocp

    env = gym.make("nmpc_gym/Pendubot-v0", **RETARGETED)
    wrapped = NMPCSafetyFilter(env, codegen=False)
    wrapped.reset(seed=3)
    x = wrapped.unwrapped.state
    model = env.unwrapped.model
    from nmpc_gym.presets import preset_for

    settings = preset_for(model).filter_settings("action", 0.002)  # the wrapper's defaults
    warm = settings.pop("warm_start")
    reference = settings.pop("proposal_reference")
    ocp = filter_ocp(model, 0.002, dt=settings.pop("dt"), **settings)
    np.testing.assert_array_equal(ocp.ubx, wrapped.ocp.ubx)
    assert ocp.steps == wrapped.ocp.steps and np.array_equal(ocp.dt, wrapped.ocp.dt)
    core = SafetyFilter(
        model, ocp, period=0.002, warm_start=warm, codegen=False, proposal_reference=reference
    )
    sim = model.simulator(0.002)
    for k in range(100):
        a = [0.5 * np.sin(0.05 * k)]
        u, report = core(x, a)
        x = np.array(sim(x, u)[0]).ravel()
        _, _, _, _, info = wrapped.step(a)
        np.testing.assert_array_equal(u, info["applied_action"])
        np.testing.assert_allclose(x, info["state"], atol=1e-13)
        assert report["qp_status"] == "success" and abs(u[0]) <= 0.3


def test_robot_without_preset_gets_its_own_limits_from_the_generic_preset():
    from dataclasses import dataclass

    import casadi as ca

    from nmpc_gym.models import Model, StateLimits
    from nmpc_gym.presets import Preset, preset_for
    from nmpc_gym.safety import SafetyFilter, filter_ocp

    @dataclass(frozen=True)
    class P:
        u_max: float = 2.0
        v_max: float = 1.0

    class DoubleIntegrator(Model):
        name, nx, nu = "double_integrator", 2, 1
        state_names, input_names, params_cls = ("p", "v"), ("a",), P

        def _build(self, x, u):
            return ca.vertcat(x[1], u[0])

        u_min = property(lambda self: np.array([-self.params.u_max]))
        u_max = property(lambda self: np.array([self.params.u_max]))
        state_limits = property(
            lambda self: StateLimits((1,), (-self.params.v_max,), (self.params.v_max,))
        )

        def equilibrium(self):
            return np.zeros(2), np.zeros(1)

    m = DoubleIntegrator(v_max=0.5)
    assert type(preset_for(m)) is Preset
    ocp = filter_ocp(m, 0.05)
    np.testing.assert_array_equal(ocp.ubx, [0.5])
    np.testing.assert_array_equal(ocp.ubu, [2.0])
    f = SafetyFilter(m, ocp, codegen=False)
    x, sim = np.zeros(2), m.simulator(0.05)
    vmax = 0.0
    for _ in range(100):
        u, _ = f(x, [2.0])  # full acceleration forever
        x = np.array(sim(x, u)[0]).ravel()
        vmax = max(vmax, abs(x[1]))
    assert vmax <= 0.5 + 0.02, vmax


def test_wrapper_is_recorded_in_the_spec():
    f = make(N=8)
    names = [w.name for w in f.spec.additional_wrappers]
    assert names[-1] == "NMPCSafetyFilter"
    assert f.spec.additional_wrappers[-1].kwargs["N"] == 8


def test_registered_filtered_ids_use_the_presets_settings():
    from nmpc_gym.presets.pendubot import FILTERED, FILTERED_SHORT

    for env_id, settings in (("nmpc_gym/PendubotFiltered-v0", FILTERED),
                             ("nmpc_gym/PendubotFilteredShort-v0", FILTERED_SHORT)):  # fmt: skip
        env = gym.make(env_id, filter_kwargs={"codegen": False}, u_max=0.3)
        f = env.get_wrapper_attr("core")
        assert f.ocp.N == settings["N"] and f.ocp.steps == settings["steps"]
        np.testing.assert_allclose(f.ocp.dt, env.unwrapped.dt)
        np.testing.assert_array_equal(f.ocp.ubu, [0.3])  # env kwargs reach the limits
        assert f.warm_start == "shift"
    with pytest.raises(ValueError, match="unknown preset"):
        gym.make("nmpc_gym/PendubotFiltered-v0", preset="nope")


def test_proposal_amplitude_beyond_the_actuator_changes_nothing():
    """The proposal enters the OCP saturated, as the actuator would apply it: a 1e3 N m
    proposal is filtered exactly like a u_max one (before, its unsaturated input reference
    outweighed the slack penalty and the velocity limits gave way by 20-56 rad/s)."""

    def run(amplitude):
        f = make()
        f.reset(seed=11)
        out = []
        for k in range(400):
            _, _, _, _, info = f.step([amplitude if (k // 25) % 2 == 0 else -amplitude])
            out.append(info["applied_action"][0])
            assert info["safety_filter"]["proposed"][0] == pytest.approx(
                amplitude if (k // 25) % 2 == 0 else -amplitude
            )
        return np.array(out)

    np.testing.assert_array_equal(run(1e3), run(U_MAX))


def test_stage_parameters_move_a_soft_constraint_every_step():
    """A Pendubot whose shoulder speed must stay below a bound that changes every step
    (a stage parameter of the OCP, the mechanism obstacle positions use)."""
    env = gym.make("nmpc_gym/Pendubot-v0", dt=0.002, substeps=1)
    lim = {"n_p": 1, "con_h_expr": lambda x, u, p: x[2] - p[0], "lh": [-1e3], "uh": [0.0],
           "idxsh": [0], "Zl": [0.0, 0.0, 0.0], "Zu": [0.0, 0.0, 0.0],
           "zl": [1e4, 1e4, 1e4], "zu": [1e4, 1e4, 1e4], "warm_start": "shift"}  # fmt: skip

    def ceiling(env, t):
        assert t.shape == (env_filter.ocp.N + 1,) and t[0] == 0.0
        return np.full((t.size, 1), 1.0 if env.unwrapped.time < 0.4 else 3.0)

    # compiled: the interior point is the C kernel's (the pure-Python path's dense QP
    # needs thousands of active-set iterations on the 59-interval L1 problem)
    f = env_filter = NMPCSafetyFilter(env, codegen=True, stage_params=ceiling, **lim)
    f.reset(seed=0)
    peak = {False: 0.0, True: 0.0}
    for _ in range(400):
        _, _, _, _, info = f.step([0.4])  # full torque: dq1 would grow far beyond 3 rad/s
        peak[info["time"] > 0.4] = max(peak[info["time"] > 0.4], info["state"][2])
    assert peak[False] <= 1.0 + 0.02 and 1.5 < peak[True] <= 3.0 + 0.02, peak
    with pytest.raises(ValueError, match="params"):
        f.core(env.unwrapped.state, [0.0], params=np.zeros((3, 2)))


def test_episode_report_summarises_the_episode():
    env = gym.make("nmpc_gym/Pendubot-v0", dt=0.002, substeps=1, max_episode_steps=200)
    f = NMPCSafetyFilter(env, codegen=False)
    f.reset(seed=1)
    modified, statuses, peak = 0, {}, np.zeros(2)
    for k in range(200):
        _, _, term, trunc, info = f.step([0.05 if k < 50 else (5.0 if (k // 25) % 2 else -5.0)])
        sf = info["safety_filter"]
        modified += sf["modified"]
        statuses[sf["qp_status"]] = statuses.get(sf["qp_status"], 0) + 1
        peak = np.maximum(peak, np.abs(info["state"][2:]) - DQ_MAX)
        assert ("safety_filter_episode" in info) == (term or trunc)
    rep = info["safety_filter_episode"]
    assert trunc and rep["steps"] == 200 and rep["modified_steps"] == modified > 0
    assert rep["qp_status"] == statuses and rep["fallbacks"] == 0
    assert rep["mean_modification"] > 4.0  # the +-5 N m proposals were cut to the 0.4 N m motor
    excess = [rep["max_excess"]["dq1 [rad/s] bound"], rep["max_excess"]["dq2 [rad/s] bound"]]
    np.testing.assert_allclose(excess, np.maximum(peak, 0.0), atol=1e-12)
    assert rep["loop_time_us"]["median"] > 0
    import json

    json.dumps(rep, allow_nan=False)  # strict JSON
    f.reset(seed=1)
    assert f.episode_report()["steps"] == 0


def test_action_filter_holds_the_velocity_limit_at_every_sample():
    """Issue 10.1 at reduced size (the full run: ``nmpc-gym bench filter``): proposals
    far beyond the actuator, pushing the velocity out; measured at every 2 ms sample
    (not only at the OCP's nodes), the excess stays within 0.05 rad/s, with no input
    violation and no fallback."""
    from nmpc_gym.benchmarks.filter import run_pendubot

    # the old uniform 10 ms grid: 0.069 rad/s between its nodes
    r = run_pendubot("adversary", 1e3, 1, episodes=1, steps=1000)
    assert r["input_violations"] == 0 and r["fallbacks"] == 0
    assert r["max_excess"] <= 0.05, r


@pytest.mark.parametrize("seed", [0, 3, 11])
def test_random_proposals_fly_the_mikrokopter_without_a_stall(seed):
    """Issue 10.2 at reduced size (full run: ``nmpc-gym bench filter``): uniformly random
    torques for 10 s behind the default filter. Seeds 0 and 3 stalled a rotor on the
    previous envelope (penalties per raw unit: a stalled rotor, 0.02 kHz, "cost" less than
    0.5 rad/s of body rate), seed 11 at its second step (the first QP, linearised on the
    proposal's own rollout, failed and the fallback was the proposal)."""
    from nmpc_gym.benchmarks.filter import run_quadrotor

    r = run_quadrotor("nmpc_gym/MikroKopter-v0", episodes=1, seconds=10.0, seed0=seed)
    assert r["crashed"] == 0, r["crash_reasons"]
    assert r["steps"] == r["steps_planned"] > 0


def test_action_filter_over_the_default_20ms_pendubot_stays_in_control():
    """The registered Pendubot's own period (20 ms, 10 sub-steps): the plain RTI of the
    action filter diverged there (NaN linearisations, the arm spun up to 265 rad/s under
    bang-bang proposals); the preset damps its iterations (Levenberg-Marquardt)."""
    env = NMPCSafetyFilter(gym.make("nmpc_gym/Pendubot-v0", max_episode_steps=None))
    assert env.solver.levenberg_marquardt == 1.0
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    dq_max = np.asarray(env.unwrapped.dq_max)
    peak, sign = np.zeros(2), 1.0
    for k in range(300):
        if k % 10 == 0:
            sign = float(rng.choice([-1.0, 1.0]))
        a = [0.4 * sign] if (k // 50) % 2 else rng.uniform(-1, 1, 1)
        _, _, _, _, info = env.step(a)
        sf = info["safety_filter"]
        assert not sf["fallback"] and sf["qp_status"] == "success"
        peak = np.maximum(peak, np.abs(info["state"][2:]))
    assert np.all(peak <= dq_max + 2.0), peak


def test_solver_options_reach_the_solver_and_clashes_are_refused():
    f = make(solver_options={"sqp_iters": 2})
    assert f.solver.sqp_iters == 2
    with pytest.raises(ValueError, match="solver_options"):
        make(solver_options={"codegen": True})


def test_exact_l1_action_filter_stays_on_the_riccati_paths():
    """The Pendubot action filter's exact-L1 velocity limits under bang-bang proposals of
    1e3 N m: the QPs are solved by the O(N) Riccati paths (active set with the L1 kinks,
    or the interior point), not the dense QP (before: every step), and the limits hold."""
    raw = gym.make("nmpc_gym/Pendubot-v0", dt=0.002, substeps=1, max_episode_steps=None)
    env = NMPCSafetyFilter(raw)
    solver = env.solver
    dq_max = np.asarray(raw.unwrapped.dq_max)
    rng = np.random.default_rng(3)
    env.reset(seed=3)
    paths, excess, sign = [], 0.0, 1.0
    for k in range(400):
        if k % 25 == 0:
            sign = float(rng.choice([-1.0, 1.0]))
        *_, info = env.step(np.array([1e3 * sign]))
        paths.append(solver.last_path)
        excess = max(excess, float(np.max(np.abs(info["state"][2:]) - dq_max)))
        assert not info["safety_filter"]["fallback"]
    assert excess <= 0.05
    assert paths.count("qp") <= 4, paths.count("qp")
    assert paths.count("riccati_active_set") >= 100  # the warm-started kinks settle


def test_terminal_speed_set_keeps_a_harsh_bang_bang_inside_the_limits():
    """The optional soft terminal set |dq_N| <= 0.25 dq_max (Pendubot preset) on top of
    the default action filter: the bench scenario's worst episode of the previous
    default (bang-bang 1e3 N m held 50 steps, seed 84: 4.0 rad/s beyond dq2's limit
    with the held proposal as reference and 0.3 s look-ahead) stays within 0.05 rad/s."""
    raw = gym.make("nmpc_gym/Pendubot-v0", dt=0.002, substeps=1, max_episode_steps=None)
    env = NMPCSafetyFilter(raw, terminal_speed=0.25)
    assert env.ocp.nh_e == 2 and np.allclose(env.ocp.uh_e, 0.25 * np.asarray(raw.unwrapped.dq_max))
    dq_max = np.asarray(raw.unwrapped.dq_max)
    rng = np.random.default_rng(84)
    env.reset(seed=84)
    x, sign, excess = env.unwrapped.state, 1.0, 0.0
    for k in range(1000):
        if k % 50 == 0:
            sign = float(rng.choice([-1.0, 1.0]))
        *_, info = env.step(np.array([1e3 * sign]))
        x = info["state"]
        excess = max(excess, float(np.max(np.abs(x[2:]) - dq_max)))
    assert excess <= 0.05, excess


@pytest.mark.parametrize("bad", [0.0, -0.5, 1.5])
def test_terminal_speed_out_of_range_raises(bad):
    raw = gym.make("nmpc_gym/Pendubot-v0", dt=0.002, substeps=1)
    with pytest.raises(ValueError, match="terminal_speed"):
        NMPCSafetyFilter(raw, terminal_speed=bad)


def test_auto_warm_start_checks_each_stage_with_its_own_parameters():
    """``warm_start="auto"`` accepts the proposal's rollout only if it meets the nonlinear
    constraints at every stage with *that stage's* parameters (a ball in flight is
    elsewhere later): a ceiling that holds now but drops later in the horizon rejects the
    rollout (before: every stage was checked with stage 0's parameters)."""
    env = gym.make("nmpc_gym/Pendubot-v0", dt=0.002, substeps=1)
    lim = {"n_p": 1, "con_h_expr": lambda x, u, p: x[2] - p[0], "lh": [-1e3], "uh": [0.0],
           "idxsh": [0], "Zl": [0.0, 0.0, 0.0], "Zu": [0.0, 0.0, 0.0],
           "zl": [1e4, 1e4, 1e4], "zu": [1e4, 1e4, 1e4], "warm_start": "auto"}  # fmt: skip
    f = NMPCSafetyFilter(env, codegen=False, **lim)
    f.reset(seed=0)
    core = f.core
    N = core.ocp.N
    x = env.unwrapped.state
    core._X[:] = x
    core._X[:, 2] = 0.5  # dq1 = 0.5 rad/s along the rollout
    core._U[:] = 0.0
    high = np.full((N + 1, 1), 1.0)
    core._last_p, core._stage_p = high[0], high
    assert core._reference_feasible()
    dropping = high.copy()
    dropping[N // 2 :] = 0.2  # later stages: the ceiling is below the rollout
    core._last_p, core._stage_p = dropping[0], dropping
    assert not core._reference_feasible()


def _bang_bang_excess(env, seed: int, period: int, steps: int = 1000) -> float:
    """Max velocity excess [rad/s] under bang-bang 1e3 N m proposals re-drawn every
    ``period`` steps (the ``bench filter`` scenario), with the plant's applied input
    checked inside the actuator bounds on every step."""
    dq_max = np.asarray(env.unwrapped.dq_max)
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    sign, excess = 1.0, 0.0
    for k in range(steps):
        if k % period == 0:
            sign = float(rng.choice([-1.0, 1.0]))
        *_, info = env.step(np.array([1e3 * sign]))
        assert not info["action_saturated"] and not info["safety_filter"]["fallback"]
        assert abs(info["applied_action"][0]) <= U_MAX
        excess = max(excess, float(np.max(np.abs(info["state"][2:]) - dq_max)))
    return excess


@pytest.mark.parametrize("seed", [25, 28, 84])
def test_default_action_filter_keeps_the_limits_under_a_harsh_bang_bang(seed):
    """Issue 10, item 1: full torque re-drawn every 50 steps (the ``bench filter``
    scenario's three worst episodes at 569d376: 2.0, 3.0 and 4.0 rad/s beyond a limit,
    the held proposal as the reference over a 0.3 s look-ahead) stays within 0.05 rad/s
    with the default filter (0.6 s, the proposal as the first input's reference)."""
    raw = gym.make("nmpc_gym/Pendubot-v0", dt=0.002, substeps=1, max_episode_steps=None)
    env = NMPCSafetyFilter(raw)
    assert env.core.proposal_reference == "first"
    assert _bang_bang_excess(env, seed, 50) <= 0.05


def test_the_longer_look_ahead_alone_does_not_hold_the_limits():
    """Seed 11 of the same scenario: the default 0.6 s look-ahead with the held proposal
    as the reference of every input breaks the dq2 limit by 1.4 rad/s (a local minimum
    that accepts the violation); with the first-input reference it stays inside."""
    raw = gym.make("nmpc_gym/Pendubot-v0", dt=0.002, substeps=1, max_episode_steps=None)
    held = NMPCSafetyFilter(raw, proposal_reference="held")
    assert _bang_bang_excess(held, 11, 50, steps=400) > 0.5
    assert _bang_bang_excess(NMPCSafetyFilter(raw), 11, 50, steps=400) <= 0.05


def test_first_input_reference_tracks_the_shifted_plan_beyond_the_first_input():
    """``proposal_reference="first"``: when the proposal's held rollout breaks a limit, the
    input reference is the proposal on stage 0 and the solver's shifted plan beyond (the
    plan the last step left); a feasible proposal is tracked over the whole horizon."""
    from nmpc_gym.safety import SafetyFilter

    raw = gym.make("nmpc_gym/Pendubot-v0", dt=0.002, substeps=1)
    f = NMPCSafetyFilter(raw, codegen=False)
    core: SafetyFilter = f.core
    f.reset(seed=0)
    f.step([0.0])
    plan_u = f.solver.U.copy()  # the shifted plan the next step starts from
    f.step([0.4])  # 0.4 N m held for 0.6 s breaks the limits: infeasible rollout
    yref = core._yref  # what the step handed to solver.set_reference
    assert yref[0, 4] == pytest.approx(0.4)
    np.testing.assert_allclose(yref[1:, 4], plan_u[1:, 0], atol=1e-12)
    assert not np.allclose(yref[1:, 4], 0.4)
    # a tiny proposal: its rollout is feasible, the whole horizon tracks it
    f.reset(seed=0)
    f.step([1e-3])
    np.testing.assert_allclose(core._yref[:, 4], 1e-3)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"proposal_reference": "plan"}, "proposal_reference"),
        ({"proposal_reference": "first", "warm_start": "reference"}, "warm_start"),
    ],
)
def test_bad_proposal_reference_raises(kwargs, match):
    raw = gym.make("nmpc_gym/Pendubot-v0", dt=0.002, substeps=1)
    with pytest.raises(ValueError, match=match):
        NMPCSafetyFilter(raw, codegen=False, **kwargs)


def test_reference_warm_start_without_explicit_choice_holds_the_proposal():
    raw = gym.make("nmpc_gym/Pendubot-v0", dt=0.002, substeps=1)
    f = NMPCSafetyFilter(raw, codegen=False, warm_start="reference")
    assert f.core.proposal_reference == "held"
