"""Tests of nmpc_gym.train: swing-up metrics, the DDPG entry point and its CLI."""

from __future__ import annotations

import csv
import json
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

import nmpc_gym
from nmpc_gym.evaluation import SwingUpEvaluation, evaluate_swingup, swingup_metrics
from nmpc_gym.train import DDPGConfig, make_train_env, train_ddpg
from nmpc_gym.train.cli import build_parser, config_from_args, main
from nmpc_gym.train.ddpg import _selection_key

gym.register_envs(nmpc_gym)


@pytest.fixture(autouse=True)
def _one_thread():
    import torch

    torch.set_num_threads(1)


def _traj(up_from: float, up_until: float, dt: float = 0.02, T: float = 6.0, offset: float = 0.0):
    t = np.arange(0, T, dt)
    x = np.zeros((t.size, 4))
    x[:, 0] = np.where((t >= up_from - 1e-9) & (t < up_until - 1e-9), offset, -np.pi)
    return x


def test_swingup_metrics_success_and_time():
    m = swingup_metrics(_traj(1.0, 3.5), 0.02)
    assert m["success"] and m["swingup_time"] == pytest.approx(1.0)
    m = swingup_metrics(_traj(1.0, 2.9), 0.02)  # held 1.9 s only
    assert not m["success"] and m["swingup_time"] is None
    m = swingup_metrics(_traj(1.0, 5.0, offset=2 * np.pi + 0.05), 0.02)  # wrapped, inside 0.1
    assert m["success"]
    m = swingup_metrics(_traj(1.0, 5.0, offset=0.15), 0.02)  # outside tolerance
    assert not m["success"]


def test_swingup_metrics_peaks_and_violations():
    x = _traj(1.0, 4.0)
    x[10, 2], x[20, 3] = -9.0, 6.5
    m = swingup_metrics(x, 0.02)  # the default Pendubot's limits (7.8, 5)
    assert m["peak_dq1"] == 9.0 and m["peak_dq2"] == 6.5
    assert m["max_violation_dq1"] == pytest.approx(1.2) and m["max_violation_dq2"] == pytest.approx(
        1.5
    )
    with pytest.raises(ValueError):
        swingup_metrics(np.zeros((5, 3)), 0.02)


def test_evaluate_swingup_is_seeded_and_counts():
    ev1 = evaluate_swingup(
        lambda o: np.array([0.4 * np.sign(o[4] + 1e-9)]), n_episodes=2, seed=3, max_steps=100
    )
    ev2 = evaluate_swingup(
        lambda o: np.array([0.4 * np.sign(o[4] + 1e-9)]), n_episodes=2, seed=3, max_steps=100
    )
    assert ev1.n_episodes == 2 and ev1.episodes[0].length == 100
    assert ev1.summary()["peak_dq1"] == ev2.summary()["peak_dq1"]
    assert [e.seed for e in ev1.episodes] == [3, 4]


def test_selection_key_prefers_low_violation_above_threshold():
    def ev(s, v):
        return SwingUpEvaluation(s, 20, 0.0, 0, 0, 0, 0, v, 0.0, None, None, 0.0)

    assert _selection_key(ev(1.0, 5.0)) > _selection_key(ev(0.95, 0.0))  # default: success first
    assert _selection_key(ev(0.95, 0.0), 0.95) > _selection_key(ev(1.0, 5.0), 0.95)
    assert _selection_key(ev(0.9, 9.0), 0.95) > _selection_key(ev(0.5, 0.0), 0.95)


def test_make_train_env_normalises_action():
    env = make_train_env("nmpc_gym/Pendubot-v0")
    assert np.all(env.action_space.low == -1) and np.all(env.action_space.high == 1)
    env.reset(seed=0)
    *_, info = env.step(np.array([1.0], dtype=np.float32))
    assert info["applied_action"][0] == pytest.approx(0.4)
    env.close()


def _tiny(tmp_path, **kw):
    base = dict(
        steps=200,
        buffer_size=250,
        learning_starts=50,
        batch_size=32,
        eval_every=100,
        eval_episodes=1,
        final_episodes=1,
        out=str(tmp_path / "run"),
        progress=False,
    )
    base.update(kw)
    return DDPGConfig(**base)


