"""Architecture: the import contracts of pyproject.toml, and imports without side effects."""

from __future__ import annotations

import importlib.util
import json
import re
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _lint_imports() -> str:
    if importlib.util.find_spec("importlinter") is None:
        pytest.skip("import-linter is not installed (pip install -e '.[test]')")
    exe = Path(sys.executable).with_name("lint-imports")
    found = str(exe) if exe.exists() else shutil.which("lint-imports")
    if found is None:
        pytest.skip("import-linter is installed but its lint-imports command is not on PATH")
    return found


def test_import_contracts_kept():
    """`lint-imports` (layers, models leaf, engine robot-agnostic, envs, cli) passes."""
    proc = subprocess.run(
        [_lint_imports(), "--no-cache", "--no-logo"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, f"import contracts broken:\n{out}"
    m = re.search(r"Contracts: (\d+) kept, (\d+) broken", out)
    assert m is not None, out
    assert int(m.group(1)) >= 5 and int(m.group(2)) == 0, out


_RECORD = """
import importlib, json, pkgutil, sys, warnings

calls = []
for _name in ("filterwarnings", "simplefilter", "resetwarnings"):
    def _rec(*a, _f=getattr(warnings, _name), _n=_name, **k):
        calls.append([_n, sys._getframe(1).f_globals.get("__name__", "?")])
        return _f(*a, **k)
    setattr(warnings, _name, _rec)
"""


def _run(code: str) -> dict:
    proc = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_import_leaves_warning_filters_unchanged():
    """``import nmpc_gym`` and the engine leave the user's global warning filters unchanged.

    The third-party modules they load (numpy, scipy.sparse, gymnasium, ...) are imported
    first, in the same order: their own import-time filters are not the package's.
    """
    light = "import nmpc_gym, nmpc_gym.nmpc, nmpc_gym.safety, nmpc_gym.presets, nmpc_gym.wrappers"
    deps = _run(
        f"""
        import json, sys
        {light}
        print(json.dumps([m for m in sys.modules if m.split(".")[0] != "nmpc_gym"]))
        """
    )
    res = _run(
        f"""
        import importlib, json, warnings
        for m in {deps!r}:
            try:
                importlib.import_module(m)
            except Exception:
                pass
        before = [repr(f) for f in warnings.filters]
        {light}
        after = [repr(f) for f in warnings.filters]
        added = [f for f in after if f not in before]
        print(json.dumps({{"added": added, "same": before == after}}))
        """
    )
    assert res["same"], f"filters added by importing nmpc_gym: {res['added']}"


def test_no_module_sets_warning_filters_at_import():
    """No module of the package calls warnings.filterwarnings/simplefilter when imported."""
    res = _run(
        _RECORD
        + """
import nmpc_gym
failed = {}
for m in pkgutil.walk_packages(nmpc_gym.__path__, "nmpc_gym."):
    try:
        importlib.import_module(m.name)
    except Exception as exc:  # reported below
        failed[m.name] = repr(exc)
ours = [c for c in calls if c[1].split(".")[0] == "nmpc_gym"]
print(json.dumps({"ours": ours, "failed": failed}))
"""
    )
    assert res["ours"] == [], f"modules that set warning filters at import: {res['ours']}"
    assert res["failed"] == {}, f"modules that fail to import: {res['failed']}"
