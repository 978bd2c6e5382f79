"""``nmpc-gym recovery`` (issue 11): schedule, U*, metrics, controllers, command."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from nmpc_gym.experiments.recovery import (
    Run,
    make_schedule,
    parse_params,
    run_controller,
    run_metrics,
    ustar,
)
from nmpc_gym.models import Pendubot
from nmpc_gym.presets.pendubot_swingup import SwingUpLibrary, tip_height, up_mask


def test_schedule_is_seeded_and_inside_the_run():
    a, b, c = make_schedule(3), make_schedule(3), make_schedule(4)
    np.testing.assert_array_equal(a.t, b.t)
    np.testing.assert_array_equal(a.x, b.x)
    assert not np.array_equal(a.x, c.x)
    assert len(a.t) == 15 and np.all(np.diff(a.t) > 2.4) and a.t[-1] + a.hold < a.duration
    assert np.all(np.abs(a.x[:, :2]) <= math.pi) and np.all(a.x[:, 2:] == 0)
    iv = a.intervals()
    assert len(iv) == 16 and iv[0][3] == 0.0 and iv[1][3] == 0.2
    assert sum(e - s for s, e, _, _ in iv) == pytest.approx(60.0)
    with pytest.raises(ValueError, match="past the duration"):
        make_schedule(0, duration=10.0, resets=15)


def test_params_from_json_text_or_file(tmp_path):
    assert parse_params('{"u_max": 6.0}') == {"u_max": 6.0}
    f = tmp_path / "p.json"
    f.write_text(json.dumps({"m1": 0.5, "dq_max": [20, 20]}))
    assert parse_params(str(f)) == {"m1": 0.5, "dq_max": [20, 20]}
    assert parse_params(None) == {}
    with pytest.raises(ValueError, match="--params"):
        parse_params("{not json")
    with pytest.raises(ValueError, match="JSON object"):
        parse_params("[1, 2]")


def test_up_is_ninety_percent_of_the_full_height():
    p = Pendubot().params
    assert up_mask(p, np.zeros(4)) and not up_mask(p, [-np.pi, 0, 0, 0])
    assert tip_height(p, [0.0, np.pi, 0, 0]) == pytest.approx(p.l1 - p.l2)
    # tilted as one body by acos(0.9) - a hair: still up; a hair more: not
    a = math.acos(0.9)
    assert up_mask(p, [a - 1e-6, 0, 0, 0]) and not up_mask(p, [a + 1e-6, 0, 0, 0])


def test_ustar_adds_holds_and_time_optimal_swingups_from_the_cache():
    m = Pendubot()
    sch = make_schedule(0, duration=10.0, resets=2)
    pkey = json.dumps({k: getattr(m.params, k) for k in m.params.__dataclass_fields__},
                      sort_keys=True)  # fmt: skip
    cache = {}
    t_ups = [0.6, 0.5, None]
    for (_, _, x, _), tu in zip(sch.intervals(), t_ups, strict=True):
        cache[json.dumps([pkey, False, np.round(x, 12).tolist()])] = {"t_up": tu}
    r = ustar(m, sch, False, cache)
    (s0, e0, _, _), (s1, e1, _, _), _ = sch.intervals()
    want = (e0 - s0 - 0.6) + (e1 - s1 - 0.2 - 0.5)  # the last start: no swing-up found
    assert r["failed"] == 1 and r["U"] == pytest.approx(want / 10.0)


def test_metrics_of_a_synthetic_run():
    m = Pendubot()
    n = 1000
    X = np.zeros((n + 1, 4))
    X[:400, 0] = -np.pi  # down for 0.8 s, then up
    X[:, 2] = 10.0
    r = Run("x", False, 0, 0.002 * np.arange(n + 1), X, 0.1 * np.ones(n), np.ones(n), np.ones(n))
    mt = run_metrics(r, m, 0.8)
    assert mt["uptime"] == pytest.approx(0.6) and mt["ratio"] == pytest.approx(0.75)
    assert mt["swingups"] == 1 and mt["max_dq1"] == 10.0
    assert mt["max_violation_dq1"] == pytest.approx(10.0 - 7.8)
    assert mt["torque_cost"] == pytest.approx(0.01)
    json.dumps(mt, allow_nan=False)


@pytest.fixture(scope="module")
def one_entry_library():
    from nmpc_gym.presets.pendubot_swingup import min_time_swingup, swingup_trajectory

    m, x0 = Pendubot(), np.array([-np.pi, 0.0, 0.0, 0.0])
    f = min_time_swingup(m, x0, N=40, steps=3, T_guess=1.5, tol=1e-6)
    libs = {}
    for vl in (False, True):
        s = swingup_trajectory(m, x0, 1.2 * f.T + 0.15, N=50, guess=f, velocity_limits=vl,
                               tol=1e-6)  # fmt: skip
        libs[vl] = SwingUpLibrary([s], {})
    return libs


@pytest.mark.parametrize("filtered", [False, pytest.param(True, marks=pytest.mark.slow)])
def test_library_controller_recovers_after_a_reset(one_entry_library, filtered):
    m = Pendubot()
    sch = make_schedule(0, duration=4.0, resets=1)
    sch.t[:], sch.duration = [1.4], 3.0
    sch.x[:] = [[np.pi - 0.05, 0.05, 0.0, 0.0]]  # near down-down, the library's start
    r = run_controller("library", m, sch, 0, filtered=filtered, libraries=one_entry_library,
                       codegen=False)  # fmt: skip
    up = up_mask(m.params, r.x)
    k = round(1.4 / 0.002)
    assert up[k - 50 : k].all() and not up[k + 10]  # up before the reset, knocked down
    assert up[-100:].all()  # and up again
    np.testing.assert_array_equal(r.x[k : k + 100], np.tile(sch.x[0], (100, 1)))  # held
    assert np.all(np.abs(r.u) <= m.params.u_max)
    if filtered:
        assert np.all(np.abs(r.x[:, 2:]) <= np.asarray(m.params.dq_max) + 0.1)


@pytest.mark.slow
def test_recovery_command_quick(tmp_path):
    from nmpc_gym.experiments.recovery import main

    assert main(["--quick", "--out", str(tmp_path), "--no-progress",
                 "--controllers", "lqr", "library"]) == 0  # fmt: skip
    data = json.loads((tmp_path / "metrics.json").read_text())
    names = [v["variant"] for v in data["variants"]]
    assert names == ["lqr", "library", "lqr +filter", "library +filter"]
    lib = {v["variant"]: v for v in data["variants"]}
    assert lib["library"]["uptime"] > lib["lqr"]["uptime"]
    assert 0 < lib["library"]["U_star"] <= 1
    assert (tmp_path / "recovery.png").stat().st_size > 10_000
    assert (tmp_path / "table.txt").read_text().count("\n") >= 6


def test_ratio_found_leaves_out_intervals_without_a_swingup():
    m = Pendubot()
    sch = make_schedule(0, duration=10.0, resets=2)
    n = round(10.0 / 0.002)
    X = np.zeros((n + 1, 4))  # always up
    r = Run("x", False, 0, 0.002 * np.arange(n + 1), X, np.zeros(n), np.ones(n), np.ones(n))
    iv = sch.intervals()
    limit = {"t_up": [0.5, None, 0.5], "ideal": [iv[0][1] - 0.5, 0.0, iv[2][1] - iv[2][0] - 0.7]}
    mt = run_metrics(r, m, sum(limit["ideal"]) / 10.0, sch, limit)
    got = (iv[0][1] - iv[0][0]) + (iv[2][1] - iv[2][0])
    assert mt["ratio_found"] == pytest.approx(got / (limit["ideal"][0] + limit["ideal"][2]))
    assert mt["ratio"] > mt["ratio_found"]  # the lost interval flatters the plain ratio


def test_ddpg_global_runs_the_policy_it_is_given():
    """``--policy`` / ``global_policy``: the learned controller of the experiment is the
    one named (a shipped name or a training run for the robot under test), not always
    the thesis robot's shipped policy."""
    from nmpc_gym.experiments.recovery import build_controller

    m = Pendubot()
    a = build_controller("ddpg-global", m, 0.002, filtered=False, libraries={}, codegen=False)
    b = build_controller(
        "ddpg-global", m, 0.002, filtered=False, libraries={}, codegen=False,
        global_policy="pendubot-ddpg-unshaped",
    )  # fmt: skip
    x = np.array([-2.5, 0.3, 0.5, -0.2])
    ua, ub = float(np.ravel(a(x))[0]), float(np.ravel(b(x))[0])
    assert math.isfinite(ua) and math.isfinite(ub) and ua != ub
    with pytest.raises((ValueError, OSError, KeyError)):
        build_controller(
            "ddpg-global", m, 0.002, filtered=False, libraries={}, codegen=False,
            global_policy="no-such-policy",
        )  # fmt: skip


