"""Figs. 6.4-6.6 and the table of sec. 6.4.3: LCL (6.1) vs squared (6.2) over seeded scenes.

``balls``: ``nmpc_gym/CrazyflieBalls-v0`` (two balls thrown at the vehicle, as in the
thesis) on the way from hover at ``(0, 0, 0.4)`` to ``p_1^d = (1, -1, 1)`` and to
``p_2^d = (0.5, -0.5, 1)``; ``clutter``: ``nmpc_gym/CrazyflieClutter-v0`` (six static
spheres) to ``p_1^d``. The reference of each goal is the obstacle-unaware optimum of
NLP (6.7) (IPOPT, T = 3 s, N = 200); the planner is the RTI NMPC of NLP (6.3)
(:class:`~nmpc_gym.experiments.obstacles.harness.Planner`, N = 50, 15 ms, d_C = 0.2 m,
weights (6.6)). Five planners fly every scene: ``lcl`` and ``squared`` with the
real-time L2 band rows (:data:`~nmpc_gym.presets.crazyflie.OBSTACLE_BAND`: every
constrained RTI in the O(N) Riccati active set), ``lcl_tight`` (the same with ``d_C``
tightened by the incursion between nodes, sec. 6.3.2), and ``lcl_l1`` / ``squared_l1``
with the thesis' exact L1 rows and penalties (6.5) (the Riccati active set with the L1
kinks, the Riccati interior point on the 1-2.5 % of RTIs where it does not settle).
With more spheres than slots each stage constrains the spheres nearest to the shifted
plan at that stage. Scene ``s`` is ``env.reset(seed=s)``; the scenes
(throws / spheres) are written to ``<name>_scenes.json`` with their seeds, and each
run flies 4 s (the 3 s reference and 1 s of hover).

Writes ``<name>.json`` (per-run metrics, the summary table, the scenes' seeds),
``<name>.csv`` (one row per run), ``<name>_scenes.json``, ``<name>_trajectories.png``
(Fig. 6.4 / 6.5), ``<name>_distance.png`` (Fig. 6.6) and ``<name>_summary.png``
(per-scene comparison).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from nmpc_gym.experiments.common import (
    environment_info,
    new_figure,
    progress,
    save_figure,
    write_json,
    write_rows,
)
from nmpc_gym.experiments.obstacles.harness import Options, Planner, Run, run_metrics, simulate
from nmpc_gym.presets.crazyflie import OBSTACLE_CLEARANCE, obstacle_reference

__all__ = ["FORMULATIONS", "GOALS", "run_balls", "run_clutter", "summarize"]

#: The thesis' goals (sec. 6.4.1).
GOALS = {"p1": (1.0, -1.0, 1.0), "p2": (0.5, -0.5, 1.0)}
#: Start (hover) of sec. 6.4.1.
START = (0.0, 0.0, 0.4)
#: Planner formulations and their colours (Fig. 6.2: LCL orange, squared blue).
FORMULATIONS = {"lcl": "tab:orange", "squared": "tab:blue"}
#: Flight time per run [s]: the 3 s reference and 1 s of hover at the goal.
FLIGHT_TIME = 4.0
#: Vehicle speed bound [m/s] of the tightened LCL planner (sec. 6.3.2): the references
#: fly at up to 1.7 m/s.
TIGHTEN_SPEED = 2.0
#: Obstacle slots of the clutter planner (the nearest spheres are constrained).
CLUTTER_CAPACITY = 4


def _scenario_runs(
    opts: Options, env_id: str, goal_name: str, capacity: int, scenes: int, name: str
) -> tuple[list[Run], list[dict[str, Any]], dict[str, Any], Any]:
    goal = GOALS[goal_name]
    ref = obstacle_reference(goal, START).trajectory
    env = gym.make(env_id, reference=ref, start=START, init_noise=0.0)
    base = env.unwrapped
    steps = round(FLIGHT_TIME / base.dt)
    planners = {
        f: Planner(env, ref, f, capacity=capacity, codegen=opts.codegen) for f in FORMULATIONS
    }
    # sec. 6.3.2: LCL with d_C tightened by the largest incursion per interval
    planners["lcl_tight"] = Planner(env, ref, "lcl", capacity=capacity, codegen=opts.codegen,
                                    tighten_speed=TIGHTEN_SPEED)  # fmt: skip
    # the thesis' exact L1 rows (6.3a, 6.3e-f) with the penalties (6.5), both formulations
    for f in FORMULATIONS:
        planners[f"{f}_l1"] = Planner(env, ref, f, capacity=capacity, codegen=opts.codegen,
                                      constraint_options={"penalty": "l1"})  # fmt: skip
    runs: list[Run] = []
    rows: list[dict[str, Any]] = []
    scenes_data = []
    bar = progress(None, f"{name} {goal_name}", total=scenes * len(planners),
                   disable=not opts.show_progress)  # fmt: skip
    for seed in range(scenes):
        ref_row = _reference_row(env, ref, seed, steps, goal_name)
        scenes_data.append({"seed": seed, "goal": goal_name, "scene": base.scene})
        rows.append(ref_row)
        for f, planner in planners.items():
            run = simulate(env, planner, seed, steps, f"{goal_name}/{f}", goal)
            runs.append(run)
            m = run_metrics(run, OBSTACLE_CLEARANCE)
            rows.append({"scenario": name, "goal": goal_name, "formulation": f, **m})
            bar.update(1)
    bar.close()
    env.close()
    return runs, rows, {"goal": goal_name, "scenes": scenes_data}, ref


def _reference_row(env: Any, ref: Any, seed: int, steps: int, goal_name: str) -> dict[str, Any]:
    """The obstacle-unaware reference against the scene's obstacles (how threatening it is)."""
    env.reset(seed=seed)
    base = env.unwrapped
    ts = base.dt * np.arange(steps + 1)
    P = ref.position(ts)
    d = np.inf
    for t, p in zip(ts, P, strict=True):
        o = base.obstacles_at(float(t))
        if o.n_active:
            d = min(d, float(np.linalg.norm(o.centre[o.active] - p, axis=1).min()))
    return {
        "scenario": "reference",
        "goal": goal_name,
        "formulation": "reference",
        "seed": seed,
        "min_distance": d if np.isfinite(d) else None,
        "violation": max(0.0, OBSTACLE_CLEARANCE - d) if np.isfinite(d) else 0.0,
        "path_length": float(np.sum(np.linalg.norm(np.diff(P, axis=0), axis=1))),
    }


