"""The chapter-4 experiment: DDPG reference + NMPC safety filter + LQR (short runs)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from nmpc_gym.experiments.swingup import (
    DEFAULT_POLICY,
    VARIANTS,
    format_table,
    main,
    run_variant,
)
from nmpc_gym.policies import available_policies

POLICY = DEFAULT_POLICY


@pytest.fixture(scope="module")
def policy_name() -> str:
    assert POLICY in available_policies()
    return POLICY


@pytest.mark.parametrize("variant", ["thesis-l2", "thesis-l1"])
def test_filtered_swingup_succeeds_within_the_limits(policy_name, variant):
    summary, episodes, _ = run_variant(variant, seeds=[0, 1], policy=policy_name, t_max=6.0)
    assert summary["success_rate"] == 1.0, [e.seed for e in episodes if not e.success]
    assert summary["max_input_violation"] == 0.0
    assert summary["fallbacks"] == 0
    # The policy alone breaks the dq2 bound by several rad/s; the filter keeps it
    # within a small fraction of a rad/s (thesis: ~1 rad/s).
    assert summary["max_violation_dq2"] < 0.1
    assert summary["max_violation_dq1"] < 0.1
    if variant == "thesis-l1":  # the exact penalty
        assert summary["max_violation_dq2"] < 1e-3


def test_policy_alone_breaks_the_bounds(policy_name):
    summary, _, _ = run_variant("policy", seeds=[0], policy=policy_name, t_max=6.0)
    assert summary["success_rate"] == 1.0
    assert summary["max_violation_dq2"] > 1.0


def test_command_writes_its_outputs(tmp_path, policy_name):
    out = tmp_path / "swing"
    rc = main(["--episodes", "1", "--variants", "policy", "thesis-l1", "--t-max", "5",
               "--out", str(out), "--policy", policy_name])  # fmt: skip
    assert rc == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert [v["variant"] for v in metrics["variants"]] == ["policy", "thesis-l1"]
    assert (out / "episodes.csv").read_text().count("\n") == 3
    for name in ("swingup.png", "swingup_policy.png", "swingup_thesis-l1.png"):
        assert (out / name).stat().st_size > 10_000
    assert "thesis-l1" in (out / "table.txt").read_text()


def test_unknown_variant_is_rejected():
    with pytest.raises(ValueError, match="unknown variant"):
        run_variant("nope", seeds=[0])


def test_table_formats_nan_free_rows():
    s = {"variant": "x", "success_rate": 0.5, "swingup_time_median": float("nan"),
         "max_violation_dq1": 0.0, "max_violation_dq2": 1.0, "mean_violation_dq2": 0.5,
         "max_input_violation": 0.0, "fallbacks": 0,
         "solve_us": {"median": np.nan, "p99": np.nan, "max": np.nan},
         "loop_us": {"median": 10.0}}  # fmt: skip
    table = format_table([s])
    assert "50%" in table and "nan" in table
    assert set(VARIANTS) >= {"policy", "thesis-l2", "thesis-l1"}