def test_interval_times_of_a_synthetic_run():
    """Per interval after its hold: first "up", up from (to the interval's end), falls."""
    from nmpc_gym.experiments.recovery import Schedule, interval_times

    m = Pendubot()
    n = 2000  # 4 s; one reset at 2 s held 0.2 s
    sch = Schedule(np.array([2.0]), np.array([[np.pi, 0.0, 0.0, 0.0]]), 0.2, 4.0,
                   np.array([-np.pi, 0.0, 0.0, 0.0]))  # fmt: skip
    X = np.zeros((n + 1, 4))
    X[:250, 0] = np.pi  # down 0.5 s, up, down again 0.8-1.0 s, up to the reset
    X[400:500, 0] = np.pi
    X[1000:1350, 0] = np.pi  # the reset (held 2.0-2.2 s) and down until 2.7 s
    r = Run("x", False, 0, 0.002 * np.arange(n + 1), X, np.zeros(n), np.ones(n), np.ones(n))
    t = interval_times(r, m, sch)
    assert t["first_up"] == pytest.approx([0.5, 0.5]) and t["drops"] == [1, 0]
    assert t["up_from"] == pytest.approx([1.0, 0.5])
    mt = run_metrics(r, m, 0.8, sch, {"t_up": [0.4, 0.3], "ideal": [1.6, 1.5]})
    assert mt["up_from"] == t["up_from"] and mt["t_up_star"] == [0.4, 0.3]


