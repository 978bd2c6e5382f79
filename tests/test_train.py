"""Tests of nmpc_gym.train: swing-up metrics, AnchoredDDPG, the DDPG entry point and its CLI."""

from __future__ import annotations

import csv
import dataclasses
import json
import re
import shlex
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import nmpc_gym
from nmpc_gym.evaluation import SwingUpEvaluation, evaluate_swingup, swingup_metrics
from nmpc_gym.train import AnchoredDDPG, DDPGConfig, make_train_env, train_ddpg
from nmpc_gym.train.cli import build_parser, config_from_args, config_to_argv, main
from nmpc_gym.train.selection import combine_evaluations, selection_key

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


def _ev(success: float, violation: float, ret: float = 0.0) -> SwingUpEvaluation:
    """An evaluation built by keyword (the figures the selection rule does not read: 0)."""
    return dataclasses.replace(
        SwingUpEvaluation.from_episodes([]),
        n_episodes=20,
        success_rate=success,
        max_violation_dq1=violation,
        mean_return=ret,
    )


def test_selection_rule_prefers_low_violation_above_threshold():
    evs = {"a": _ev(1.0, 5.0), "b": _ev(0.95, 0.0), "c": _ev(0.9, 9.0), "d": _ev(0.5, 0.0)}

    def best(names: str, min_success: float = 1.0) -> str:
        return max(names, key=lambda n: selection_key(evs[n], min_success))

    assert best("ab") == "a"  # default threshold 1: success first
    assert best("ab", 0.95) == "b"  # both above the threshold: the smaller violation wins
    assert best("cd", 0.95) == "c"  # none above: the success rate wins
    assert best("abcd", 0.95) == "b"
    # ties above the threshold: the larger success rate, then the return
    assert selection_key(_ev(1.0, 0.0), 0.9) > selection_key(_ev(0.95, 0.0), 0.9)
    assert selection_key(_ev(1.0, 0.0, ret=2.0)) > selection_key(_ev(1.0, 0.0, ret=1.0))


def test_combine_evaluations_takes_the_worse_of_both():
    alone, lqr = _ev(1.0, 0.5, ret=3.0), _ev(0.8, 0.1, ret=5.0)
    assert combine_evaluations(alone, lqr, "alone") is alone
    assert combine_evaluations(alone, lqr, "lqr") is lqr
    both = combine_evaluations(alone, lqr, "both")
    assert (both.success_rate, both.max_violation_dq1, both.mean_return) == (0.8, 0.5, 3.0)
    with pytest.raises(ValueError):
        combine_evaluations(alone, None, "both")
    with pytest.raises(ValueError):
        combine_evaluations(alone, lqr, "worst")


def test_make_train_env_normalises_action():
    env = make_train_env("nmpc_gym/Pendubot-v0")
    assert np.all(env.action_space.low == -1) and np.all(env.action_space.high == 1)
    env.reset(seed=0)
    *_, info = env.step(np.array([1.0], dtype=np.float32))
    assert info["applied_action"][0] == pytest.approx(0.4)
    env.close()


# ---------------------------------------------------------------- AnchoredDDPG
def _algo(cls, seed, **kw):
    """A tiny SB3-style model (``learn(200)`` with ``buffer_size=250`` takes ~1 s)."""
    env = make_train_env("nmpc_gym/Pendubot-v0")
    return cls("MlpPolicy", env, buffer_size=250, learning_starts=50, batch_size=32,
               policy_kwargs={"net_arch": [16, 16]}, seed=seed, device="cpu", **kw)  # fmt: skip


def test_anchored_ddpg_without_anchor_is_sb3_ddpg():
    import torch
    from stable_baselines3 import DDPG

    a = _algo(AnchoredDDPG, 3).learn(total_timesteps=200)
    b = _algo(DDPG, 3).learn(total_timesteps=200)
    sa, sb = a.policy.state_dict(), b.policy.state_dict()
    assert sa.keys() == sb.keys() and a._n_updates == b._n_updates > 100
    assert all(torch.equal(sa[k], sb[k]) for k in sa)  # same maths, same random numbers


