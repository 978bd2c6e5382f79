"""Plot a training curve (``evaluations.csv``): success rate and peak joint velocities.

``python -m nmpc_gym.train plot RUN_DIR [--out curve.png]`` (needs matplotlib:
``pip install nmpc_gym[viz]``).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

__all__ = ["plot_curve", "read_curve", "velocity_limits"]


def read_curve(path: str | Path) -> list[dict[str, float | None]]:
    """Rows of an ``evaluations.csv`` (a run directory or the file itself), as floats."""
    p = Path(path)
    if p.is_dir():
        p = p / "evaluations.csv"
    rows = []
    with open(p, newline="") as f:
        for r in csv.DictReader(f):
            rows.append({k: (float(v) if v not in ("", "None") else None) for k, v in r.items()})
    return rows


def _card_env(card: dict[str, Any]) -> tuple[str, dict[str, Any]] | None:
    """``(env_id, env_kwargs)`` of a policy card or ``run.json`` (``None`` if absent)."""
    for d in (card, card.get("config"), card.get("hyperparameters")):
        if isinstance(d, dict) and isinstance(d.get("env_id"), str):
            return d["env_id"], dict(d.get("env_kwargs") or {})
    return None


def velocity_limits(path: str | Path) -> tuple[float, ...] | None:
    """The joint-velocity limits [rad/s] of the env a curve was trained on.

    Read from the model of the env in the run's card (``policy.json`` or ``run.json``
    next to ``evaluations.csv``; ``NAME.json`` next to a shipped ``NAME.curve.csv``):
    the upper bounds of its ``state_limits``. ``None`` without a card.
    """
    p = Path(path)
    folder, csv_file = (p, p / "evaluations.csv") if p.is_dir() else (p.parent, p)
    stem = csv_file.name.removesuffix(".curve.csv")
    for card_path in (folder / "policy.json", folder / "run.json", folder / f"{stem}.json"):
        if card_path.is_file():
            env = _card_env(json.loads(card_path.read_text()))
            if env is not None:
                break
    else:
        return None
    import gymnasium as gym

    import nmpc_gym

    gym.register_envs(nmpc_gym)
    e = gym.make(env[0], **env[1])
    try:
        return tuple(float(v) for v in e.unwrapped.model.state_limits.ub)
    finally:
        e.close()


def plot_curve(
    path: str | Path, out: str | Path | None = None, dq_max: tuple[float, ...] | None = None
) -> Path:
    """Plot success rate and peak ``|dq1|``, ``|dq2|`` against training steps.

    Args:
        path: run directory or ``evaluations.csv``.
        out: PNG path (default: ``curve.png`` next to the CSV).
        dq_max: velocity limits drawn as dashed lines [rad/s]; default: the model's of
            the run's env (:func:`velocity_limits`), none without a card.

    Returns:
        The PNG path.
    """
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:  # pragma: no cover - optional dependency
        raise ImportError("plotting needs matplotlib: pip install 'nmpc_gym[viz]'") from exc
    rows = read_curve(path)
    p = Path(path)
    out = Path(out) if out is not None else (p if p.is_dir() else p.parent) / "curve.png"
    steps = [r["step"] for r in rows]
    fig, (a1, a2) = plt.subplots(2, 1, sharex=True, figsize=(7, 5))
    a1.plot(steps, [r["success_rate"] for r in rows], "o-", ms=3, label="policy alone")
    if rows and rows[0].get("lqr_success_rate") is not None:
        a1.plot(steps, [r["lqr_success_rate"] for r in rows], "s--", ms=3,
                label="with LQR switch")  # fmt: skip
        a1.legend()
    a1.set_ylabel("success rate")
    a1.set_ylim(-0.05, 1.05)
    a1.grid(alpha=0.3)
    if dq_max is None:
        dq_max = velocity_limits(path)
    for i, (key, c) in enumerate((("peak_dq1", "C0"), ("peak_dq2", "C1"))):
        name = key.removeprefix("peak_")
        a2.plot(steps, [r[key] for r in rows], "o-", ms=3, color=c, label=f"max |{name}|")
        if dq_max is not None:
            a2.axhline(dq_max[i], color=c, ls="--", lw=1, label=f"{name} limit")
    a2.set_ylabel("peak velocity [rad/s]")
    a2.set_xlabel("training steps")
    a2.legend(ncol=2, fontsize="small")
    a2.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