def summarize(rows: list[dict[str, Any]], runs: list[Run]) -> list[dict[str, Any]]:
    """The table: per goal and formulation, over the scenes (solve times pooled over RTIs)."""
    out = []
    keys = sorted({(r["goal"], r["formulation"]) for r in rows}, key=lambda k: (k[0], k[1]))
    for goal, form in keys:
        rs = [r for r in rows if r["goal"] == goal and r["formulation"] == form]
        md = np.array([np.inf if r["min_distance"] is None else r["min_distance"] for r in rs])
        row: dict[str, Any] = {
            "goal": goal,
            "formulation": form,
            "scenes": len(rs),
            "min_distance_min": float(md.min()),
            "min_distance_median": float(np.median(md)),
            "violations": int(sum(r["violation"] > 1e-3 for r in rs)),
            "violation_max": float(max(r["violation"] for r in rs)),
            "path_length_mean": float(np.mean([r["path_length"] for r in rs])),
        }
        if form != "reference":
            sel = [r for r in runs if r.label == f"{goal}/{form}"]
            s = np.concatenate([r.solve_us for r in sel]) * 1e-3
            # CPU time of the planner call (not the time waiting for a shared CPU)
            cpu = np.concatenate([r.cpu_us for r in sel]) * 1e-3
            path = np.concatenate([r.path for r in sel])
            ttg = [r["time_to_goal"] for r in rs]
            row.update(
                collisions=int(sum(r["collision"] for r in rs)),
                violation_between_max=float(max(r["violation_between"] for r in rs)),
                time_to_goal_mean=float(np.mean([t for t in ttg if t is not None]))
                if any(t is not None for t in ttg)
                else None,
                not_arrived=int(sum(t is None for t in ttg)),
                final_error_mean=float(np.mean([r["final_error"] for r in rs])),
                solve_mean_ms=float(s.mean()),
                solve_median_ms=float(np.median(s)),
                solve_p99_ms=float(np.percentile(s, 99)),
                solve_max_ms=float(s.max()),
                cpu_median_ms=float(np.median(cpu)),
                cpu_p99_ms=float(np.percentile(cpu, 99)),
                cpu_max_ms=float(cpu.max()),
                paths={
                    str(k): int(n)
                    for k, n in zip(*np.unique(path, return_counts=True), strict=True)
                },
                fallbacks=int(sum(r["fallbacks"] for r in rs)),
                first_plan_distance_median=_median(r["first_plan_distance"] for r in rs),
            )
        out.append(row)
    return out


