"""Fig. 5.6 and beyond: steps under a round-trip time, without / with the state predictor.

Two steps from (0, 0, 0.4): the steep one to (1, -1, 1) (the goal) and a moderate one to
(0.3, -0.3, 0.58) on which the uncompensated degradation shows before it crashes. Per
step and mode, RTTs beyond 4 periods are scanned until the loop is unstable. Extra runs
at 4 periods (60 ms): a fractional RTT (2.5 periods), 10 ms jitter with the online RTT
estimate, a plant whose mass is 10 % above the model's, and the goal step with the
clamped (overshoot-free) reference.
"""

from __future__ import annotations

from typing import Any

from nmpc_gym.evaluation.tracking import step_metrics, timing_stats
from nmpc_gym.experiments.crazyflie.harness import (
    MODERATE_TARGET,
    NMPC_CLAMP,
    QUICK_TARGET,
    START,
    TARGET,
    Options,
    Run,
)
from nmpc_gym.experiments.crazyflie.report import (
    LEGEND,
    Column,
    figure,
    finish,
    plot_axis,
    table,
    title,
)

__all__ = ["run"]

COLUMNS = [
    Column("step", "step"),
    Column("rtt_ms", "RTT [ms]", ".1f"),
    Column("compensated", "predictor"),
    Column("stable", "stable"),
    Column("crashed", "crashed"),
    Column("overshoot_pct", "overshoot (x, y, z) [%]"),
    Column("settling_s", "settling [s]"),
    Column("oscillations", "oscill."),
    Column("rmse", "RMSE [m]"),
    Column("solve_p99_ms", "solve p99 [ms]"),
    Column("variant", "variant"),
]


def _variant(rec: dict[str, Any]) -> str:
    parts = []
    if rec.get("jitter_s"):
        parts.append(
            f"jitter {rec['jitter_s'] * 1e3:g} ms"
            + (", online RTT" if rec.get("online_rtt") else "")
        )
    if rec.get("plant_mass_factor", 1.0) != 1.0:
        parts.append(f"plant mass x{rec['plant_mass_factor']:g}")
    if rec.get("clamp_m") is not None:
        parts.append(f"reference clamped to {rec['clamp_m']:g} m")
    return "; ".join(parts)


