"""Fig. 5.6 as a degradation curve: the uncompensated NMPC's step response over the RTT.

The thesis (sec. 5.4.4, Fig. 5.6) shows the NMPC without delay compensation degrading
*gradually* over four RTTs (growing overshoot and oscillation) and unstable only beyond.
With the weights of sec. 5.4.3 the package's NMPC instead flies RTT 0 and 1 period and
flips within about 0.12 s from 2 periods (30 ms) on, with converged SQP and in acados too
(``reviews/acados-side-by-side``), so neither the RTI nor the solver causes it.

This experiment sweeps the RTT (0..8 periods, no predictor) for the thesis weights and
for the same weights with the input block ``6e-2 I_4`` scaled by ``10, 100, 300, 1000``
(the state weights unchanged), on the moderate step (0, 0, 0.4) -> (0.3, -0.3, 0.58), and
for the thesis weights and the ``x1000`` alternative on the steep step to (1, -1, 1). Per
run: overshoot per axis, oscillations (band crossings), settling time, RMSE, and a status:
``stable`` (within 5 cm of the target over the last second), ``not settled`` (flies, but
not within 5 cm at the end) or ``crashed``.

It also computes the spectral radius of the *linearised* loop at hover with the RTI's
local feedback (:func:`delayed_spectral_radius`): the same limits follow without any RTI,
constraint or large-step effect (thesis weights: radius 1.135 at 2 periods).

What it shows (full run, see the README/issue note for the numbers): the stability limit
moves with the input weight, i.e. with the closed loop's bandwidth: the 5.4.3 weights put
position (120, 100) far above attitude (1e-3) and roll/pitch rates (1e-5) and the rotor
speeds at 6e-2 per krpm^2, a fast attitude loop whose delay margin lies between one and
two periods. That is physics of these weights, not a units error: the rotor speeds are in
krpm throughout the thesis (``C_T`` in N/krpm^2, bounds 0..22 krpm, the PWM map of sec.
5.5) and reading the weight as per rpm^2 (``x 1e6``) does not fly at all. A 1000 times
larger input weight degrades gradually as in Fig. 5.6 (stable to 4 periods) but is slower
and overshoots more in z, and does not fly the steep step even without delay.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from nmpc_gym.evaluation.tracking import step_metrics
from nmpc_gym.experiments.crazyflie.harness import (
    MODERATE_TARGET,
    QUICK_TARGET,
    START,
    TARGET,
    Options,
    Run,
)
from nmpc_gym.experiments.crazyflie.report import LEGEND, Column, figure, finish, table, title
from nmpc_gym.models import Crazyflie
from nmpc_gym.nmpc import RTISolver
from nmpc_gym.presets.crazyflie import crazyflie_ocp, crazyflie_weights

__all__ = [
    "ALTERNATIVE_SCALE",
    "INPUT_SCALES",
    "QUICK_ALTERNATIVE_SCALE",
    "delayed_spectral_radius",
    "run",
    "scaled_weights",
]

#: Spectral radii up to ``1 + RHO_TOL`` count as stable (the hover linearisation keeps one
#: neutral mode, the quaternion norm direction, at exactly 1).
RHO_TOL = 1e-6

#: Factors on the input block of ``W`` (1 = the thesis' 5.4.3 weights).
INPUT_SCALES = (1.0, 10.0, 30.0, 100.0, 300.0, 1000.0)
#: The alternative drawn next to the thesis weights at N = 50 (the factor that flies the
#: moderate step to 4 periods); ``--quick`` (N = 20, 2 s) draws ``x30``.
ALTERNATIVE_SCALE = 1000.0
QUICK_ALTERNATIVE_SCALE = 30.0

COLUMNS = [
    Column("step", "step"),
    Column("weights", "weights"),
    Column("rtt_periods", "RTT [periods]", "g"),
    Column("rtt_ms", "RTT [ms]", ".0f"),
    Column("status", "status"),
    Column("overshoot_pct", "overshoot (x, y, z) [%]", ".1f"),
    Column("oscillations", "oscill."),
    Column("settling_s", "settling [s]", ".2f"),
    Column("rmse", "RMSE [m]", ".3f"),
    Column("crash", "crash"),
]


def scaled_weights(scale: float) -> tuple[np.ndarray, np.ndarray]:
    """``(W, W_N)`` of sec. 5.4.3 with the input block of ``W`` multiplied by ``scale``."""
    W, W_N = crazyflie_weights()
    nx = W_N.shape[0]
    W = W.copy()
    W[nx:, nx:] *= float(scale)
    return W, W_N


def delayed_spectral_radius(
    scale: float, N: int, period: float, delays: tuple[float, ...], codegen: bool = True
) -> list[float]:
    """Spectral radius of the linearised closed loop at hover with a loop delay of ``d``
    periods, per ``d`` in ``delays`` (integers).

    The RTI's local controller at the hover iterate is ``u_k = K x_{k-d}`` (the first
    stage's Riccati gain of OCP (5.1) with :func:`scaled_weights`,
    :meth:`~nmpc_gym.nmpc.RTISolver.local_feedback`) acting on ``x_{k+1} = A x_k + B
    u_k``; the delayed loop is the companion system of ``(x_k, ..., x_{k-d})``. A radius
    above 1 means the loop diverges from any small perturbation (no RTI, constraint or
    step size involved).
    """
    model = Crazyflie()
    W, W_N = scaled_weights(scale)
    ocp = crazyflie_ocp(N=N, dt=period, model=model, W=W, W_e=W_N)
    solver = RTISolver(ocp, codegen=codegen)
    x_h, u_h = model.hover()
    solver.reset(x_h, u_h)
    K, _, A, B = solver.local_feedback()
    nx = A.shape[0]
    out = []
    for d in delays:
        if d != int(d):
            raise ValueError(f"delayed_spectral_radius: integer delays only, got {d}")
        d = int(d)
        Z = np.zeros((nx * (d + 1), nx * (d + 1)))
        Z[:nx, :nx] = A
        Z[:nx, d * nx :] += B @ K
        for i in range(1, d + 1):
            Z[i * nx : (i + 1) * nx, (i - 1) * nx : i * nx] = np.eye(nx)
        out.append(float(np.abs(np.linalg.eigvals(Z)).max()))
    return out


def _label(scale: float) -> str:
    return "thesis 5.4.3" if scale == 1.0 else f"input weight x{scale:g}"


def _status(rec: dict[str, Any]) -> str:
    if rec["crashed"]:
        return "crashed"
    return "stable" if rec["stable"] else "not settled"


def run(opts: Options) -> dict[str, Any]:
    """The RTT sweeps without compensation per weight set and step; figure and table."""
    if opts.quick:
        N, dur, alt = 20, 2.0, QUICK_ALTERNATIVE_SCALE
        steps = {"moderate": QUICK_TARGET}
        scales = {"moderate": (1.0, alt)}
        rtts: tuple[float, ...] = (0, 2)
    else:
        N, dur, alt = 50, 8.0, ALTERNATIVE_SCALE
        steps = {"moderate": MODERATE_TARGET, "large": TARGET}
        scales = {"moderate": INPUT_SCALES, "large": (1.0, alt)}
        rtts = (0, 1, 2, 3, 4, 5, 6, 8)
    results: list[dict[str, Any]] = []
    runs: dict[tuple[str, float, float], Run] = {}
    jobs = [(s, w, r) for s in steps for w in scales[s] for r in rtts]
    for step, scale, rtt in opts.bar(jobs, "delay degradation", total=len(jobs)):
        target = steps[step]
        W, W_N = scaled_weights(scale)
        r = opts.simulate(opts.nmpc(target, N, W=W, W_e=W_N), target, dur, rtt_periods=rtt)
        r.label = f"RTT {r.rtt_s * 1e3:.0f} ms"
        runs[(step, scale, rtt)] = r
        m = step_metrics(r, START, target)
        rec = {
            "step": step,
            "target": target,
            "weights": _label(scale),
            "input_scale": scale,
            "input_weight": float(W[-1, -1]),
            "rtt_periods": rtt,
            "rtt_ms": r.rtt_s * 1e3,
            "crashed": r.crashed,
            "crash": r.end,
            "stable": m["stable"],
            "overshoot_pct": m["overshoot_pct"],
            "max_overshoot_pct": m["max_overshoot_pct"],
            "oscillations": m["oscillations_total"],
            "settling_s": m["settling_s_max"],
            "rmse": m["rmse"],
            "final_error_m": m["final_error"],
            "fallbacks": r.fallbacks,
        }
        rec["status"] = _status(rec)
        results.append(rec)

    linear = {
        _label(w): dict(
            zip(
                [f"{d:g}" for d in rtts],
                delayed_spectral_radius(w, N, opts.period, rtts, opts.codegen),
                strict=True,
            )
        )
        for w in scales["moderate"]
    }
    limits = {}
    for step in steps:
        for scale in scales[step]:
            mine = [r for r in results if r["step"] == step and r["input_scale"] == scale]
            bad = [r["rtt_periods"] for r in mine if r["crashed"]]
            first = min(bad) if bad else None
            ok = [
                r["rtt_periods"]
                for r in mine
                if not r["crashed"] and (first is None or r["rtt_periods"] < first)
            ]
            rho = linear.get(_label(scale), {})
            lin = [float(d) for d, v in rho.items() if v > 1.0 + RHO_TOL]
            limits[f"{step}/{_label(scale)}"] = {
                "first_crash_rtt_periods": first,
                "largest_rtt_flown_periods": max(ok) if ok else None,
                "stable_rtt_periods": [r["rtt_periods"] for r in mine if r["stable"]],
                "linear_first_unstable_rtt_periods": min(lin) if lin else None,
                "linear_largest_stable_rtt_periods": max(
                    (
                        float(d)
                        for d, v in rho.items()
                        if v <= 1.0 + RHO_TOL and (not lin or float(d) < min(lin))
                    ),
                    default=None,
                ),
            }
    rows = [
        {
            **{k: r[k] for k in ("step", "weights", "input_scale", "input_weight")},
            **{k: r[k] for k in ("rtt_periods", "rtt_ms", "status", "crashed", "stable")},
            **dict(
                zip(
                    ("overshoot_x_pct", "overshoot_y_pct", "overshoot_z_pct"),
                    [None if r["crashed"] else v for v in r["overshoot_pct"]],
                    strict=True,
                )
            ),
            "max_overshoot_pct": None if r["crashed"] else r["max_overshoot_pct"],
            "oscillations": None if r["crashed"] else r["oscillations"],
            "settling_s": r["settling_s"],
            "rmse": r["rmse"],
            "final_error_m": r["final_error_m"],
            "crash": r["crash"],
        }
        for r in results
    ]
    printed = [
        {**row, "overshoot_pct": None if r["crashed"] else r["overshoot_pct"]}
        for row, r in zip(rows, results, strict=True)
    ]
    lines = table(printed, COLUMNS)
    for k, v in limits.items():
        first, flown = v["first_crash_rtt_periods"], v["largest_rtt_flown_periods"]
        lines.append(
            f"{k}: "
            + ("crashes even without delay" if flown is None else f"flies up to RTT {flown:g}")
            + ("" if first is None or flown is None else f", crashes from {first:g}")
            + ("" if first is not None else ", no crash")
            + f" (periods; scanned {', '.join(f'{x:g}' for x in rtts)})"
        )
    lines.append("linearised loop at hover, spectral radius per RTT [periods] (> 1: unstable):")
    for k, v in linear.items():
        lines.append(f"  {k:20s} " + "  ".join(f"{d}: {r:.3f}" for d, r in v.items()))
    fig = _figure(steps, scales, rtts, runs, results, alt, N, limits)
    return finish(
        opts,
        "delay-degradation",
        {
            "N": N,
            "duration_s": dur,
            "start": START,
            "steps": steps,
            "input_scales": {k: list(v) for k, v in scales.items()},
            "alternative_scale": alt,
            "results": results,
            "limits": limits,
            "linear_spectral_radius": linear,
        },
        fig,
        rows,
        lines,
    )


def _short(scale: float) -> str:
    return "thesis" if scale == 1.0 else f"x{scale:g}"


def _figure(
    steps: dict[str, tuple[float, ...]],
    scales: dict[str, tuple[float, ...]],
    rtts: tuple[float, ...],
    runs: dict[tuple[str, float, float], Run],
    results: list[dict[str, Any]],
    alt: float,
    N: int,
    limits: dict[str, Any],
) -> Any:
    """(a, b) the step's x(t) per RTT for the thesis weights / the alternative; (c) maximum
    overshoot and (d) oscillations over the RTT per weight set; (e) the status per weight
    set and RTT (both steps); (f) the largest RTT flown against the response at RTT 0."""
    import matplotlib.pyplot as plt

    fig, axes = figure(2, 3, figsize=(15, 8.6), constrained_layout=False)
    fig.subplots_adjust(left=0.05, right=0.985, bottom=0.07, top=0.87, wspace=0.42, hspace=0.42)
    show = "moderate"
    target = steps[show]
    fig.suptitle(
        f"Crazyflie RTI NMPC (N = {N}) without delay compensation: step (0, 0, 0.4) -> "
        f"{target} under a round-trip time of 0..{max(rtts):g} periods of 15 ms\n"
        "weights of sec. 5.4.3 ('thesis') and the same with the input weight "
        "(6e-2 per krpm^2) scaled by " + ", ".join(_short(w) for w in scales[show] if w != 1.0),
        fontsize=11,
    )
    cmap = plt.get_cmap("viridis")
    for ax, scale, letter in ((axes[0, 0], 1.0, "a"), (axes[0, 1], alt, "b")):
        for i, rtt in enumerate(rtts):
            r = runs.get((show, scale, rtt))
            if r is None or r.t.size == 0:
                continue
            c = cmap(i / max(len(rtts) - 1, 1))
            lab = f"RTT {rtt:g} ({r.rtt_s * 1e3:.0f} ms)" + (
                f", crashed at {r.t[-1]:.2f} s" if r.crashed else ""
            )
            ax.plot(r.t, r.p[:, 0], color=c, lw=1.2, label=lab)
            if r.crashed:
                ax.plot(r.t[-1], min(r.p[-1, 0], target[0] * 1.65), "x", color=c, ms=8, mew=2)
        ax.axhline(target[0], color="k", ls="--", lw=0.9, label="reference")
        ax.set_ylim(-0.05, target[0] * 1.7)
        ax.set_xlim(0.0, min(4.0, max(r.t[-1] for r in runs.values() if r.t.size)))
        ax.set_xlabel("t [s]")
        ax.set_ylabel("x [m]")
        ax.grid(alpha=0.3)
        ax.legend(**{**LEGEND, "fontsize": 7}, loc="lower right", bbox_to_anchor=(1.0, 0.02))
        title(ax, f"({letter}) {_label(scale)}: x(t) per RTT (x: crash)")
    colors = {s: cmap(i / max(len(scales[show]) - 1, 1)) for i, s in enumerate(scales[show])}
    for ax, key, ylabel, letter, name in (
        (axes[1, 0], "max_overshoot_pct", "max. overshoot over x, y, z [%]", "c", "overshoot"),
        (axes[1, 1], "oscillations", "oscillations (2 % band crossings)", "d", "oscillations"),
    ):
        for i, scale in enumerate(scales[show]):
            rs = sorted(
                (r for r in results if r["step"] == show and r["input_scale"] == scale),
                key=lambda r: r["rtt_periods"],
            )
            xs = [r["rtt_periods"] for r in rs if not r["crashed"]]
            ys = [r[key] for r in rs if not r["crashed"]]
            c = colors[scale]
            lw = 2.2 if scale in (1.0, alt) else 1.0
            ax.plot(xs, ys, "o-", color=c, lw=lw, ms=4, label=_label(scale))
            xb = [r["rtt_periods"] for r in rs if r["crashed"]]
            ax.plot(xb, [0.97 - 0.03 * i] * len(xb), "x", color=c, ms=6, mew=1.8,
                    transform=ax.get_xaxis_transform(), clip_on=False)  # fmt: skip
        ax.set_xlabel("round-trip time [periods]")
        ax.set_ylabel(ylabel)
        ax.set_xticks(list(rtts))
        ax.grid(alpha=0.3)
        ax.set_ylim(0, max([1.0] + [r[key] or 0.0 for r in results if not r["crashed"]]) * 1.6)
        ax.legend(**{**LEGEND, "fontsize": 7}, loc="upper left", bbox_to_anchor=(0, 0.8), ncol=2)
        title(ax, f"({letter}) {name} vs RTT, {show} step (x at the top: crashed)")
    axes[0, 1].set_ylim(axes[0, 0].get_ylim())
    _stability_map(axes[0, 2], steps, scales, rtts, results)
    _limits_bar(axes[1, 2], scales, rtts, results, limits)
    return fig


_STATUS_CODE = {"stable": 2, "not settled": 1, "crashed": 0}


def _stability_map(ax: Any, steps, scales, rtts, results) -> None:
    """(e) status per (step, weight set) row and RTT column; cells show the overshoot."""
    from matplotlib.colors import ListedColormap

    rows = [(s, w) for s in steps for w in scales[s]]
    grid = np.full((len(rows), len(rtts)), np.nan)
    for i, (s, w) in enumerate(rows):
        for j, rtt in enumerate(rtts):
            rec = next(
                (r for r in results if r["step"] == s and r["input_scale"] == w
                 and r["rtt_periods"] == rtt), None,
            )  # fmt: skip
            if rec is None:
                continue
            grid[i, j] = _STATUS_CODE[rec["status"]]
            txt = "crash" if rec["crashed"] else f"{rec['max_overshoot_pct']:.0f}%"
            ax.text(j, i, txt, ha="center", va="center", fontsize=6.5, clip_on=True)
    cols = ["#e8807f", "#ffd966", "#93c47d"]
    ax.imshow(grid, cmap=ListedColormap(cols), vmin=0, vmax=2, aspect="auto")
    ax.set_xticks(range(len(rtts)), [f"{r:g}" for r in rtts])
    ax.set_yticks(range(len(rows)), [f"{s}, {_short(w)}" for s, w in rows], fontsize=8)
    ax.set_xlabel("round-trip time [periods]")
    ax.set_xticks(np.arange(-0.5, len(rtts)), minor=True)
    ax.set_yticks(np.arange(-0.5, len(rows)), minor=True)
    ax.grid(which="minor", color="w", lw=1.5)
    ax.tick_params(which="minor", length=0)
    title(ax, "(e) green stable, yellow not settled, red crashed\n(cells: max. overshoot)")


def _limits_bar(ax: Any, scales, rtts, results, limits) -> None:
    """(f) the largest RTT flown without a crash per weight set (moderate step), with the
    response at RTT 0: the delay margin is bought with a slower, less damped response."""
    show = "moderate"
    pos, ys, notes, labels = [], [], [], []
    for scale in scales[show]:
        mine = [r for r in results if r["step"] == show and r["input_scale"] == scale]
        crash = [r["rtt_periods"] for r in mine if r["crashed"]]
        first = min(crash) if crash else None
        flown = [r["rtt_periods"] for r in mine
                 if not r["crashed"] and (first is None or r["rtt_periods"] < first)]  # fmt: skip
        r0 = next((r for r in mine if r["rtt_periods"] == 0), None)
        pos.append(len(pos))
        labels.append(_short(scale))
        ys.append(max(flown) if flown else 0.0)
        if r0 is None or r0["crashed"]:
            notes.append("crashes at RTT 0")
        else:
            st = r0["settling_s"]
            notes.append(
                f"RTT 0: {r0['max_overshoot_pct']:.0f} %, "
                + (f"settles {st:.1f} s" if st is not None else "not settled")
            )
    ax.barh(pos, ys, color="#6fa8dc", label="closed loop: largest RTT flown")
    key = "linear_largest_stable_rtt_periods"
    lin = [limits[f"{show}/{_label(w)}"][key] for w in scales[show]]
    lp = [(p, v) for p, v in zip(pos, lin, strict=True) if v is not None]
    if lp:
        ax.plot([v for _, v in lp], [p for p, _ in lp], "k|", ms=16, mew=2.5,
                label="linearised at hover: largest stable RTT")  # fmt: skip
    ax.legend(**{**LEGEND, "fontsize": 7}, loc="lower right")
    ax.set_yticks(pos, [f"{lab}\n{n}" for lab, n in zip(labels, notes, strict=True)], fontsize=7)
    ax.set_xlabel("largest RTT without a crash [periods]")
    ax.set_xlim(0, max(rtts) + 0.5)
    ax.set_xticks(list(rtts))
    ax.grid(alpha=0.3, axis="x")
    title(ax, f"(f) delay margin vs the response, {show} step")