def _median(values: Any) -> float | None:
    v = [x for x in values if x is not None]
    return float(np.median(v)) if v else None


def _paired(rows: list[dict[str, Any]], suffix: str = "") -> dict[str, Any]:
    """LCL vs squared on the same scenes (positive: the squared form keeps further away);
    ``suffix="_l1"`` compares the thesis' exact-L1 planners."""
    res = {}
    for goal in sorted({r["goal"] for r in rows}):
        by = {
            (r["formulation"].removesuffix(suffix), r["seed"]): r
            for r in rows
            if r["goal"] == goal and r["formulation"] in ("lcl" + suffix, "squared" + suffix)
        }
        seeds = sorted({s for (_, s) in by})
        dd = [
            by["squared", s]["min_distance"] - by["lcl", s]["min_distance"]
            for s in seeds
            if by["squared", s]["min_distance"] is not None
            and by["lcl", s]["min_distance"] is not None
        ]
        dp = [by["squared", s]["path_length"] - by["lcl", s]["path_length"] for s in seeds]
        dt = [
            by["squared", s]["time_to_goal"] - by["lcl", s]["time_to_goal"]
            for s in seeds
            if by["squared", s]["time_to_goal"] is not None
            and by["lcl", s]["time_to_goal"] is not None
        ]
        dfp = [
            by["squared", s]["first_plan_distance"] - by["lcl", s]["first_plan_distance"]
            for s in seeds
            if by["squared", s].get("first_plan_distance") is not None
            and by["lcl", s].get("first_plan_distance") is not None
        ]
        res[goal] = {
            "first_plan_distance_squared_minus_lcl_mean": float(np.mean(dfp)) if dfp else None,
            "first_plan_distance_squared_minus_lcl_median": float(np.median(dfp)) if dfp else None,
            "first_plan_squared_further_fraction": float(np.mean(np.array(dfp) > 1e-4))
            if dfp
            else None,
            "min_distance_squared_minus_lcl_mean": float(np.mean(dd)) if dd else None,
            "min_distance_squared_minus_lcl_max": float(np.max(dd)) if dd else None,
            "path_squared_minus_lcl_mean": float(np.mean(dp)),
            "path_lcl_shorter_fraction": float(np.mean(np.array(dp) > 0)),
            "time_to_goal_squared_minus_lcl_mean": float(np.mean(dt)) if dt else None,
        }
    return res


def _print_table(summary: list[dict[str, Any]]) -> None:
    cols = [
        ("goal", "goal", "{}"), ("formulation", "form", "{}"), ("collisions", "coll", "{}"),
        ("min_distance_min", "dmin[m]", "{:.4f}"), ("violation_max", "viol[m]", "{:.2g}"),
        ("violation_between_max", "viol_btw", "{:.2g}"),
        ("path_length_mean", "path[m]", "{:.3f}"), ("time_to_goal_mean", "t_goal[s]", "{:.2f}"),
        ("final_error_mean", "err[m]", "{:.3f}"), ("solve_median_ms", "med[ms]", "{:.2f}"),
        ("solve_mean_ms", "mean[ms]", "{:.2f}"),
        ("solve_p99_ms", "p99[ms]", "{:.2f}"), ("solve_max_ms", "max[ms]", "{:.1f}"),
        ("cpu_median_ms", "cpu_med", "{:.2f}"), ("cpu_p99_ms", "cpu_p99", "{:.2f}"),
        ("cpu_max_ms", "cpu_max", "{:.1f}"), ("fallbacks", "fb", "{}"),
        ("first_plan_distance_median", "plan1[m]", "{:.4f}"),
    ]  # fmt: skip
    print("  ".join(f"{h:>9}" for _, h, _ in cols))
    for r in summary:
        cells = []
        for k, _, f in cols:
            v = r.get(k)
            cells.append(f"{'-' if v is None else f.format(v):>9}")
        print("  ".join(cells))


