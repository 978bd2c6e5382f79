"""Fig. 5.5: steps of growing size, NMPC (N = 50) vs the LQR baseline saturated like a motor."""

from __future__ import annotations

from typing import Any

import numpy as np

from nmpc_gym.evaluation.tracking import step_metrics
from nmpc_gym.experiments.crazyflie.harness import (
    LQR_CLAMP,
    NMPC_CLAMP,
    START,
    TARGET,
    ControllerFactory,
    Options,
    Run,
    lqr,
)
from nmpc_gym.experiments.crazyflie.report import (
    LEGEND,
    Column,
    figure,
    finish,
    table,
    title,
)

__all__ = ["CONTROLLERS", "run"]

#: The four controllers compared, in plotting order.
CONTROLLERS = ("nmpc", "nmpc-clamped", "lqr", "lqr-clamped")
MARKERS = {"nmpc": "o-", "nmpc-clamped": "d-", "lqr": "s--", "lqr-clamped": "^:"}

COLUMNS = [
    Column("controller", "controller"),
    Column("scale", "scale"),
    Column(("x_target", "y_target", "z_target"), "target [m]"),
    Column("rmse", "RMSE [m]"),
    Column("max_overshoot_pct", "overshoot [%]"),
    Column("settling_s", "settling [s]"),
    Column("crashed", "crashed"),
    Column("bound_violation_steps", "steps beyond bounds"),
    Column("max_bound_violation_krpm", "max beyond [krpm]"),
]


def _controller(opts: Options, name: str, target: tuple[float, ...], N: int) -> ControllerFactory:
    if name == "nmpc":
        return opts.nmpc(target, N)
    if name == "nmpc-clamped":
        return opts.nmpc(target, N, max_position_error=NMPC_CLAMP)
    return lqr(target, max_position_error=LQR_CLAMP if name == "lqr-clamped" else None)


def _better(n: dict[str, Any], q: dict[str, Any]) -> tuple[bool, bool]:
    """Is the NMPC run ``n`` better than the LQR run ``q`` in RMSE, in overshoot?"""
    if n["crashed"]:
        return False, False
    if q["crashed"]:
        return True, True
    return (
        n["rmse"] < q["rmse"],
        (n["max_overshoot_pct"] or 0.0) <= (q["max_overshoot_pct"] or 0.0),
    )