def run(opts: Options) -> dict[str, Any]:
    """RTT sweeps of both steps with and without the predictor, instability scan, variants."""
    N = 10 if opts.quick else 50
    steps = (
        {"moderate": QUICK_TARGET} if opts.quick else {"large": TARGET, "moderate": MODERATE_TARGET}
    )
    dur = 2.0 if opts.quick else 6.0
    rtts = (0, 2, 4) if opts.quick else (0, 1, 2, 3, 4)
    scan = () if opts.quick else (5, 6, 8, 10, 12, 16, 20)
    results: list[dict[str, Any]] = []
    runs: dict[tuple[str, bool, float], Run] = {}

    def one(
        step: str, rtt: float, comp: bool, clamp: float | None = None, **kw: Any
    ) -> dict[str, Any]:
        target = steps[step]
        r = opts.simulate(
            opts.nmpc(target, N, max_position_error=clamp),
            target,
            dur,
            rtt_periods=rtt,
            compensate=comp,
            **kw,
        )
        r.label = f"RTT {r.rtt_s * 1e3:.0f} ms"
        if not kw and clamp is None:
            runs[(step, comp, rtt)] = r
        rec = {
            "step": step,
            "target": target,
            "rtt_periods": rtt,
            "rtt_ms": r.rtt_s * 1e3,
            "compensated": comp,
            "jitter_s": r.meta["jitter_s"],
            "online_rtt": r.meta["online_rtt"],
            "plant_mass_factor": r.meta["plant_mass_factor"],
            "clamp_m": clamp,
            **step_metrics(r, START, target),
            "solve": timing_stats(r.solve_us),
        }
        rec["variant"] = _variant(rec)
        results.append(rec)
        return rec

    threshold: dict[str, Any] = {}
    for step in steps:
        for comp in (False, True):
            key = "compensated" if comp else "uncompensated"
            for rtt in opts.bar(rtts, f"delay {step} {key}"):
                one(step, rtt, comp)
            mine = [r for r in results if r["step"] == step and r["compensated"] == comp]
            unstable = [r["rtt_periods"] for r in mine if not r["stable"]]
            first = min(unstable) if unstable else None
            if first is None:
                for rtt in opts.bar(scan, f"scan {step} {key}"):
                    if not one(step, rtt, comp)["stable"]:
                        first = rtt
                        break
            mine = [r for r in results if r["step"] == step and r["compensated"] == comp]
            ok = [
                r["rtt_periods"]
                for r in mine
                if r["stable"] and (first is None or r["rtt_periods"] < first)
            ]
            threshold[f"{step}/{key}"] = {
                "first_unstable_rtt_periods": first,
                "first_unstable_rtt_ms": None if first is None else first * opts.period * 1e3,
                "largest_stable_rtt_periods": max(ok) if ok else None,
                "scanned_up_to_periods": max([*rtts, *scan]),
            }
    goal = next(iter(steps))
    if not opts.quick:
        one("large", 2.5, True)  # a fractional RTT
        one("large", 4, True, jitter=0.01, online_rtt=True)  # 60..70 ms, estimated online
        one("large", 4, True, jitter=0.01)  # same, nominal 60 ms compensated
        one("large", 4, True, plant_mass_factor=1.1)  # model-plant mismatch
        one("moderate", 4, True, plant_mass_factor=1.1)
    # the goal step with the clamped reference (overshoot-free), with and without predictor
    one(goal, max(rtts), True, clamp=NMPC_CLAMP)
    one(goal, max(rtts), False, clamp=NMPC_CLAMP)
    if not opts.quick:
        one(goal, 0, False, clamp=NMPC_CLAMP)
        one(goal, max(rtts), True, clamp=NMPC_CLAMP, plant_mass_factor=1.1)

    fig = _figure(opts, steps, rtts, runs, results)
    rows = [
        {
            **{k: r[k] for k in ("step", "rtt_periods", "rtt_ms", "compensated", "jitter_s")},
            "online_rtt": r["online_rtt"],
            "plant_mass_factor": r["plant_mass_factor"],
            "clamp_m": r["clamp_m"],
            "stable": r["stable"],
            "crashed": r["crashed"],
            **dict(
                zip(
                    ("overshoot_x_pct", "overshoot_y_pct", "overshoot_z_pct"),
                    r["overshoot_pct"],
                    strict=True,
                )
            ),
            "max_overshoot_pct": r["max_overshoot_pct"],
            "settling_s": r["settling_s_max"],
            "oscillations": r["oscillations_total"],
            "rmse": r["rmse"],
            "solve_p99_ms": r["solve"]["p99_ms"],
            "variant": r["variant"],
        }
        for r in results
    ]
    printed = [
        {**row, "overshoot_pct": r["overshoot_pct"]} for row, r in zip(rows, results, strict=True)
    ]
    lines = table(printed, COLUMNS)
    for k, v in threshold.items():
        lines.append(
            f"threshold {k}: first unstable RTT = "
            + (
                "none"
                if v["first_unstable_rtt_ms"] is None
                else f"{v['first_unstable_rtt_ms']:g} ms"
            )
            + f", largest stable = {v['largest_stable_rtt_periods']} periods"
            f" (scanned to {v['scanned_up_to_periods']})"
        )
    plain_goal = next(
        (
            r
            for r in results
            if r["step"] == goal
            and r["compensated"]
            and r["rtt_periods"] == max(rtts)
            and not r["variant"]
        ),
        None,
    )
    clamped_goal = next(
        (
            r
            for r in results
            if r["step"] == goal
            and r["compensated"]
            and r["rtt_periods"] == max(rtts)
            and r["clamp_m"] == NMPC_CLAMP
            and r["plant_mass_factor"] == 1.0
        ),
        None,
    )
    return finish(
        opts,
        "delay",
        {
            "N": N,
            "start": START,
            "steps": steps,
            "results": results,
            "threshold": threshold,
            "goal_rtt_max_compensated": plain_goal,
            "goal_rtt_max_compensated_clamped": clamped_goal,
            "nmpc_clamp_m": NMPC_CLAMP,
        },
        fig,
        rows,
        lines,
    )


