"""nmpc_gym.evaluation: the one swing-up success detector, its metrics and strict JSON."""

from __future__ import annotations

import json
import math

import gymnasium as gym
import numpy as np
import pytest

import nmpc_gym
from nmpc_gym.envs import PendubotEnv
from nmpc_gym.evaluation import (
    EpisodeResult,
    SwingUpEvaluation,
    UprightHold,
    evaluate_swingup,
    swingup_metrics,
)
from nmpc_gym.experiments.common import write_json, write_rows
from nmpc_gym.models import Crazyflie, Pendubot
from nmpc_gym.presets import preset_for

gym.register_envs(nmpc_gym)

DT = 0.002  # rows of the synthetic trajectories [s]


def _strict(text: str):
    """json.loads that refuses NaN / Infinity (strict JSON)."""

    def bad(c: str):
        raise ValueError(f"non-strict JSON constant {c}")

    return json.loads(text, parse_constant=bad)


def _hanging(T: float) -> np.ndarray:
    x = np.zeros((round(T / DT) + 1, 4))
    x[:, 0] = -np.pi
    return x


def _hold(x: np.ndarray, t0: float, t1: float, q=(0.0, 0.0)) -> None:
    """Upright (angles ``q``) on the rows with ``t0 <= t < t1``."""
    k0, k1 = round(t0 / DT), round(t1 / DT)
    x[k0:k1, 0], x[k0:k1, 1] = q


def test_upright_hold_is_detected_at_its_start():
    x = _hanging(6.0)
    # upright from 1.3 s, angles wrapped by whole turns and inside the 0.1 rad tolerance
    _hold(x, 1.3, 4.0, q=(2 * np.pi + 0.09, -2 * np.pi - 0.09))
    m = swingup_metrics(x, DT)
    assert m["success"] is True
    assert m["swingup_time"] == pytest.approx(1.3, abs=1e-12)


def test_hold_must_last_the_full_hold_time():
    # rows k0 .. k0 + n span n * DT: n = 1000 rows after the first = exactly 2 s
    x = _hanging(6.0)
    k0 = 500
    x[k0 : k0 + 1000, 0] = 0.0  # spans 999 * DT < 2 s
    assert not swingup_metrics(x, DT)["success"]
    x[k0 + 1000, 0] = 0.0  # now spans 1000 * DT = 2 s
    m = swingup_metrics(x, DT)
    assert m["success"] and m["swingup_time"] == pytest.approx(k0 * DT)
    assert swingup_metrics(x, DT, hold=2.5)["swingup_time"] is None


def test_swing_through_the_top_is_not_a_swingup():
    # a full turn in 1 s: |q1| < 0.1 for ~32 ms only, then hanging; a real hold later
    t = np.arange(0.0, 6.0 + DT / 2, DT)
    x = _hanging(6.0)
    turn = t < 1.0
    x[turn, 0] = -np.pi + 2 * np.pi * t[turn]
    x[turn, 2] = 2 * np.pi
    assert np.any(Pendubot.is_upright(x))  # it does pass through the top
    assert not swingup_metrics(x, DT)["success"]
    _hold(x, 3.0, 5.5)
    assert swingup_metrics(x, DT)["swingup_time"] == pytest.approx(3.0)
    # one angle outside the tolerance: never upright
    y = _hanging(6.0)
    _hold(y, 1.0, 5.0, q=(0.0, 0.101))
    assert not swingup_metrics(y, DT)["success"]
    assert swingup_metrics(y, DT, tol=0.2)["swingup_time"] == pytest.approx(1.0)


def test_violation_is_measured_against_the_models_limits():
    x = _hanging(3.0)
    x[100, 2], x[200, 3] = -7.0, 4.5
    x[300, 3] = -4.75
    slow = Pendubot(dq_max=(6.0, 4.0))  # not the chapter-4 (7.8, 5)
    m = swingup_metrics(x, DT, slow)
    assert m["peak_dq1"] == 7.0 and m["peak_dq2"] == 4.75
    assert m["max_violation_dq1"] == pytest.approx(1.0)
    assert m["max_violation_dq2"] == pytest.approx(0.75)
    d = swingup_metrics(x, DT)  # default model: within (7.8, 5)
    assert d["max_violation_dq1"] == 0.0 and d["max_violation_dq2"] == 0.0
    # inputs against the model's input bounds
    weak = Pendubot(u_max=0.3)
    u = np.array([[0.1], [-0.35], [0.32]])
    assert swingup_metrics(x, DT, weak, inputs=u)["max_input_violation"] == pytest.approx(0.05)
    assert swingup_metrics(x, DT, inputs=u)["max_input_violation"] == 0.0
    assert m["max_input_violation"] is None  # not recorded


def test_the_goal_test_is_the_presets_and_the_envs():
    x = np.array([0.05, -0.099, 3.0, -3.0])
    far = np.array([0.05, 0.1, 0.0, 0.0])
    up = preset_for(Pendubot()).upright
    assert up(x) is True and up(far) is False
    assert PendubotEnv.is_upright(x) is True and up(far, tol=0.2) is True
    env = gym.make("nmpc_gym/Pendubot-v0")
    env.reset(seed=0, options={"state": [0.0, 0.0, 0.0, 0.0]})
    assert env.step(np.zeros(1, np.float32))[4]["upright"] is True
    env.reset(seed=0)
    assert env.step(np.zeros(1, np.float32))[4]["upright"] is False