def test_anchored_ddpg_actor_moves_toward_the_anchor(tmp_path):
    from stable_baselines3 import DDPG

    obs = np.random.default_rng(0).uniform(-1, 1, (256, 6)).astype(np.float32)
    anchor = _algo(AnchoredDDPG, 1)  # another random actor: the anchor pi_0
    target = anchor.predict(obs, deterministic=True)[0]

    def distance(m):
        return float(np.abs(m.predict(obs, deterministic=True)[0] - target).mean())

    start, end = {}, {}
    for bc in (0.0, 1.0):
        m = _algo(AnchoredDDPG, 0, bc_weight=bc, learning_rate=3e-3)
        m.set_anchor(anchor.actor)
        start[bc] = distance(m)
        m.learn(total_timesteps=200)
        end[bc] = distance(m)
    assert start[0.0] == start[1.0] > 0.2
    assert end[1.0] < 0.3 * start[1.0]  # the BC term pulled the actor to pi_0 ...
    assert end[1.0] < 0.3 * end[0.0]  # ... which the plain DDPG update does not
    # bc_weight and policy_delay are saved constructor arguments, the anchor is not
    m.save(tmp_path / "m.zip")
    loaded = AnchoredDDPG.load(tmp_path / "m.zip", device="cpu")
    assert (loaded.bc_weight, loaded.policy_delay, loaded.anchor) == (1.0, 1, None)
    DDPG.load(tmp_path / "m.zip", device="cpu")  # plain DDPG loads it too
    with pytest.raises(ValueError):
        _algo(AnchoredDDPG, 0, bc_weight=-1.0)
    with pytest.raises(ValueError):
        _algo(AnchoredDDPG, 0, policy_delay=0)


def test_anchored_ddpg_policy_delay_and_critic_warmup():
    m = _algo(AnchoredDDPG, 0, policy_delay=3)
    m.learn(total_timesteps=120)
    actor = {k: v.clone() for k, v in m.actor.state_dict().items()}
    critic = {k: v.clone() for k, v in m.critic.state_dict().items()}
    n = m._n_updates
    m.train_critic(5)  # critic-only TD updates: the actor stays
    assert m._n_updates == n
    assert all((m.actor.state_dict()[k] == v).all() for k, v in actor.items())
    assert any((m.critic.state_dict()[k] != v).any() for k, v in critic.items())


# ---------------------------------------------------------------- train_ddpg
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


_ABSOLUTE = re.compile(r"(?:^|[\s='\"(])(/[\w.-]+/\S*)")


def _absolute_paths(doc):
    """Every absolute path in the strings of a JSON document."""
    if isinstance(doc, dict):
        return [p for v in doc.values() for p in _absolute_paths(v)]
    if isinstance(doc, list):
        return [p for v in doc for p in _absolute_paths(v)]
    return _ABSOLUTE.findall(doc) if isinstance(doc, str) else []


def _reparse(command: str) -> DDPGConfig:
    """The config of a recorded ``... ddpg ARGS`` command."""
    argv = shlex.split(command)
    return config_from_args(build_parser().parse_args(argv[argv.index("ddpg") :]))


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
    assert "lqr_success_rate" in rows[0]
    # the curve's wall time runs since the start (not the evaluation's own duration)
    wt = [float(r["wall_time"]) for r in rows]
    assert wt[1] > wt[0] >= float(rows[0]["eval_wall_time"]) > 0
    assert {"upright_fraction", "closeness", "lqr_upright_fraction"} <= rows[0].keys()
    card = json.loads((out / "policy.json").read_text())
    assert (
        card["steps"] == 200 and card["seed"] == 0 and card["env_kwargs"] == {"limit_penalty": 0.5}
    )
    assert card["hyperparameters"]["net"] == [64, 64]
    assert card["best_step"] in (100, 200) and card["final_evaluation"]["n_episodes"] == 1
    assert card["final_evaluation_with_lqr"]["n_episodes"] == 1
    assert m["steps_per_s"] > 0 and len(m["curve"]) == 2
    # a config built in Python records the equivalent command, paths relative
    assert card["command"].startswith("nmpc-gym train ddpg ") and _absolute_paths(card) == []
    assert dataclasses.replace(_reparse(card["command"]), out=str(out)) == _tiny(
        tmp_path, env_kwargs={"limit_penalty": 0.5}
    )
    # the saved best model loads as a numpy policy and agrees with SB3
    from stable_baselines3 import DDPG

    from nmpc_gym.policies import ReferencePolicy, observation_for

    pi = ReferencePolicy.from_zip(
        str(out / "best_model.zip"),
        card["action_low"],
        card["action_high"],
        observe=observation_for(card["env_id"]),
    )
    sb = DDPG.load(out / "best_model.zip", device="cpu")
    o = np.array([0.1, 0.9, 1.0, 0.0, 2.0, -3.0], dtype=np.float32)
    np.testing.assert_allclose(pi(o), 0.4 * sb.predict(o, deterministic=True)[0], atol=1e-5)
    # zip is small: no replay buffer
    assert (out / "best_model.zip").stat().st_size < 400_000


