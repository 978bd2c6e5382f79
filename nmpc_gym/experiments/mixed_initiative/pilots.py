"""The ch.-7 experiments: seeded pilot runs, Figs. 7.5-7.9, the table."""

from __future__ import annotations

from typing import Any

import numpy as np

from nmpc_gym.envs.quadrotor import QuadrotorEnv
from nmpc_gym.experiments.common import (
    environment_info,
    new_figure,
    progress,
    save_figure,
    write_json,
    write_rows,
)
from nmpc_gym.experiments.mixed_initiative.harness import (
    COLORS,
    PILOT_NAMES,
    Options,
    Run,
    fmt,
    make_env,
    run_episode,
    summarize,
)
from nmpc_gym.presets.mixed_initiative import MixedInitiativeParams

__all__ = ["run_comparison", "run_named"]

#: The safe ball's radius (Table 7.1) and the control period, from their one source.
R_BALL = MixedInitiativeParams().r
PERIOD_MS = 1e3 * QuadrotorEnv.DEFAULT_DT

#: Runs kept in memory for the comparison figures (``all``).
_RUNS: dict[str, list[Run]] = {}
#: The virtual horizons of Fig. 7.9.
NB_SWEEP = (1, 5, 10, 25, 50)
#: Episode length of ``--quick`` [steps] (3 s).
QUICK_STEPS = 200

TABLE_KEYS = (
    ("runs", "runs"),
    ("max_distance", "max dist [m]"),
    ("r", "r [m]"),
    ("runs_outside_ball", "runs outside B"),
    ("time_outside_ball_max", "max time outside B [s]"),
    ("collisions", "collisions"),
    ("crashes", "crashes"),
    ("min_clearance", "min clearance [m]"),
    ("mean_lambda", "mean lambda"),
    ("rotor_speed_violation", "rotor viol. [kHz]"),
    ("torque_violation", "torque viol. [N m]"),
    ("solve_median_us", "solve median [us]"),
    ("solve_mean_us", "solve mean [us]"),
    ("solve_p99_us", "solve p99 [us]"),
    ("cpu_median_us", "CPU median [us]"),
    ("cpu_p99_us", "CPU p99 [us]"),
    ("late_steps", "late (> period)"),
    ("fallbacks", "fallbacks"),
)


def _pilot_runs(pilot: str, opts: Options, n_b: int = 10, n_runs: int | None = None,
                seed0: int = 0) -> list[Run]:  # fmt: skip
    env = make_env(n_b=n_b, codegen=opts.codegen, deadline=opts.deadline)
    n = opts.n_runs(20, 2) if n_runs is None else n_runs
    steps = QUICK_STEPS if opts.quick else None
    out = []
    bar = progress(range(n), f"{pilot} N_b={n_b}", disable=not opts.show_progress)
    for k in bar:
        out.append(run_episode(env, pilot, seed0 + k, codegen=opts.codegen, max_steps=steps))
    env.close()
    return out


def _rows(runs: list[Run]) -> list[dict[str, Any]]:
    rows = []
    for r in runs:
        row = dict(r.metrics)
        row["cpu_median_us"] = float(np.median(r.cpu_us))
        row["cpu_p99_us"] = float(np.percentile(r.cpu_us, 99))
        rows.append(row)
    return rows


def _summary(runs: list[Run]) -> dict[str, Any]:
    rows = [{**m, "_times": r.time_us} for r, m in zip(runs, _rows(runs), strict=True)]
    s = summarize(rows, r=R_BALL)
    cpu = np.concatenate([r.cpu_us for r in runs])
    s["cpu_median_us"] = float(np.median(cpu))
    s["cpu_p99_us"] = float(np.percentile(cpu, 99))
    s["cpu_mean_us"] = float(np.mean(cpu))
    return s


def run_named(name: str, opts: Options) -> dict[str, Any]:
    """``novice``, ``experienced`` or ``nb-sweep``."""
    if name == "nb-sweep":
        return run_nb_sweep(opts)
    runs = _pilot_runs(name, opts)
    _RUNS[name] = runs
    summary = _summary(runs)
    data = {"pilot": name, "summary": summary, "runs": _rows(runs), "env": environment_info()}
    write_json(opts.out / f"{name}.json", data)
    write_rows(opts.out / f"{name}.csv", _rows(runs))
    fig_inputs(opts, {name: runs})
    fig_rotors(opts, {name: runs})
    _print_table({name: summary})
    return data


def run_comparison(opts: Options) -> dict[str, Any]:
    """Figs. 7.5 and 7.7 and the table, from the runs of both pilots (``all``)."""
    runs = {p: _RUNS[p] for p in PILOT_NAMES if p in _RUNS}
    fig_trajectories(opts, runs)
    fig_distance_lambda(opts, runs)
    fig_inputs(opts, runs)
    fig_rotors(opts, runs)
    table = {p: _summary(rs) for p, rs in runs.items()}
    write_json(opts.out / "table.json", {"table": table, "env": environment_info()})
    (opts.out / "table.md").write_text(_markdown(table) + "\n", encoding="utf-8")
    _print_table(table)
    return table


