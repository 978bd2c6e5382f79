"""Ship a trained run as a package reference policy.

``python -m nmpc_gym.train ship RUN_DIR NAME`` copies the run's ``best_model.zip``,
its ``policy.json`` card (with ``name`` set) and its training curve
(``evaluations.csv``) to ``nmpc_gym/policies/data/NAME.{zip,json,curve.csv}``, where
:func:`nmpc_gym.policies.load_policy` finds them.
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

from nmpc_gym._json import dumps as json_dumps

__all__ = ["ship_policy"]


def ship_policy(run_dir: str | Path, name: str, data_dir: str | Path | None = None) -> Path:
    """Copy a run's best model, card and curve into the policy data directory.

    Args:
        run_dir: output directory of a ``python -m nmpc_gym.train ddpg`` run.
        name: registry name (lower case, digits and dashes), e.g. ``"pendubot-ddpg"``.
        data_dir: destination (default: the package's ``policies/data``).

    Returns:
        The path of the shipped zip.
    """
    if not re.fullmatch(r"[a-z0-9][a-z0-9-]*", name):
        raise ValueError(
            f"ship_policy: name must be lower case letters, digits and dashes, got {name!r}"
        )
    run = Path(run_dir)
    for f in ("best_model.zip", "policy.json"):
        if not (run / f).exists():
            raise FileNotFoundError(f"ship_policy: {run / f} not found (is {run} a finished run?)")
    if data_dir is None:
        from nmpc_gym.policies.registry import DATA_DIR

        data_dir = DATA_DIR
    dst = Path(data_dir)
    dst.mkdir(parents=True, exist_ok=True)
    card = json.loads((run / "policy.json").read_text())
    card["name"] = name
    shutil.copyfile(run / "best_model.zip", dst / f"{name}.zip")
    (dst / f"{name}.json").write_text(json_dumps(card) + "\n")
    if (run / "evaluations.csv").exists():
        shutil.copyfile(run / "evaluations.csv", dst / f"{name}.curve.csv")
    return dst / f"{name}.zip"