def test_train_init_from(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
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
    # recorded relative to the working directory
    assert card["init_from"] == "run/final_model.zip" == card["hyperparameters"]["init_from"]
    assert card["init_from_run"]["steps"] == 100
    assert card["init_from_run"]["file"] == "run/policy.json" and _absolute_paths(card) == []
    a = DDPG.load(src, device="cpu").actor.state_dict()
    b = DDPG.load(tmp_path / "ft" / "final_model.zip", device="cpu").actor.state_dict()
    for k in a:
        np.testing.assert_allclose(a[k].numpy(), b[k].numpy())


def test_json_robot_params_end_to_end(tmp_path, monkeypatch):
    """``--env-kwargs`` with robot parameters as plain JSON through the CLI (LQR assist and
    evaluation with the LQR switch on the retargeted robot), and a params dataclass through
    the Python API: both cards are JSON with no absolute path, and their commands reparse."""
    monkeypatch.chdir(tmp_path)
    kwargs = {"dt": 0.02, "params": {"m1": 0.3, "u_max": 6.0}}
    rc = main(["ddpg", "--steps", "100", "--buffer-size", "150", "--learning-starts", "50",
               "--batch-size", "32", "--eval-every", "0", "--eval-episodes", "1",
               "--final-episodes", "1", "--lqr-assist", "--upright-bonus", "1.0",
               "--out", str(tmp_path / "json"), "--env-kwargs", json.dumps(kwargs),
               "--no-progress"])  # fmt: skip
    assert rc == 0
    card = json.loads((tmp_path / "json" / "policy.json").read_text())
    assert card["env_kwargs"] == kwargs and card["action_high"] == [6.0]
    assert card["final_evaluation_with_lqr"]["n_episodes"] == 1
    assert _absolute_paths(card) == [] and "--out json " in card["command"]
    cfg = _reparse(card["command"])
    assert cfg.env_kwargs == kwargs and cfg.out == "json" and cfg.lqr_assist
    run = json.loads((tmp_path / "json" / "run.json").read_text())
    assert run["config"]["out"] == "json" and _absolute_paths(run) == []

    from nmpc_gym.models.pendubot import PendubotParams

    cfg = _tiny(tmp_path, steps=60, eval_every=0, final_episodes=0, out="api",
                env_kwargs={"params": PendubotParams(m1=0.3)})  # fmt: skip
    assert cfg.env_kwargs["params"]["m1"] == 0.3  # stored as its dict
    train_ddpg(cfg)
    card = json.loads(Path("api/policy.json").read_text())
    assert card["env_kwargs"]["params"]["dq_max"] == [7.8, 5.0] and _absolute_paths(card) == []
    assert _reparse(card["command"]) == cfg
    with pytest.raises(TypeError):
        DDPGConfig(env_kwargs={"params": object()})


# ---------------------------------------------------------------- CLI
def test_cli_has_one_flag_per_config_field_and_round_trips():
    fields = {f.name for f in dataclasses.fields(DDPGConfig)}
    parsed = vars(build_parser().parse_args(["ddpg"]))
    assert fields - {"command"} <= parsed.keys()  # `command` is the command line itself
    assert config_from_args(build_parser().parse_args(["ddpg"])) == DDPGConfig()
    kwargs = {"dt": 0.02, "params": {"m1": 0.3, "u_max": 6.0}}
    changed = [
        DDPGConfig(
            env_id="nmpc_gym/PendubotFilteredShort-v0", steps=1234, seed=7, out="runs/x",
            net=[32, 16], noise=0.2, learning_rate=3e-4, buffer_size=1000, batch_size=64,
            gamma=0.98, tau=0.01, train_freq=2, gradient_steps=3, learning_starts=10,
            env_kwargs=kwargs, eval_every=100, eval_episodes=3, eval_seed=5, final_episodes=4,
            final_seed=6, checkpoint_every=50, tensorboard="tb", progress=False, verbose=1,
            init_from="runs/a/best_model.zip", select_min_success=0.9, upright_bonus=1.0,
            bonus_width=0.2, note="it's a \"note\" with 100% of the quotes", select_on="both",
            lqr_assist=True, prefill_steps=5, critic_warmup=6, policy_delay=2, bc_weight=0.5,
            fresh_optimizers=True, params='{"m2": 0.1}', switch_entry=[0.2, 0.2, 2.0, 2.0],
            switch_exit=[0.4, 0.4, 4.0, 4.0],
        ),
        DDPGConfig(eval_lqr=False),
    ]  # fmt: skip
    default = DDPGConfig()
    covered = {f for f in fields for c in changed if getattr(c, f) != getattr(default, f)}
    assert covered == fields - {"command"}
    for cfg in changed:
        argv = config_to_argv(cfg)
        assert all(a.startswith("--") for a in argv if a.startswith("-"))
        assert config_from_args(build_parser().parse_args(["ddpg", *argv])) == cfg
    # the shorthands and aliases of the recorded commands
    cfg = config_from_args(build_parser().parse_args(
        ["ddpg", "--env", "nmpc_gym/Pendubot-v0", "--lr", "5e-4", "--limit-penalty", "2.5",
         "--env-kwargs", '{"velocity_penalty": 0.01}', "--no-eval-lqr"]))  # fmt: skip
    assert cfg.learning_rate == 5e-4 and not cfg.eval_lqr
    assert cfg.env_kwargs == {"velocity_penalty": 0.01, "limit_penalty": 2.5}
    for bad in (["ppo"], ["ddpg", "--env-kwargs", "[1]"], ["ddpg", "--select-on", "worst"]):
        with pytest.raises(SystemExit):
            build_parser().parse_args(bad)


@pytest.mark.parametrize(
    "name",
    ["pendubot-ddpg", "pendubot-ddpg-unshaped", "pendubot-ddpg-filtered", "pendubot-ddpg-global"],
)
def test_shipped_card_is_portable_and_its_command_parses(name):
    from nmpc_gym.policies import policy_card

    card = policy_card(name)
    assert _absolute_paths(card) == []
    assert card["command"].startswith(("python -m nmpc_gym.train ddpg ", "nmpc-gym train ddpg "))
    cfg = dataclasses.asdict(_reparse(card["command"]))
    reselected = {"select_on", "select_min_success"} if "reselection" in card else set()
    for k, v in card["hyperparameters"].items():
        assert k in reselected or cfg[k] == v, k


def test_cli_main_tiny(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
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
    assert "--out cli " in card["command"]
    assert "written to" in capsys.readouterr().out


def test_module_entry_point_help():
    r = subprocess.run(
        [sys.executable, "-m", "nmpc_gym.train", "ddpg", "--help"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0 and "--limit-penalty" in r.stdout
    assert r.stdout.startswith("usage: python -m nmpc_gym.train ddpg ")


def test_nmpc_gym_train_help(capsys):
    from nmpc_gym.cli import main as nmpc_gym_main

    for argv, usage in ((["train", "--help"], "usage: nmpc-gym train "),
                        (["train", "ddpg", "--help"], "usage: nmpc-gym train ddpg ")):  # fmt: skip
        with pytest.raises(SystemExit) as exc:
            nmpc_gym_main(argv)
        assert exc.value.code == 0
        assert capsys.readouterr().out.startswith(usage)


def test_config_validation():
    with pytest.raises(ValueError):
        DDPGConfig(steps=0)
    with pytest.raises(ValueError):
        DDPGConfig(net=[])


# ---------------------------------------------------------------- shaping wrappers
def test_upright_bonus_wrapper():
    from nmpc_gym.wrappers.shaping import UprightBonus

    plain = gym.make("nmpc_gym/Pendubot-v0")
    env = UprightBonus(gym.make("nmpc_gym/Pendubot-v0"), bonus=2.0, width=0.1)
    assert isinstance(env, gym.RewardWrapper)
    assert env.spec.additional_wrappers[-1].kwargs == {"bonus": 2.0, "width": 0.1}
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
    with pytest.raises(TypeError, match="CartPole"):
        UprightBonus(gym.make("CartPole-v1"))
    with pytest.raises(TypeError, match="CrazyflieEnv"):  # its preset has no goal_error
        UprightBonus(gym.make("nmpc_gym/Crazyflie-v0"))
    with pytest.raises(ValueError):
        UprightBonus(gym.make("nmpc_gym/Pendubot-v0"), width=0.0)


def test_lqr_assist_wrapper():
    from nmpc_gym.presets.pendubot import pendubot_lqr
    from nmpc_gym.wrappers.shaping import LQRAssist

    env = LQRAssist(gym.make("nmpc_gym/Pendubot-v0"))
    assert (
        isinstance(env, gym.ActionWrapper) and env.spec.additional_wrappers[-1].name == "LQRAssist"
    )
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
    # the LQR of the env's own robot: a 6 N m Pendubot at 10 ms
    big = LQRAssist(gym.make("nmpc_gym/Pendubot-v0", dt=0.01, params={"u_max": 6.0}))
    assert big.lqr.dt == 0.01 and float(big.lqr.u_max[0]) == 6.0
    with pytest.raises(TypeError, match="MikroKopterEnv"):  # its preset has no LQR
        LQRAssist(gym.make("nmpc_gym/MikroKopter-v0"))


# ---------------------------------------------------------------- tools and filtered envs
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


def test_reselect_from_curve(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    train_ddpg(_tiny(tmp_path, steps=200, eval_every=100, final_episodes=1))
    rc = main(["select", str(tmp_path / "run"), "--select-on", "both", "--final-episodes", "2",
               "--out", str(tmp_path / "sel")])  # fmt: skip
    assert rc == 0
    card = json.loads((tmp_path / "sel" / "policy.json").read_text())
    assert card["best_step"] in (100, 200) and card["hyperparameters"]["select_on"] == "both"
    assert card["final_evaluation_with_lqr"]["n_episodes"] == 2
    assert card["reselection"]["command"].startswith("python -m nmpc_gym.train select run ")
    assert card["reselection"]["from_run"] == "run" and _absolute_paths(card) == []
    assert (tmp_path / "sel" / "best_model.zip").exists()


def test_filtered_short_env_registered_and_defaults_unchanged():
    from nmpc_gym.presets.pendubot import FILTERED, FILTERED_SHORT
    from nmpc_gym.wrappers import NMPCSafetyFilter

    assert FILTERED["N"] == 10  # the v0 env is untouched
    assert FILTERED_SHORT == {**FILTERED, "N": 3}
    env = gym.make("nmpc_gym/PendubotFilteredShort-v0", limit_penalty=1.5)
    f = env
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


# ---------------------------------------------------------------- issue 11: configuration
def test_selection_tie_break_without_success_is_not_the_laziest():
    from nmpc_gym.train.selection import combine_progress

    lazy, active = _ev(0.0, 0.0, ret=-900.0), _ev(0.0, 12.0, ret=-300.0)
    # before: the smaller violation won, i.e. the checkpoint that never moves
    assert selection_key(lazy, 0.95, (0.0, 0.007)) < selection_key(active, 0.95, (0.05, 0.3))
    # same progress: the larger return, then the smaller violation
    assert selection_key(lazy, 0.95, (0.1, 0.3)) < selection_key(active, 0.95, (0.1, 0.3))
    # any success still beats any progress; the rule with success is unchanged
    assert selection_key(_ev(0.05, 30.0), 0.95) > selection_key(active, 0.95, (0.9, 0.9))
    assert selection_key(_ev(0.5, 1.0), 0.95) > selection_key(_ev(0.5, 2.0), 0.95)
    assert combine_progress((0.2, 0.5), (0.4, 0.3), "both") == (0.2, 0.3)
    assert combine_progress((0.2, 0.5), (0.4, 0.3), "lqr") == (0.4, 0.3)
    assert combine_progress((0.2, 0.5), None, "alone") == (0.2, 0.5)


def test_progress_meter_measures_upright_time():
    from nmpc_gym.train.selection import ProgressMeter

    env = ProgressMeter(gym.make("nmpc_gym/Pendubot-v0"))
    env.reset(options={"state": [0.0, 0.0, 0.0, 0.0]})
    for _ in range(3):  # the first steps at up-up stay within 0.1 rad
        env.step(np.zeros(1, dtype=np.float32))
    env.reset(seed=0)  # down-down, zero torque: stays down
    for _ in range(3):
        env.step(np.zeros(1, dtype=np.float32))
    assert env.n == 6 and env.upright_fraction == pytest.approx(0.5)
    down = np.exp(-0.5 * np.pi**2)
    assert env.closeness == pytest.approx((3 * 1.0 + 3 * down) / 6, abs=0.01)


def test_params_option_file_and_json(tmp_path):
    f = tmp_path / "robot.json"
    f.write_text('{"m2": 0.15, "u_max": 4.0}')
    cfg = DDPGConfig(params=str(f), env_kwargs={"dt": 0.02, "params": {"m1": 0.3, "m2": 0.1}})
    assert cfg.env_kwargs == {"dt": 0.02, "params": {"m1": 0.3, "m2": 0.15, "u_max": 4.0}}
    argv = config_to_argv(cfg)
    assert config_from_args(build_parser().parse_args(["ddpg", *argv])) == cfg
    cfg = config_from_args(build_parser().parse_args(["ddpg", "--params", '{"b1": 0.01}']))
    assert cfg.env_kwargs == {"params": {"b1": 0.01}}
    env = make_train_env(cfg.env_id, cfg.env_kwargs)
    assert env.unwrapped.model.params.b1 == 0.01
    for bad in ("[1, 2]", "{not json", str(tmp_path / "missing.json")):
        with pytest.raises(ValueError, match="params"):
            DDPGConfig(params=bad)
        with pytest.raises(SystemExit):
            config_from_args(build_parser().parse_args(["ddpg", "--params", bad]))


def test_switch_box_from_the_configuration():
    from nmpc_gym.policies import SwitchingController
    from nmpc_gym.presets import preset_for
    from nmpc_gym.train.selection import with_lqr_switch
    from nmpc_gym.wrappers.shaping import LQRAssist, preset_switch

    env = make_train_env("nmpc_gym/Pendubot-v0", lqr_assist=True, switch_entry=[0.3, 0.3, 3.0, 3.0])
    assist = env.env
    assert isinstance(assist, LQRAssist)
    np.testing.assert_allclose(assist.switch.entry, [0.3, 0.3, 3.0, 3.0])
    np.testing.assert_allclose(assist.switch.exit, [0.9, 0.9, 9.0, 9.0])  # preset's ratio 3
    x0 = np.array([0.25, -0.2, 2.0, 0.0])  # outside the default box, inside this one
    env.reset(options={"state": x0})
    *_, info = env.step(np.ones(1, dtype=np.float32))
    assert info["lqr_active"]
    sc = with_lqr_switch(lambda o: np.zeros(1), env, [0.3, 0.3, 3.0, 3.0], [0.5, 0.5, 5.0, 5.0])
    assert isinstance(sc, SwitchingController)
    default = preset_switch(preset_for(env.unwrapped.model))
    np.testing.assert_allclose(default.entry, [0.1, 0.1, 1.0, 1.0])
    with pytest.raises(ValueError, match="entry"):
        make_train_env("nmpc_gym/Pendubot-v0", lqr_assist=True, switch_entry=[0.3, 0.3])
    with pytest.raises(ValueError):
        DDPGConfig(switch_entry=[0.3, 0.3, 3.0, 3.0], switch_exit=[0.1, 0.1, 1.0, 1.0])
    with pytest.raises(ValueError):
        DDPGConfig(switch_exit=[0.3, 0.3, 3.0, 3.0])
    with pytest.raises(ValueError):
        DDPGConfig(switch_entry=[0.0, 0.3, 3.0, 3.0])
