"""Reporting of the chapter-5 experiments: printed tables, JSON/CSV/PNG files, plot helpers.

Every experiment returns its numbers as a dict and its table as a list of dict rows; the
rows are printed by :func:`table` (columns named by key, never by position), written to
``<name>.csv`` by :func:`~nmpc_gym.experiments.common.write_rows` (a
:class:`csv.DictWriter`, the header is the rows' keys) and the dict to ``<name>.json``
(strict JSON: NaN/inf become ``null``, ``allow_nan=False``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from nmpc_gym.experiments.common import (
    environment_info,
    new_figure,
    save_figure,
    write_json,
    write_rows,
)
from nmpc_gym.experiments.crazyflie.harness import Options, Run

__all__ = [
    "LEGEND",
    "Column",
    "figure",
    "finish",
    "fmt",
    "plot_axis",
    "plot_reference",
    "run_rows",
    "table",
    "title",
]

#: Legend style of the figures (readable at 100 % in a two-column paper).
LEGEND: dict[str, Any] = {"fontsize": 8, "framealpha": 0.85}


# ---------------------------------------------------------------------------- tables
def fmt(v: Any, spec: str = ".3g") -> str:
    """A value for a table cell: ``None`` -> ``-``, tuples in parentheses, floats by ``spec``."""
    if v is None:
        return "-"
    if isinstance(v, (list, tuple)):
        return "(" + ", ".join(fmt(x, spec) for x in v) + ")"
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (float, np.floating)):
        return "-" if not np.isfinite(v) else format(float(v), spec)
    return str(v)


@dataclass(frozen=True)
class Column:
    """One printed column: the row key (a tuple of keys prints as ``(a, b, c)``), its header
    and the number format."""

    key: str | tuple[str, ...]
    header: str
    spec: str = ".3g"

    def cell(self, row: Mapping[str, Any]) -> str:
        """The formatted value of this column in ``row`` (``-`` if missing)."""
        if isinstance(self.key, tuple):
            return fmt(tuple(row.get(k) for k in self.key), self.spec)
        return fmt(row.get(self.key), self.spec)


def table(rows: Sequence[Mapping[str, Any]], columns: Sequence[Column]) -> list[str]:
    """Aligned text lines (header first) of the ``columns`` of dict ``rows``."""
    cells = [[c.cell(r) for c in columns] for r in rows]
    widths = [max([len(c.header)] + [len(row[i]) for row in cells]) for i, c in enumerate(columns)]
    line = "  ".join(c.header.ljust(w) for c, w in zip(columns, widths, strict=True))
    out = [line.rstrip()]
    for row in cells:
        out.append("  ".join(v.ljust(w) for v, w in zip(row, widths, strict=True)).rstrip())
    return out


def run_rows(runs: Sequence[Run]) -> list[dict[str, Any]]:
    """The time series of ``runs`` as dict rows (position, reference, input, solve time)."""
    rows = []
    for r in runs:
        for k in range(r.t.size):
            row: dict[str, Any] = {"run": r.label, "t": r.t[k]}
            row.update(zip(("x", "y", "z"), r.p[k], strict=True))
            row.update(zip(("x_ref", "y_ref", "z_ref"), r.ref[k], strict=True))
            row.update((f"u{i + 1}", v) for i, v in enumerate(r.u[k]))
            row["solve_us"] = r.solve_us[k]
            rows.append(row)
    return rows


# ---------------------------------------------------------------------------- figures
def figure(nrows: int, ncols: int, **kwargs: Any) -> tuple[Any, Any]:
    """A figure of ``nrows x ncols`` panels (matplotlib, Agg)."""
    kwargs.setdefault("figsize", (4.6 * ncols, 3.0 * nrows))
    return new_figure(nrows, ncols, **kwargs)


def title(ax: Any, text: str) -> None:
    """A panel title at a readable size."""
    ax.set_title(text, fontsize=10)


def plot_axis(ax: Any, run: Run, j: int, *, x: np.ndarray | None = None, **kw: Any) -> Any:
    """Plot ``run.p[:, j]`` over time (or over ``x``), labelled with the run's name and, if it
    crashed, how and when; a crash is marked by an ``x`` at its last sample."""
    label = kw.pop("label", run.label)
    if run.crashed:
        label = f"{label}, {run.end}" if label else run.end
    xs = run.t if x is None else x
    (line,) = ax.plot(xs, run.p[:, j], label=label, **kw)
    if run.crashed and run.t.size:
        ax.plot(xs[-1], run.p[-1, j], "x", color=line.get_color(), ms=8, mew=2)
    return line


def plot_reference(ax: Any, t: np.ndarray, y: np.ndarray, label: str = "reference") -> None:
    """The reference as a labelled dashed black line."""
    ax.plot(t, y, "k--", lw=0.9, label=label)


# ---------------------------------------------------------------------------- files
def finish(
    opts: Options,
    name: str,
    data: dict[str, Any],
    fig: Any,
    rows: Sequence[Mapping[str, Any]],
    lines: Sequence[str],
) -> dict[str, Any]:
    """Write ``<name>.json`` (``data`` + provenance), ``<name>.csv`` (``rows``), ``<name>.png``
    (``fig``), print ``lines`` and return the data with the file paths."""
    data = {
        "experiment": name,
        "quick": opts.quick,
        "period_s": opts.period,
        **data,
        "environment": environment_info(),
    }
    out = opts.out
    files = {
        "json": write_json(out / f"{name}.json", data),
        "csv": write_rows(out / f"{name}.csv", rows),
        "png": save_figure(fig, out / f"{name}.png"),
    }
    print(f"== crazyflie {name}" + (" (quick)" if opts.quick else ""))
    for ln in lines:
        print(ln)
    print("files: " + ", ".join(str(p) for p in files.values()))
    data["files"] = {k: str(v) for k, v in files.items()}
    return data
