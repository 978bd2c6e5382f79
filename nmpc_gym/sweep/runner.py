"""Running a sweep: backends, the resumable journal, the results table and plots.

``run_sweep(config, out)`` runs every cell of a :class:`~nmpc_gym.sweep.config.SweepConfig`
that ``out`` has not completed yet:

* **backends**: ``"process"`` (default) — a local pool of ``jobs`` worker processes
  (``spawn``; ``jobs=1`` runs in this process); ``"ray"`` — Ray tasks, on a local
  instance started with ``num_cpus=jobs`` or on a running cluster (``ray_address``,
  e.g. ``"auto"``), which is how a sweep leaves one machine (``pip install
  "nmpc_gym[ray]"``). Each cell calls the experiment's Python API
  (:mod:`nmpc_gym.sweep.experiments`) in the worker; nothing shells out.
* **journal** ``out/cells.jsonl``: one JSON line per finished cell (its key, status,
  row or error, seconds), appended and flushed to disk by the driver as each result
  arrives. A rerun reads it and skips the cells already done (``ok``; failed cells are
  retried unless ``skip_failed``), so a sweep killed at any point resumes where it
  stopped; a torn last line (a kill mid-write) is ignored.
* **failures**: an exception in a cell is recorded with its traceback
  (``status = "failed"``) and the sweep goes on; a worker that dies takes only its
  in-flight cells with it.
* **outputs**: ``results.csv`` (one row per cell: experiment, configuration, seed,
  status, seconds, error, the experiment's columns), ``results.parquet`` when pyarrow is
  installed, ``summary.csv`` / ``summary.json`` (per experiment x configuration: the
  experiment's own aggregate, e.g. the ``nmpc-gym swingup`` table), one
  ``summary_<experiment>.png`` per experiment, and ``sweep.json`` (backend, jobs, wall
  time, counts).
"""

from __future__ import annotations

import json
import math
import os
import time
import traceback
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from nmpc_gym.sweep.config import Cell, SweepConfig
from nmpc_gym.sweep.experiments import get_experiment, summarize

__all__ = ["BACKENDS", "SweepResult", "read_journal", "run_cell", "run_sweep"]

BACKENDS = ("process", "ray")
JOURNAL = "cells.jsonl"


def _scalar(v: Any) -> Any:
    """A JSON scalar (numpy scalars -> Python, non-finite floats -> None)."""
    if hasattr(v, "item") and callable(v.item):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if v is None or isinstance(v, bool | int | float | str):
        return v
    return json.dumps(v, default=str)  # lists and tables kept as JSON text in the cell


def run_cell(experiment: str, config: dict[str, Any], seed: int) -> dict[str, Any]:
    """Run one cell in this process; never raises for an experiment's error.

    Returns ``{"status": "ok", "row": {...}, "seconds": s}`` or ``{"status": "failed",
    "error": "Type: message", "traceback": ..., "seconds": s}``.
    """
    t0 = time.perf_counter()
    try:
        row = get_experiment(experiment).run(dict(config), int(seed))
        row = {str(k): _scalar(v) for k, v in row.items()}
        return {"status": "ok", "row": row, "seconds": time.perf_counter() - t0}
    except Exception as exc:
        return {
            "status": "failed",
            "error": f"{type(exc).__name__}: {exc}",
            "traceback": traceback.format_exc(limit=30),
            "seconds": time.perf_counter() - t0,
        }


def _init_worker() -> None:
    """Worker processes: one thread per numeric library (the pool supplies parallelism)."""
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ.setdefault(var, "1")


def read_journal(out: str | Path) -> dict[str, dict[str, Any]]:
    """``key -> latest record`` of ``out/cells.jsonl`` (torn or foreign lines skipped)."""
    path = Path(out) / JOURNAL
    records: dict[str, dict[str, Any]] = {}
    if not path.is_file():
        return records
    with path.open(encoding="utf-8") as fh:
        for line in fh:
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                continue  # a line cut by a kill mid-write
            if isinstance(rec, dict) and isinstance(rec.get("key"), str):
                records[rec["key"]] = rec
    return records