def test_train_ddpg_tiny_run_writes_everything(tmp_path):
    m = train_ddpg(_tiny(tmp_path, env_kwargs={"limit_penalty": 0.5}))
    out = tmp_path / "run"
    for f in (
        "best_model.zip",
        "final_model.zip",
        "evaluations.csv",
        "metrics.json",
        "policy.json",
        "run.json",
        "checkpoints/step_100.zip",
        "checkpoints/step_200.zip",
    ):
        assert (out / f).exists(), f
    rows = list(csv.DictReader(open(out / "evaluations.csv")))
    assert [int(r["step"]) for r in rows] == [100, 200]
    card = json.loads((out / "policy.json").read_text())
    assert (
        card["steps"] == 200 and card["seed"] == 0 and card["env_kwargs"] == {"limit_penalty": 0.5}
    )
    assert card["hyperparameters"]["net"] == [64, 64]
    assert card["best_step"] in (100, 200) and card["final_evaluation"]["n_episodes"] == 1
    assert m["steps_per_s"] > 0 and len(m["curve"]) == 2
    # the saved best model loads as a numpy policy and agrees with SB3
    from stable_baselines3 import DDPG

    from nmpc_gym.policies import PendubotObservation, ReferencePolicy

    pi = ReferencePolicy.from_zip(
        str(out / "best_model.zip"),
        card["action_low"],
        card["action_high"],
        observe=PendubotObservation(),
    )
    sb = DDPG.load(out / "best_model.zip", device="cpu")
    o = np.array([0.1, 0.9, 1.0, 0.0, 2.0, -3.0], dtype=np.float32)
    np.testing.assert_allclose(pi(o), 0.4 * sb.predict(o, deterministic=True)[0], atol=1e-5)
    # zip is small: no replay buffer
    assert (out / "best_model.zip").stat().st_size < 400_000


def test_train_init_from(tmp_path):
    train_ddpg(_tiny(tmp_path, steps=100, eval_every=0, final_episodes=0))
    src = tmp_path / "run" / "final_model.zip"
    from stable_baselines3 import DDPG

    cfg = _tiny(
        tmp_path,
        steps=60,
        learning_starts=100,
        eval_every=0,
        final_episodes=0,
        out=str(tmp_path / "ft"),
        init_from=str(src),
    )
    train_ddpg(cfg)  # learning_starts > steps: weights stay those loaded
    card = json.loads((tmp_path / "ft" / "policy.json").read_text())
    assert card["init_from"] == str(src) and card["init_from_run"]["steps"] == 100
    a = DDPG.load(src, device="cpu").actor.state_dict()
    b = DDPG.load(tmp_path / "ft" / "final_model.zip", device="cpu").actor.state_dict()
    for k in a:
        np.testing.assert_allclose(a[k].numpy(), b[k].numpy())


def test_cli_parsing():
    args = build_parser().parse_args(
        [
            "ddpg",
            "--env",
            "nmpc_gym/Pendubot-v0",
            "--steps",
            "1000",
            "--seed",
            "3",
            "--out",
            "x",
            "--net",
            "32",
            "32",
            "--noise",
            "0.2",
            "--limit-penalty",
            "2.5",
            "--eval-every",
            "500",
            "--eval-episodes",
            "5",
            "--env-kwargs",
            '{"velocity_penalty": 0.01}',
        ]
    )
    cfg = config_from_args(args, "cmd")
    assert cfg.steps == 1000 and cfg.seed == 3 and cfg.net == [32, 32] and cfg.noise == 0.2
    assert cfg.env_kwargs == {"velocity_penalty": 0.01, "limit_penalty": 2.5}
    assert cfg.eval_every == 500 and cfg.eval_episodes == 5 and cfg.command == "cmd"
    with pytest.raises(SystemExit):
        build_parser().parse_args(["ppo"])


def test_cli_main_tiny(tmp_path, capsys):
    rc = main(
        [
            "ddpg",
            "--steps",
            "200",
            "--buffer-size",
            "250",
            "--learning-starts",
            "50",
            "--batch-size",
            "32",
            "--eval-every",
            "200",
            "--eval-episodes",
            "1",
            "--final-episodes",
            "1",
            "--out",
            str(tmp_path / "cli"),
            "--no-progress",
        ]
    )
    assert rc == 0
    card = json.loads((tmp_path / "cli" / "policy.json").read_text())
    assert card["command"].startswith("python -m nmpc_gym.train ddpg --steps 200")
    assert "written to" in capsys.readouterr().out