#: Rest states of the seed-0 schedule (resets 1, 3, 5 and 9) from which the first shipped
#: global policy (v1, uptime 0.76 U*) was slowest: up to stay 0.97-1.45 s after the
#: time-optimal swing-up (1.36-1.91 s against U*'s 0.40-0.56 s); v2: 0.16-0.49 s after.
SLOW_STARTS = ((-2.04, 2.28), (-0.49, -2.96), (0.92, 0.72), (-0.70, -2.29))


def test_shipped_global_policy_swings_up_near_the_time_optimum():
    """The recovery row ``ddpg-global`` (the shipped policy + LQR switch) from rest: up to
    stay within ``U*``'s time-optimal swing-up time + 0.75 s from each of
    :data:`SLOW_STARTS` (v1 of the policy was 0.97-1.45 s over and fails this; v2 at most
    0.49 s)."""
    from nmpc_gym.experiments.recovery import Schedule, interval_times
    from nmpc_gym.presets.pendubot_swingup import fastest_swingup

    m = Pendubot()
    extra = []
    for q in SLOW_STARTS:
        x0 = np.array([*q, 0.0, 0.0])
        star = fastest_swingup(m, x0, velocity_limits=False, N=40, steps=3, max_iter=300,
                               tol=1e-6, T_guesses=(1.5,))  # fmt: skip
        assert star.success
        sch = Schedule(np.zeros(0), np.zeros((0, 4)), 0.2, 2.5, x0)
        r = run_controller("ddpg-global", m, sch, 0, filtered=False, libraries={},
                           codegen=False)  # fmt: skip
        up_from = interval_times(r, m, sch)["up_from"][0]
        assert up_from is not None, q
        extra.append(up_from - star.t_up)
    assert max(extra) <= 0.75, extra


def _fake_run(tmp_path, steps_and_policies):
    """A run directory whose checkpoints are shipped policies (same robot and period)."""
    import shutil

    from nmpc_gym.policies import policy_card
    from nmpc_gym.policies.registry import policy_path

    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    card = policy_card(steps_and_policies[0][1])
    (run / "run.json").write_text(json.dumps({"config": card["hyperparameters"]}))
    for step, name in steps_and_policies:
        shutil.copyfile(policy_path(name), run / "checkpoints" / f"step_{step}.zip")
    return run


def test_rank_checkpoints_picks_the_one_up_longest(tmp_path, capsys):
    """``--rank-checkpoints``: every checkpoint runs as ``ddpg-global`` over the seeded
    schedules; the thesis' down-down swing-up (``pendubot-ddpg``) is up far less of a
    recovery run than the global policy."""
    from nmpc_gym.experiments.recovery import main, rank_checkpoints

    run = _fake_run(tmp_path, [(100, "pendubot-ddpg-global"), (200, "pendubot-ddpg")])
    r = rank_checkpoints(run, [7])
    assert r["best_step"] == 100 and r["mean"][100] > r["mean"][200] + 0.2
    assert r["uptime"][100] == [r["mean"][100]] and r["seeds"] == [7]
    assert main(["--rank-checkpoints", str(run), "--seed", "7", "--no-progress"]) == 0
    assert "best step 100" in capsys.readouterr().out
    saved = json.loads((run / "recovery_ranking.json").read_text())
    assert saved["best_step"] == 100
    with pytest.raises(FileNotFoundError, match="no checkpoints"):
        rank_checkpoints(tmp_path, [7])


@pytest.mark.slow
def test_train_select_takes_the_given_step_and_env_overrides(tmp_path, monkeypatch):
    """``train select RUN --step N --env-kwargs JSON``: the checkpoint chosen elsewhere, re-
    evaluated (and carded) with the overrides; the training's env_kwargs stay in the
    hyperparameters (the card's command still reparses to them)."""
    from nmpc_gym.train.cli import main

    monkeypatch.chdir(tmp_path)
    env = {"reward": "normalized", "reset_distribution": "uniform", "max_episode_steps": 60}
    assert main(["ddpg", "--steps", "200", "--buffer-size", "250", "--learning-starts", "50",
                 "--batch-size", "32", "--eval-every", "100", "--eval-episodes", "1",
                 "--final-episodes", "1", "--out", "run", "--no-progress",
                 "--env-kwargs", json.dumps(env)]) == 0  # fmt: skip
    assert main(["select", "run", "--step", "100", "--env-kwargs", '{"max_episode_steps": 500}',
                 "--final-episodes", "1"]) == 0  # fmt: skip
    card = json.loads((tmp_path / "run" / "selected_step_100" / "policy.json").read_text())
    assert card["best_step"] == 100 and card["reselection"]["step"] == 100
    assert card["env_kwargs"]["max_episode_steps"] == 500
    assert card["hyperparameters"]["env_kwargs"]["max_episode_steps"] == 60
    assert card["final_evaluation"]["n_episodes"] == 1
    with pytest.raises(FileNotFoundError, match="step 150"):
        main(["select", "run", "--step", "150"])
