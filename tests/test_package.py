"""Package-level behaviour: registration, CLI, README/CI consistency."""

from __future__ import annotations

import importlib
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import pytest

import nmpc_gym
from nmpc_gym._registration import ENV_IDS, register_envs

ROOT = Path(__file__).resolve().parent.parent


def test_envs_registered_idempotently():
    for env_id in ENV_IDS:
        assert env_id in gym.registry
    before = dict(gym.registry)
    register_envs()
    importlib.reload(nmpc_gym)
    assert set(gym.registry) == set(before)


def test_pendubot_makes_through_gym():
    env = gym.make("nmpc_gym/Pendubot-v0")
    obs, _info = env.reset(seed=0)
    assert obs.shape == (6,)
    assert env.spec.max_episode_steps == 500
    assert env.unwrapped.dt == pytest.approx(0.02)
    env.close()


def test_cli_help_lists_subcommands():
    out = subprocess.run(
        [sys.executable, "-m", "nmpc_gym.cli", "--help"], capture_output=True, text=True, check=True
    ).stdout
    for cmd in ("demo", "train", "bench"):
        assert cmd in out


def test_ci_runs_readme_test_command():
    readme = (ROOT / "README.md").read_text()
    lines = readme.splitlines()
    i = lines.index("<!-- test-command -->")
    cmd = lines[i + 2]
    assert "pytest" in cmd and "torch==2.13.0" in cmd
    assert "test-command" in (ROOT / ".ci" / "run").read_text()
    # The README opens with exactly the two set-up commands (main job first).
    blocks = [ln for ln in lines if ln.startswith("python3 -m venv")]
    assert len(blocks) >= 2 and blocks[1] == cmd


def test_readme_python_example_runs():
    readme = (ROOT / "README.md").read_text()
    start = readme.index("```python\n") + len("```python\n")
    code = readme[start : readme.index("```", start)]
    namespace: dict = {}
    exec(compile(code, "README.md", "exec"), namespace)
    info = namespace["info"]["safety_filter"]
    assert info["qp_status"] == "success"
    assert abs(info["applied"][0]) <= 0.4