def test_module_entry_point_help():
    r = subprocess.run(
        [sys.executable, "-m", "nmpc_gym.train", "ddpg", "--help"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0 and "--limit-penalty" in r.stdout


def test_config_validation():
    with pytest.raises(ValueError):
        DDPGConfig(steps=0)
    with pytest.raises(ValueError):
        DDPGConfig(net=[])


def test_upright_bonus_wrapper():
    from nmpc_gym.train import UprightBonus

    plain = gym.make("nmpc_gym/Pendubot-v0")
    env = UprightBonus(gym.make("nmpc_gym/Pendubot-v0"), bonus=2.0, width=0.1)
    for x0, expect in (
        ([0.0, 0.0, 0.0, 0.0], 2.0),
        ([2 * np.pi, 0.0, 0, 0], 2.0),
        ([0.1, 0.0, 0.0, 0.0], 2.0 * np.exp(-0.5)),
    ):
        plain.reset(options={"state": x0})
        env.reset(options={"state": x0})
        _, r0, *_ = plain.step(np.zeros(1))
        _, r1, *_, info = env.step(np.zeros(1))
        e = (info["state"][:2] + np.pi) % (2 * np.pi) - np.pi  # after the step
        assert info["upright_bonus"] == pytest.approx(2.0 * np.exp(-0.5 * e @ e / 0.01))
        assert info["upright_bonus"] == pytest.approx(expect, rel=0.1)
        assert r1 - r0 == pytest.approx(info["upright_bonus"])
    with pytest.raises(TypeError):
        UprightBonus(gym.make("CartPole-v1"))


def test_plot_curve(tmp_path):
    pytest.importorskip("matplotlib")
    (tmp_path / "evaluations.csv").write_text(
        "step,success_rate,peak_dq1,peak_dq2,median_swingup_time\n"
        "5000,0.0,12.0,20.0,\n10000,0.5,9.0,7.0,2.5\n"
    )
    assert main(["plot", str(tmp_path)]) == 0
    assert (tmp_path / "curve.png").stat().st_size > 1000


def test_ship_policy(tmp_path):
    train_ddpg(_tiny(tmp_path, steps=100, eval_every=100, final_episodes=0))
    data = tmp_path / "data"
    assert main(["ship", str(tmp_path / "run"), "my-policy", "--data-dir", str(data)]) == 0
    assert {p.name for p in data.iterdir()} == {
        "my-policy.zip",
        "my-policy.json",
        "my-policy.curve.csv",
    }
    assert json.loads((data / "my-policy.json").read_text())["name"] == "my-policy"
    with pytest.raises(ValueError):
        main(["ship", str(tmp_path / "run"), "Bad Name", "--data-dir", str(data)])


def test_lqr_assist_wrapper():
    from nmpc_gym.policies import pendubot_lqr
    from nmpc_gym.train import LQRAssist

    env = LQRAssist(gym.make("nmpc_gym/Pendubot-v0"))
    x0 = np.array([0.05, -0.03, 0.2, 0.0])
    env.reset(options={"state": x0})
    *_, info = env.step(np.array([0.4], dtype=np.float32))  # overridden near up-up
    assert info["lqr_active"]
    np.testing.assert_allclose(info["applied_action"], pendubot_lqr(dt=0.02)(x0), atol=1e-6)
    env.reset(seed=0)  # down-down: the agent acts
    *_, info = env.step(np.array([0.3], dtype=np.float32))
    assert not info["lqr_active"] and info["applied_action"][0] == pytest.approx(0.3)
    wrapped = make_train_env("nmpc_gym/Pendubot-v0", lqr_assist=True)
    assert np.all(wrapped.action_space.high == 1)


def test_reselect_from_curve(tmp_path):
    train_ddpg(_tiny(tmp_path, steps=200, eval_every=100, final_episodes=1))
    rc = main(["select", str(tmp_path / "run"), "--select-on", "both", "--final-episodes", "2",
               "--out", str(tmp_path / "sel")])  # fmt: skip
    assert rc == 0
    card = json.loads((tmp_path / "sel" / "policy.json").read_text())
    assert card["best_step"] in (100, 200) and card["hyperparameters"]["select_on"] == "both"
    assert card["final_evaluation_with_lqr"]["n_episodes"] == 2
    assert card["reselection"]["command"].startswith("python -m nmpc_gym.train select")
    assert (tmp_path / "sel" / "best_model.zip").exists()


def test_filtered_short_env_registered_and_defaults_unchanged():
    from nmpc_gym.wrappers.safety_filter import (
        PENDUBOT_FILTERED_DEFAULTS,
        PENDUBOT_FILTERED_SHORT_DEFAULTS,
        NMPCSafetyFilter,
    )

    assert PENDUBOT_FILTERED_DEFAULTS["N"] == 10  # the v0 env is untouched
    assert PENDUBOT_FILTERED_SHORT_DEFAULTS == {**PENDUBOT_FILTERED_DEFAULTS, "N": 3}
    env = gym.make("nmpc_gym/PendubotFilteredShort-v0", limit_penalty=1.5)
    f = env.unwrapped if isinstance(env.unwrapped, NMPCSafetyFilter) else env
    while not isinstance(f, NMPCSafetyFilter):
        f = f.env
    assert f.ocp.N == 3 and np.allclose(f.ocp.dt, 0.02) and f.warm_start == "shift"
    assert f.env.unwrapped.limit_penalty == 1.5
    env.close()


def test_shipped_policy_swings_up_through_short_filter_not_v0():
    """The diagnosis in numbers: the 200 ms hold look-ahead of PendubotFiltered-v0 blocks
    the shipped swing-up, the 60 ms one of PendubotFilteredShort-v0 lets it through
    inside the velocity bounds."""
    from nmpc_gym.policies import load_policy

    pol = load_policy("pendubot-ddpg-unshaped")
    short = evaluate_swingup(pol, "nmpc_gym/PendubotFilteredShort-v0", n_episodes=2)
    assert short.success_rate == 1.0
    assert short.peak_dq1 < 7.8 + 0.1 and short.peak_dq2 < 5.0 + 0.2
    v0 = evaluate_swingup(pol, "nmpc_gym/PendubotFiltered-v0", n_episodes=1)
    assert v0.success_rate == 0.0


def test_prefill_critic_warmup_and_anchor(tmp_path):
    from stable_baselines3 import DDPG

    train_ddpg(_tiny(tmp_path, steps=100, eval_every=0, final_episodes=0))
    src = tmp_path / "run" / "final_model.zip"
    o = np.random.default_rng(0).uniform(-1, 1, (64, 6)).astype(np.float32)
    a0 = DDPG.load(src, device="cpu").predict(o, deterministic=True)[0]
    moved = {}
    for bc in (0.0, 1e3):
        out = tmp_path / f"ft_bc{bc:g}"
        cfg = _tiny(
            tmp_path,
            steps=100,
            learning_starts=0,
            eval_every=0,
            final_episodes=0,
            out=str(out),
            init_from=str(src),
            prefill_steps=80,
            critic_warmup=5,
            policy_delay=2,
            bc_weight=bc,
            fresh_optimizers=True,
            learning_rate=3e-3,
        )
        train_ddpg(cfg)
        hp = json.loads((out / "policy.json").read_text())["hyperparameters"]
        assert (hp["prefill_steps"], hp["critic_warmup"], hp["policy_delay"]) == (80, 5, 2)
        assert hp["bc_weight"] == bc and hp["fresh_optimizers"] is True
        b = DDPG.load(out / "final_model.zip", device="cpu")  # plain DDPG loads it
        moved[bc] = float(np.abs(b.predict(o, deterministic=True)[0] - a0).mean())
    assert moved[1e3] < 0.5 * moved[0.0]  # the anchor holds the actor near the initial one
    # defaults keep SB3's plain DDPG update
    d = DDPGConfig()
    assert (d.prefill_steps, d.critic_warmup, d.policy_delay, d.bc_weight) == (0, 0, 1, 0.0)
    assert d.fresh_optimizers is False
    with pytest.raises(ValueError):
        DDPGConfig(bc_weight=-1)
    with pytest.raises(ValueError):
        DDPGConfig(policy_delay=0)


def test_cli_fine_tuning_options():
    args = build_parser().parse_args(
        [
            "ddpg",
            "--prefill-steps",
            "5000",
            "--critic-warmup",
            "2000",
            "--policy-delay",
            "2",
            "--bc-weight",
            "0.5",
            "--fresh-optimizers",
        ]
    )
    cfg = config_from_args(args)
    assert cfg.fresh_optimizers is True
    assert (cfg.prefill_steps, cfg.critic_warmup, cfg.policy_delay, cfg.bc_weight) == (
        5000,
        2000,
        2,
        0.5,
    )
