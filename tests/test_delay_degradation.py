"""``nmpc-gym crazyflie delay-degradation`` (issue 9, item 4): the uncompensated NMPC's
step response over the RTT for the thesis weights and larger input weights."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from nmpc_gym.experiments.crazyflie.delay_degradation import (
    QUICK_ALTERNATIVE_SCALE,
    scaled_weights,
)
from nmpc_gym.presets.crazyflie import crazyflie_weights


def check_delay_degradation(data, rows):
    """The quick run's numbers (N = 20, 2 s, RTT 0 and 2 periods): the thesis weights fly
    without delay and crash at 30 ms; the x30 input weight still flies at 30 ms."""
    res = {(r["input_scale"], r["rtt_periods"]): r for r in data["results"]}
    assert set(res) == {(1.0, 0), (1.0, 2), (QUICK_ALTERNATIVE_SCALE, 0),
                        (QUICK_ALTERNATIVE_SCALE, 2)}  # fmt: skip
    thesis0, thesis2 = res[(1.0, 0)], res[(1.0, 2)]
    assert thesis0["status"] == "stable" and thesis0["max_overshoot_pct"] < 5.0  # measured 2.1
    assert thesis2["crashed"] and thesis2["status"] == "crashed"
    alt2 = res[(QUICK_ALTERNATIVE_SCALE, 2)]
    assert not alt2["crashed"] and alt2["max_overshoot_pct"] < 30.0  # measured 16.7
    # a larger input weight buys delay margin with a slower, less damped response
    assert res[(QUICK_ALTERNATIVE_SCALE, 0)]["max_overshoot_pct"] > thesis0["max_overshoot_pct"]
    assert data["limits"]["moderate/thesis 5.4.3"]["first_crash_rtt_periods"] == 2
    assert data["limits"]["moderate/input weight x30"]["first_crash_rtt_periods"] is None
    assert data["alternative_scale"] == QUICK_ALTERNATIVE_SCALE
    # the linearised loop at hover agrees: unstable at 2 periods with the thesis weights
    rho = data["linear_spectral_radius"]
    assert rho["thesis 5.4.3"]["2"] > 1.05  # measured 1.135
    assert rho["input weight x30"]["2"] < 1.0 + 1e-6
    assert abs(rho["thesis 5.4.3"]["0"] - 1.0) < 1e-6  # the neutral quaternion-norm mode
    by = {(float(r["input_scale"]), float(r["rtt_periods"])): r for r in rows}
    assert by[(1.0, 2.0)]["status"] == "crashed" and by[(1.0, 2.0)]["max_overshoot_pct"] == ""
    for key in ("overshoot_x_pct", "oscillations", "settling_s", "rmse", "input_weight"):
        assert key in rows[0]
    assert float(by[(QUICK_ALTERNATIVE_SCALE, 2.0)]["input_weight"]) == pytest.approx(1.8)


def test_scaled_weights_scale_only_the_input_block():
    W, W_N = crazyflie_weights()
    W2, W2_N = scaled_weights(1000.0)
    nx = W_N.shape[0]
    np.testing.assert_array_equal(W2[:nx, :nx], W[:nx, :nx])
    np.testing.assert_array_equal(W2_N, W_N)
    np.testing.assert_allclose(np.diag(W2)[nx:], 60.0)  # 6e-2 per krpm^2 x 1000
    np.testing.assert_array_equal(scaled_weights(1.0)[0], W)


def test_delay_degradation_quick(tmp_path):
    from nmpc_gym.experiments.crazyflie import run_experiment

    data = run_experiment(
        "delay-degradation", tmp_path, quick=True, codegen=False, show_progress=False
    )
    for ext in ("png", "json", "csv"):
        assert (tmp_path / f"delay-degradation.{ext}").stat().st_size > 0

    def no_constant(name):
        raise ValueError(f"non-strict JSON constant {name}")

    text = (tmp_path / "delay-degradation.json").read_text(encoding="utf-8")
    strict = json.loads(text, parse_constant=no_constant)
    assert strict["experiment"] == "delay-degradation" and strict["quick"] is True
    with (tmp_path / "delay-degradation.csv").open(encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    check_delay_degradation(strict, rows)
    assert len(data["results"]) == 4