def run(opts: Options) -> dict[str, Any]:
    """Each controller on steps ``START + scale * (TARGET - START)``; overshoot, RMSE, bounds."""
    direction = np.array(TARGET) - np.array(START)
    scales = (0.05, 1.0) if opts.quick else (0.05, 0.1, 0.2, 0.5, 1.0)
    N = 10 if opts.quick else 50
    dur = 1.5 if opts.quick else 5.0
    results: list[dict[str, Any]] = []
    runs: dict[tuple[str, float], Run] = {}
    for s in opts.bar(scales, "lqr-vs-nmpc"):
        shrink = 0.3 if opts.quick and s == 1.0 else 1.0
        target = tuple(float(v) for v in np.array(START) + s * direction * shrink)
        for name in CONTROLLERS:
            r = opts.simulate(
                _controller(opts, name, target, N), target, dur, label=f"{name} x{s:g}"
            )
            runs[(name, s)] = r
            results.append(
                {"controller": name, "scale": s, "target": target, **step_metrics(r, START, target)}
            )
    rows = [
        {
            "controller": r["controller"],
            "scale": r["scale"],
            **dict(zip(("x_target", "y_target", "z_target"), r["target"], strict=True)),
            "rmse": r["rmse"],
            "max_overshoot_pct": r["max_overshoot_pct"],
            "settling_s": r["settling_s_max"],
            "crashed": r["crashed"],
            "bound_violation_steps": r["bound_violation_steps"],
            "max_bound_violation_krpm": r["max_bound_violation"],
        }
        for r in results
    ]
    by = {(r["controller"], r["scale"]): r for r in results}
    wins = []
    for s in scales:
        for nm in ("nmpc", "nmpc-clamped"):
            for lq in ("lqr", "lqr-clamped"):
                rmse, over = _better(by[(nm, s)], by[(lq, s)])
                wins.append(
                    {
                        "scale": s,
                        "nmpc": nm,
                        "versus": lq,
                        "nmpc_better_rmse": rmse,
                        "nmpc_better_overshoot": over,
                    }
                )
    both = [s for s in scales if not runs[("lqr", s)].crashed and not runs[("nmpc", s)].crashed]
    s_cmp = max(both) if both else scales[0]
    s_big = scales[-1]

    fig, axes = figure(2, 2, figsize=(10, 6.6))
    shown = [("nmpc", s_cmp), ("lqr", s_cmp)] + [(c, s_big) for c in CONTROLLERS]
    for (name, s), color in zip(shown, [f"C{i}" for i in range(len(shown))], strict=True):
        r = runs[(name, s)]
        tgt = np.asarray(by[(name, s)]["target"])
        for ax, j in ((axes[0, 0], 0), (axes[0, 1], 2)):
            y = (r.p[:, j] - START[j]) / (tgt[j] - START[j])  # normalised: 0 start, 1 target
            label = r.label + (f", {r.end}" if r.crashed else "")
            ax.plot(r.t, y, color=color, lw=1.3, ls="-" if s == s_big else "-.", label=label)
            if r.crashed and r.t.size:
                ax.plot(r.t[-1], np.clip(y[-1], -0.4, 1.5), "x", color=color, ms=8, mew=2)
    for ax, name, letter in ((axes[0, 0], "x", "a"), (axes[0, 1], "z", "b")):
        ax.axhline(1.0, color="k", ls="--", lw=0.9, label="reference (target)")
        ax.set_ylim(-0.4, 1.5)
        ax.set_xlabel("t [s]")
        ax.set_ylabel(f"normalised {name}: (p - p0) / step")
        ax.grid(alpha=0.3)
        title(ax, f"({letter}) {name} step response, x{s_cmp:g} and x{s_big:g}")
    axes[0, 0].legend(**{**LEGEND, "fontsize": 7}, loc="lower right")
    crashed = [r for r in results if r["crashed"]]
    for name in CONTROLLERS:
        rs = [r for r in results if r["controller"] == name]
        sc = [r["scale"] for r in rs]
        over = [np.nan if r["crashed"] else r["max_overshoot_pct"] for r in rs]
        (line,) = axes[1, 0].plot(sc, over, MARKERS[name], label=name)
        axes[1, 1].plot(
            sc, [r["rmse"] for r in rs], MARKERS[name], color=line.get_color(), label=name
        )
    if crashed:  # a crashed run has no overshoot: marked at the top edge of (c)
        xs = [r["scale"] for r in crashed]
        axes[1, 0].plot(xs, [0.96] * len(xs), "rx", ms=9, mew=2, label="crashed",
                        transform=axes[1, 0].get_xaxis_transform(), clip_on=False)  # fmt: skip
        axes[1, 1].plot(xs, [r["rmse"] for r in crashed], "rx", ms=10, mew=2, label="crashed")
    axes[1, 0].set_ylabel("max overshoot [%]")
    axes[1, 1].set_ylabel("RMSE [m]")
    title(axes[1, 0], "(c) largest overshoot vs step size")
    title(axes[1, 1], "(d) RMSE vs step size")
    step_txt = ", ".join(f"{v:g}" for v in direction)
    for ax in axes[1]:
        ax.set_xlabel(f"step size s (target = start + s ({step_txt}) m)")
        ax.set_xscale("log")
        ax.grid(alpha=0.3, which="both")
        ax.legend(**LEGEND)

    lines = [
        f"lqr-clamped: position error clamped to +-{LQR_CLAMP} m per axis; "
        f"nmpc-clamped: position reference clamped to {NMPC_CLAMP} m (radius); N = {N}",
        *table(rows, COLUMNS),
        "NMPC better than the LQR? (RMSE / overshoot)",
    ]
    pivot = []
    for s in scales:
        for nm in ("nmpc", "nmpc-clamped"):
            row: dict[str, Any] = {"scale": s, "nmpc": nm}
            for w in wins:
                if w["scale"] == s and w["nmpc"] == nm:
                    row[w["versus"]] = (w["nmpc_better_rmse"], w["nmpc_better_overshoot"])
            pivot.append(row)
    lines += table(
        pivot,
        [
            Column("scale", "scale"),
            Column("nmpc", "NMPC"),
            Column("lqr", "vs lqr"),
            Column("lqr-clamped", "vs lqr-clamped"),
        ],
    )
    return finish(
        opts,
        "lqr-vs-nmpc",
        {
            "N": N,
            "start": START,
            "direction": direction,
            "lqr_clamp_m": LQR_CLAMP,
            "nmpc_clamp_m": NMPC_CLAMP,
            "results": results,
            "comparison": wins,
            "largest_step_both_survive": s_cmp,
        },
        fig,
        rows,
        lines,
    )
