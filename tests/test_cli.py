"""The ``nmpc-gym`` command line: every subcommand has ``--help`` under its own name, every
option and experiment has a help line, and the JSON files are strict (``null``, no NaN)."""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import subprocess
import sys

import pytest

from nmpc_gym._json import dumps, jsonable
from nmpc_gym.benchmarks import BENCHMARKS
from nmpc_gym.cli import main


def _subcommands() -> list[str]:
    """The subcommands of ``nmpc-gym``, read from its parser (new ones are checked too)."""
    shown: list[argparse.ArgumentParser] = []
    original = argparse.ArgumentParser.print_help
    try:
        argparse.ArgumentParser.print_help = lambda self, file=None: shown.append(self)
        with contextlib.suppress(SystemExit):
            main(["--help"])
    finally:
        argparse.ArgumentParser.print_help = original
    (sub,) = [a for a in shown[0]._actions if isinstance(a, argparse._SubParsersAction)]
    return list(sub.choices)


#: every command line of the package that has a --help
COMMANDS = [
    [],
    *([name] for name in _subcommands()),
    *(["bench", name] for name in BENCHMARKS),
    *(["train", sub] for sub in ("ddpg", "ship", "select", "plot")),
]


def _help(argv: list[str], monkeypatch) -> tuple[str, list[argparse.ArgumentParser]]:
    """Run ``nmpc-gym ARGV --help`` in-process; return the text and the parsers printed."""
    shown: list[argparse.ArgumentParser] = []
    original = argparse.ArgumentParser.print_help

    def record(self, file=None):
        shown.append(self)
        return original(self, file)

    monkeypatch.setattr(argparse.ArgumentParser, "print_help", record)
    out = io.StringIO()
    with contextlib.redirect_stdout(out), pytest.raises(SystemExit) as exc:
        main([*argv, "--help"])
    assert exc.value.code == 0
    return out.getvalue(), shown


@pytest.mark.parametrize("argv", COMMANDS, ids=lambda a: " ".join(a) or "nmpc-gym")
def test_help_is_the_commands_own_and_every_option_is_explained(argv, monkeypatch):
    text, shown = _help(argv, monkeypatch)
    prog = " ".join(["nmpc-gym", *argv])
    assert text.startswith(f"usage: {prog} ") or text.startswith(f"usage: {prog}\n"), text[:200]
    assert len(shown) == 1
    missing = []
    for action in shown[0]._actions:
        if isinstance(action, argparse._HelpAction) or action.help == argparse.SUPPRESS:
            continue
        if isinstance(action, argparse._SubParsersAction):
            missing += [f"{prog} {c.dest}" for c in action._choices_actions if not c.help]
            continue
        if not action.help:
            missing.append(f"{prog} {'/'.join(action.option_strings) or action.dest}")
    assert not missing, f"options without help text: {missing}"


def test_bench_help_lists_every_shipped_benchmark_with_one_line(monkeypatch):
    text, _ = _help(["bench"], monkeypatch)
    for name in BENCHMARKS:
        line = next(ln for ln in text.splitlines() if ln.strip().startswith(name + " "))
        assert len(line.split(maxsplit=1)) == 2, line  # name and its summary


def test_train_help_outside_the_cli_names_the_module():
    """``python -m nmpc_gym.train --help`` (``__main__`` calls ``main()`` with its default prog)."""
    from nmpc_gym.train.cli import main as train_main

    out = io.StringIO()
    with contextlib.redirect_stdout(out), pytest.raises(SystemExit):
        train_main(["--help"])
    assert out.getvalue().startswith("usage: python -m nmpc_gym.train "), out.getvalue()[:100]


def test_experiment_names_have_help():
    from nmpc_gym.experiments import crazyflie, obstacles

    for package in (crazyflie, obstacles):
        for name, exp in package.EXPERIMENTS.items():
            assert len(exp.help) > 20, (name, exp.help)


# ------------------------------------------------------------------------ strict JSON
def _strict_loads(text: str):
    def reject(const):
        raise ValueError(f"not JSON: {const}")

    return json.loads(text, parse_constant=reject)


def test_dumps_writes_null_for_missing_values():
    import numpy as np

    data = {"nan": float("nan"), "inf": np.float64("inf"), "arr": np.array([1.0, np.nan]),
            "ok": np.float32(0.5), "n": np.int64(3), "flag": np.bool_(True)}  # fmt: skip
    assert _strict_loads(dumps(data)) == {
        "nan": None, "inf": None, "arr": [1.0, None], "ok": 0.5, "n": 3, "flag": True,
    }  # fmt: skip
    assert jsonable((1, float("-inf"))) == [1, None]


def test_benchmark_json_is_strict(tmp_path):
    path = tmp_path / "envs.json"
    proc = subprocess.run(
        [sys.executable, "-m", "nmpc_gym.cli", "bench", "envs", "--steps", "50", "--trials", "1",
         "--envs", "nmpc_gym/Pendubot-v0", "--json", str(path)],
        capture_output=True, text=True, cwd=tmp_path, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    data = _strict_loads(path.read_text())
    assert {r["env"] for r in data["results"]} == {"Acrobot-v1", "nmpc_gym/Pendubot-v0"}


def test_no_plain_json_dump_left_in_the_package():
    """Every file the package writes goes through nmpc_gym._json (or allow_nan=False)."""
    import re
    from pathlib import Path

    import nmpc_gym

    root = Path(nmpc_gym.__file__).parent
    offenders = []
    for f in root.rglob("*.py"):
        for i, line in enumerate(f.read_text().splitlines(), 1):
            if re.search(r"json\.dump\(", line) and "allow_nan=False" not in line:
                offenders.append(f"{f.relative_to(root)}:{i}")
            if ".write_text(json.dumps(" in line and "allow_nan=False" not in line:
                offenders.append(f"{f.relative_to(root)}:{i}")
    assert not offenders, offenders
