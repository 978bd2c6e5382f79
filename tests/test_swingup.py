"""The chapter-4 experiment: DDPG reference + NMPC safety filter + LQR (short runs)."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from nmpc_gym.evaluation import HOLD, swingup_metrics
from nmpc_gym.experiments import swingup
from nmpc_gym.experiments.swingup import (
    DEFAULT_POLICY,
    DT,
    VARIANTS,
    format_table,
    main,
    make_env,
    plot_record,
    run_variant,
)
from nmpc_gym.models import Pendubot
from nmpc_gym.policies import available_policies
from nmpc_gym.protocols import StatePolicy

POLICY = DEFAULT_POLICY
T_MAX = 6.0


def _strict(text: str):
    def bad(c: str):
        raise ValueError(f"non-strict JSON constant {c}")

    return json.loads(text, parse_constant=bad)


@pytest.fixture(scope="module")
def policy_name() -> str:
    assert POLICY in available_policies()
    return POLICY


def _check_episodes(run, dt: float = DT) -> None:
    """Numbers of a run that must hold whatever the variant."""
    for e in run.episodes:
        assert e.success, e
        assert 0.0 < e.swingup_time < T_MAX - HOLD
        # the episode ends when the hold is complete: at t_up + 2 s
        assert e.length == round(e.swingup_time / dt) + round(HOLD / dt)
        for v in (e.peak_dq1, e.peak_dq2, e.episode_return, e.max_input_violation):
            assert math.isfinite(v)
        assert e.max_violation_dq1 >= 0.0 and e.max_violation_dq2 >= 0.0
        assert e.max_input_violation == 0.0


@pytest.mark.parametrize("variant", ["thesis-l2", "thesis-l1"])
def test_filtered_swingup_succeeds_within_the_limits(policy_name, variant):
    run = run_variant(variant, seeds=[0, 1], policy=policy_name, t_max=T_MAX, record_first=True)
    s = run.summary()
    assert s["success_rate"] == 1.0, [e.seed for e in run.episodes if not e.success]
    _check_episodes(run)
    assert s["max_input_violation"] == 0.0
    assert s["fallbacks"] == 0
    # the OCP: N = 10 intervals of the env's period (no dt given), one ERK4 step each
    assert s["ocp"] == {"N": 10, "dt": DT, "steps": 1}
    # The policy alone breaks the dq2 bound by several rad/s; the filter keeps it
    # within a small fraction of a rad/s (thesis: ~1 rad/s).
    assert s["max_violation_dq2"] < 0.1
    assert s["max_violation_dq1"] < 0.1
    if variant == "thesis-l1":  # the exact penalty
        assert s["max_violation_dq2"] < 1e-3
    # the swing-up figures are those of the shared metrics on the recorded trajectory
    rec, e0 = run.record, run.episodes[0]
    m = swingup_metrics(rec["x"], DT, run.model, inputs=rec["u"])
    assert {k: getattr(e0, k) for k in m} == m
    assert len(rec["x"]) == len(rec["u"]) + 1 == e0.length + 1
    assert rec["lqr"].any() and not rec["lqr"][0]  # DDPG first, then the LQR
    assert s["solve_us"]["median"] > 0 and s["loop_us"]["median"] > 0
    # proposed (the policy's reference input) vs applied (what the plant got): the filter
    # changes the input where the policy would break a velocity limit, never beyond u_max
    assert rec["proposed"].shape == rec["u"].shape
    assert np.max(np.abs(rec["u"])) <= float(run.model.u_max[0])
    assert np.max(np.abs(rec["proposed"] - rec["u"])) > 1e-3


def test_policy_alone_breaks_the_bounds(policy_name):
    run = run_variant("policy", seeds=[0], policy=policy_name, t_max=T_MAX)
    s = run.summary()
    assert s["success_rate"] == 1.0
    _check_episodes(run)
    assert s["max_violation_dq2"] > 1.0
    assert s["ocp"] is None and s["solve_us"] == {"median": None, "p99": None, "max": None}


def test_the_env_period_is_the_one_source(policy_name):
    # a 4 ms plant: the filter's OCP, the LQR and the episode length follow the env
    run = run_variant("thesis-l1", seeds=[0], policy=policy_name, t_max=0.2, dt=0.004)
    assert run.summary()["ocp"] == {"N": 10, "dt": 0.004, "steps": 1}
    assert run.episodes[0].length == 50
    assert "N = 10 x 4 ms" in run.label
    env = make_env(0.004, 0.2)
    assert env.unwrapped.dt == 0.004 and env.spec.max_episode_steps == 51


def test_reference_is_a_state_policy_that_does_not_advance_the_switch(policy_name):
    from nmpc_gym.policies import as_policy
    from nmpc_gym.presets import preset_for

    env = make_env()
    base = env.unwrapped
    preset = preset_for(base.model)
    ddpg = as_policy(policy_name, env)
    ctrl = swingup._SwingUpController(
        ddpg, preset.lqr(base.model, base.dt), preset.switch(), hold=10
    )
    assert isinstance(ctrl, StatePolicy)
    up = np.array([0.02, -0.02, 0.1, 0.1])
    X, U = ctrl.rollout(up, 5, base.dt, 1)
    np.testing.assert_array_equal(U, ddpg.rollout(up, 5, base.dt, 1)[1])  # switch still off
    assert not ctrl.active
    u = ctrl(up)  # advances the switch: the LQR acts
    assert ctrl.active and np.allclose(u, ctrl.lqr(up))
    X, U = ctrl.rollout(up, 5, base.dt, 1)
    np.testing.assert_allclose(U[0], ctrl.lqr(up))
    assert np.all(np.abs(X[-1, :2]) < 0.1)
    ctrl.reset()
    assert not ctrl.active
    # policy alone: the DDPG input is held over its own period (10 plant periods)
    down = base.model.down_down + 0.05
    first = ctrl(down)
    assert all(np.array_equal(ctrl(down + k), first) for k in range(1, 10))


def test_plot_draws_the_models_limits(tmp_path, monkeypatch):
    pytest.importorskip("matplotlib")
    figs = []
    monkeypatch.setattr(swingup, "save_figure", lambda fig, path: figs.append(fig) or path)
    model = Pendubot(dq_max=(6.0, 4.0), u_max=0.3)
    t = np.arange(51) * DT
    rec = {"t": t, "x": np.zeros((51, 4)), "u": np.zeros((50, 1)), "lqr": t[:-1] > 0.05,
           "swingup_time": 0.02}  # fmt: skip
    plot_record(rec, tmp_path / "p.png", "test", model)
    ax = figs[0].axes
    levels = {(a.get_ylabel(), ln.get_label()): ln.get_ydata()[0] for a in ax for ln in a.lines}
    assert levels[("velocity [rad/s]", "dq1 limit")] == 6.0
    assert levels[("velocity [rad/s]", "dq2 limit")] == 4.0
    assert levels[("torque [N m]", "u limit")] == 0.3
    assert [a.get_ylabel() for a in ax] == ["angle [rad]", "velocity [rad/s]", "torque [N m]"]
    assert ax[-1].get_xlabel() == "time [s]"
    assert all(a.get_legend() is not None for a in ax)


def test_command_writes_its_outputs(tmp_path, policy_name):
    out = tmp_path / "swing"
    rc = main(["--episodes", "1", "--variants", "policy", "thesis-l1", "--t-max", "5",
               "--out", str(out), "--policy", policy_name])  # fmt: skip
    assert rc == 0
    metrics = _strict((out / "metrics.json").read_text())  # strict JSON: no NaN
    assert [v["variant"] for v in metrics["variants"]] == ["policy", "thesis-l1"]
    assert metrics["dt"] == DT and metrics["environment"]["python"]
    pol, filt = metrics["variants"]
    assert pol["solve_us"]["median"] is None and filt["solve_us"]["median"] > 0
    assert pol["max_violation_dq2"] > 1.0 > filt["max_violation_dq2"]
    with open(out / "episodes.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["variant"] for r in rows] == ["policy", "thesis-l1"]
    assert float(rows[1]["max_violation_dq2"]) == filt["max_violation_dq2"]
    assert float(rows[0]["swingup_time"]) == pol["median_swingup_time"]
    for name in ("swingup.png", "swingup_policy.png", "swingup_thesis-l1.png"):
        assert (out / name).stat().st_size > 10_000
    assert "thesis-l1" in (out / "table.txt").read_text()


def test_unknown_variant_is_rejected():
    with pytest.raises(ValueError, match="unknown variant"):
        run_variant("nope", seeds=[0])
    assert set(VARIANTS) >= {"policy", "thesis-l2", "thesis-l1", "long-l2"}


def test_table_marks_missing_values_without_nan():
    s = {"variant": "x", "success_rate": 0.5, "median_swingup_time": None,
         "max_violation_dq1": 0.0, "max_violation_dq2": 1.0, "mean_violation_dq2": 0.5,
         "max_input_violation": None, "fallbacks": 0,
         "solve_us": {"median": None, "p99": None, "max": None},
         "loop_us": {"median": 10.0}}  # fmt: skip
    row = format_table([s]).splitlines()[2].split()
    assert row == ["x", "50%", "-", "0.000", "1.000", "0.500", "-", "-", "10", "0"]
    assert "nan" not in format_table([s]).lower()


@pytest.mark.slow
def test_twenty_seeds_behind_the_exact_penalty(policy_name):
    run = run_variant("thesis-l1", seeds=range(20), policy=policy_name, t_max=T_MAX)
    s = run.summary()
    assert s["success_rate"] == 1.0 and s["fallbacks"] == 0
    _check_episodes(run)
    assert s["max_violation_dq1"] < 1e-3 and s["max_violation_dq2"] < 1e-3
