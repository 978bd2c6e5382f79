"""Fig. 5.4: time per RTI vs N for each QP backend, and where condensing stops paying."""

from __future__ import annotations

from typing import Any

import numpy as np

from nmpc_gym.control import helix
from nmpc_gym.evaluation.tracking import timing_stats, tracking_metrics
from nmpc_gym.experiments.crazyflie.harness import Options
from nmpc_gym.experiments.crazyflie.report import LEGEND, Column, figure, finish, table, title
from nmpc_gym.nmpc.qp import daqp_available

__all__ = ["QP_BACKENDS", "run"]

#: The QP backends compared (DAQP only if it is installed).
QP_BACKENDS = ("daqp_condensed", "osqp_condensed", "osqp_sparse")

COLUMNS = [
    Column("backend", "backend"),
    Column("N", "N"),
    Column("median_ms", "median [ms]", ".3f"),
    Column("mean_ms", "mean [ms]", ".3f"),
    Column("p99_ms", "p99 [ms]", ".3f"),
    Column("max_ms", "max [ms]", ".3f"),
    Column("condensing", "condensing"),
    Column("rmse", "RMSE [m]", ".4f"),
    Column("fallbacks", "fallbacks"),
    Column("prep_median_ms", "prep median [ms]", ".3f"),
    Column("qp_median_ms", "QP median [ms]", ".3f"),
    Column("qp_iter_median", "QP iter", "g"),
]


def run(opts: Options) -> dict[str, Any]:
    """Closed-loop helix tracking with every backend and horizon; RTI times per step."""
    Ns = (10, 20) if opts.quick else (10, 20, 30, 40, 50)
    backends = [b for b in QP_BACKENDS if b != "daqp_condensed" or daqp_available()]
    hx = helix(duration=1.0 if opts.quick else 4.0, dt=opts.period)
    res: dict[str, dict[int, dict[str, Any]]] = {b: {} for b in backends}
    rows = []
    period_ms = opts.period * 1e3
    for b, N in opts.bar([(b, N) for b in backends for N in Ns], "solvers"):
        r = opts.simulate(opts.nmpc(hx, N, qp_solver=b), hx, hx.duration, label=f"{b} N={N}")
        period_ms = r.dt * 1e3
        solver = r.controller.solver
        m = tracking_metrics(r)
        res[b][N] = {
            **timing_stats(r.solve_us),
            "rmse": m["rmse"],
            "crashed": m["crashed"],
            "fallbacks": r.fallbacks,
            "prep_median_ms": float(np.median(r.prep_us)) / 1e3,
            "qp_median_ms": float(np.median(r.qp_us)) / 1e3,
            "qp_iter_median": float(np.median(r.qp_iter)),
            "condensing": solver.condensing,
            "compiled": solver.compiled,
        }
        rows.append({"backend": b, "N": N, **res[b][N]})

    def first_faster(a: str, b: str) -> int | None:
        """The first N from which backend ``a`` has the lower median than ``b``."""
        return next((N for N in Ns if res[a][N]["median_ms"] < res[b][N]["median_ms"]), None)

    break_even: dict[str, Any] = {
        "osqp_sparse_beats_osqp_condensed_from_N": first_faster("osqp_sparse", "osqp_condensed"),
        "fastest_backend_per_N": {
            N: min(backends, key=lambda b: res[b][N]["median_ms"]) for N in Ns
        },
    }
    if "daqp_condensed" in backends:
        break_even["osqp_sparse_beats_daqp_condensed_from_N"] = first_faster(
            "osqp_sparse", "daqp_condensed"
        )
    p99_max = max(res[b][N]["p99_ms"] for b in backends for N in Ns)
    best_p99 = {N: min(res[b][N]["p99_ms"] for b in backends) for N in Ns}

    fig, axes = figure(1, 2, figsize=(10, 3.8))
    for b, mk in zip(backends, "osd", strict=False):
        axes[0].plot(Ns, [res[b][N]["median_ms"] for N in Ns], mk + "-", label=b)
        axes[1].plot(Ns, [res[b][N]["p99_ms"] for N in Ns], mk + "--", label=b)
    for ax, stat, letter in zip(axes, ("median", "99th percentile"), "ab", strict=True):
        ax.axhline(period_ms, color="r", lw=1.0, ls=":", label=f"control period {period_ms:g} ms")
        ax.set_xlabel("horizon N")
        ax.set_ylabel(f"{stat} time per RTI [ms]")
        ax.set_yscale("log")
        ax.set_xticks(list(Ns))
        ax.grid(alpha=0.3, which="both")
        ax.legend(**LEGEND)
        title(ax, f"({letter}) {stat} RTI time, closed-loop helix")

    lines = table(rows, COLUMNS)
    fastest = ", ".join(f"N={N}: {b}" for N, b in break_even["fastest_backend_per_N"].items())
    lines.append(f"fastest backend (median) per N: {fastest}")
    for key in (
        "osqp_sparse_beats_osqp_condensed_from_N",
        "osqp_sparse_beats_daqp_condensed_from_N",
    ):
        if key in break_even:
            v = break_even[key]
            lines.append(f"{key}: {f'never (N <= {max(Ns)})' if v is None else v}")
    lines.append(
        f"largest p99 over all backends/N: {p99_max:.3f} ms; best backend p99 per N: "
        + ", ".join(f"N={N}: {v:.3f}" for N, v in best_p99.items())
    )
    return finish(
        opts,
        "solvers",
        {
            "results": res,
            "break_even": break_even,
            "p99_best_backend_ms": best_p99,
            "p99_max_ms": p99_max,
            "period_ms": period_ms,
            "p99_best_within_period": all(v < period_ms for v in best_p99.values()),
        },
        fig,
        rows,
        lines,
    )
