"""Thesis chapter 5 as commands: Crazyflie position control under communication delay.

``nmpc-gym crazyflie <name> --out DIR [--quick]`` (or ``python -m
nmpc_gym.experiments.crazyflie <name> ...``) runs one experiment on
``nmpc_gym/Crazyflie-v0`` and writes ``DIR/<name>.png``, ``DIR/<name>.json`` (the
numbers, printed as well) and ``DIR/<name>.csv``:

* ``horizons`` - closed loop for N = 10..50 (Fig. 5.3): the steep step
  (0, 0, 0.4) -> (1, -1, 1) and the helix, tracking RMSE per axis;
* ``solvers`` - time per RTI vs N for each QP backend (Fig. 5.4), median / p99,
  and where condensing stops paying;
* ``lqr-vs-nmpc`` - steps of growing size (Fig. 5.5): overshoot, settling time,
  RMSE, input-bound violations (LQR saturated like a real motor);
* ``delay`` - the step without / with the state predictor for RTT = 0..4 periods
  (Fig. 5.6), then the RTT at which each becomes unstable, a fractional RTT and an
  online-estimated jittery RTT;
* ``helix``, ``smooth-step`` - the references of sec. 5.5.5 at RTT = 60 ms with the
  solve times over time (Fig. 5.10).

``--quick`` runs a seconds-long version (short horizons and runs, small steps) used
by the tests. Times are wall-clock on the machine at hand (shared CPUs inflate the
tails): they are measurements, not assertions.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import nmpc_gym  # noqa: F401 - registers the envs
from nmpc_gym.control import (
    DelayCompensated,
    PositionLQR,
    PositionNMPC,
    RTTEstimator,
    StatePredictor,
    Trajectory,
    helix,
    reference_function,
    smooth_step,
)
from nmpc_gym.experiments import CRAZYFLIE_EXPERIMENTS
from nmpc_gym.experiments.common import (
    environment_info,
    new_figure,
    output_dir,
    progress,
    save_figure,
    write_csv,
    write_json,
)
from nmpc_gym.wrappers.delay import CommunicationDelay

__all__ = ["EXPERIMENTS", "Run", "main", "simulate", "step_metrics", "tracking_metrics"]

DT = 0.015
START = (0.0, 0.0, 0.4)
TARGET = (1.0, -1.0, 1.0)
QUICK_TARGET = (0.3, -0.3, 0.7)
ENV_SUBSTEPS = 3
#: Position-error clamp [m] of the ``lqr-clamped`` variant in ``lqr-vs-nmpc``.
LQR_CLAMP = 0.05
#: Clamp radius [m] of the NMPC's position reference (``PositionNMPC.max_position_error``)
#: in the ``clamped`` runs: the plain RTI flips on the 1.4 m step for N <= 40 (its
#: Gauss-Newton QP at hover barely penalises rotation); 0.3 m keeps N = 10..50 in the
#: RTI's region of attraction and removes the overshoot. The plain runs are kept.
NMPC_CLAMP = 0.3


# ============================================================================ simulation
@dataclass
class Run:
    """Log of one closed-loop run (arrays over the control periods actually flown)."""

    label: str
    t: np.ndarray  # time after each step [s]
    p: np.ndarray  # true position after each step (T, 3)
    ref: np.ndarray  # reference at the same time (T, 3)
    u: np.ndarray  # input sent at each step (T, 4)
    solve_us: np.ndarray  # controller time per step [us] (RTI time_total for the NMPC)
    crashed: bool
    crash: str
    unsat_violation: np.ndarray  # max(u_unsat - 22, -u_unsat, 0) per step [krpm]
    fallbacks: int = 0
    meta: dict[str, Any] = field(default_factory=dict)
    qp_us: np.ndarray = field(default_factory=lambda: np.zeros(0))  # NMPC: QP solve [us]
    prep_us: np.ndarray = field(default_factory=lambda: np.zeros(0))  # NMPC: preparation [us]
    qp_iter: np.ndarray = field(default_factory=lambda: np.zeros(0))  # NMPC: QP iterations


def simulate(
    controller: Callable[..., Any],
    reference: Any,
    duration: float,
    *,
    rtt_periods: float = 0.0,
    compensate: bool = False,
    online_rtt: bool = False,
    jitter: float = 0.0,
    start: Sequence[float] = START,
    seed: int = 0,
    label: str = "",
    show_progress: bool = False,
    plant_mass_factor: float = 1.0,
) -> Run:
    """Fly ``controller(x, t) -> u`` on ``Crazyflie-v0`` behind a communication delay.

    Args:
        controller: e.g. :class:`PositionNMPC` or :class:`PositionLQR` (a fresh one).
        reference: the position reference the metrics compare with (the controller
            holds its own copy).
        duration: seconds to fly.
        rtt_periods: round-trip time in control periods (any number >= 0), split by
            :meth:`CommunicationDelay.from_rtt`.
        compensate: put a :class:`StatePredictor` (true model) in front of the controller.
        online_rtt: the predictor compensates a median estimate of the measured RTT
            (:class:`RTTEstimator`) instead of the nominal one.
        jitter: measurement-delay jitter [s] (uniform, seeded).
        start: hover position at ``t = 0``.
        seed: env / jitter seed.
        label: name of the run.
        show_progress: tqdm bar over the steps.
        plant_mass_factor: the simulated plant's mass relative to the model's
            (model-plant mismatch; the controller and predictor keep the nominal model).
    """
    n_steps = round(duration / DT)
    ref_fn = reference_function(reference)
    plant = None
    if plant_mass_factor != 1.0:
        from dataclasses import replace

        from nmpc_gym.models.quadrotor import CrazyflieParams

        base = CrazyflieParams()
        plant = replace(base, m=base.m * float(plant_mass_factor))
    env = gym.make(
        "nmpc_gym/Crazyflie-v0",
        reference=ref_fn,
        start=tuple(start),
        init_noise=0.0,
        substeps=ENV_SUBSTEPS,
        max_episode_steps=n_steps + 1,
        plant_params=plant,
    )
    env = CommunicationDelay.from_rtt(env, rtt_periods, unit="periods", jitter=jitter, seed=seed)
    model = env.unwrapped.model
    ctrl: Callable[..., Any] = controller
    if compensate:
        pred = StatePredictor(
            model, DT, rtt=env.rtt, substeps=ENV_SUBSTEPS, max_rtt=env.rtt + jitter + 10 * DT
        )
        est = RTTEstimator(initial=env.rtt) if online_rtt else None
        ctrl = DelayCompensated(controller, pred, est)
    _, info = env.reset(seed=seed)
    T, P, R, U, S, V = [], [], [], [], [], []
    QP, PR, QI = [], [], []
    crashed, crash, fallbacks = False, "", 0
    nmpc = controller if isinstance(controller, PositionNMPC) else None
    lqr = controller if isinstance(controller, PositionLQR) else None
    it = range(n_steps)
    if show_progress:
        it = progress(it, label or "run")
    for k in it:
        x_meas = info["state"]
        t_now = k * DT
        t0 = time.perf_counter()
        if compensate:
            d = info["delay"]
            u = ctrl(x_meas, d["measurement_time"], rtt=d["rtt"] if online_rtt else None)
        else:
            u = ctrl(x_meas, t_now)
        elapsed = (time.perf_counter() - t0) * 1e6
        if nmpc is not None and nmpc.last is not None:
            S.append(nmpc.last.time_total)
            QP.append(nmpc.last.time_qp)
            PR.append(nmpc.last.time_prep)
            QI.append(nmpc.last.qp_iter)
            fallbacks += bool(nmpc.last.fallback)
        else:
            S.append(elapsed)
        uu = lqr.last_unsaturated if lqr is not None else u
        V.append(float(np.max(np.maximum(np.maximum(uu - 22.0, -uu), 0.0))))
        _, _, terminated, _, info = env.step(u)
        xt = info["true_state"]
        T.append((k + 1) * DT)
        P.append(xt[0:3].copy())
        R.append(np.asarray(ref_fn((k + 1) * DT), dtype=float))
        U.append(np.asarray(u, dtype=float))
        if terminated:
            crashed, crash = True, str(info.get("crash", "terminated"))
            break
    env.close()
    return Run(
        label,
        np.array(T),
        np.array(P).reshape(-1, 3),
        np.array(R).reshape(-1, 3),
        np.array(U).reshape(-1, 4),
        np.array(S),
        crashed,
        crash,
        np.array(V),
        fallbacks,
        {
            "rtt_s": rtt_periods * DT,
            "rtt_periods": rtt_periods,
            "compensated": compensate,
            "online_rtt": online_rtt,
            "jitter_s": jitter,
            "duration_s": duration,
        },
        np.array(QP),
        np.array(PR),
        np.array(QI),
    )


# ============================================================================ metrics
def tracking_metrics(run: Run, skip: float = 0.0) -> dict[str, Any]:
    """RMSE per axis and of the distance [m] (after ``skip`` seconds), crash flag."""
    sel = run.t > skip
    e = run.p[sel] - run.ref[sel]
    rmse = np.sqrt(np.mean(e**2, axis=0)) if e.size else np.full(3, np.nan)
    return {
        "rmse_x": rmse[0],
        "rmse_y": rmse[1],
        "rmse_z": rmse[2],
        "rmse": float(np.sqrt(np.mean(np.sum(e**2, axis=1)))) if e.size else float("nan"),
        "max_error": float(np.max(np.linalg.norm(e, axis=1))) if e.size else float("nan"),
        "crashed": run.crashed,
        "crash": run.crash,
        "flown_s": float(run.t[-1]) if run.t.size else 0.0,
    }


def step_metrics(
    run: Run,
    start: Sequence[float],
    target: Sequence[float],
    band: float = 0.02,
    stable_tol: float = 0.05,
    stable_window: float = 1.0,
) -> dict[str, Any]:
    """Step-response numbers of a run.

    * ``overshoot_pct``: per axis, the largest excursion beyond the target against
      the step direction, in % of the step (axes with a step under 1 mm: ``None``);
      ``max_overshoot_pct`` over the axes;
    * ``settling_s``: per axis, the first time after which the error stays within
      ``band`` (2 %) of the step (``None`` if it never settles); ``settling_s_max``;
    * ``oscillations``: per axis, how often the error crosses from one side of the
      band to the other (0: monotone or one overshoot that decays without crossing back);
    * ``stable``: no crash and the distance to the target stays below
      ``stable_tol`` (5 cm) over the last ``stable_window`` (1 s) of the run;
    * RMSE (:func:`tracking_metrics`), ``bound_violation_steps`` /
      ``max_bound_violation`` of the *commanded* (pre-saturation) input [krpm].
    """
    s0, s1 = np.asarray(start, float), np.asarray(target, float)
    step = s1 - s0
    out: dict[str, Any] = tracking_metrics(run)
    os_, st, osc = [], [], []
    for j in range(3):
        a = abs(step[j])
        if a < 1e-3 or run.t.size == 0:
            os_.append(None)
            st.append(None)
            osc.append(None)
            continue
        sgn = np.sign(step[j])
        e = (run.p[:, j] - s1[j]) * sgn  # > 0: beyond the target
        os_.append(max(float(np.max(e)) / a * 100.0, 0.0))
        outside = np.abs(e) > band * a
        if run.crashed or outside[-1]:
            st.append(None)
        else:
            idx = np.nonzero(outside)[0]
            st.append(float(run.t[idx[-1] + 1]) if idx.size else float(run.t[0]))
        side = np.where(e > band * a, 1, np.where(e < -band * a, -1, 0))
        side = side[side != 0]
        osc.append(int(np.sum(side[1:] != side[:-1])) if side.size else 0)
    out["overshoot_pct"] = os_
    vals = [v for v in os_ if v is not None]
    out["max_overshoot_pct"] = max(vals) if vals else None
    out["settling_s"] = st
    sv = [v for v in st if v is not None]
    out["settling_s_max"] = max(sv) if len(sv) == len(vals) and sv else None
    out["oscillations"] = osc
    out["oscillations_total"] = int(sum(v for v in osc if v is not None))
    tail = run.t > (run.t[-1] - stable_window) if run.t.size else np.zeros(0, bool)
    dist = np.linalg.norm(run.p - s1, axis=1)
    out["stable"] = bool(
        not run.crashed and run.t.size and dist[tail].size and float(dist[tail].max()) < stable_tol
    )
    out["final_error"] = float(dist[-1]) if dist.size else None
    out["bound_violation_steps"] = int(np.sum(run.unsat_violation > 1e-9))
    out["max_bound_violation"] = (
        float(run.unsat_violation.max()) if run.unsat_violation.size else 0.0
    )
    return out


def timing_stats(us: np.ndarray) -> dict[str, float]:
    """Median, mean, p99 and max of times in microseconds (returned in ms)."""
    us = np.asarray(us, dtype=float)
    if us.size == 0:
        return {
            "median_ms": float("nan"),
            "mean_ms": float("nan"),
            "p99_ms": float("nan"),
            "max_ms": float("nan"),
        }
    return {
        "median_ms": float(np.median(us)) / 1e3,
        "mean_ms": float(np.mean(us)) / 1e3,
        "p99_ms": float(np.percentile(us, 99)) / 1e3,
        "max_ms": float(np.max(us)) / 1e3,
    }


def _run_rows(runs: Sequence[Run]) -> tuple[list[str], list[list[Any]]]:
    header = [
        "run",
        "t",
        "x",
        "y",
        "z",
        "x_ref",
        "y_ref",
        "z_ref",
        "u1",
        "u2",
        "u3",
        "u4",
        "solve_us",
    ]
    rows = []
    for r in runs:
        for k in range(r.t.size):
            rows.append([r.label, r.t[k], *r.p[k], *r.ref[k], *r.u[k], r.solve_us[k]])
    return header, rows


def _fmt(v: Any, f: str = ".3g") -> str:
    if v is None:
        return "-"
    if isinstance(v, (list, tuple)):
        return "(" + ", ".join(_fmt(x, f) for x in v) + ")"
    if isinstance(v, (bool, np.bool_)):
        return str(bool(v))
    if isinstance(v, (float, np.floating)):
        return format(float(v), f)
    return str(v)


def _plot_xyz(axes: Sequence[Any], runs: Sequence[Run], ref: bool = True) -> None:
    for j, name in enumerate("xyz"):
        ax = axes[j]
        for r in runs:
            (line,) = ax.plot(r.t, r.p[:, j], label=r.label, lw=1.2)
            if r.crashed and r.t.size:
                ax.plot(r.t[-1], r.p[-1, j], "x", color=line.get_color(), ms=8)
        if ref and runs:
            longest = max(runs, key=lambda r: r.t.size)
            ax.plot(longest.t, longest.ref[:, j], "k--", lw=0.9, label="reference")
        ax.set_ylabel(f"{name} [m]")
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("t [s]")


class _Ctx:
    """Options shared by the experiments."""

    def __init__(self, out: Path, quick: bool, codegen: bool, show_progress: bool) -> None:
        self.out, self.quick, self.codegen, self.show = out, quick, codegen, show_progress

    def nmpc(self, reference: Any, N: int, **kw: Any) -> PositionNMPC:
        return PositionNMPC(reference, N=N, dt=DT, codegen=self.codegen, **kw)

    def bar(self, it: Any, desc: str, total: int | None = None) -> Any:
        return progress(it, desc, total=total, disable=not self.show)


def _finish(
    ctx: _Ctx,
    name: str,
    data: dict[str, Any],
    fig: Any,
    csv_header: Sequence[str],
    csv_rows: list[list[Any]],
    lines: list[str],
) -> dict[str, Any]:
    data = {"experiment": name, "quick": ctx.quick, **data, "environment": environment_info()}
    files = {
        "json": write_json(ctx.out / f"{name}.json", data),
        "csv": write_csv(ctx.out / f"{name}.csv", csv_header, csv_rows),
        "png": save_figure(fig, ctx.out / f"{name}.png"),
    }
    print(f"== crazyflie {name}" + (" (quick)" if ctx.quick else ""))
    for ln in lines:
        print(ln)
    print("files: " + ", ".join(str(p) for p in files.values()))
    data["files"] = {k: str(v) for k, v in files.items()}
    return data


# ============================================================================ experiments
def exp_horizons(ctx: _Ctx) -> dict[str, Any]:
    """Fig. 5.3: closed loop for N = 10..50, the steep step and the helix."""
    Ns = (10, 20) if ctx.quick else (10, 20, 30, 40, 50)
    target = QUICK_TARGET if ctx.quick else TARGET
    t_step = 1.5 if ctx.quick else 6.0
    hx = helix(duration=2.0 if ctx.quick else 15.0)
    t_hel = hx.duration
    results, step_runs, rows_tab = [], [], []
    plain_runs = []
    for N in ctx.bar(Ns, "horizons"):
        r_p = simulate(ctx.nmpc(target, N), target, t_step, label=f"N={N} plain")
        m_p = step_metrics(r_p, START, target)
        r_s = simulate(
            ctx.nmpc(target, N, max_position_error=NMPC_CLAMP), target, t_step, label=f"N={N}"
        )
        m_s = step_metrics(r_s, START, target)
        plain_runs.append(r_p)
        r_h = simulate(ctx.nmpc(hx, N), hx, t_hel, label=f"N={N}")
        m_h = tracking_metrics(r_h)
        m_h1 = tracking_metrics(r_h, skip=1.0)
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
        rows_tab.append(
            [
                N,
                m_s["rmse_x"],
                m_s["rmse_y"],
                m_s["rmse_z"],
                m_s["crashed"],
                m_s["max_overshoot_pct"],
                m_s["settling_s_max"],
                m_h["rmse_x"],
                m_h["rmse_y"],
                m_h["rmse_z"],
                m_h["crashed"],
                m_h1["rmse"],
                m_p["rmse_x"],
                m_p["rmse_y"],
                m_p["rmse_z"],
                m_p["crashed"],
                m_p["crash"] if "crash" in m_p else r_p.crash,
                float(r_p.t[-1]) if r_p.t.size else 0.0,
                m_p["max_overshoot_pct"],
                m_p["settling_s_max"],
            ]
        )
    fig, axes = new_figure(2, 2, figsize=(9, 5.6))
    _plot_xyz([axes[0, 0], axes[0, 1], axes[1, 0]], step_runs)
    for j, ax in enumerate((axes[0, 0], axes[0, 1], axes[1, 0])):
        for r in plain_runs:
            ax.plot(r.t, r.p[:, j], ":", lw=0.8, color="0.5")
    axes[0, 0].set_title(
        f"step {START} -> {target}, reference clamped to {NMPC_CLAMP} m (dotted: plain)",
        fontsize=8,
    )
    axes[0, 0].legend(fontsize=7)
    ax = axes[1, 1]
    for _j, name in enumerate("xyz"):
        ax.plot(Ns, [r["helix"][f"rmse_{name}"] for r in results], "o-", label=f"helix {name}")
    ax.set_xlabel("N")
    ax.set_ylabel("RMSE [m]")
    ax.set_title("helix tracking RMSE")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    lines = [
        f"step, reference clamped to {NMPC_CLAMP} m (PositionNMPC.max_position_error):",
        "N   step RMSE (x, y, z) [m]    crash  overshoot%  settle[s] | helix RMSE (x, y, z) [m] crash | helix RMSE after 1 s",  # noqa: E501
    ]
    for r in rows_tab:
        lines.append(
            f"{r[0]:<3} {_fmt(tuple(r[1:4]))}  {_fmt(r[4])}  {_fmt(r[5])}  {_fmt(r[6])} | "
            f"{_fmt(tuple(r[7:10]))} {_fmt(r[10])} | {_fmt(r[11])}"
        )
    lines.append("plain step (thesis formulation, no clamp):")
    lines.append("N   step RMSE (x, y, z) [m]    crash (reason, at t [s])  overshoot%  settle[s]")
    for r in rows_tab:
        lines.append(
            f"{r[0]:<3} {_fmt(tuple(r[12:15]))}  {_fmt(r[15])} ({r[16] or '-'}, {_fmt(r[17])})  "
            f"{_fmt(r[18])}  {_fmt(r[19])}"
        )
    best = min(results, key=lambda r: (r["step"]["crashed"], r["helix"]["rmse"]))
    return _finish(
        ctx,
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
        [
            "N",
            "step_rmse_x",
            "step_rmse_y",
            "step_rmse_z",
            "step_crashed",
            "step_max_overshoot_pct",
            "step_settling_s",
            "helix_rmse_x",
            "helix_rmse_y",
            "helix_rmse_z",
            "helix_crashed",
            "helix_rmse_after_1s",
            "plain_step_rmse_x",
            "plain_step_rmse_y",
            "plain_step_rmse_z",
            "plain_step_crashed",
            "plain_step_crash",
            "plain_step_t_end",
            "plain_step_max_overshoot_pct",
            "plain_step_settling_s",
        ],
        rows_tab,
        lines,
    )


QP_BACKENDS = ("daqp_condensed", "osqp_condensed", "osqp_sparse")


def exp_solvers(ctx: _Ctx) -> dict[str, Any]:
    """Fig. 5.4: time per RTI vs N for each QP backend (closed-loop helix tracking)."""
    from nmpc_gym.nmpc.qp import daqp_available

    Ns = (10, 20) if ctx.quick else (10, 20, 30, 40, 50)
    backends = [b for b in QP_BACKENDS if b != "daqp_condensed" or daqp_available()]
    hx = helix(duration=1.0 if ctx.quick else 4.0)
    res: dict[str, dict[int, dict[str, Any]]] = {b: {} for b in backends}
    rows, series = [], {b: [] for b in backends}
    combos = [(b, N) for b in backends for N in Ns]
    for b, N in ctx.bar(combos, "solvers"):
        c = ctx.nmpc(hx, N, qp_solver=b)
        run = simulate(c, hx, hx.duration, label=f"{b} N={N}")
        st = timing_stats(run.solve_us)
        m = tracking_metrics(run)
        res[b][N] = {
            **st,
            "rmse": m["rmse"],
            "crashed": m["crashed"],
            "fallbacks": run.fallbacks,
            "prep_median_ms": float(np.median(run.prep_us)) / 1e3,
            "qp_median_ms": float(np.median(run.qp_us)) / 1e3,
            "qp_iter_median": float(np.median(run.qp_iter)),
            "condensing": c.solver.condensing,
            "compiled": c.solver.compiled,
        }
        series[b].append(st)
        rows.append(
            [
                b,
                N,
                st["median_ms"],
                st["mean_ms"],
                st["p99_ms"],
                st["max_ms"],
                c.solver.condensing,
                m["rmse"],
                run.fallbacks,
                res[b][N]["prep_median_ms"],
                res[b][N]["qp_median_ms"],
                res[b][N]["qp_iter_median"],
            ]
        )

    # break-even: from which N is the sparse QP faster than the condensed one?
    def first_faster(a: str, b: str) -> int | None:
        for N in Ns:
            if res[a][N]["median_ms"] < res[b][N]["median_ms"]:
                return N
        return None

    break_even = {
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
    fig, axes = new_figure(1, 2, figsize=(9, 3.4))
    for b in backends:
        axes[0].plot(Ns, [s["median_ms"] for s in series[b]], "o-", label=b)
        axes[1].plot(Ns, [s["p99_ms"] for s in series[b]], "s--", label=b)
    for ax, t in zip(axes, ("median", "p99"), strict=True):
        ax.axhline(DT * 1e3, color="r", lw=0.8, ls=":")
        ax.set_xlabel("N")
        ax.set_ylabel(f"{t} time per RTI [ms]")
        ax.set_yscale("log")
        ax.grid(alpha=0.3, which="both")
    axes[0].legend(fontsize=7)
    lines = [
        "backend          N   median  mean    p99     max [ms]  condensing  rmse[m]  fallbacks  "
        "prep/QP median [ms]  QP iter"
    ]
    for r in rows:
        lines.append(
            f"{r[0]:<16} {r[1]:<3} {r[2]:7.3f} {r[3]:7.3f} {r[4]:7.3f} {r[5]:7.3f}  {r[6]:<10}  "
            f"{r[7]:.4f}  {r[8]}  {r[9]:.3f}/{r[10]:.3f}  {r[11]:g}"
        )
    lines.append(f"break-even: {break_even}")
    lines.append(
        f"largest p99 over all backends/N: {p99_max:.3f} ms; best backend p99 per N: "
        + ", ".join(f"N={N}: {v:.3f}" for N, v in best_p99.items())
    )
    return _finish(
        ctx,
        "solvers",
        {
            "results": res,
            "break_even": break_even,
            "p99_best_backend_ms": best_p99,
            "p99_max_ms": p99_max,
            "period_ms": DT * 1e3,
            "p99_best_within_period": all(v < DT * 1e3 for v in best_p99.values()),
        },
        fig,
        [
            "backend",
            "N",
            "median_ms",
            "mean_ms",
            "p99_ms",
            "max_ms",
            "condensing",
            "rmse",
            "fallbacks",
            "prep_median_ms",
            "qp_median_ms",
            "qp_iter_median",
        ],
        rows,
        lines,
    )


def exp_lqr_vs_nmpc(ctx: _Ctx) -> dict[str, Any]:
    """Fig. 5.5: steps of growing size, NMPC (N = 50) vs the saturated LQR."""
    direction = np.array(TARGET) - np.array(START)
    scales = (0.05, 1.0) if ctx.quick else (0.05, 0.1, 0.2, 0.5, 1.0)
    N = 10 if ctx.quick else 50
    dur = 1.5 if ctx.quick else 5.0
    results, rows, runs = [], [], {}
    for s in ctx.bar(scales, "lqr-vs-nmpc"):
        target = tuple(np.array(START) + s * direction * (0.3 if ctx.quick and s == 1.0 else 1.0))
        for name in ("nmpc", "nmpc-clamped", "lqr", "lqr-clamped"):
            if name == "nmpc":
                c: Any = ctx.nmpc(target, N)
            elif name == "nmpc-clamped":
                c = ctx.nmpc(target, N, max_position_error=NMPC_CLAMP)
            else:
                c = PositionLQR(
                    target, max_position_error=LQR_CLAMP if name == "lqr-clamped" else None
                )
            run = simulate(c, target, dur, label=f"{name} step x{s}")
            m = step_metrics(run, START, target)
            runs[(name, s)] = run
            results.append({"controller": name, "scale": s, "target": target, **m})
            rows.append(
                [
                    name,
                    s,
                    *target,
                    m["rmse"],
                    m["max_overshoot_pct"],
                    m["settling_s_max"],
                    m["crashed"],
                    m["bound_violation_steps"],
                    m["max_bound_violation"],
                ]
            )
    # the largest step both survive, and the largest step
    both = [s for s in scales if not runs[("lqr", s)].crashed and not runs[("nmpc", s)].crashed]
    s_cmp = max(both) if both else scales[0]
    fig, axes = new_figure(2, 2, figsize=(9, 5.6))
    for r in (
        runs[("nmpc", s_cmp)],
        runs[("lqr", s_cmp)],
        runs[("lqr-clamped", scales[-1])],
        runs[("nmpc", scales[-1])],
    ):
        axes[0, 0].plot(r.t, r.p[:, 0], label=r.label)
        axes[0, 1].plot(r.t, r.p[:, 2], label=r.label)
    for ax, j, nm in ((axes[0, 0], 0, "x"), (axes[0, 1], 2, "z")):
        ax.plot(runs[("nmpc", s_cmp)].t, runs[("nmpc", s_cmp)].ref[:, j], "k--", lw=0.8)
        ax.set_ylabel(f"{nm} [m]")
        ax.set_xlabel("t [s]")
        ax.grid(alpha=0.3)
    axes[0, 0].set_title(f"steps x{s_cmp} (largest plain LQR survives), x{scales[-1]}", fontsize=8)
    axes[0, 0].legend(fontsize=7)
    for name, mk in (("nmpc", "o-"), ("nmpc-clamped", "d-"), ("lqr", "s--"), ("lqr-clamped", "^:")):
        rs = [r for r in results if r["controller"] == name]
        axes[1, 0].plot(
            [r["scale"] for r in rs],
            [r["max_overshoot_pct"] if not r["crashed"] else np.nan for r in rs],
            mk,
            label=name,
        )
        axes[1, 1].plot([r["scale"] for r in rs], [r["rmse"] for r in rs], mk, label=name)
        for r in rs:
            if r["crashed"]:
                axes[1, 1].plot(r["scale"], r["rmse"], "rx", ms=9)
    axes[1, 0].set_ylabel("max overshoot [%]")
    axes[1, 1].set_ylabel("RMSE [m] (x: crashed)")
    for ax in axes[1]:
        ax.set_xlabel("step size (x (1,-1,0.6) m)")
        ax.set_xscale("log")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    lines = [
        f"lqr-clamped: position error clamped to +-{LQR_CLAMP} m per axis; "
        f"nmpc-clamped: position reference clamped to {NMPC_CLAMP} m (radius)",
        "ctrl  scale  target             RMSE[m]  overshoot%  settle[s]  crashed  viol.steps  max viol[krpm]",  # noqa: E501
    ]
    for r in rows:
        lines.append(
            f"{r[0]:<12} {r[1]:<5}  {_fmt(tuple(r[2:5]))}  {_fmt(r[5])}  {_fmt(r[6])}  "
            f"{_fmt(r[7])}  {_fmt(r[8])}  {r[9]}  {_fmt(r[10])}"
        )
    wins = []
    for s in scales:
        for nm in ("nmpc", "nmpc-clamped"):
            n = next(r for r in results if r["controller"] == nm and r["scale"] == s)
            for lq in ("lqr", "lqr-clamped"):
                q = next(r for r in results if r["controller"] == lq and r["scale"] == s)
                wins.append(
                    {
                        "scale": s,
                        "nmpc": nm,
                        "versus": lq,
                        "nmpc_better_rmse": bool(
                            (not n["crashed"]) and (q["crashed"] or n["rmse"] < q["rmse"])
                        ),
                        "nmpc_better_overshoot": bool(
                            (not n["crashed"])
                            and (
                                q["crashed"]
                                or (n["max_overshoot_pct"] or 0) <= (q["max_overshoot_pct"] or 0)
                            )
                        ),
                    }
                )
    lines.append(
        "NMPC better (scale, nmpc, versus, RMSE, overshoot): "
        + str(
            [
                (
                    w["scale"],
                    w["nmpc"],
                    w["versus"],
                    w["nmpc_better_rmse"],
                    w["nmpc_better_overshoot"],
                )
                for w in wins
            ]
        )
    )
    return _finish(
        ctx,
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
        [
            "controller",
            "scale",
            "x_target",
            "y_target",
            "z_target",
            "rmse",
            "max_overshoot_pct",
            "settling_s",
            "crashed",
            "bound_violation_steps",
            "max_bound_violation_krpm",
        ],
        rows,
        lines,
    )


MODERATE_TARGET = (0.3, -0.3, 0.58)


def exp_delay(ctx: _Ctx) -> dict[str, Any]:
    """Fig. 5.6 and beyond: steps under RTT = 0..4 periods, without / with the predictor.

    Two steps from (0, 0, 0.4): the steep one to (1, -1, 1) (the goal) and a moderate
    one to (0.3, -0.3, 0.58) on which the uncompensated degradation can be seen
    before it crashes. Per step and mode, RTTs beyond 4 periods are scanned until the
    loop is unstable. Extra runs at 60 ms: a fractional RTT (37.5 ms), 10 ms jitter
    with the online RTT estimate, and a plant whose mass is 10 % above the model's.
    """
    N = 10 if ctx.quick else 50
    steps = (
        {"moderate": QUICK_TARGET} if ctx.quick else {"large": TARGET, "moderate": MODERATE_TARGET}
    )
    dur = 2.0 if ctx.quick else 6.0
    rtts = (0, 2, 4) if ctx.quick else (0, 1, 2, 3, 4)
    scan = () if ctx.quick else (5, 6, 8, 10, 12, 16, 20)
    results: list[dict[str, Any]] = []
    runs: dict[tuple[str, bool, float], Run] = {}

    def one(
        step: str, rtt: float, comp: bool, clamp: float | None = None, **kw: Any
    ) -> dict[str, Any]:
        target = steps[step]
        run = simulate(
            ctx.nmpc(target, N, max_position_error=clamp),
            target,
            dur,
            rtt_periods=rtt,
            compensate=comp,
            label=f"RTT={rtt * DT * 1e3:.0f} ms {'comp' if comp else 'no comp'}",
            **kw,
        )
        if not kw and clamp is None:
            runs[(step, comp, rtt)] = run
        m = step_metrics(run, START, target)
        rec = {
            "step": step,
            "target": target,
            "rtt_periods": rtt,
            "rtt_ms": rtt * DT * 1e3,
            "compensated": comp,
            **kw,
            **({"clamp": clamp} if clamp is not None else {}),
            **m,
            "solve": timing_stats(run.solve_us),
        }
        results.append(rec)
        return rec

    threshold: dict[str, Any] = {}
    for step in steps:
        for comp in (False, True):
            key = "compensated" if comp else "uncompensated"
            for rtt in ctx.bar(rtts, f"delay {step} {key}"):
                one(step, rtt, comp)
            mine = [r for r in results if r["step"] == step and r["compensated"] == comp]
            unstable = [r["rtt_periods"] for r in mine if not r["stable"]]
            first = min(unstable) if unstable else None
            if first is None:
                for rtt in ctx.bar(scan, f"scan {step} {key}"):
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
                "first_unstable_rtt_ms": None if first is None else first * DT * 1e3,
                "largest_stable_rtt_periods": max(ok) if ok else None,
                "scanned_up_to_periods": max([*rtts, *scan]),
            }
    if not ctx.quick:
        one("large", 2.5, True)  # 37.5 ms: a fractional RTT
        one("large", 4, True, jitter=0.01, online_rtt=True)  # 60..70 ms, estimated online
        one("large", 4, True, jitter=0.01)  # same, nominal 60 ms compensated
        one("large", 4, True, plant_mass_factor=1.1)  # model-plant mismatch
        one("moderate", 4, True, plant_mass_factor=1.1)
    # the goal step with the clamped reference (overshoot-free), with and without predictor
    one(first := next(iter(steps)), max(rtts), True, clamp=NMPC_CLAMP)
    one(first, max(rtts), False, clamp=NMPC_CLAMP)
    if not ctx.quick:
        one(first, 0, False, clamp=NMPC_CLAMP)
        one(first, max(rtts), True, clamp=NMPC_CLAMP, plant_mass_factor=1.1)
    fig, axes = new_figure(2, 2, figsize=(9, 5.6), sharex=True)
    show = "moderate"
    for col, comp in enumerate((False, True)):
        for rtt in rtts:
            r = runs[(show, comp, rtt)]
            axes[0, col].plot(r.t, r.p[:, 0], label=f"RTT={rtt * DT * 1e3:.0f} ms")
            axes[1, col].plot(r.t, r.p[:, 2])
            if r.crashed and r.t.size:  # mark where the run ended in a crash
                axes[0, col].plot(r.t[-1], np.clip(r.p[-1, 0], -0.3, 0.7), "rx", ms=8)
                axes[1, col].plot(r.t[-1], np.clip(r.p[-1, 2], 0.0, 1.0), "rx", ms=8)
        axes[0, col].axhline(steps[show][0], color="k", ls="--", lw=0.8)
        axes[1, col].axhline(steps[show][2], color="k", ls="--", lw=0.8)
        axes[0, col].set_title(
            f"{show} step, " + ("with predictor" if comp else "no compensation (x: crash)")
        )
        axes[0, col].set_ylabel("x [m]")
        axes[1, col].set_ylabel("z [m]")
        axes[1, col].set_xlabel("t [s]")
        for ax in axes[:, col]:
            ax.grid(alpha=0.3)
        axes[0, col].set_ylim(-0.3, steps[show][0] + 0.4)
        axes[1, col].set_ylim(0.0, steps[show][2] + 0.4)
    axes[0, 0].legend(fontsize=7)
    lines = [
        "step     RTT[ms] comp  stable crashed overshoot%(x,y,z)      max%   settle[s]  oscill.  RMSE[m]  solve p99[ms]"  # noqa: E501
    ]
    rows = []
    for r in results:
        tag = ""
        if r.get("jitter"):
            tag += " (jitter 10 ms" + (", online RTT)" if r.get("online_rtt") else ")")
        if r.get("plant_mass_factor"):
            tag += f" (plant mass x{r['plant_mass_factor']})"
        if r.get("clamp"):
            tag += f" (reference clamped to {r['clamp']} m)"
        lines.append(
            f"{r['step']:<8} {r['rtt_ms']:<7.1f} {_fmt(r['compensated']):<5} {_fmt(r['stable']):<6} "  # noqa: E501
            f"{_fmt(r['crashed']):<7} {_fmt(r['overshoot_pct'])}  {_fmt(r['max_overshoot_pct'])}  "
            f"{_fmt(r['settling_s_max'])}  {r['oscillations_total']}  {_fmt(r['rmse'])}  "
            f"{_fmt(r['solve']['p99_ms'])}{tag}"
        )
        rows.append(
            [
                r["step"],
                r["rtt_periods"],
                r["rtt_ms"],
                r["compensated"],
                r.get("jitter", 0.0),
                r.get("online_rtt", False),
                r.get("plant_mass_factor", 1.0),
                r.get("clamp"),
                r["stable"],
                r["crashed"],
                r["max_overshoot_pct"],
                r["settling_s_max"],
                r["oscillations_total"],
                r["rmse"],
            ]
        )
    for k, v in threshold.items():
        lines.append(
            f"threshold {k}: first unstable RTT = {_fmt(v['first_unstable_rtt_ms'])} ms, "
            f"largest stable = {v['largest_stable_rtt_periods']} periods (scanned to {v['scanned_up_to_periods']})"  # noqa: E501
        )
    first_step = next(iter(steps))
    goal = next(
        (
            r
            for r in results
            if r["step"] == first_step
            and r["compensated"]
            and r["rtt_periods"] == max(rtts)
            and len(r)
            and "jitter" not in r
            and "plant_mass_factor" not in r
            and "clamp" not in r
        ),
        None,
    )
    goal_clamped = next(
        (
            r
            for r in results
            if r["step"] == first_step
            and r["compensated"]
            and r["rtt_periods"] == max(rtts)
            and r.get("clamp") == NMPC_CLAMP
            and "plant_mass_factor" not in r
        ),
        None,
    )
    return _finish(
        ctx,
        "delay",
        {
            "N": N,
            "start": START,
            "steps": steps,
            "results": results,
            "threshold": threshold,
            "goal_rtt_max_compensated": goal,
            "goal_rtt_max_compensated_clamped": goal_clamped,
            "nmpc_clamp_m": NMPC_CLAMP,
        },
        fig,
        [
            "step",
            "rtt_periods",
            "rtt_ms",
            "compensated",
            "jitter_s",
            "online_rtt",
            "plant_mass_factor",
            "clamp_m",
            "stable",
            "crashed",
            "max_overshoot_pct",
            "settling_s",
            "oscillations",
            "rmse",
        ],
        rows,
        lines,
    )


def _tracking_experiment(
    ctx: _Ctx, name: str, ref: Trajectory, extra: dict[str, Any]
) -> dict[str, Any]:
    """Track ``ref`` at RTT = 60 ms with / without the predictor; solve times over time."""
    N = 10 if ctx.quick else 50
    rtt = 4
    hold = 0.5 if ctx.quick else 1.5
    dur = ref.duration + hold
    runs, results = [], []
    for comp in ctx.bar((True, False), name):
        run = simulate(
            ctx.nmpc(ref, N),
            ref,
            dur,
            rtt_periods=rtt,
            compensate=comp,
            label="with predictor" if comp else "no compensation",
        )
        runs.append(run)
        m = tracking_metrics(run)
        m1 = tracking_metrics(run, skip=1.0)
        fs = (
            step_metrics(run, ref.p[0], ref.p[-1], stable_window=hold)
            if name == "smooth-step"
            else None
        )
        results.append(
            {
                "compensated": comp,
                **m,
                "rmse_after_1s": m1["rmse"],
                "rmse_after_1s_xyz": [m1["rmse_x"], m1["rmse_y"], m1["rmse_z"]],
                "solve": timing_stats(run.solve_us),
                "fallbacks": run.fallbacks,
                **(
                    {
                        "overshoot_pct": fs["overshoot_pct"],
                        "max_overshoot_pct": fs["max_overshoot_pct"],
                        "stable": fs["stable"],
                    }
                    if fs
                    else {}
                ),
            }
        )
    fig, axes = new_figure(2, 2, figsize=(9, 5.6))
    ax = axes[0, 0]
    for r in runs:
        ax.plot(r.p[:, 0], r.p[:, 1], lw=1.1, label=r.label)
    ax.plot(ref.p[:, 0], ref.p[:, 1], "k--", lw=0.8, label="reference")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    ax = axes[0, 1]
    for r in runs:
        ax.plot(r.t, np.linalg.norm(r.p - r.ref, axis=1), lw=1.0, label=r.label)
    ax.set_ylabel("|p - p_ref| [m]")
    ax.set_xlabel("t [s]")
    ax.set_yscale("log")
    ax.grid(alpha=0.3)
    for r in runs:
        axes[1, 0].plot(r.t, r.p[:, 2], label=r.label)
    axes[1, 0].plot(runs[0].t, runs[0].ref[:, 2], "k--", lw=0.8)
    axes[1, 0].set_ylabel("z [m]")
    axes[1, 0].set_xlabel("t [s]")
    axes[1, 0].grid(alpha=0.3)
    ax = axes[1, 1]
    ax.plot(runs[0].t, runs[0].solve_us / 1e3, lw=0.8, label="RTI time (with predictor)")
    ax.axhline(DT * 1e3, color="r", ls=":", lw=0.8, label="15 ms period")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("solve time [ms]")
    ax.set_title("solution times over time (Fig. 5.10)")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    lines = [
        f"reference {ref.name}: {ref.duration:.2f} s + {hold} s hold, N={N}, RTT={rtt * DT * 1e3:.0f} ms"  # noqa: E501
    ]
    for r in results:
        lines.append(
            f"{'with predictor' if r['compensated'] else 'no compensation':<16} crashed={_fmt(r['crashed'])} "  # noqa: E501
            f"RMSE(x,y,z)={_fmt((r['rmse_x'], r['rmse_y'], r['rmse_z']))} m, RMSE={_fmt(r['rmse'])} m, "  # noqa: E501
            f"after 1 s {_fmt(r['rmse_after_1s'])} m, max err {_fmt(r['max_error'])} m, "
            + (
                f"overshoot {_fmt(r['overshoot_pct'])} %, stable={r['stable']}, "
                if "stable" in r
                else ""
            )
            + f"solve median/p99/max {_fmt(r['solve']['median_ms'])}/{_fmt(r['solve']['p99_ms'])}/"
            f"{_fmt(r['solve']['max_ms'])} ms"
        )
    header, rows = _run_rows(runs)
    return _finish(
        ctx,
        name,
        {"N": N, "rtt_ms": rtt * DT * 1e3, "reference": ref.meta, **extra, "results": results},
        fig,
        header,
        rows,
        lines,
    )


def exp_helix(ctx: _Ctx) -> dict[str, Any]:
    """Sec. 5.5.5 helix at RTT = 60 ms."""
    ref = helix(duration=2.0 if ctx.quick else 15.0)
    ref.save(ctx.out / "helix_reference.npz")
    ref.save(ctx.out / "helix_reference.csv")
    return _tracking_experiment(ctx, "helix", ref, {})


def exp_smooth_step(ctx: _Ctx) -> dict[str, Any]:
    """Sec. 5.5.5 smooth step (IPOPT, T = 6 s, N = 400) at RTT = 60 ms."""
    T, Nr = (1.5, 100) if ctx.quick else (6.0, 400)
    target = QUICK_TARGET if ctx.quick else TARGET
    res = smooth_step(START, target, T=T, N=Nr)
    ref = res.trajectory
    ref.save(ctx.out / "smooth_step_reference.npz")
    ref.save(ctx.out / "smooth_step_reference.csv")
    assert ref.x is not None and ref.u is not None
    F = ctx.nmpc(START, 10).model.discretize(T / Nr, 1)
    defect = max(
        float(np.max(np.abs(np.array(F(res.x[k], res.u[k])).ravel() - res.x[k + 1])))
        for k in range(Nr)
    )
    info = {
        "ipopt": {
            "status": res.status,
            "success": res.success,
            "iterations": res.iterations,
            "build_s": res.time_build,
            "solve_s": res.time_solve,
            "cost": res.cost,
            "max_dynamics_defect": defect,
            "u_min": float(res.u.min()),
            "u_max": float(res.u.max()),
        }
    }
    print(
        f"smooth step IPOPT: {res.status}, {res.iterations} it, build {res.time_build:.2f} s, "
        f"solve {res.time_solve:.2f} s, max defect {defect:.2e}, u in [{res.u.min():.2f}, {res.u.max():.2f}] krpm"  # noqa: E501
    )
    return _tracking_experiment(ctx, "smooth-step", ref, info)


EXPERIMENTS: dict[str, Callable[[_Ctx], dict[str, Any]]] = {
    "horizons": exp_horizons,
    "solvers": exp_solvers,
    "lqr-vs-nmpc": exp_lqr_vs_nmpc,
    "delay": exp_delay,
    "helix": exp_helix,
    "smooth-step": exp_smooth_step,
}
assert tuple(EXPERIMENTS) == CRAZYFLIE_EXPERIMENTS


def run_experiment(
    name: str,
    out: str | Path,
    quick: bool = False,
    codegen: bool = True,
    show_progress: bool = True,
) -> dict[str, Any]:
    """Run one experiment (or ``"all"``) and return its numbers (also written to ``out``)."""
    names = list(EXPERIMENTS) if name == "all" else [name]
    for n in names:
        if n not in EXPERIMENTS:
            raise ValueError(
                f"crazyflie: unknown experiment {n!r}; choose from {[*EXPERIMENTS, 'all']}"
            )
    ctx = _Ctx(output_dir(out), quick, codegen, show_progress)
    data = {}
    for n in names:
        t0 = time.perf_counter()
        data[n] = EXPERIMENTS[n](ctx)
        print(f"({n}: {time.perf_counter() - t0:.1f} s)")
    return data[name] if name != "all" else data


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The command-line options (shared by ``nmpc-gym crazyflie`` and ``python -m``)."""
    p.add_argument("name", choices=[*EXPERIMENTS, "all"], help="experiment to run")
    p.add_argument("--out", default="results/crazyflie", help="output folder (PNG, JSON, CSV)")
    p.add_argument("--quick", action="store_true", help="seconds-long version (used by the tests)")
    p.add_argument("--no-codegen", action="store_true", help="CasADi VM instead of compiled C")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bars")


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``python -m nmpc_gym.experiments.crazyflie``."""
    p = argparse.ArgumentParser(
        prog="nmpc-gym crazyflie",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_arguments(p)
    a = p.parse_args(argv)
    run_experiment(
        a.name, a.out, quick=a.quick, codegen=not a.no_codegen, show_progress=not a.no_progress
    )
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