# ---------------------------------------------------------------------------- figures
def _representative(runs: list[Run], goal: str) -> int:
    """The seed where the squared form keeps the largest extra distance (else scene 0)."""
    by = {(r.label, r.seed): r for r in runs if r.label.startswith(goal + "/")}
    best, seed = -np.inf, 0
    for (label, s), r in by.items():
        if label.endswith("/lcl") and (f"{goal}/squared", s) in by:
            q = by[f"{goal}/squared", s]
            gap = np.min(q.distance, initial=np.inf) - np.min(r.distance, initial=np.inf)
            if np.isfinite(gap) and gap > best:
                best, seed = gap, s
    return seed


def _plot_obstacles_3d(ax: Any, run: Run, static: bool) -> None:
    C = run.centres
    active = np.isfinite(run.distance)
    if static:
        u, v = np.mgrid[0 : 2 * np.pi : 24j, 0 : np.pi : 12j]
        radii = run.scene.get("radii", [])
        for j in range(C.shape[1]):
            c, r = C[0, j], radii[j]
            X = c[0] + r * np.cos(u) * np.sin(v)
            Y = c[1] + r * np.sin(u) * np.sin(v)
            Z = c[2] + r * np.cos(v)
            ax.plot_surface(X, Y, Z, color="tab:red", alpha=0.35, linewidth=0)
        return
    for j in range(C.shape[1]):
        a = active[:, j]
        if a.any():
            ax.plot(*C[a, j].T, color="tab:red", lw=1.2)
            ax.scatter(*C[a, j][-1], color="tab:red", s=12)


def _trajectory_figure(opts: Options, name: str, results: dict[str, Any], static: bool) -> Any:
    goals = list(results)
    fig = new_figure(1, len(goals), figsize=(5.2 * len(goals), 4.6),
                     subplot_kw={"projection": "3d"})[0]  # fmt: skip
    axes = fig.axes
    for ax, goal in zip(axes, goals, strict=True):
        runs, ref = results[goal]["runs"], results[goal]["ref"]
        seed = results[goal]["seed"]
        sel = {r.label.split("/")[1]: r for r in runs if r.seed == seed}
        P = ref.position(np.linspace(0, FLIGHT_TIME, 300))
        ax.plot(*P.T, "--", color="k", lw=1.2, label="reference (6.7)")
        _plot_obstacles_3d(ax, sel["lcl"], static)
        for f, c in FORMULATIONS.items():
            lab = r"LCL $\|\cdot\|_2$" if f == "lcl" else r"$\|\cdot\|_2^2$"
            ax.plot(*sel[f].x[:, 0:3].T, color=c, lw=1.8, label=lab)
        ax.scatter(*GOALS[goal], marker="*", s=160, color="gold", edgecolor="k", zorder=5)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_zlabel("z [m]")
        ax.set_title(f"{name}: to ${goal[0]}_{goal[1]}^d$ = {GOALS[goal]}, scene {seed}")
        ax.view_init(elev=22, azim=-125)
        ax.legend(fontsize=8, loc="upper left")
    return save_figure(fig, opts.out / f"{name}_trajectories.png")


