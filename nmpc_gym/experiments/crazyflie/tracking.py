"""Sec. 5.5.5: tracking a reference at RTT = 60 ms with / without the predictor (helix here;
the smooth step in :mod:`~nmpc_gym.experiments.crazyflie.smooth_step`), solve times over
time (Fig. 5.10)."""

from __future__ import annotations

from typing import Any

import numpy as np

from nmpc_gym.control import Trajectory, helix
from nmpc_gym.evaluation.tracking import step_metrics, timing_stats, tracking_metrics
from nmpc_gym.experiments.crazyflie.harness import Options
from nmpc_gym.experiments.crazyflie.report import (
    LEGEND,
    figure,
    finish,
    fmt,
    plot_axis,
    plot_reference,
    run_rows,
    title,
)

__all__ = ["RTT_PERIODS", "run", "track"]

#: Round-trip time of the tracking experiments, in control periods (60 ms at 15 ms).
RTT_PERIODS = 4


def track(
    opts: Options, name: str, ref: Trajectory, extra: dict[str, Any], step: bool = False
) -> dict[str, Any]:
    """Track ``ref`` (then hold its end) at ``RTT_PERIODS`` with and without the predictor.

    ``step``: also report the step-response numbers from ``ref``'s first to its last point.
    """
    N = 10 if opts.quick else 50
    hold = 0.5 if opts.quick else 1.5
    dur = ref.duration + hold
    runs, results = [], []
    for comp in opts.bar((True, False), name):
        r = opts.simulate(
            opts.nmpc(ref, N),
            ref,
            dur,
            rtt_periods=RTT_PERIODS,
            compensate=comp,
            label="with predictor" if comp else "no compensation",
        )
        runs.append(r)
        m, m1 = tracking_metrics(r), tracking_metrics(r, skip=1.0)
        rec: dict[str, Any] = {
            "compensated": comp,
            **m,
            "rmse_after_1s": m1["rmse"],
            "rmse_after_1s_xyz": [m1["rmse_x"], m1["rmse_y"], m1["rmse_z"]],
            "solve": timing_stats(r.solve_us),
            "fallbacks": r.fallbacks,
        }
        if step:
            fs = step_metrics(r, ref.p[0], ref.p[-1], stable_window=hold)
            rec.update({k: fs[k] for k in ("overshoot_pct", "max_overshoot_pct", "stable")})
        results.append(rec)
    rtt_ms = runs[0].rtt_s * 1e3
    period_ms = runs[0].dt * 1e3

    fig, axes = figure(2, 2, figsize=(10, 6.6))
    ax = axes[0, 0]
    for r in runs:
        plot_axis(ax, r, 1, x=r.p[:, 0], lw=1.2)
    ref_line = ax.plot(ref.p[:, 0], ref.p[:, 1], "k--", lw=0.9, label="reference")
    start = ax.plot(*runs[0].p[0, :2], "ko", ms=4, label="start (hover)")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    # the runs are named in (b) and (c); here only what is new, clear of the curves
    ax.legend(handles=[*ref_line, *start], **{**LEGEND, "fontsize": 7}, loc="upper right")
    ax.grid(alpha=0.3)
    title(ax, f"(a) {ref.name}, top view, RTT {rtt_ms:.0f} ms")
    ax = axes[0, 1]
    for r in runs:
        err = np.linalg.norm(r.p - r.ref, axis=1)
        (line,) = ax.plot(r.t, err, lw=1.0, label=r.label + (f", {r.end}" if r.crashed else ""))
        if r.crashed and r.t.size:
            ax.plot(r.t[-1], err[-1], "x", color=line.get_color(), ms=8, mew=2)
    ax.set_ylabel("|p - p_ref| [m]")
    ax.set_xlabel("t [s]")
    ax.set_yscale("log")
    ax.grid(alpha=0.3, which="both")
    ax.legend(**LEGEND)
    title(ax, "(b) tracking error")
    ax = axes[1, 0]
    for r in runs:
        plot_axis(ax, r, 2, lw=1.2)
    plot_reference(ax, runs[0].t, runs[0].ref[:, 2])
    ax.set_ylabel("z [m]")
    ax.set_xlabel("t [s]")
    ax.grid(alpha=0.3)
    ax.legend(**LEGEND)
    title(ax, "(c) height")
    ax = axes[1, 1]
    ax.plot(runs[0].t, runs[0].solve_us / 1e3, lw=0.8, label="RTI time (with predictor)")
    ax.axhline(period_ms, color="r", ls=":", lw=1.0, label=f"control period {period_ms:g} ms")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("solve time [ms]")
    ax.legend(**LEGEND)
    ax.grid(alpha=0.3)
    title(ax, "(d) solution time per sample (Fig. 5.10)")

    lines = [
        f"reference {ref.name}: {ref.duration:.2f} s + {hold} s hold, N={N}, RTT={rtt_ms:.0f} ms"
    ]
    for r in results:
        s = r["solve"]
        lines.append(
            f"{'with predictor' if r['compensated'] else 'no compensation':<16} "
            f"crashed={fmt(r['crashed'])} ({r['crash'] or '-'} after {r['flown_s']:.2f} s), "
            f"RMSE (x, y, z) = {fmt((r['rmse_x'], r['rmse_y'], r['rmse_z']))} m, "
            f"RMSE = {fmt(r['rmse'])} m, after 1 s {fmt(r['rmse_after_1s'])} m, "
            f"max err {fmt(r['max_error'])} m, "
            + (
                f"overshoot {fmt(r['overshoot_pct'])} %, stable={fmt(r['stable'])}, "
                if step
                else ""
            )
            + f"solve median/p99/max {fmt(s['median_ms'])}/{fmt(s['p99_ms'])}/{fmt(s['max_ms'])} ms"
        )
    return finish(
        opts,
        name,
        {"N": N, "rtt_ms": rtt_ms, "reference": ref.meta, **extra, "results": results},
        fig,
        run_rows(runs),
        lines,
    )


def run(opts: Options) -> dict[str, Any]:
    """The helix of sec. 5.5.5 (15 s; entry from hover 0.3 m off it) at RTT = 60 ms."""
    ref = helix(duration=2.0 if opts.quick else 15.0, dt=opts.period)
    ref.save(opts.out / "helix_reference.npz")
    ref.save(opts.out / "helix_reference.csv")
    return track(opts, "helix", ref, {})
