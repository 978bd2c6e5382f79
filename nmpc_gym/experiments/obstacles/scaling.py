"""Solve time per RTI vs the number of obstacles at N = 50 (thesis sec. 6.4.3 reports one
number per scenario: 4.76 / 7.97 ms for two balls, 8.5 ms in the clutter, acados + HPIPM).

For each ``K``: ``nmpc_gym/CrazyflieClutter-v0`` with ``K`` spheres along the way to
``p_1^d`` (scene seed 0), the LCL planner with ``K`` slots (every sphere constrained),
the first :data:`STEPS` samples of the flight (through the cluttered part). The times are
bimodal: samples whose unconstrained solution is feasible take the Riccati shortcut
(~0.4 ms), the others the Riccati active set or the dense QP; both medians are reported,
as wall time of the RTI and as CPU time of the whole planner call (on a shared machine
the wall-time tails measure the scheduler, not the solver). Writes
``scaling.json``, ``scaling.csv`` and ``scaling.png`` (median, p99, max vs ``K``).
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
from nmpc_gym.experiments.obstacles.harness import Options, Planner, run_metrics, simulate
from nmpc_gym.experiments.obstacles.scenarios import GOALS, START
from nmpc_gym.presets.crazyflie import OBSTACLE_CLEARANCE, obstacle_reference

__all__ = ["COUNTS", "run"]

#: Numbers of obstacles measured.
COUNTS = (1, 2, 3, 4, 6, 8, 10, 12, 15, 20)
#: Samples per count (1.5 s: the approach and the passage through the spheres).
STEPS = 100


def run(opts: Options) -> dict[str, Any]:
    counts = (1, 2, 4) if opts.quick else COUNTS
    steps = 30 if opts.quick else STEPS
    goal = GOALS["p1"]
    ref = obstacle_reference(goal, START).trajectory
    rows = []
    for K in progress(counts, "scaling", disable=not opts.show_progress):
        env = gym.make("nmpc_gym/CrazyflieClutter-v0", reference=ref, start=START,
                       init_noise=0.0, n_spheres=K)  # fmt: skip
        planner = Planner(env, ref, "lcl", capacity=K, codegen=opts.codegen)
        run_ = simulate(env, planner, 0, steps, f"K={K}", goal)
        m = run_metrics(run_, OBSTACLE_CLEARANCE)
        s = run_.solve_us * 1e-3
        cons = run_.path != "shortcut"  # steps with an active inequality
        c = s[cons]
        cpu = run_.cpu_us * 1e-3
        rows.append({
            "obstacles": K,
            "samples": int(s.size),
            "constrained_samples": int(c.size),
            "dense_qp_samples": int(np.sum(run_.path == "qp")),
            "constrained_median_ms": float(np.median(c)) if c.size else None,
            "solve_median_ms": float(np.median(s)),
            "solve_mean_ms": float(s.mean()),
            "solve_p99_ms": float(np.percentile(s, 99)),
            "solve_max_ms": float(s.max()),
            "cpu_median_ms": float(np.median(cpu)),
            "cpu_p99_ms": float(np.percentile(cpu, 99)),
            "cpu_max_ms": float(cpu.max()),
            "cpu_constrained_median_ms": float(np.median(cpu[cons])) if c.size else None,
            "fallbacks": m["fallbacks"],
            "min_distance": m["min_distance"],
            "collision": m["collision"],
        })  # fmt: skip
        env.close()
    fig, ax = new_figure(1, 1, figsize=(8.0, 3.8))
    K = [r["obstacles"] for r in rows]
    curves = (
        ("cpu_median_ms", "o-", "C0", "CPU median, all samples"),
        ("cpu_constrained_median_ms", "d-", "C1", "CPU median, constrained samples"),
        ("cpu_p99_ms", "s--", "C2", "CPU p99"),
        ("cpu_max_ms", "^:", "C3", "CPU max"),
        ("solve_p99_ms", "s--", "0.6", "wall p99 (shared machine)"),
    )
    for key, ls, col, lab in curves:
        ax.plot(K, [np.nan if r[key] is None else r[key] for r in rows], ls, color=col,
                label=lab)  # fmt: skip
    ax.set_xticks(K)
    ax.axhline(3.0, color="tab:red", lw=1, alpha=0.6)
    ax.text(K[-1], 3.15, "goal p99 3 ms", color="tab:red", fontsize=8, ha="right", va="bottom")
    ax.axhline(1.0, color="tab:green", lw=1, alpha=0.6)
    ax.text(K[-1], 0.95, "goal median 1 ms", color="tab:green", fontsize=8, ha="right",
            va="top")  # fmt: skip
    ax.set_yscale("log")
    ax.set_xlabel("number of obstacles (constraint slots)")
    ax.set_ylabel("time per sample [ms]")
    ax.set_title(f"planner time per sample vs obstacles, N = 50, {steps} samples each",
                 fontsize=10)  # fmt: skip
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    png = save_figure(fig, opts.out / "scaling.png")
    data = {"rows": rows, "steps": steps, "figure": png.name, "environment": environment_info()}
    write_json(opts.out / "scaling.json", data)
    write_rows(opts.out / "scaling.csv", rows)
    print(f"{'K':>3} {'median':>8} {'med(con)':>8} {'ncon':>4} {'nQP':>4} {'p99':>8} "
          f"{'cpu_med':>8} {'cpu_con':>8} {'cpu_p99':>8} {'cpu_max':>8} {'fb':>4} "
          f"{'dmin':>7}")  # fmt: skip
    for r in rows:
        cm, cc = r["constrained_median_ms"], r["cpu_constrained_median_ms"]
        print(f"{r['obstacles']:>3} {r['solve_median_ms']:8.2f} "
              f"{'-' if cm is None else f'{cm:.2f}':>8} {r['constrained_samples']:>4} "
              f"{r['dense_qp_samples']:>4} {r['solve_p99_ms']:8.2f} {r['cpu_median_ms']:8.2f} "
              f"{'-' if cc is None else f'{cc:.2f}':>8} {r['cpu_p99_ms']:8.2f} "
              f"{r['cpu_max_ms']:8.2f} {r['fallbacks']:>4} {r['min_distance']:7.4f}")  # fmt: skip
    print(f"wrote {png}")
    return data
