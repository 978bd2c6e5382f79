"""Fig. 5.3: closed loop for N = 10..50 on the steep step and on the helix."""

from __future__ import annotations

from typing import Any

from nmpc_gym.control import helix
from nmpc_gym.evaluation.tracking import step_metrics, timing_stats, tracking_metrics
from nmpc_gym.experiments.crazyflie.harness import (
    NMPC_CLAMP,
    QUICK_TARGET,
    START,
    TARGET,
    Options,
)
from nmpc_gym.experiments.crazyflie.report import (
    LEGEND,
    Column,
    figure,
    finish,
    plot_axis,
    plot_reference,
    table,
    title,
)

__all__ = ["run"]


def _xyz(prefix: str) -> tuple[str, str, str]:
    return (f"{prefix}_x", f"{prefix}_y", f"{prefix}_z")


STEP_COLUMNS = [
    Column("N", "N"),
    Column(_xyz("step_rmse"), "step RMSE (x, y, z) [m]"),
    Column("step_crashed", "crashed"),
    Column("step_max_overshoot_pct", "overshoot [%]"),
    Column("step_settling_s", "settling [s]"),
    Column(_xyz("helix_rmse"), "helix RMSE (x, y, z) [m]"),
    Column("helix_crashed", "crashed"),
    Column("helix_rmse_after_1s", "helix RMSE after 1 s [m]"),
]
PLAIN_COLUMNS = [
    Column("N", "N"),
    Column(_xyz("plain_step_rmse"), "step RMSE (x, y, z) [m]"),
    Column("plain_step_crashed", "crashed"),
    Column("plain_step_crash", "reason"),
    Column("plain_step_t_end", "flown [s]"),
    Column("plain_step_max_overshoot_pct", "overshoot [%]"),
    Column("plain_step_settling_s", "settling [s]"),
]


def run(opts: Options) -> dict[str, Any]:
    """Steep step (plain and with the clamped reference) and helix for each horizon N."""
    Ns = (10, 20) if opts.quick else (10, 20, 30, 40, 50)
    target = QUICK_TARGET if opts.quick else TARGET
    t_step = 1.5 if opts.quick else 6.0
    hx = helix(duration=2.0 if opts.quick else 15.0, dt=opts.period)
    results, rows, step_runs, plain_runs = [], [], [], []
    for N in opts.bar(Ns, "horizons"):
        r_p = opts.simulate(opts.nmpc(target, N), target, t_step, label=f"N={N} plain")
        r_s = opts.simulate(
            opts.nmpc(target, N, max_position_error=NMPC_CLAMP), target, t_step, label=f"N={N}"
        )
        r_h = opts.simulate(opts.nmpc(hx, N), hx, hx.duration, label=f"N={N}")
        m_p, m_s = step_metrics(r_p, START, target), step_metrics(r_s, START, target)
        m_h, m_h1 = tracking_metrics(r_h), tracking_metrics(r_h, skip=1.0)
        plain_runs.append(r_p)
        step_runs.append(r_s)
        results.append(
            {
                "N": N,
                "step": m_s,
                "step_plain": m_p,
                "helix": m_h,
                "helix_after_1s": m_h1,
                "solve_step": timing_stats(r_s.solve_us),
                "solve_helix": timing_stats(r_h.solve_us),
            }
        )
        rows.append(
            {
                "N": N,
                **{f"step_rmse_{a}": m_s[f"rmse_{a}"] for a in "xyz"},
                "step_crashed": m_s["crashed"],
                "step_max_overshoot_pct": m_s["max_overshoot_pct"],
                "step_settling_s": m_s["settling_s_max"],
                **{f"helix_rmse_{a}": m_h[f"rmse_{a}"] for a in "xyz"},
                "helix_crashed": m_h["crashed"],
                "helix_rmse_after_1s": m_h1["rmse"],
                **{f"plain_step_rmse_{a}": m_p[f"rmse_{a}"] for a in "xyz"},
                "plain_step_crashed": m_p["crashed"],
                "plain_step_crash": m_p["crash"] or None,
                "plain_step_t_end": m_p["flown_s"],
                "plain_step_max_overshoot_pct": m_p["max_overshoot_pct"],
                "plain_step_settling_s": m_p["settling_s_max"],
            }
        )

    fig, axes = figure(2, 2, figsize=(10, 6.4))
    step_axes = (axes[0, 0], axes[0, 1], axes[1, 0])
    for j, (ax, name) in enumerate(zip(step_axes, "xyz", strict=True)):
        for r_s, r_p in zip(step_runs, plain_runs, strict=True):
            line = plot_axis(ax, r_s, j, lw=1.3)
            plot_axis(ax, r_p, j, ls=":", lw=1.1, color=line.get_color(), label=r_p.label)
        plot_reference(ax, step_runs[0].t, step_runs[0].ref[:, j])
        ax.set_ylabel(f"{name} [m]")
        ax.set_xlabel("t [s]")
        ax.grid(alpha=0.3)
        title(ax, f"({'abc'[j]}) step {START} -> {target}: {name}")
    # (a): the clamped runs; (b): the plain ones (dotted, x: where a run crashed)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    plain = [i for i, lab in enumerate(labels) if " plain" in lab]
    clamped = [i for i in range(len(labels)) if i not in plain]
    axes[0, 0].legend(
        [handles[i] for i in clamped],
        [labels[i] for i in clamped],
        title=f"reference clamped to {NMPC_CLAMP} m",
        title_fontsize=8,
        **LEGEND,
    )
    axes[0, 1].legend(
        [handles[i] for i in plain],
        [labels[i] for i in plain],
        title="plain reference (dotted)",
        title_fontsize=8,
        **LEGEND,
    )
    ax = axes[1, 1]
    for name, mk in zip("xyz", "os^", strict=True):
        ax.plot(
            Ns, [r["helix"][f"rmse_{name}"] for r in results], mk + "-", label=f"{name}, whole run"
        )
    ax.plot(
        Ns, [r["helix_after_1s"]["rmse"] for r in results], "kD--", label="3D, after the 1 s entry"
    )
    ax.set_xlabel("horizon N")
    ax.set_ylabel("RMSE [m]")
    ax.set_yscale("log")
    ax.set_xticks(list(Ns))
    ax.grid(alpha=0.3, which="both")
    ax.legend(**LEGEND)
    title(ax, f"(d) helix tracking RMSE ({hx.duration:.0f} s, 0.3 m entry)")

    lines = [f"step, reference clamped to {NMPC_CLAMP} m (PositionNMPC.max_position_error):"]
    lines += table(rows, STEP_COLUMNS)
    lines += ["plain step (thesis formulation, no clamp):", *table(rows, PLAIN_COLUMNS)]
    best = min(results, key=lambda r: (r["step"]["crashed"], r["helix"]["rmse"]))
    return finish(
        opts,
        "horizons",
        {
            "target": target,
            "start": START,
            "nmpc_clamp_m": NMPC_CLAMP,
            "helix": hx.meta,
            "results": results,
            "best_N_by_helix_rmse": best["N"],
        },
        fig,
        rows,
        lines,
    )