def _distance_figure(opts: Options, name: str, results: dict[str, Any]) -> Any:
    goals = list(results)
    fig, axes = new_figure(1, len(goals), figsize=(5.2 * len(goals), 3.6), squeeze=False)
    for ax, goal in zip(axes[0], goals, strict=True):
        seed = results[goal]["seed"]
        sel = {r.label.split("/")[1]: r for r in results[goal]["runs"] if r.seed == seed}
        many = sel["lcl"].distance.shape[1] > 2
        ins = ax.inset_axes([0.3, 0.64, 0.4, 0.33])
        tmin, dlo = [], []
        for f, c in FORMULATIONS.items():
            r = sel[f]
            D = np.where(np.isfinite(r.distance), r.distance, np.nan)
            name_f = "LCL" if f == "lcl" else "squared"
            if D.shape[1] > 2:  # many spheres: the closest one at each instant
                D = np.nanmin(D, axis=1, keepdims=True)
            for j in range(D.shape[1]):
                ls = "-" if j == 0 else ":"
                lab = f"{name_f}, closest sphere" if r.distance.shape[1] > 2 else (
                    f"{name_f}, $b_{j + 1}$")  # fmt: skip
                ax.plot(r.t, D[:, j], ls, color=c, lw=1.5, label=lab)
                ins.plot(r.t, D[:, j], ls, color=c, lw=1.5)
            k = int(np.nanargmin(np.where(np.isfinite(r.distance), r.distance, np.nan)) //
                    r.distance.shape[1])  # fmt: skip
            tmin.append(r.t[k])
            dlo.append(np.min(r.distance))
        for a in (ax, ins):
            a.axhline(OBSTACLE_CLEARANCE, color="tab:red", lw=1.2)
        ax.text(1.01, OBSTACLE_CLEARANCE, "$d_C$", color="tab:red", va="center",
                transform=ax.get_yaxis_transform())  # fmt: skip
        tc = float(np.mean(tmin))
        ins.set_xlim(tc - 0.12, tc + 0.12)
        ins.set_ylim(OBSTACLE_CLEARANCE - 0.01, min(dlo) + 0.06)
        ins.tick_params(labelsize=7)
        ins.grid(alpha=0.3)
        ax.set_ylim(0, 3.2)
        ax.set_xlabel("t [s]")
        ax.set_ylabel("distance to obstacle centre [m]")
        ax.set_title(f"{name} to ${goal[0]}_{goal[1]}^d$, scene {seed}")
        # many spheres: the curves stay low, the legend goes below the inset
        ax.legend(fontsize=7, loc="center right" if many else "upper right")
        ax.grid(alpha=0.3)
    return save_figure(fig, opts.out / f"{name}_distance.png")


def _summary_figure(opts: Options, name: str, rows: list[dict[str, Any]]) -> Any:
    goals = sorted({r["goal"] for r in rows})
    fig, axes = new_figure(1, 2, figsize=(9.5, 3.8))
    markers = {"p1": "o", "p2": "s"}
    for goal in goals:
        by = {(r["formulation"], r["seed"]): r for r in rows if r["goal"] == goal}
        seeds = sorted({s for (f, s) in by if f == "lcl"})
        ml = np.array([by["lcl", s]["min_distance"] or np.nan for s in seeds], float)
        ms = np.array([by["squared", s]["min_distance"] or np.nan for s in seeds], float)
        pl = np.array([by["lcl", s]["path_length"] for s in seeds])
        ps = np.array([by["squared", s]["path_length"] for s in seeds])
        hit = np.array([by["lcl", s]["collision"] or by["squared", s]["collision"] for s in seeds])
        for ax, a, b in ((axes[0], ml, ms), (axes[1], pl, ps)):
            ax.scatter(a[~hit], b[~hit], s=14, marker=markers.get(goal, "o"), label=goal,
                       alpha=0.7)  # fmt: skip
            if hit.any():
                ax.scatter(a[hit], b[hit], s=30, marker="x", color="tab:red",
                           label=f"{goal}: a collision (run ended)")  # fmt: skip
    for ax, what in zip(axes, ("closest distance to an obstacle [m]", "path length [m]"),
                        strict=True):  # fmt: skip
        lo, hi = ax.get_xlim()
        lo2, hi2 = ax.get_ylim()
        lo, hi = min(lo, lo2), max(hi, hi2)
        ax.plot([lo, hi], [lo, hi], color="0.5", lw=1)
        ax.set_xlim(lo, hi)
        ax.set_ylim(lo, hi)
        ax.set_xlabel(f"LCL (6.1): {what}")
        ax.set_ylabel(f"squared (6.2): {what}")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    axes[0].axvline(OBSTACLE_CLEARANCE, color="tab:red", lw=1)
    axes[0].axhline(OBSTACLE_CLEARANCE, color="tab:red", lw=1)
    axes[0].set_title("closest approach per scene", fontsize=10)
    axes[1].set_title("path length per scene", fontsize=10)
    fig.suptitle(f"{name}: LCL (6.1) vs squared (6.2) on the same seeded scenes "
                 "(above the diagonal: squared keeps further away / flies further)",
                 fontsize=9)  # fmt: skip
    return save_figure(fig, opts.out / f"{name}_summary.png")


