"""The documentation site builds with ``mkdocs build --strict`` and its generated pages
carry what the package says (spaces, ids, experiments), not copies."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "docs"))


def test_doctests_are_fenced_and_roles_become_code():
    from griffe_doctest import fence_doctests, rst_to_md

    text = 'Example:\n    >>> x = {"a": [1]}\n    >>> x["a"][0]\n    1\n\nAfter.'
    assert fence_doctests(text).split("\n") == [
        "Example:", "    ```python", '    >>> x = {"a": [1]}', '    >>> x["a"][0]', "    1",
        "    ```", "", "After.",
    ]  # fmt: skip
    assert rst_to_md(":class:`~nmpc_gym.models.Model` and ``dt``") == "`Model` and `dt`"
    assert rst_to_md(":meth:`Pendubot.is_upright <nmpc_gym.models.Pendubot.is_upright>`") == (
        "`Pendubot.is_upright`"
    )


def test_env_pages_are_generated_from_the_envs():
    pytest.importorskip("mkdocs")
    import gymnasium as gym
    import hooks

    import nmpc_gym

    gym.register_envs(nmpc_gym)
    page = hooks.env_page("nmpc_gym/MikroKopter-v0")
    env = gym.make("nmpc_gym/MikroKopter-v0")
    assert page.startswith("# nmpc_gym/MikroKopter-v0\n")
    assert f"| action space | `{env.action_space}` |" in page  # the actual space
    assert "| action space, `normalize_actions=True` | `Box(-1.0, 1.0, (4,), float32)` |" in page
    assert f"| control period `dt` | {env.unwrapped.dt:g} s" in page
    assert "`rotor_limit_exceeded`" in page  # an info key of an actual step
    assert "## Rewards" in page and "``" not in page  # the docstring, in Markdown
    pages = hooks.all_pages()
    from nmpc_gym._registration import ENV_IDS
    from nmpc_gym.experiments import crazyflie, obstacles

    assert {f"envs/{i.split('/')[1].lower()}.md" for i in ENV_IDS} <= set(pages)
    for name in crazyflie.EXPERIMENTS:
        assert f"nmpc-gym crazyflie {name} --out" in pages[f"experiments/crazyflie/{name}.md"]
    for name in obstacles.EXPERIMENTS:
        assert f"experiments/obstacles/{name}.md" in pages
    assert pages["index.md"].startswith("# nmpc_gym")  # the README


def test_mkdocs_build_strict(tmp_path):
    """``mkdocs build --strict``: no broken link, no docstring the API pages cannot render."""
    pytest.importorskip("mkdocs")
    pytest.importorskip("material")
    pytest.importorskip("mkdocstrings_handlers.python")
    site = tmp_path / "site"
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    proc = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "-q", "-d", str(site)],
        cwd=ROOT, capture_output=True, text=True, timeout=600, env=env,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    for page in ("index.html", "envs/pendubot-v0/index.html", "experiments/swingup/index.html",
                 "experiments/crazyflie/delay/index.html", "api/envs/index.html"):  # fmt: skip
        assert (site / page).exists(), page
    shipped = sorted((ROOT / "docs/figures/crazyflie").glob("delay*.png"))
    if shipped:  # the experiment page shows the shipped figure, and the file is in the site
        page = (site / "experiments/crazyflie/delay/index.html").read_text()
        assert 'src="../../../figures/crazyflie/delay.png"' in page
        assert (site / "figures/crazyflie/delay.png").exists()
    api = (site / "api/envs/index.html").read_text()
    assert "reward_and_done" in api and "check_reset_options" in api  # the documented hooks