def test_online_detector_equals_the_offline_metrics():
    rng = np.random.default_rng(3)
    x = _hanging(8.0)
    for t0 in (0.5, 2.0, 5.0):  # short holds, then a long one
        _hold(x, t0, t0 + (0.7 if t0 < 5 else 2.5))
    x[:, :2] += rng.uniform(-0.05, 0.05, size=(len(x), 2))
    det = UprightHold(Pendubot(), DT)
    k_done = next(k for k, row in enumerate(x) if det.update(row))
    assert det.swingup_time == swingup_metrics(x, DT)["swingup_time"]
    assert k_done == round(det.swingup_time / DT) + 1000
    det.reset()
    assert not det.success and det.swingup_time is None


def test_bad_inputs_raise():
    with pytest.raises(ValueError, match=r"shape \(T, 4\)"):
        swingup_metrics(np.zeros((5, 3)), DT)
    with pytest.raises(TypeError, match="upright"):  # not a swing-up robot
        swingup_metrics(np.zeros((5, 13)), DT, Crazyflie())
    for kw in ({"dt": 0.0}, {"dt": math.nan}, {"tol": 0.0}, {"hold": -1.0}):
        with pytest.raises(ValueError):
            UprightHold(Pendubot(), **{"dt": DT, **kw})
    with pytest.raises(TypeError, match="model"):
        evaluate_swingup(lambda o: 0, gym.make("CartPole-v1"), n_episodes=1)


def test_evaluate_swingup_reads_the_env_limits_and_is_seeded():
    def bang(o):
        return np.array([0.4 * np.sign(o[4] + 1e-9)], dtype=np.float32)

    kw = {"dq_max": (1.0, 1.5)}
    ev = evaluate_swingup(bang, n_episodes=2, seed=3, env_kwargs=kw, max_steps=60)
    again = evaluate_swingup(bang, n_episodes=2, seed=3, env_kwargs=kw, max_steps=60)
    assert [e.seed for e in ev.episodes] == [3, 4]
    assert [e.length for e in ev.episodes] == [60, 60]
    assert ev.summary() | {"wall_time": 0} == again.summary() | {"wall_time": 0}
    for e in ev.episodes:
        assert e.peak_dq1 > 1.0  # the pumping exceeds the lowered limit
        assert e.max_violation_dq1 == pytest.approx(e.peak_dq1 - 1.0)
        assert e.max_violation_dq2 == pytest.approx(max(e.peak_dq2 - 1.5, 0.0))
        assert not e.success and e.swingup_time is None
    assert ev.success_rate == 0.0 and ev.median_swingup_time is None


def _episode(seed: int, t_up: float | None, v2: float) -> EpisodeResult:
    return EpisodeResult(seed, t_up is not None, t_up, 8.0, 5.0 + v2, 0.2, v2, -1.0 * seed, 10)


def test_aggregate_and_strict_json(tmp_path):
    ev = SwingUpEvaluation.from_episodes(
        [_episode(0, 1.0, 0.0), _episode(1, None, 0.4), _episode(2, 3.0, 0.2)], 1.5
    )
    assert ev.success_rate == pytest.approx(2 / 3) and ev.n_episodes == 3
    assert ev.median_swingup_time == 2.0 and ev.max_swingup_time == 3.0
    assert ev.max_violation_dq2 == 0.4 and ev.mean_violation_dq2 == pytest.approx(0.2)
    assert ev.mean_return == -1.0 and ev.max_input_violation is None
    none = SwingUpEvaluation.from_episodes([_episode(0, None, 0.0)])
    assert none.median_swingup_time is None and none.max_swingup_time is None
    empty = SwingUpEvaluation.from_episodes([])
    assert empty.n_episodes == 0 and empty.success_rate == 0.0
    for d in (ev.to_dict(), none.summary(), empty.summary()):
        text = json.dumps(d, allow_nan=False)  # raises on NaN / inf
        assert "NaN" not in text and _strict(text) == d
    # the experiment writers: NaN/inf become null / empty cells, never 'NaN'
    p = write_json(tmp_path / "m.json", {"a": math.nan, "b": [math.inf, 1.0], "c": None})
    assert _strict(p.read_text()) == {"a": None, "b": [None, 1.0], "c": None}
    rows = [e.to_dict() for e in ev.episodes] + [{"seed": 9, "extra": math.nan}]
    lines = write_rows(tmp_path / "e.csv", rows).read_text().splitlines()
    assert lines[0].split(",") == [*EpisodeResult.__dataclass_fields__, "extra"]
    assert lines[2].split(",")[2] == "" and "nan" not in "".join(lines).lower()


def test_training_curve_limits_come_from_the_runs_env(tmp_path):
    from nmpc_gym.train.plot import plot_curve, velocity_limits

    run = tmp_path / "run"
    run.mkdir()
    (run / "evaluations.csv").write_text(
        "step,success_rate,peak_dq1,peak_dq2\n5000,0.0,12.0,20.0\n10000,0.5,9.0,7.0\n"
    )
    assert velocity_limits(run) is None  # no card: no limits guessed
    card = {"command": "x", "config": {"env_id": "nmpc_gym/Pendubot-v0",
                                       "env_kwargs": {"dq_max": [6.0, 4.0]}}}  # fmt: skip
    (run / "run.json").write_text(json.dumps(card))
    assert velocity_limits(run) == velocity_limits(run / "evaluations.csv") == (6.0, 4.0)
    pytest.importorskip("matplotlib")
    assert plot_curve(run).stat().st_size > 1000