# ---------------------------------------------------------------------------- entry points
def _run(opts: Options, name: str, env_id: str, goals: list[str], capacity: int) -> dict[str, Any]:
    scenes = opts.scenes if opts.scenes is not None else (3 if opts.quick else 50)
    results, rows, scene_data = {}, [], []
    for goal in goals:
        runs, r, sd, ref = _scenario_runs(opts, env_id, goal, capacity, scenes, name)
        rows += r
        scene_data.append(sd)
        results[goal] = {"runs": runs, "ref": ref, "seed": _representative(runs, goal)}
    all_runs = [r for g in results.values() for r in g["runs"]]
    summary = summarize(rows, all_runs)
    paired = _paired(rows)
    paired_l1 = _paired(rows, "_l1")
    figs = [
        _trajectory_figure(opts, name, results, static=name == "clutter"),
        _distance_figure(opts, name, results),
        _summary_figure(opts, name, rows),
    ]
    data = {
        "env_id": env_id,
        "clearance": OBSTACLE_CLEARANCE,
        "capacity": capacity,
        "scenes_per_goal": scenes,
        "flight_time": FLIGHT_TIME,
        "summary": summary,
        "lcl_vs_squared": paired,
        "lcl_vs_squared_l1": paired_l1,
        "runs": rows,
        "figures": [p.name for p in figs],
        "environment": environment_info(),
    }
    write_json(opts.out / f"{name}.json", data)
    write_json(opts.out / f"{name}_scenes.json", {"env_id": env_id, "goals": scene_data})
    write_rows(opts.out / f"{name}.csv", rows)
    _print_table(summary)
    for tag, pr in (("L2 band", paired), ("exact L1", paired_l1)):
        for goal, p in pr.items():
            dd = p["min_distance_squared_minus_lcl_mean"]
            dt = p["time_to_goal_squared_minus_lcl_mean"]
            fp = p["first_plan_distance_squared_minus_lcl_mean"]
            print(f"{goal} ({tag}): squared - LCL: first plan after an obstacle appears "
                  f"{'-' if fp is None else f'{fp:+.4f}'} m (mean; squared further in "
                  f"{100 * (p['first_plan_squared_further_fraction'] or 0):.0f} %), "
                  "closest distance "
                  f"{'-' if dd is None else f'{dd:.2e}'} m (mean), path "
                  f"{p['path_squared_minus_lcl_mean']:.4f} m, time to goal "
                  f"{'-' if dt is None else f'{dt:.3f}'} s; LCL shorter in "
                  f"{100 * p['path_lcl_shorter_fraction']:.0f} % of the scenes")  # fmt: skip
    for p in figs:
        print(f"wrote {p}")
    return data


def run_balls(opts: Options) -> dict[str, Any]:
    """Figs. 6.4, 6.6: balls thrown at the vehicle, goals p1 and p2 (2 slots: the 2 balls)."""
    return _run(opts, "balls", "nmpc_gym/CrazyflieBalls-v0", ["p1", "p2"], capacity=2)


def run_clutter(opts: Options) -> dict[str, Any]:
    """Fig. 6.5: six static spheres on the way to p1 (the nearest 4 constrained)."""
    return _run(opts, "clutter", "nmpc_gym/CrazyflieClutter-v0", ["p1"], CLUTTER_CAPACITY)
