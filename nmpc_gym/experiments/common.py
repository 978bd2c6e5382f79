"""Shared helpers of the experiment scripts: output folders, JSON/CSV/PNG writers, progress."""

from __future__ import annotations

import argparse
import csv
import os
import platform
import textwrap
import time
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from nmpc_gym._json import dumps as json_dumps
from nmpc_gym._json import jsonable

__all__ = [
    "environment_info",
    "new_figure",
    "output_dir",
    "progress",
    "save_figure",
    "to_jsonable",
    "write_csv",
    "write_json",
    "write_rows",
]


def output_dir(path: str | Path) -> Path:
    """Create (if needed) and return the output folder."""
    out = Path(path).expanduser()
    out.mkdir(parents=True, exist_ok=True)
    return out


def to_jsonable(obj: Any) -> Any:
    """Numpy scalars/arrays, paths and non-finite floats made JSON-safe (NaN/inf -> None);
    :func:`nmpc_gym._json.jsonable`, the one converter of every file the package writes."""
    return jsonable(obj)


def write_json(path: str | Path, data: Any) -> Path:
    """Write ``data`` as indented, strict JSON (see :func:`to_jsonable`: no NaN/inf)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json_dumps(data)
    path.write_text(text + "\n", encoding="utf-8")
    return path


def write_csv(path: str | Path, header: Sequence[str], rows: Iterable[Sequence[Any]]) -> Path:
    """Write rows (numbers are written with ``repr`` precision)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(list(header))
        for row in rows:
            w.writerow([to_jsonable(v) if not isinstance(v, str) else v for v in row])
    return path


def write_rows(path: str | Path, rows: Sequence[Mapping[str, Any]]) -> Path:
    """Write dict rows as CSV; the header is the union of their keys in first-seen order.

    Values go through :func:`to_jsonable` (a missing key or a ``None``/NaN value is an
    empty cell), so a column is found by name, never by position.
    """
    fields: dict[str, None] = {}
    for row in rows:
        fields.update(dict.fromkeys(row))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=list(fields), restval="")
        w.writeheader()
        for row in rows:
            w.writerow({k: ("" if v is None else v) for k, v in to_jsonable(dict(row)).items()})
    return path


def new_figure(nrows: int = 1, ncols: int = 1, **kwargs: Any) -> tuple[Any, Any]:
    """A matplotlib figure on the Agg backend (``pip install "nmpc_gym[viz]"``)."""
    try:
        import matplotlib

        matplotlib.use("Agg", force=True)
        import matplotlib.pyplot as plt
    except ImportError as exc:  # pragma: no cover - optional dependency
        raise ImportError(
            'the experiment plots need matplotlib: pip install "nmpc_gym[viz]"'
        ) from exc
    kwargs.setdefault("figsize", (4.0 * ncols, 2.8 * nrows))
    kwargs.setdefault("constrained_layout", True)
    return plt.subplots(nrows, ncols, **kwargs)


def save_figure(fig: Any, path: str | Path) -> Path:
    """Save a figure as PNG and close it."""
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def progress(
    iterable: Iterable[Any] | None, desc: str, total: int | None = None, disable: bool = False
) -> Any:
    """A tqdm progress bar (stderr) over ``iterable`` (``None``: advanced by ``update()``)."""
    from tqdm.auto import tqdm

    return tqdm(iterable, desc=desc, total=total, disable=disable, leave=False, dynamic_ncols=True)


def environment_info() -> dict[str, Any]:
    """Where and when a result was produced (for the JSON files)."""
    import casadi

    from nmpc_gym._codegen import cpu_id
    from nmpc_gym.nmpc.qp import daqp_available

    try:
        load: list[float] | None = list(os.getloadavg())
    except (AttributeError, OSError):
        load = None
    return {
        "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "python": platform.python_version(),
        "casadi": casadi.__version__,
        "daqp": daqp_available(),
        "cpu": cpu_id(),
        "load_average": load,
    }


# ----------------------------------------------------------------------------- command lines
def experiment_epilog(experiments: Mapping[str, Any], width: int = 88) -> str:
    """The experiments of a command and their ``help``, wrapped with a hanging indent."""
    pad = max(len(n) for n in experiments) + 4
    items = [*((n, e.help) for n, e in experiments.items()), ("all", "every experiment above")]
    lines = ["experiments:"]
    for n, text in items:
        first = f"  {n:<{pad - 2}}"
        lines += textwrap.wrap(text, width, initial_indent=first, subsequent_indent=" " * pad)
    return "\n".join(lines)


def add_experiment_arguments(
    p: argparse.ArgumentParser,
    experiments: Mapping[str, Any],
    description: str,
    default_out: str,
    quick_help: str,
) -> None:
    """The options every experiment command shares: ``NAME`` (or ``all``), ``--out``,
    ``--quick``, ``--no-codegen``, ``--no-progress``; the experiments in the epilog."""
    p.description = textwrap.fill(description, 88)
    p.epilog = experiment_epilog(experiments)
    p.formatter_class = argparse.RawDescriptionHelpFormatter
    p.add_argument(
        "name",
        choices=[*experiments, "all"],
        metavar="NAME",
        help=f"experiment to run: {', '.join(experiments)} or all (see below)",
    )
    p.add_argument(
        "--out",
        default=default_out,
        help="output folder of the PNG, JSON and CSV files (default: %(default)s)",
    )
    p.add_argument("--quick", action="store_true", help=quick_help)
    p.add_argument(
        "--no-codegen",
        action="store_true",
        help="evaluate the NMPC's CasADi functions in the CasADi VM instead of compiled C",
    )
    p.add_argument("--no-progress", action="store_true", help="hide the progress bars")


def selected_experiments(command: str, name: str, experiments: Mapping[str, Any]) -> list[str]:
    """``[name]``, or every experiment for ``"all"``.

    Raises:
        ValueError: for an unknown experiment name.
    """
    if name != "all" and name not in experiments:
        raise ValueError(
            f"{command}: unknown experiment {name!r}; choose from {[*experiments, 'all']}"
        )
    return list(experiments) if name == "all" else [name]