def _figure(
    opts: Options,
    steps: dict[str, tuple[float, ...]],
    rtts: tuple[float, ...],
    runs: dict[tuple[str, bool, float], Run],
    results: list[dict[str, Any]],
) -> Any:
    """(a) x(t) without, (b) with the predictor on the moderate step; (c) settling time and
    (d) RMSE over the RTT for both steps and modes, unstable runs marked."""
    fig, axes = figure(2, 2, figsize=(10, 6.6))
    show = "moderate"
    target = steps[show]
    comp_rtts = sorted(rtt for (s, c, rtt) in runs if s == show and c)
    wide = sorted({comp_rtts[0], max(rtts), *comp_rtts[len(comp_rtts) // 2 :: 3], comp_rtts[-1]})
    for ax, comp, shown, letter in (
        (axes[0, 0], False, rtts, "a"),
        (axes[0, 1], True, wide, "b"),
    ):
        for rtt in shown:
            plot_axis(ax, runs[(show, comp, rtt)], 0, lw=1.2)
        ax.axhline(target[0], color="k", ls="--", lw=0.9, label="reference")
        ax.set_ylim(-0.1, target[0] * 1.6)
        ax.set_xlabel("t [s]")
        ax.set_ylabel("x [m]")
        ax.grid(alpha=0.3)
        ax.legend(**{**LEGEND, "fontsize": 7}, loc="lower right")
        mode = "with the state predictor" if comp else "no delay compensation"
        title(ax, f"({letter}) step to {target}, {mode}")
    for ax, key, ylabel, letter in (
        (axes[1, 0], "settling_s_max", "settling time [s]", "c"),
        (axes[1, 1], "rmse", "RMSE [m]", "d"),
    ):
        tops = iter((0.96, 0.90, 0.84, 0.78))
        for step in steps:
            for comp, ls in ((False, ":"), (True, "-")):
                rs = sorted(
                    (
                        r
                        for r in results
                        if r["step"] == step and r["compensated"] == comp and not r["variant"]
                    ),
                    key=lambda r: r["rtt_ms"],
                )
                xs = [r["rtt_ms"] for r in rs]
                ys = [r[key] if r["stable"] else float("nan") for r in rs]
                mode = "predictor" if comp else "no compensation"
                (line,) = ax.plot(xs, ys, "o" + ls, ms=4, label=f"{step}, {mode}")
                bad = [r for r in rs if not r["stable"]]
                if not bad:
                    continue
                xb, c = [r["rtt_ms"] for r in bad], line.get_color()
                if key == "rmse":  # a crashed run has an RMSE (of the part it flew)
                    ax.plot(xb, [r["rmse"] for r in bad], "x", color=c, ms=8, mew=2)
                else:  # ... but no settling time: marked near the top edge
                    ax.plot(xb, [next(tops)] * len(xb), "x", color=c, ms=8, mew=2,
                            transform=ax.get_xaxis_transform(), clip_on=False)  # fmt: skip
        ax.plot([], [], "kx", ms=8, mew=2, label="x: unstable / crashed")
        ax.set_xlabel("round-trip time [ms]")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.legend(**{**LEGEND, "fontsize": 7})
        title(ax, f"({letter}) {ylabel.split(' [')[0]} over the RTT")
    axes[1, 1].set_yscale("log")
    return fig
