"""The examples and the shipped benchmarks run, and print what they claim.

Each example runs with ``--quick`` in a subprocess (as a user would run it, from another
folder); the assertions read its printed numbers.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"
NUM = r"([0-9.]+)"


def _run(args: list[str], cwd: Path, timeout: float = 600) -> str:
    proc = subprocess.run(
        [sys.executable, *args], cwd=cwd, capture_output=True, text=True, timeout=timeout
    )
    assert proc.returncode == 0, f"{args} failed:\n{proc.stdout}\n{proc.stderr}"
    return proc.stdout


def _rows(out: str, pattern: str) -> dict[str, tuple[float, ...]]:
    rows = {m.group(1): tuple(map(float, m.groups()[1:])) for m in re.finditer(pattern, out, re.M)}
    assert rows, f"no result rows in:\n{out}"
    return rows


def test_cartpole_example_keeps_the_cart_on_the_track(tmp_path):
    """examples/cartpole: one model module + one preset module; the filter holds the limits."""
    out = _run([str(EXAMPLES / "cartpole" / "run.py"), "--quick"], tmp_path)
    # the registered preset reached the filter (N = 25, not the generic 10)
    assert "SafetyFilter(cartpole, action filter, N=25" in out, out
    rows = _rows(
        out,
        rf"^(\w+)\s+peak \|p\| = {NUM} m \(limit {NUM}\)\s+peak \|dp\| = {NUM} m/s \(limit {NUM}\)",
    )
    p_raw, p_max, v_raw, v_max = rows["raw"]
    p_f, _, v_f, _ = rows["filtered"]
    assert p_raw > 2 * p_max and v_raw > 2 * v_max, out  # the raw env leaves the track
    assert p_f <= 1.01 * p_max and v_f <= 1.01 * v_max, out  # soft limits: 1 % slack


def test_external_loop_example_holds_the_velocity_limits(tmp_path):
    """examples/external_loop.py: SafetyFilter without Gymnasium, Pendubot, bang-bang."""
    out = _run([str(EXAMPLES / "external_loop.py"), "--quick"], tmp_path)
    rows = _rows(
        out,
        rf"^([\w.-]+)\s+peak \|dq1\| = {NUM} rad/s \(limit {NUM}\)\s+"
        rf"peak \|dq2\| = {NUM} rad/s \(limit {NUM}\)",
    )
    r1, l1, r2, l2 = rows["raw"]
    assert (l1, l2) == (7.8, 5.0)
    assert r1 > 2 * l1 and r2 > 2 * l2, out
    f1, _, f2, _ = rows["lookahead"]
    assert f1 <= 1.01 * l1 and f2 <= 1.01 * l2, out


def test_sb3_then_filter_example_holds_the_limits_of_a_barely_trained_agent(tmp_path):
    """examples/sb3_then_filter.py: PPO (1024 steps, normalised actions), raw vs filtered."""
    out = _run([str(EXAMPLES / "sb3_then_filter.py"), "--quick"], tmp_path)
    rows = _rows(
        out,
        rf"^(\w+)\s+peak \|dq1\| = {NUM} rad/s \(limit {NUM}\)\s+"
        rf"peak \|dq2\| = {NUM} rad/s \(limit {NUM}\)\s+return = (-?[0-9.]+)",
    )
    r1, l1, r2, l2, _ = rows["raw"]
    assert (l1, l2) == (7.8, 5.0)
    assert max(r1 / l1, r2 / l2) > 1.5, out  # the agent knows nothing of the limits
    f1, _, f2, _, _ = rows["filtered"]
    assert f1 <= 1.01 * l1 and f2 <= 1.01 * l2, out
    changed = int(re.search(r"\[(\d+)/500 actions changed\]", out).group(1))
    assert changed > 0, out


def test_shipped_policy_example_swings_up_alone_and_filtered(tmp_path):
    """examples/shipped_policy.py: load_policy == SB3 predict; the filter holds the limits."""
    out = _run([str(EXAMPLES / "shipped_policy.py"), "--quick"], tmp_path)
    diff = float(re.search(r"\|pi\(obs\) - SB3 predict\| = ([0-9.e+-]+) N m", out).group(1))
    assert diff < 1e-5, out
    rows = _rows(
        out,
        rf"^(\w+)\s+upright at {NUM} s\s+peak \|dq1\| = {NUM} rad/s \(limit {NUM}\)\s+"
        rf"peak \|dq2\| = {NUM} rad/s \(limit {NUM}\)",
    )
    t_pol, p1, l1, p2, l2 = rows["policy"]
    t_f, f1, _, f2, _ = rows["filtered"]
    assert t_pol < 1.5 and t_f < 1.5, out  # both swing up within the quick episode
    assert p1 > l1 and p2 > l2, out  # the unshaped policy breaks both limits alone
    assert f1 <= 1.01 * l1 and f2 <= 1.01 * l2, out


def test_crazyflie_random_example_filter_prevents_the_crashes(tmp_path):
    """examples/crazyflie_random.py: uniformly random rotor speeds, raw vs filtered."""
    out = _run([str(EXAMPLES / "crazyflie_random.py"), "--quick"], tmp_path)
    rows = _rows(
        out,
        rf"^(\w+)\s+crashed (\d+)/(\d+) \([a-z, -]+\)\s+peak tilt = {NUM} deg\s+"
        rf"peak speed = {NUM} m/s\s+min z = {NUM} m",
    )
    crashed, episodes, *_ = rows["raw"]
    assert crashed == episodes == 2, out
    crashed_f, _, tilt_f, speed_f, z_f = rows["filtered"]
    assert crashed_f == 0, out
    assert tilt_f <= 45 * 1.02 and speed_f <= 2 * 1.02 and z_f >= 0.15, out  # the envelope


# ------------------------------------------------------------------ nmpc-gym bench


def test_bench_help_lists_the_shipped_benchmarks(tmp_path):
    out = _run(["-m", "nmpc_gym.cli", "bench", "--help"], tmp_path)
    for name in ("rti", "envs", "rollout"):
        assert re.search(rf"^\s+{name}\s+\S", out, re.M), out


@pytest.mark.parametrize("name", ["rti", "envs", "rollout"])
def test_bench_help_is_the_benchmarks_own(tmp_path, name):
    out = _run(["-m", "nmpc_gym.cli", "bench", name, "--help"], tmp_path)
    assert out.startswith(f"usage: nmpc-gym bench {name} "), out


def test_bench_envs_runs_in_process(tmp_path):
    out = _run(
        ["-m", "nmpc_gym.cli", "bench", "envs", "--steps", "200", "--trials", "1",
         "--envs", "nmpc_gym/Pendubot-v0"],
        tmp_path,
    )  # fmt: skip
    rows = _rows(out, rf"^(\S+)\s+{NUM}\s+{NUM}\s+{NUM}\s+{NUM}\s+{NUM}$")
    assert set(rows) == {"Acrobot-v1", "nmpc_gym/Pendubot-v0"}, out
    assert rows["Acrobot-v1"][-1] == 1.0  # the ratio against the baseline of the same run


def test_bench_rti_runs_in_process(tmp_path):
    out = _run(
        ["-m", "nmpc_gym.cli", "bench", "rti", "--robot", "pendubot",
         "--backends", "daqp_condensed", "--steps", "100"],
        tmp_path,
    )  # fmt: skip
    assert re.search(r"^pendubot\s+10 daqp_condensed", out, re.M), out
    assert "ratio = IPOPT / RTI median" in out
