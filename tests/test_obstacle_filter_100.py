"""The obstacle-filter experiment's metrics (issue 12): the closest approach between samples.

A ball crossing the vehicle within one 15 ms period passes closer than any sample shows;
the experiment must report that approach (``min_distance_continuous``, what the env's
collision test uses) next to the sampled one, count its violation of ``d_C``, and draw
the figure from the JSON alone. No solver is built: the hover LQR flies.
"""

from __future__ import annotations

import json
import math

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("matplotlib")

import nmpc_gym  # noqa: F401  (registers the envs)
from nmpc_gym.experiments.obstacles import filtering
from nmpc_gym.experiments.obstacles.harness import Options
from nmpc_gym.experiments.obstacles.scenarios import START

SPEED = 20.0  # m/s: 0.3 m per period, the closest point halfway between two samples
OFFSET = 0.15  # m: lateral miss distance, between contact (0.11 m) and d_C (0.2 m)
TOL = 6e-3  # m: the seeded reset perturbs the start by a few mm


class _Scene(gym.Wrapper):
    """Replays one fixed scene at every reset (the experiment resets with a seed only)."""

    def __init__(self, env: gym.Env, scene: dict) -> None:
        super().__init__(env)
        self.scene = scene

    def reset(self, **kwargs):
        return self.env.reset(**kwargs, options={"scene": self.scene})


def _fly_by(env: gym.Env) -> dict:
    """A horizontal fly-by of one ball whose closest approach is at t = 10.5 dt."""
    dt, g = env.unwrapped.dt, env.unwrapped.g
    t_c = 10.5 * dt
    vz = 0.5 * g * t_c  # back at the start height at t_c
    origin = [START[0] - SPEED * t_c, START[1] + OFFSET, START[2]]
    return {"radius": 0.05, "throws": [{"t_throw": 0.0, "origin": origin,
                                        "velocity": [SPEED, 0.0, vz]}]}  # fmt: skip


@pytest.fixture()
def episode():
    env = gym.make("nmpc_gym/CrazyflieBalls-v0", reference=START, start=START, n_balls=1)
    env = _Scene(env, _fly_by(env))
    pol = filtering.HoverPolicy(env, START)
    base = env.unwrapped
    row = filtering._episode(env, lambda: env.step(pol.act_state(base.state)), 3, 25)
    yield env, row
    env.close()


def test_closest_approach_between_samples_is_reported(episode):
    env, row = episode
    dt = env.unwrapped.dt
    half = 0.5 * SPEED * dt
    sampled = math.hypot(half, OFFSET)  # 0.212 m at the samples either side
    assert not row["collision"] and row["crash"] == ""
    assert row["steps"] == 25
    # the samples stay outside d_C; the pass itself is 5 cm inside it
    assert row["min_distance"] == pytest.approx(sampled, abs=TOL)
    assert row["min_distance"] > filtering.OBSTACLE_CLEARANCE
    assert row["violation"] == 0.0
    assert row["min_distance_continuous"] == pytest.approx(OFFSET, abs=TOL)
    assert row["violation_continuous"] == pytest.approx(0.2 - OFFSET, abs=TOL)
    assert row["t_min_distance"] in (pytest.approx(10 * dt), pytest.approx(11 * dt))
    # a raw policy: no filter report, no QP paths
    assert row["fallbacks"] == 0 and row["qp_paths"] is None
    assert row["modified_fraction"] is None


def test_summary_json_and_figure_from_json(episode, tmp_path):
    _, row = episode
    tag = {"env": "CrazyflieBalls-v0", "policy": "hover", "contact_distance": 0.11}
    rows = [
        {**tag, "filter": "none", **row},
        {**tag, "filter": "lcl", **row, "seed": 3, "collision": True, "crash": "collision"},
    ]
    cases = [("nmpc_gym/CrazyflieBalls-v0", "hover")]
    data = filtering._write(Options(tmp_path), rows, cases, 1, 2)
    by = {s["filter"]: s for s in data["summary"]}
    assert by["none"]["violations"] == 0 and by["none"]["violations_continuous"] == 1
    assert by["none"]["min_distance_continuous_min"] == pytest.approx(OFFSET, abs=TOL)
    assert by["none"]["collisions"] == 0 and by["lcl"]["collision_seeds"] == [3]
    assert by["none"]["loop_max_ms"] >= by["none"]["loop_p99_ms_median"]
    saved = json.loads((tmp_path / "filter.json").read_text())
    assert saved["episodes_completed"] == 1 and not saved["complete"]
    assert saved["cases"] == [list(c) for c in cases]
    (tmp_path / "filter.png").unlink()
    png = filtering.render(tmp_path)
    assert png.exists() and png.stat().st_size > 10_000
    header = (tmp_path / "filter.csv").read_text().splitlines()[0].split(",")
    assert {"min_distance_continuous", "violation_continuous", "qp_paths"} <= set(header)
    assert np.isfinite(saved["summary"][0]["min_distance_min"])