def _markdown(table: dict[str, dict[str, Any]]) -> str:
    head = "| pilot | " + " | ".join(label for _, label in TABLE_KEYS) + " |"
    sep = "|" + "---|" * (len(TABLE_KEYS) + 1)
    lines = [head, sep]
    for p, s in table.items():
        lines.append(f"| {p} | " + " | ".join(fmt(s.get(k)) for k, _ in TABLE_KEYS) + " |")
    return "\n".join(lines)


def _print_table(table: dict[str, dict[str, Any]]) -> None:
    print(_markdown(table))


# ----------------------------------------------------------------------------- figures
def _rep(runs: list[Run]) -> Run:
    """The representative run: seed 0 (the first)."""
    return runs[0]


def fig_trajectories(opts: Options, runs: dict[str, list[Run]]) -> None:
    """Fig. 7.5: 3-D trajectories among the obstacles, both pilots, the reference."""
    from nmpc_gym.envs.arena import load_arena_scene

    ref, _, centres, radii, _, vr = load_arena_scene()["_arrays"]
    fig, _ = new_figure(1, 1, figsize=(6.4, 5.6), subplot_kw={"projection": "3d"})
    ax = fig.axes[0]
    u, v = np.mgrid[0 : 2 * np.pi : 16j, 0 : np.pi : 9j]
    for c, rad in zip(centres, radii, strict=True):
        xs = c[0] + rad * np.cos(u) * np.sin(v)
        ys = c[1] + rad * np.sin(u) * np.sin(v)
        ax.plot_surface(xs, ys, c[2] + rad * np.cos(v), color="purple", alpha=0.35, linewidth=0)
    ax.plot(*ref.T, "k--", lw=1.0, label="reference")
    for p, rs in runs.items():
        r = _rep(rs)
        ax.plot(*r.p.T, color=COLORS[p], lw=1.3, label=f"{p} (seed {r.seed})")
    ax.scatter(*ref[-1], marker="*", s=160, color="gold", edgecolor="k", label="goal", zorder=5)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_box_aspect((1, 1, 0.7))
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(f"Fig. 7.5: trajectories among obstacles (purple; vehicle radius {vr} m)",
                 fontsize=9)  # fmt: skip
    save_figure(fig, opts.out / "fig7_5_trajectories.png")


def fig_inputs(opts: Options, runs: dict[str, list[Run]]) -> None:
    """Fig. 7.6: pilot inputs vs MI NMPC commands (representative run per pilot)."""
    pilots = list(runs)
    fig, axes = new_figure(3, len(pilots), figsize=(5.2 * len(pilots), 6.4), squeeze=False)
    labels = ("roll phi [rad]", "pitch theta [rad]", "mean rotor speed [kHz]")
    for j, p in enumerate(pilots):
        r = _rep(runs[p])
        sig_ref = (r.nu_ref[:, 0], r.nu_ref[:, 1], r.nu_ref[:, 2:6].mean(axis=1))
        sig_cmd = (r.nu_cmd[:, 0], r.nu_cmd[:, 1], r.nu_cmd[:, 2:6].mean(axis=1))
        for i in range(3):
            ax = axes[i, j]
            ax.plot(r.t, sig_ref[i], color="0.45", lw=0.9, label="pilot input")
            ax.plot(r.t, sig_cmd[i], color=COLORS[p], lw=1.0, label="MI NMPC command")
            ax.set_ylabel(labels[i])
            ax.grid(alpha=0.3)
        letter = "ab"[PILOT_NAMES.index(p)] if p in PILOT_NAMES else "a"
        axes[0, j].set_title(f"({letter}) {p.capitalize()} (seed {r.seed})")
        axes[-1, j].set_xlabel("t [s]")
        axes[0, j].legend(fontsize=8, loc="upper right")
    tag = "_".join(pilots) if len(pilots) == 1 else "both"
    save_figure(fig, opts.out / f"fig7_6_inputs_{tag}.png")


def fig_distance_lambda(opts: Options, runs: dict[str, list[Run]]) -> None:
    """Fig. 7.7: distance to the reference vs ``r`` (left), PH index (right); all runs."""
    fig, axes = new_figure(1, 2, figsize=(10.0, 3.6))
    for p, rs in runs.items():
        for k, r in enumerate(rs):
            kw = {"color": COLORS[p], "lw": 0.5, "alpha": 0.25}
            axes[0].plot(r.t, r.dist, **kw)
            axes[1].plot(r.t, r.lam, **kw)
            if k == 0:
                axes[0].plot([], [], color=COLORS[p], label=f"{p} ({len(rs)} runs)")
        n = min(len(r.t) for r in rs)
        axes[1].plot(rs[0].t[:n], np.median([r.lam[:n] for r in rs], axis=0), color=COLORS[p],
                     lw=1.6, label=f"{p}: median")  # fmt: skip
    axes[0].axhline(R_BALL, color="k", ls="--", lw=1.0, label=f"r = {R_BALL:g} m")
    axes[0].set_ylabel("distance to the reference [m]")
    axes[1].set_ylabel("PH index lambda")
    axes[1].set_ylim(0.0, 1.02)
    for ax in axes:
        ax.set_xlabel("t [s]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper right")
    axes[0].set_title("distance to the reference")
    axes[1].set_title("human control authority")
    save_figure(fig, opts.out / "fig7_7_distance_lambda.png")


