"""Issue 11: the Pendubot from any state, on any Pendubot.

The normalized reward and the uniform starts of :class:`~nmpc_gym.envs.pendubot.PendubotEnv`
(the default reward and starts unchanged), and retargeting by parameters alone: a
``--params`` robot reaches the env, the LQR (and its switch), the preset's OCP and the
safety filter's limits, and one short training run on it learns something checkable.
"""

from __future__ import annotations

import json
import math

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import nmpc_gym
from nmpc_gym.envs.pendubot import NORMALIZED_WEIGHTS, PendubotEnv, velocity_scale_of
from nmpc_gym.models.pendubot import Pendubot, PendubotParams
from nmpc_gym.train import DDPGConfig, make_train_env

gym.register_envs(nmpc_gym)

#: The two retargeted robots of the README (``--params``): heavier and longer links with
#: viscous friction and a 2 N m motor; the thesis' links with a 10x motor (4 N m) and
#: viscous friction. (Not Coulomb friction: the preset's LQR fails with it, see
#: :func:`test_lqr_with_coulomb_friction`.)
HEAVY = {
    "m1": 0.5, "l1": 0.25, "a1": 0.14, "J1": 0.0026, "m2": 0.2, "l2": 0.3, "a2": 0.15,
    "J2": 0.0015, "b1": 0.005, "b2": 0.002, "u_max": 2.0, "dq_max": [6.3, 4.1],
}  # fmt: skip
STRONG = {"u_max": 4.0, "b1": 0.005, "b2": 0.002}


@pytest.fixture(autouse=True)
def _one_thread():
    import torch

    torch.set_num_threads(1)


# ---------------------------------------------------------------- reward and starts
def test_velocity_scale_hand_derived():
    p = PendubotParams()
    dv = 2 * 9.81 * (0.193 * 0.1032 + 0.073 * (0.1483 + 0.1065))
    m11 = 0.193 * 0.1032**2 + 0.073 * (0.1483 + 0.1065) ** 2 + 3.54e-4 + 2.0e-4 + 4.74e-4
    m22 = 0.073 * 0.1065**2 + 2.0e-4
    v1, v2 = velocity_scale_of(p)
    assert v1 == pytest.approx(math.sqrt(2 * dv / m11)) and v1 == pytest.approx(13.9, abs=0.05)
    assert v2 == pytest.approx(math.sqrt(2 * 2 * 9.81 * 0.073 * 0.1065 / m22))
    # energy check: at down-down with dq1 = v1 (rigid), the kinetic energy lifts it to up-up
    m = Pendubot(p)
    e_kin = float(m.energy([-math.pi, 0.0, v1, 0.0])) - float(m.energy(m.down_down))
    assert e_kin == pytest.approx(float(m.energy(m.up_up)) - float(m.energy(m.down_down)))
    # the motor and friction do not enter, the masses do
    assert velocity_scale_of(PendubotParams(u_max=4.0, b1=0.1, fc1=0.1)) == (v1, v2)
    heavy = velocity_scale_of(Pendubot.make_params(HEAVY))
    assert heavy[0] < v1 and heavy[1] < v2


def test_default_reward_is_unchanged():
    """The default reward is bit-identical to its formula (shipped policies depend on it)."""
    env = PendubotEnv()
    x0 = np.array([-2.0, 0.7, 3.0, -4.0])
    env.reset(options={"state": x0})
    _, r, *_ = env.step(np.array([0.3], dtype=np.float32))
    q1, q2, dq1, dq2 = env.state.tolist()
    want = math.cos(q1) + math.cos(q1 + q2)
    want -= 1e-3 * (dq1 * dq1 + dq2 * dq2)
    un = float(np.float32(0.3)) / 0.4
    want -= 1e-2 * un * un
    assert r == want  # exact
    assert (env.velocity_penalty, env.torque_penalty) == (1e-3, 1e-2)
    # the default starts: down-down plus the noise, the same draw as before
    a, _ = PendubotEnv().reset(seed=5)
    rng = np.random.default_rng(5)  # gymnasium's np_random of seed 5
    noise = rng.uniform(-0.05, 0.05, size=4)
    x = np.array([-np.pi, 0, 0, 0]) + noise
    np.testing.assert_allclose(a, PendubotEnv().observation_map(x), atol=1e-7)