class _Journal:
    """Append-only record of finished cells, flushed to disk per cell."""

    def __init__(self, out: Path) -> None:
        self.path = out / JOURNAL
        # a torn last line (no newline) must not swallow the next record
        if self.path.is_file() and self.path.stat().st_size:
            with self.path.open("rb") as fh:
                fh.seek(-1, os.SEEK_END)
                torn = fh.read(1) != b"\n"
            if torn:
                with self.path.open("a", encoding="utf-8") as fh:
                    fh.write("\n")
        self._fh = self.path.open("a", encoding="utf-8")

    def write(self, cell: Cell, result: dict[str, Any]) -> dict[str, Any]:
        rec = {
            "key": cell.key,
            "experiment": cell.experiment,
            "config_name": cell.config_name,
            "config": cell.config,
            "seed": cell.seed,
            **result,
            "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        }
        self._fh.write(json.dumps(rec, allow_nan=False, default=str) + "\n")
        self._fh.flush()
        os.fsync(self._fh.fileno())
        return rec

    def close(self) -> None:
        self._fh.close()


@dataclass
class SweepResult:
    """What :func:`run_sweep` did and produced.

    Attributes:
        rows: one dict per cell of the config (``status`` "ok" / "failed" / "missing").
        summaries: one dict per experiment x configuration.
        ran, skipped, failed: cells run now, skipped (done before), failed (now or kept).
        wall_s: wall time of this invocation [s].
        files: the written outputs.
        interrupted: stopped by ``KeyboardInterrupt`` (the journal has what finished).
    """

    rows: list[dict[str, Any]]
    summaries: list[dict[str, Any]]
    ran: int
    skipped: int
    failed: int
    wall_s: float
    files: list[Path] = field(default_factory=list)
    interrupted: bool = False


# ----------------------------------------------------------------------------- backends
OnResult = Callable[[Cell, dict[str, Any]], None]


def _run_local(cells: Sequence[Cell], jobs: int, on_result: OnResult) -> None:
    if jobs == 1:
        for cell in cells:
            on_result(cell, run_cell(cell.experiment, cell.config, cell.seed))
        return
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    pool = ProcessPoolExecutor(jobs, mp_context=mp.get_context("spawn"), initializer=_init_worker)
    try:
        futures = {
            pool.submit(run_cell, c.experiment, c.config, c.seed): c for c in cells
        }  # fmt: skip
        for fut in as_completed(futures):
            cell = futures[fut]
            try:
                res = fut.result()
            except BrokenProcessPool as exc:  # a worker died (segfault, OOM kill)
                res = {"status": "failed", "error": f"worker process died: {exc}", "seconds": None}
            on_result(cell, res)
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _run_ray(cells: Sequence[Cell], jobs: int, on_result: OnResult, address: str | None) -> None:
    try:
        import ray
    except ImportError as exc:
        raise ImportError(
            'the Ray backend needs ray: pip install "nmpc_gym[ray]" (or pip install ray)'
        ) from exc
    started = not ray.is_initialized()
    if started:
        kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
        if address is None:
            kwargs["num_cpus"] = jobs
        else:
            kwargs["address"] = address
        ray.init(**kwargs)
    try:
        task = ray.remote(num_cpus=1, max_retries=0)(run_cell)
        env = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
        refs = {
            task.options(runtime_env={"env_vars": env}).remote(c.experiment, c.config, c.seed): c
            for c in cells
        }
        while refs:
            done, _ = ray.wait(list(refs), num_returns=1)
            for ref in done:
                cell = refs.pop(ref)
                try:
                    res = ray.get(ref)
                except Exception as exc:  # a dead worker / node: only this cell fails
                    res = {"status": "failed", "error": f"{type(exc).__name__}: {exc}",
                           "seconds": None}  # fmt: skip
                on_result(cell, res)
    finally:
        if started:
            ray.shutdown()


# ----------------------------------------------------------------------------- outputs
_FIXED = ("experiment", "config", "seed", "status", "seconds", "error")


def _table(cells: Sequence[Cell], records: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    rows = []
    for c in cells:
        rec = records.get(c.key)
        row: dict[str, Any] = {
            "experiment": c.experiment,
            "config": c.config_name,
            "seed": c.seed,
            "status": "missing" if rec is None else rec["status"],
            "seconds": None if rec is None else rec.get("seconds"),
            "error": None if rec is None else rec.get("error"),
        }
        if rec is not None and rec["status"] == "ok":
            row.update({k: v for k, v in rec["row"].items() if k not in _FIXED})
        rows.append(row)
    return rows


def _summaries(cells: Sequence[Cell], rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    configs: dict[tuple[str, str], dict[str, Any]] = {}
    for c, r in zip(cells, rows, strict=True):
        groups.setdefault((c.experiment, c.config_name), []).append(r)
        configs[(c.experiment, c.config_name)] = c.config
    out = []
    for (exp, name), rs in groups.items():
        ok = sorted((r for r in rs if r["status"] == "ok"), key=lambda r: r["seed"])
        metrics = {k: v for r in ok for k, v in r.items() if k not in _FIXED}
        clean = [{"seed": r["seed"], **{k: r.get(k) for k in metrics}} for r in ok]
        s = summarize(get_experiment(exp), clean)
        out.append({
            "experiment": exp,
            "config": name,
            "cells": len(rs),
            "ok": len(ok),
            "failed": sum(r["status"] == "failed" for r in rs),
            "missing": sum(r["status"] == "missing" for r in rs),
            **{k: _scalar(v) if not isinstance(v, dict) else v for k, v in s.items()},
            "options": configs[(exp, name)],
        })  # fmt: skip
    return out


def _write_outputs(out: Path, rows: list[dict[str, Any]], summaries: list[dict[str, Any]],
                   meta: dict[str, Any]) -> list[Path]:  # fmt: skip
    from nmpc_gym.experiments.common import write_json, write_rows

    files = [write_rows(out / "results.csv", rows)]
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        pass
    else:
        keys = list(dict.fromkeys(k for r in rows for k in r))
        cols = {}
        for k in keys:
            vals = [r.get(k) for r in rows]
            kinds = {type(v) for v in vals if v is not None}
            if len(kinds) > 1 and not kinds <= {int, float}:
                vals = [None if v is None else str(v) for v in vals]  # mixed: as text
            cols[k] = vals
        pq.write_table(pa.table(cols), out / "results.parquet")
        files.append(out / "results.parquet")
    flat = [{k: v for k, v in s.items() if not isinstance(v, dict)} for s in summaries]
    files.append(write_rows(out / "summary.csv", flat))
    files.append(write_json(out / "summary.json", {**meta, "summaries": summaries}))
    files.extend(_plots(out, rows))
    return files


def _plots(out: Path, rows: Sequence[dict[str, Any]]) -> list[Path]:
    """One figure per experiment: its metrics per configuration, every seed a dot."""
    try:
        from nmpc_gym.experiments.common import new_figure, save_figure
    except ImportError:  # pragma: no cover
        return []
    import numpy as np

    paths = []
    for exp_name in dict.fromkeys(r["experiment"] for r in rows):
        exp = get_experiment(exp_name)
        mine = [r for r in rows if r["experiment"] == exp_name and r["status"] == "ok"]
        metrics = [m for m in exp.metrics if any(r.get(m[0]) is not None for r in mine)]
        if not mine or not metrics:
            continue
        names = list(dict.fromkeys(r["config"] for r in rows if r["experiment"] == exp_name))
        # one grid key for all: tick labels are its values, the key is the axis label
        keys = {n.split("=", 1)[0] for n in names}
        single = len(keys) == 1 and all("=" in n and "," not in n for n in names)
        ticks = [n.split("=", 1)[1] for n in names] if single else names
        try:
            fig, axes = new_figure(1, len(metrics), figsize=(3.6 * len(metrics) + 0.6, 4.0),
                                   squeeze=False)  # fmt: skip
        except ImportError:
            return paths
        rng = np.random.default_rng(0)
        for ax, (key, label, *scale) in zip(axes[0], metrics, strict=True):
            rate_plot = key in ("success", "crashed")
            for i, name in enumerate(names):
                vals = [r.get(key) for r in mine if r["config"] == name]
                vals = [float(v) for v in vals if v is not None and not isinstance(v, str)]
                if not vals:
                    continue
                if rate_plot:
                    rate = 100.0 * sum(vals) / len(vals)
                    ax.bar(i, rate, color="C0", alpha=0.7)
                    ax.text(i, rate, f"{rate:.0f}%", ha="center", va="bottom", fontsize=8)
                    continue
                x = i + 0.12 * rng.uniform(-1, 1, len(vals))
                ax.plot(x, vals, "o", ms=3, alpha=0.5, color="C0")
                med = float(np.median(vals))
                ax.plot([i - 0.3, i + 0.3], [med] * 2, "-", color="C3", lw=2)
            if rate_plot:
                ax.set_ylabel(f"{label} [% of seeds]")
                ax.set_ylim(0, 112)
            else:
                ax.set_ylabel(label)
                if scale and scale[0] == "symlog":
                    pos = [float(r[key]) for r in mine if isinstance(r.get(key), int | float)
                           and r[key] > 0]  # fmt: skip
                    ax.set_yscale("symlog", linthresh=min(pos) if pos else 1e-3)
                elif scale:
                    ax.set_yscale(scale[0])
            ax.set_xticks(range(len(names)))
            ax.set_xticklabels(ticks, rotation=30 if not single else 0,
                               ha="right" if not single else "center", fontsize=8)  # fmt: skip
            if single:
                ax.set_xlabel(next(iter(keys)))
            ax.grid(alpha=0.3, axis="y", which="both")
        n_seeds = len({r["seed"] for r in mine})
        fig.suptitle(f"sweep: {exp_name}, {n_seeds} seeds per configuration "
                     "(dots: seeds, red: median)", fontsize=11)  # fmt: skip
        paths.append(save_figure(fig, out / f"summary_{exp_name}.png"))
    return paths


# ----------------------------------------------------------------------------- driver
def run_sweep(
    config: SweepConfig,
    out: str | Path,
    *,
    backend: str = "process",
    jobs: int | None = None,
    ray_address: str | None = None,
    skip_failed: bool = False,
    show_progress: bool = True,
    max_cells: int | None = None,
) -> SweepResult:
    """Run the cells of ``config`` not yet done in ``out``; write the table and plots.

    Args:
        config: the parsed sweep (:func:`~nmpc_gym.sweep.config.load_config`).
        out: output folder (holds the journal: rerun with the same folder to resume).
        backend: ``"process"`` or ``"ray"``.
        jobs: parallel workers (default: the CPU count; ``1``: in this process).
        ray_address: a running Ray cluster (``"auto"``, ``"ray://host:10001"``); default
            a local instance with ``num_cpus=jobs``.
        skip_failed: keep recorded failures instead of retrying them.
        show_progress: tqdm bar on stderr.
        max_cells: run at most this many pending cells now (the rest stay pending).
    """
    if backend not in BACKENDS:
        raise ValueError(f"run_sweep: backend must be one of {BACKENDS}, got {backend!r}")
    if jobs is None:
        jobs = os.cpu_count() or 1
    if isinstance(jobs, bool) or not isinstance(jobs, int) or not 1 <= jobs <= 4096:
        raise ValueError(f"run_sweep: jobs must be an integer in [1, 4096], got {jobs!r}")
    from nmpc_gym.experiments.common import environment_info, output_dir, progress

    out = output_dir(out)
    t0 = time.perf_counter()
    done = read_journal(out)
    keep = {"ok", "failed"} if skip_failed else {"ok"}
    pending = [c for c in config.cells if done.get(c.key, {}).get("status") not in keep]
    skipped = len(config.cells) - len(pending)
    if max_cells is not None:
        pending = pending[:max_cells]
    journal = _Journal(out)
    bar = progress(None, f"sweep {config.name}", total=len(config.cells),
                   disable=not show_progress)  # fmt: skip
    bar.update(skipped)
    counts = {"ran": 0, "failed": 0}

    def on_result(cell: Cell, res: dict[str, Any]) -> None:
        done[cell.key] = journal.write(cell, res)
        counts["ran"] += 1
        counts["failed"] += res["status"] != "ok"
        bar.update(1)
        if counts["failed"]:
            bar.set_postfix_str(f"{counts['failed']} failed")

    interrupted = False
    try:
        with bar:
            if pending:
                if backend == "ray":
                    _run_ray(pending, jobs, on_result, ray_address)
                else:
                    _run_local(pending, jobs, on_result)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        journal.close()
    wall = time.perf_counter() - t0
    rows = _table(config.cells, done)
    summaries = _summaries(config.cells, rows)
    failed = sum(r["status"] == "failed" for r in rows)
    meta = {
        "sweep": config.name,
        "backend": backend,
        "jobs": jobs,
        "cells": len(config.cells),
        "ran": counts["ran"],
        "skipped": skipped,
        "failed": failed,
        "missing": sum(r["status"] == "missing" for r in rows),
        "wall_s": wall,
        "interrupted": interrupted,
        "environment": environment_info(),
    }
    files = _write_outputs(out, rows, summaries, meta)
    from nmpc_gym.experiments.common import write_json

    files.append(write_json(out / "sweep.json", {**meta, "config": config.document}))
    return SweepResult(rows, summaries, counts["ran"], skipped, failed, wall, files, interrupted)


def format_summary(summaries: Iterable[dict[str, Any]], width: int = 10) -> str:
    """A plain-text table of the summaries (numeric columns, 4 significant digits)."""
    summaries = list(summaries)
    if not summaries:
        return "(no cells)"
    keys = [
        k
        for k in dict.fromkeys(k for s in summaries for k in s)
        if k != "options" and not isinstance(summaries[0].get(k), dict | list)
    ]

    def fmt(v: Any) -> str:
        if v is None:
            return "-"
        if isinstance(v, float):
            return f"{v:.4g}"
        return str(v)

    cols = [[k, *(fmt(s.get(k)) for s in summaries)] for k in keys]
    widths = [max(len(x) for x in col) for col in cols]
    lines = []
    for i in range(len(summaries) + 1):
        lines.append("  ".join(col[i].rjust(w) for col, w in zip(cols, widths, strict=True)))
        if i == 0:
            lines.append("-" * len(lines[0]))
    return "\n".join(lines)