def fig_rotors(opts: Options, runs: dict[str, list[Run]]) -> None:
    """Fig. 7.8: propeller speeds vs the bound (representative run per pilot)."""
    from nmpc_gym.models.quadrotor import MikroKopterParams

    om_max = MikroKopterParams().omega_max
    pilots = list(runs)
    fig, axes = new_figure(1, len(pilots), figsize=(5.2 * len(pilots), 3.2), squeeze=False)
    for j, p in enumerate(pilots):
        ax = axes[0, j]
        r = _rep(runs[p])
        for i in range(4):
            ax.plot(r.t, r.omega[:, i], lw=0.8, label=f"Omega_{i + 1}")
        ax.axhline(om_max, color="k", ls="--", lw=1.0, label=f"bound {om_max} kHz")
        ax.set_ylim(0.0, om_max * 1.35)
        ax.set_title(f"{p} (seed {r.seed})")
        ax.set_xlabel("t [s]")
        ax.set_ylabel("propeller speed [kHz]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=3, loc="upper center", framealpha=0.9)
    tag = "_".join(pilots) if len(pilots) == 1 else "both"
    save_figure(fig, opts.out / f"fig7_8_rotor_speeds_{tag}.png")


# ----------------------------------------------------------------------------- N_b sweep
def run_nb_sweep(opts: Options) -> dict[str, Any]:
    """Fig. 7.9: solve time per SQP iteration (one RTI per step) for several ``N_b``."""
    n_runs = opts.runs if opts.runs is not None else (1 if opts.quick else 3)
    nbs = (1, 10, 50) if opts.quick else NB_SWEEP
    times: dict[str, dict[int, np.ndarray]] = {p: {} for p in PILOT_NAMES}
    cpu: dict[str, dict[int, np.ndarray]] = {p: {} for p in PILOT_NAMES}
    rows = []
    for p in PILOT_NAMES:
        for nb in nbs:
            rs = _pilot_runs(p, opts, n_b=nb, n_runs=n_runs, seed0=100)
            times[p][nb] = np.concatenate([r.time_us for r in rs])
            cpu[p][nb] = np.concatenate([r.cpu_us for r in rs])
            s = _summary(rs)
            rows.append({"pilot": p, "n_b": nb, **{k: s[k] for k in (
                "runs", "steps", "solve_median_us", "solve_mean_us", "solve_p99_us",
                "cpu_median_us", "cpu_mean_us", "cpu_p99_us", "mean_lambda", "max_distance",
                "collisions", "late_steps", "fallbacks")}})  # fmt: skip
    fig, axes = new_figure(2, 2, figsize=(10.0, 6.4), sharey="row")
    for j, p in enumerate(PILOT_NAMES):
        for i, (src, what) in enumerate(((times, "wall time"), (cpu, "CPU time of the thread"))):
            ax = axes[i, j]
            data = [np.maximum(src[p][nb], 1.0) / 1e3 for nb in nbs]
            parts = ax.violinplot(data, showmeans=True, showextrema=True)
            for body in parts["bodies"]:
                body.set_facecolor(COLORS[p])
                body.set_alpha(0.4)
            ax.set_yscale("log")
            ax.set_xticks(range(1, len(nbs) + 1), [str(nb) for nb in nbs])
            ax.set_title(f"{p}: {what} per RTI (bar: mean)", fontsize=10)
            ax.axhline(PERIOD_MS, color="k", ls="--", lw=0.8, label=f"period {PERIOD_MS:g} ms")
            ax.grid(alpha=0.3, which="both")
            ax.legend(fontsize=8, loc="upper right")
        axes[1, j].set_xlabel("virtual horizon N_b")
    axes[0, 0].set_ylabel("solve time [ms]")
    axes[1, 0].set_ylabel("solve time [ms]")
    save_figure(fig, opts.out / "fig7_9_solve_time_nb.png")
    data = {"n_b": list(nbs), "runs_per_n_b": n_runs, "rows": rows, "env": environment_info()}
    write_json(opts.out / "nb-sweep.json", data)
    write_rows(opts.out / "nb-sweep.csv", rows)
    keys = (
        "pilot", "n_b", "solve_median_us", "solve_mean_us", "solve_p99_us", "cpu_median_us",
        "cpu_p99_us", "mean_lambda", "max_distance", "collisions", "late_steps", "fallbacks",
    )  # fmt: skip
    print("| " + " | ".join(keys) + " |")
    print("|" + "---|" * len(keys))
    for row in rows:
        print("| " + " | ".join(fmt(row[k]) for k in keys) + " |")
    return data