def test_normalized_reward_scales_with_the_robot():
    for params in (None, HEAVY):
        env = PendubotEnv(reward="normalized", params=params)
        v1, v2 = env.velocity_scale
        u_max = env.model.params.u_max
        env.reset(options={"state": [-2.0, 0.7, 3.0, -4.0]})
        _, r, *_ = env.step(np.array([0.5 * u_max], dtype=np.float32))
        q1, q2, dq1, dq2 = env.state.tolist()
        w_v, w_u = NORMALIZED_WEIGHTS["velocity_penalty"], NORMALIZED_WEIGHTS["torque_penalty"]
        want = math.cos(q1) + math.cos(q1 + q2)
        un = float(np.float32(0.5 * u_max)) / u_max
        want -= w_v * ((dq1 / v1) ** 2 + (dq2 / v2) ** 2) + w_u * un * un
        assert r == pytest.approx(want, rel=1e-12)
    # explicit weights and scale win
    env = PendubotEnv(reward="normalized", velocity_penalty=1.0, velocity_scale=(2.0, 4.0))
    env.reset(options={"state": [0.0, 0.0, 2.0, 4.0]})
    _, r, *_ = env.step(np.zeros(1, dtype=np.float32))
    x = env.state
    assert r == pytest.approx(
        math.cos(x[0]) + math.cos(x[0] + x[1]) - (x[2] / 2) ** 2 - (x[3] / 4) ** 2, rel=1e-12
    )
    with pytest.raises(ValueError, match="reward"):
        PendubotEnv(reward="shaped")
    with pytest.raises(ValueError, match="velocity_scale"):
        PendubotEnv(reward="normalized", velocity_scale=(0.0, 1.0))


def test_uniform_reset_covers_the_state_space():
    env = PendubotEnv(reset_distribution="uniform", params=HEAVY)
    X = np.array([env.reset(seed=s)[1]["state"] for s in range(400)])
    assert np.all(np.abs(X[:, :2]) <= np.pi)
    assert np.all(np.abs(X[:, 2:]) <= [6.3, 4.1])  # the robot's dq_max by default
    # spread: every quadrant of (q1, q2) is visited, velocities use most of the range
    quadrants = {(a > 0, b > 0) for a, b in X[:, :2]}
    assert len(quadrants) == 4 and np.abs(X[:, 2]).max() > 5.5
    assert X[:, 0].std() == pytest.approx(2 * np.pi / math.sqrt(12), rel=0.15)
    # seeded: the same seed gives the same start
    np.testing.assert_array_equal(env.reset(seed=3)[1]["state"], env.reset(seed=3)[1]["state"])
    # bounded velocities can be set; zero gives rest starts
    env = PendubotEnv(reset_distribution="uniform", init_velocity=(0.0, 0.0))
    assert np.all(env.reset(seed=1)[1]["state"][2:] == 0)
    with pytest.raises(ValueError, match="reset_distribution"):
        PendubotEnv(reset_distribution="gaussian")
    with pytest.raises(ValueError, match="init_velocity"):
        PendubotEnv(reset_distribution="uniform", init_velocity=(-1.0, 1.0))


@settings(max_examples=25, deadline=None)
@given(
    w=st.floats(0, 1e6),
    v=st.tuples(st.floats(1e-6, 1e6), st.floats(1e-6, 1e6)),
    seed=st.integers(0, 2**31 - 1),
)
def test_normalized_reward_is_finite_property(w, v, seed):
    env = PendubotEnv(
        reward="normalized",
        velocity_penalty=w,
        velocity_scale=v,
        reset_distribution="uniform",
    )
    env.reset(seed=seed)
    _, r, *_ = env.step(env.action_space.sample())
    assert math.isfinite(r)


def test_check_env_with_the_new_options():
    from gymnasium.utils.env_checker import check_env

    check_env(
        gym.make(
            "nmpc_gym/Pendubot-v0", reward="normalized", reset_distribution="uniform"
        ).unwrapped,
        skip_render_check=True,
    )


