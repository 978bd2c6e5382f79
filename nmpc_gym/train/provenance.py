"""Provenance records of a run: portable paths and commands, versions, the parent run.

Cards (``policy.json``) and ``run.json`` carry no absolute path of the machine a policy
was trained on: a file inside the package (e.g. a shipped policy used as ``init_from``)
is recorded relative to the package's parent (``nmpc_gym/policies/data/...``, as in a
checkout), any other path relative to the working directory, so the recorded command
reproduces the run from the root of a fresh clone.
"""

from __future__ import annotations

import json
import os
import platform
import shlex
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import nmpc_gym

__all__ = ["git_commit", "parent_record", "portable_command", "portable_path", "versions"]

_PACKAGE = Path(nmpc_gym.__file__).resolve().parent


def portable_path(path: str | os.PathLike[str], cwd: str | os.PathLike[str] | None = None) -> str:
    """``path`` without the machine's absolute prefix.

    A relative path is returned as given; an absolute one inside the ``nmpc_gym`` package
    relative to the package's parent directory, any other relative to ``cwd`` (default:
    the working directory).

    >>> portable_path("runs/ddpg")
    'runs/ddpg'
    >>> portable_path("/work/runs/a/best_model.zip", cwd="/work")
    'runs/a/best_model.zip'
    """
    if not os.path.isabs(path):
        return str(path)
    p = Path(os.path.normpath(path))
    if _inside_package(p):
        return p.resolve().relative_to(_PACKAGE.parent).as_posix()
    try:
        return Path(os.path.relpath(p, Path.cwd() if cwd is None else cwd)).as_posix()
    except ValueError:  # on another drive (Windows)
        return p.name


def _inside_package(p: Path) -> bool:
    try:
        p.resolve().relative_to(_PACKAGE)
    except ValueError:
        return False
    return True


def portable_command(command: str, cwd: str | os.PathLike[str] | None = None) -> str:
    """``command`` with every absolute-path argument (``/x``, ``--flag=/x``) made portable.

    >>> portable_command("nmpc-gym train ddpg --out /work/runs/a --init-from=/work/b.zip", "/work")
    'nmpc-gym train ddpg --out runs/a --init-from=b.zip'
    """
    out = []
    for tok in shlex.split(command):
        flag, eq, value = tok.partition("=")
        if eq and flag.startswith("-") and os.path.isabs(value):
            tok = f"{flag}={portable_path(value, cwd)}"
        elif os.path.isabs(tok):
            tok = portable_path(tok, cwd)
        out.append(tok)
    return shlex.join(out)


def parent_record(init_from: str | None) -> dict[str, Any] | None:
    """The card (or ``run.json``) of the run that wrote ``init_from``, if it can be found
    (without its curve; its ``file`` and recorded command portable)."""
    if init_from is None:
        return None
    p = Path(init_from).resolve()
    for d in (p.parent, p.parent.parent):
        for name in ("policy.json", "run.json"):
            f = d / name
            if f.exists():
                rec = json.loads(f.read_text())
                rec.pop("curve", None)
                if isinstance(rec.get("command"), str):
                    rec["command"] = portable_command(rec["command"])
                return {"file": portable_path(f), **rec}
    return None


def versions() -> dict[str, str]:
    """Versions of Python and the libraries a run depends on."""
    import stable_baselines3
    import torch

    return {
        "python": platform.python_version(),
        "nmpc_gym": nmpc_gym.__version__,
        "stable_baselines3": stable_baselines3.__version__,
        "torch": torch.__version__,
        "gymnasium": gym.__version__,
        "numpy": np.__version__,
    }


def git_commit() -> dict[str, Any] | None:
    """``{"commit": HEAD, "dirty": bool}`` of the checkout the package runs from (``dirty``:
    tracked files under ``nmpc_gym/`` differ from HEAD), ``None`` outside a git checkout."""
    import subprocess

    root = _PACKAGE.parent
    try:
        head = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"],
            capture_output=True, text=True, timeout=10, check=True,
        ).stdout.strip()  # fmt: skip
        diff = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no", "--",
             "nmpc_gym"],
            capture_output=True, text=True, timeout=10, check=True,
        ).stdout.strip()  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return None
    return {"commit": head, "dirty": bool(diff)} if head else None
