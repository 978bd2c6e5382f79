"""Fig. 6.3 and Proposition 1 checked numerically.

Left: the clearance circle around an obstacle and the boundaries of the linearised
feasible sets ``H_1`` (of (6.1), solid) and ``H_2`` (of (6.2), dashed) at three
linearisation points ``p*``. Right: where each boundary lies along the direction of
``p*`` as a function of the distance ``r = ||p* - o||``: ``H_1`` is the tangent plane
of the clearance sphere (offset ``d`` for every ``r``), ``H_2`` lies at
``(r^2 + d^2) / (2 r) = d + (r - d)^2 / (2 r)``.

The check samples linearisation points ``p_bar`` (feasible, ``r >= d``, and, beyond the
proposition, infeasible ones ``0 < r < d``) and points ``p`` around each, and counts
how many violate ``p in H_2 => p in H_1`` and ``p in H_i => p in S``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from nmpc_gym.experiments.common import environment_info, new_figure, save_figure, write_json
from nmpc_gym.experiments.obstacles.harness import Options
from nmpc_gym.nmpc.constraints import linearized_halfspace
from nmpc_gym.presets.crazyflie import OBSTACLE_CLEARANCE

__all__ = ["check_proposition", "run"]

#: Linearisation points of Fig. 6.3, in units of the clearance (obstacle at the origin).
POINTS = ((1.7, 0.5), (-1.4, 1.6), (0.6, -2.6))


def check_proposition(
    n_lin: int, n_pts: int, d: float = OBSTACLE_CLEARANCE, seed: int = 0, dim: int = 3
) -> dict[str, Any]:
    """Sample ``n_lin`` linearisation points and ``n_pts`` points around each; count the
    violations of Proposition 1 (``H_2 ⊆ H_1``, ``H_i ⊂ S``) on both sides of the clearance."""
    rng = np.random.default_rng(seed)
    o = rng.normal(size=dim)
    out: dict[str, Any] = {"clearance": d, "n_linearisation_points": n_lin, "n_points": n_pts}
    for side, (lo, hi) in (("feasible", (1.0, 10.0)), ("infeasible", (0.02, 1.0))):
        n = rng.normal(size=(n_lin, dim))
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        r = d * rng.uniform(lo, hi, n_lin)
        counts = {"in_H2": 0, "in_H1": 0, "H2_not_H1": 0, "H1_not_S": 0, "H2_not_S": 0}
        gap = []
        for i in range(n_lin):
            pb = o + r[i] * n[i]
            a1, b1 = linearized_halfspace(pb, o, d, "lcl")
            a2, b2 = linearized_halfspace(pb, o, d, "squared")
            P = pb + d * 4.0 * rng.normal(size=(n_pts, dim))
            in1 = P @ a1 >= b1
            in2 = P @ a2 >= b2
            inS = np.linalg.norm(P - o, axis=1) >= d * (1 - 1e-12)
            counts["in_H1"] += int(in1.sum())
            counts["in_H2"] += int(in2.sum())
            counts["H2_not_H1"] += int((in2 & ~in1).sum())
            counts["H1_not_S"] += int((in1 & ~inS).sum())
            counts["H2_not_S"] += int((in2 & ~inS).sum())
            # offsets of the boundaries along n from the obstacle
            gap.append(b2 / np.linalg.norm(a2) - a2 @ o / np.linalg.norm(a2) - d)
        g = np.array(gap)
        counts["conservativeness_m"] = {
            "formula": "(r - d)^2 / (2 r)",
            "max_abs_error_vs_formula": float(np.max(np.abs(g - (r - d) ** 2 / (2 * r)))),
            "median": float(np.median(g)),
            "max": float(g.max()),
        }
        out[side] = counts
    return out


def run(opts: Options) -> dict[str, Any]:
    d = 1.0
    fig, (ax, ax2) = new_figure(1, 2, figsize=(9.0, 4.2))
    th = np.linspace(0, 2 * np.pi, 400)
    ax.fill(d * np.cos(th), d * np.sin(th), color="tab:red", alpha=0.15, lw=0)
    ax.plot(d * np.cos(th), d * np.sin(th), color="tab:red", lw=1.5, label=r"clearance $d_C$")
    ax.plot(0, 0, "x", color="k", ms=8)
    L = 6.0
    s = np.linspace(-L, L, 2)
    colors = ("tab:orange", "tab:green", "tab:purple")
    for pt, c in zip(POINTS, colors, strict=True):
        pb = np.array(pt) * 1.0
        for form, ls in (("lcl", "-"), ("squared", "--")):
            a, b = linearized_halfspace(pb, np.zeros(2), d, form)
            a_n = a / np.linalg.norm(a)
            b_n = b / np.linalg.norm(a)
            t = np.array([-a_n[1], a_n[0]])
            line = b_n * a_n + s[:, None] * t
            ax.plot(line[:, 0], line[:, 1], ls, color=c, lw=1.6)
        ax.plot(*pb, "*", color=c, ms=13, mec="k", mew=0.5)
    ax.plot([], [], "-", color="k", label=r"$H_1$ boundary, $\|\cdot\|_2$ (6.1)")
    ax.plot([], [], "--", color="k", label=r"$H_2$ boundary, $\|\cdot\|_2^2$ (6.2)")
    ax.plot([], [], "*", color="0.6", mec="k", mew=0.5, ms=10, ls="none", label="$p^*$")
    ax.set_xlim(-3.2, 3.2)
    ax.set_ylim(-3.2, 3.2)
    ax.set_aspect("equal")
    ax.set_xlabel(r"$p_x / d_C$")
    ax.set_ylabel(r"$p_y / d_C$")
    ax.set_title("Linearised feasible sets at three points $p^*$ (Fig. 6.3)")
    ax.legend(loc="lower left", fontsize=8, framealpha=0.9)
    ax.grid(alpha=0.3)

    r = np.linspace(0.15, 5.0, 400)
    ax2.plot(r, np.ones_like(r), "-", color="k", lw=1.6, label=r"$H_1$ boundary: $d$")
    ax2.plot(r, (r**2 + 1) / (2 * r), "--", color="k", lw=1.6,
             label=r"$H_2$ boundary: $(r^2+d^2)/(2r)$")  # fmt: skip
    ax2.axvline(1.0, color="tab:red", lw=1.0, alpha=0.7)
    ax2.axvspan(0.0, 1.0, color="tab:red", alpha=0.08)
    ax2.text(0.55, 3.6, "p* infeasible", ha="center", fontsize=8, color="tab:red")
    ax2.set_xlim(0, 5)
    ax2.set_ylim(0, 4)
    ax2.set_xlabel(r"distance of the linearisation point $r = \|p^* - o\| / d_C$")
    ax2.set_ylabel(r"distance of the boundary from $o$ $[d_C]$")
    ax2.set_title("Boundary offset along $p^* - o$")
    ax2.legend(fontsize=8, loc="upper right")
    ax2.grid(alpha=0.3)
    png = save_figure(fig, opts.out / "proposition.png")

    n_lin, n_pts = (200, 200) if opts.quick else (5000, 400)
    check = check_proposition(n_lin, n_pts)
    data = {"check": check, "figure": png.name, "environment": environment_info()}
    write_json(opts.out / "proposition.json", data)
    for side in ("feasible", "infeasible"):
        c = check[side]
        print(
            f"Proposition 1 ({side} linearisation points, {n_lin} x {n_pts} samples): "
            f"in H2 but not H1: {c['H2_not_H1']}, in H1 not S: {c['H1_not_S']}, in H2 not S: "
            f"{c['H2_not_S']} (|H1| {c['in_H1']}, |H2| {c['in_H2']}); H2 lies (r-d)^2/(2r) "
            f"further out (median {c['conservativeness_m']['median']:.3g} m)"
        )
    print(f"wrote {png}")
    return data