# ---------------------------------------------------------------- retargeting
def test_params_flow_to_env_lqr_preset_and_filter(tmp_path):
    """``--params FILE`` -> env, its LQR and switch, the preset's OCP, the safety filter."""
    from nmpc_gym.presets import preset_for
    from nmpc_gym.presets.pendubot import pendubot_lqr
    from nmpc_gym.wrappers import NMPCSafetyFilter
    from nmpc_gym.wrappers.shaping import LQRAssist

    f = tmp_path / "heavy.json"
    f.write_text(json.dumps(HEAVY))
    cfg = DDPGConfig(params=str(f), env_kwargs={"reward": "normalized"}, lqr_assist=True)
    env = make_train_env(cfg.env_id, cfg.env_kwargs, lqr_assist=True)
    base = env.unwrapped
    p = base.model.params
    assert (p.m1, p.l1, p.m2, p.b1, p.u_max, p.dq_max) == (0.5, 0.25, 0.2, 0.005, 2.0, (6.3, 4.1))
    assert float(base.action_space.high[0]) == 2.0
    np.testing.assert_allclose(base.velocity_scale, velocity_scale_of(p))
    # the dynamics are the heavy robot's (friction included), not the thesis'
    assert base.model.xdot([0, 0, 1.0, 0], [0.0])[2] < 0  # viscous friction brakes dq1
    x, u = np.array([0.3, -0.2, 1.0, -2.0]), np.array([1.0])
    assert not np.allclose(base.model.xdot(x, u), Pendubot().xdot(x, u))
    # the LQR in the training loop: the heavy robot's, saturated at its 2 N m
    assist = env.env
    assert isinstance(assist, LQRAssist) and assist.lqr.model is base.model
    assert float(assist.lqr.u_max[0]) == 2.0
    thesis_K = pendubot_lqr(dt=base.dt).K
    assert not np.allclose(assist.lqr.K, thesis_K)
    assert assist.lqr.closed_loop_spectral_radius() < 1
    # the preset's OCP (4.1): the robot's input bound and soft velocity limits
    ocp = preset_for(base.model).ocp(base.model, dt=0.02)
    assert float(ocp.ubu[0]) == 2.0 and float(ocp.lbu[0]) == -2.0
    np.testing.assert_allclose(np.abs(ocp.ubx), [6.3, 4.1])
    # the safety filter over the env enforces the same robot's limits
    raw = gym.make(cfg.env_id, **cfg.env_kwargs)
    filt = NMPCSafetyFilter(raw, codegen=False)
    assert float(filt.ocp.ubu[0]) == 2.0
    np.testing.assert_allclose(np.abs(filt.ocp.ubx), [6.3, 4.1])
    assert filt.model.params == p


def _lqr_catches(params: dict | None, n: int = 20, dt: float = 0.02) -> int:
    """Starts (uniform in the default switch's entry box) the preset's LQR brings to up-up."""
    from nmpc_gym.presets import preset_for

    env = PendubotEnv(dt=dt, params=params)
    lqr = preset_for(env.model).lqr(env.model, dt)
    rng = np.random.default_rng(0)
    ok = 0
    for _ in range(n):
        env.reset(options={"state": rng.uniform(-1, 1, 4) * [0.1, 0.1, 1.0, 1.0]})
        for _ in range(round(3.0 / dt)):
            _, _, term, _, _ = env.step(lqr(env.state).astype(np.float32))
            if term:
                break
        ok += bool(Pendubot.is_upright(env.state, 0.05))
    return ok


def test_lqr_catches_on_the_retargeted_robots():
    assert _lqr_catches(None) == 20
    assert _lqr_catches(HEAVY) >= 18  # measured 19/20
    assert _lqr_catches(STRONG) >= 16  # measured 18/20


def test_lqr_with_coulomb_friction():
    """pendubot_lqr designs without the smoothed Coulomb friction (linearised at dq = 0
    it is a damping fc / fc_eps = 0.2 N m s/rad the robot has only below 0.05 rad/s: the
    LQR designed with it caught 0/40). At the thesis' 2 ms: 15/20 measured; at 20 ms the
    sampled LQR still chatters on this much stiction (0/20)."""
    assert _lqr_catches({**HEAVY, "fc1": 0.01, "fc2": 0.005}, dt=0.002) >= 14


