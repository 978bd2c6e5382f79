"""Plot a training curve (``evaluations.csv``): success rate and peak joint velocities.

``python -m nmpc_gym.train plot RUN_DIR [--out curve.png]`` (needs matplotlib:
``pip install nmpc_gym[viz]``).
"""

from __future__ import annotations

import csv
from pathlib import Path

__all__ = ["plot_curve", "read_curve"]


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


def plot_curve(
    path: str | Path, out: str | Path | None = None, dq_max: tuple[float, float] = (7.8, 5.0)
) -> Path:
    """Plot success rate and peak ``|dq1|``, ``|dq2|`` against training steps.

    Args:
        path: run directory or ``evaluations.csv``.
        out: PNG path (default: ``curve.png`` next to the CSV).
        dq_max: velocity limits drawn as dashed lines [rad/s].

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
    for key, lim, c in (("peak_dq1", dq_max[0], "C0"), ("peak_dq2", dq_max[1], "C1")):
        a2.plot(steps, [r[key] for r in rows], "o-", ms=3, color=c, label=f"max |{key[5:]}|")
        a2.axhline(lim, color=c, ls="--", lw=1)
    a2.set_ylabel("peak velocity [rad/s]")
    a2.set_xlabel("training steps")
    a2.legend()
    a2.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
