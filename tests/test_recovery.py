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