@pytest.mark.slow
def test_retarget_heavy_robot_by_one_command(tmp_path, monkeypatch):
    """The README's heavy-robot retargeting command at reduced size: ``--params`` plus the
    normalized reward and uniform starts, fine-tuning the shipped global policy. The run
    keeps swinging the heavy robot up (and the LQR switch of *its* robot holds it), and
    the card records the robot, so ``load_policy``-style loaders rebuild it."""
    from nmpc_gym.policies.registry import policy_path
    from nmpc_gym.train.cli import main
    from nmpc_gym.train.hold import hold_report

    monkeypatch.chdir(tmp_path)
    argv = [
        "ddpg", "--steps", "2500", "--seed", "5", "--out", "heavy", "--no-progress",
        "--params", json.dumps(HEAVY),
        "--env-kwargs", json.dumps(
            {"reward": "normalized", "reset_distribution": "uniform", "velocity_penalty": 1.0}
        ),
        "--init-from", str(policy_path("pendubot-ddpg-global")), "--prefill-steps", "2000",
        "--learning-starts", "0", "--critic-warmup", "500", "--bc-weight", "0.05",
        "--noise", "0.2", "--lr", "5e-4", "--upright-bonus", "1.0", "--select-on", "both",
        "--select-min-success", "0.95", "--eval-every", "2500", "--eval-episodes", "10",
        "--final-episodes", "10",
    ]  # fmt: skip
    assert main(argv) == 0
    card = json.loads((tmp_path / "heavy" / "policy.json").read_text())
    assert card["env_kwargs"]["params"]["m1"] == 0.5 and card["action_high"] == [2.0]
    assert card["final_evaluation"]["success_rate"] >= 0.1
    assert card["final_evaluation_with_lqr"]["success_rate"] >= 0.1
    res = hold_report(str(tmp_path / "heavy"), n_episodes=2, card=True)
    assert res["env_kwargs"]["params"]["u_max"] == 2.0
    assert "hold_evaluation" in json.loads((tmp_path / "heavy" / "policy.json").read_text())


def test_hold_report_of_the_shipped_global_policy(tmp_path, capsys):
    """``train hold``: the global policy from uniform starts gets up and stays up."""
    from nmpc_gym.policies import available_policies, policy_card
    from nmpc_gym.train.cli import main
    from nmpc_gym.train.hold import hold_report

    assert "pendubot-ddpg-global" in available_policies()
    card = policy_card("pendubot-ddpg-global")
    assert card["env_kwargs"]["reset_distribution"] == "uniform"
    assert card["final_evaluation"]["n_episodes"] == 100
    assert card["final_evaluation"]["success_rate"] >= 0.95
    assert card["hold_evaluation"]["with_lqr"]["up_at"] >= 0.95
    out = tmp_path / "hold.json"
    assert main(["hold", "pendubot-ddpg-global", "--episodes", "1", "--json", str(out)]) == 0
    assert "up at 5 s and held 2 s" in capsys.readouterr().out
    res = json.loads(out.read_text())
    for mode in ("alone", "with_lqr"):
        f = res[mode]
        assert f["n_episodes"] == 1 and f["success_rate"] == 1.0  # seed 30000
        assert f["up_at"] == 1.0 and f["up_at_end"] == 1.0 and 0.5 < f["uptime"] < 1.0
    with pytest.raises(ValueError, match="beyond the episode"):
        hold_report("pendubot-ddpg-global", n_episodes=1, t_up=9.0)
    with pytest.raises(ValueError, match="run directory"):
        hold_report("pendubot-ddpg-global", n_episodes=1, card=True)


def test_load_policy_from_a_retargeted_run_directory(tmp_path):
    """``load_policy(RUN_DIR)``: a policy retrained with ``--params`` (not shipped) loads with
    its own robot and torque range from its card."""
    import shutil

    from nmpc_gym.policies import load_policy, policy_card
    from nmpc_gym.policies.registry import policy_path

    card = policy_card("pendubot-ddpg-global")
    card["env_kwargs"] = {**card["env_kwargs"], "params": HEAVY}
    card["action_low"], card["action_high"] = [-2.0], [2.0]
    (tmp_path / "policy.json").write_text(json.dumps(card))
    shutil.copyfile(policy_path("pendubot-ddpg-global"), tmp_path / "best_model.zip")
    pi = load_policy(str(tmp_path), codegen=False)
    assert pi.model.params.m1 == 0.5 and pi.model.params.u_max == 2.0
    a = pi(pi.observe(np.array([-3.0, 0.1, 0.0, 0.0])))
    b = load_policy("pendubot-ddpg-global", codegen=False)(pi.observe([-3.0, 0.1, 0.0, 0.0]))
    np.testing.assert_allclose(a, 5.0 * b, rtol=1e-5)  # the same actor on a 5x torque range
    with pytest.raises(ValueError, match="unknown policy"):
        load_policy(str(tmp_path / "missing"))
