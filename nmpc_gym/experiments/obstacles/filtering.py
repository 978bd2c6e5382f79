"""The safety filter over any policy among obstacles (beyond the thesis).

:class:`~nmpc_gym.wrappers.NMPCSafetyFilter` with the obstacle OCP and the predicted
obstacle positions of :func:`~nmpc_gym.presets.crazyflie.obstacle_filter` (the
thesis' exact L1 rows (6.3e-f), per-stage nearest obstacles) over three policies that know
nothing of the obstacles:

* ``straight`` — flies the straight line from the start to ``p_1^d``: the saturated LQR
  baseline of ch. 5 on a pursuit point :data:`PURSUIT` m ahead along the line (a
  time-invariant policy, rolled out over the horizon in closed loop: reference mode);
* ``random`` — random propeller speeds around a balancing LQR at the start
  (``u = u_LQR(x) + U(-RANDOM_SPREAD, RANDOM_SPREAD)`` krpm, saturated), hovering
  while the balls are thrown at it (they aim at the start);
* ``hover`` — the balancing LQR at the start alone (a sitting target for the balls).

All are rolled out in closed loop over the horizon (reference mode; the random
policy draws its noise in the rollout as well). The action-filter mode (the proposal
held over the horizon) is not used: a held input makes the quadrotor's prediction
diverge within the horizon, and the filter then reacts to a flipped prediction.

The filter OCP is :func:`~nmpc_gym.presets.crazyflie.obstacle_filter`'s: the preset's
envelope (tilt <= 45 deg, speed, body rates, floor and the arena as soft L1 limits) with
the obstacle rows, tracking with the weights (6.6), over
:data:`~nmpc_gym.presets.crazyflie.OBSTACLE_FILTER_N` = 50 intervals of 15 ms (0.75 s: a
ball is in view over nearly all of its 0.4-0.8 s flight). The RTI is warm-started from
its own shifted plan (:data:`WARM_START`), the policy's rollout being the tracked
reference: restarted at the rollout every sample (``"reference"``), one Gauss-Newton
step from a plan through the ball never converges to the dodge (measured, hover policy,
8 episodes at N = 50: 1 collision with ``"reference"``, 0 with ``"shift"``). For each
seeded episode the raw policy and the filtered ones (LCL and squared, ``--filters``) fly
the same scene; writes
``filter.json``, ``filter.csv`` (one row per episode: collisions, the closest approach at
the samples and over the whole episode incl. between samples, the fraction of steps the
filter modified the proposal, fallbacks, the QP paths, the loop time per step) and
``filter.png`` (closest approach per episode; :func:`render` re-draws it from the JSON).
The seeds run one after the other over all cases and the files are rewritten after every
seed (``episodes_completed`` in ``filter.json``): an interrupted run keeps the same number
of episodes for every policy.
"""

from __future__ import annotations

import time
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
from nmpc_gym.experiments.obstacles.harness import Options
from nmpc_gym.experiments.obstacles.scenarios import GOALS, START
from nmpc_gym.presets.crazyflie import OBSTACLE_CLEARANCE, PositionLQR, obstacle_filter

__all__ = ["RandomPolicy", "StraightLinePolicy", "render", "run"]

#: Distance [m] of the straight-line policy's pursuit point.
PURSUIT = 0.06
#: Half-width [krpm] of the random policy's perturbation.
RANDOM_SPREAD = 4.0
#: Warm start of the filter's RTI: its shifted plan (the policy's rollout is the
#: reference it tracks; see the module docstring).
WARM_START = "shift"
#: Episode length [s].
EPISODE = 6.0


class StraightLinePolicy:
    """Flies straight at ``goal``: the LQR on a pursuit point ``PURSUIT`` m ahead."""

    def __init__(self, env: Any, goal: Any) -> None:
        self.goal = np.asarray(goal, dtype=float)
        self.lqr = PositionLQR.for_env(env, tuple(self.goal))

    def act_state(self, x: Any) -> np.ndarray:
        x = np.array(x, dtype=float)
        e = x[0:3] - self.goal
        n = float(np.linalg.norm(e))
        x[0:3] = self.goal + e * min(1.0, PURSUIT / max(n, 1e-12))
        return self.lqr(x, 0.0)


class HoverPolicy:
    """Hovers at ``point`` (the balancing LQR), whatever is thrown at it."""

    def __init__(self, env: Any, point: Any) -> None:
        self.lqr = PositionLQR.for_env(env, tuple(point), max_position_error=0.05)

    def act_state(self, x: Any) -> np.ndarray:
        return self.lqr(x, 0.0)


class RandomPolicy:
    """A balancing LQR at ``point`` plus uniform noise, saturated to the actuator range."""

    def __init__(self, env: Any, point: Any, seed: int) -> None:
        self.lqr = PositionLQR.for_env(env, tuple(point), max_position_error=0.05)
        self.rng = np.random.default_rng(seed)
        self.lo, self.hi = env.unwrapped.model.u_min, env.unwrapped.model.u_max

    def act_state(self, x: Any) -> np.ndarray:
        u = self.lqr(x, 0.0) + self.rng.uniform(-RANDOM_SPREAD, RANDOM_SPREAD, 4)
        return np.clip(u, self.lo, self.hi)


def _episode(env: Any, step, seed: int, steps: int, solver: Any = None) -> dict[str, Any]:
    """One seeded episode of ``step()``; ``solver`` (the filter's RTI) to count its QP paths.

    ``min_distance`` is the closest approach at the samples (where the OCP's obstacle
    rows act), ``min_distance_continuous`` the closest over the whole episode incl.
    between samples (the env's ``step_min_obstacle_distance``, relative motion linear
    over a period: what the collision test uses); the violations are of ``d_C`` by each.
    """
    _, info = env.reset(seed=seed)
    dmin, dcont, t_min = np.inf, np.inf, None
    solve, loop, fb, mod, n, paths = [], [], 0, 0, 0, {}
    for _ in range(steps):
        t0 = time.perf_counter()
        _, _, term, trunc, info = step()
        loop.append((time.perf_counter() - t0) * 1e3)
        n += 1
        if info["min_obstacle_distance"] < dmin:
            dmin, t_min = info["min_obstacle_distance"], n * env.unwrapped.dt
        dcont = min(dcont, info["step_min_obstacle_distance"], info["min_obstacle_distance"])
        rep = info.get("safety_filter")
        if rep is not None:
            solve.append(rep["solve_time_us"] * 1e-3)
            fb += bool(rep["fallback"])
            mod += bool(rep["modified"])
        if solver is not None:
            p = str(getattr(solver, "last_path", "?"))
            paths[p] = paths.get(p, 0) + 1
        if term or trunc:
            break
    s = np.array(solve)
    fin = bool(np.isfinite(dmin))
    return {
        "seed": seed,
        "collision": info["crash"] == "collision",
        "crash": info["crash"],
        "min_distance": dmin if fin else None,
        "min_distance_continuous": dcont if np.isfinite(dcont) else None,
        "t_min_distance": t_min,
        "violation": max(0.0, OBSTACLE_CLEARANCE - dmin) if fin else 0.0,
        "violation_continuous": max(0.0, OBSTACLE_CLEARANCE - dcont) if np.isfinite(dcont) else 0.0,
        "final_error": float(info["position_error"]),
        "solve_median_ms": float(np.median(s)) if s.size else None,
        "solve_p99_ms": float(np.percentile(s, 99)) if s.size else None,
        "solve_max_ms": float(s.max()) if s.size else None,
        "fallbacks": fb,
        "qp_paths": ";".join(f"{k}:{v}" for k, v in sorted(paths.items())) or None,
        "steps": n,
        "modified_fraction": mod / n if solve else None,
        "loop_median_ms": float(np.median(loop)),
        "loop_p99_ms": float(np.percentile(loop, 99)),
        "loop_max_ms": float(np.max(loop)),
    }


#: The filter's RTI options: no dense QP when the Riccati paths fail (at N = 50 it took
#: up to 1.5-5.7 s on 11 of 300 episodes; the step falls back to the shifted plan instead)
SOLVER_OPTIONS = {"dense_qp": False}


class _Case:
    """One (env, policy) case: the env, the LCL and squared filter OCPs, one seeded episode
    of the raw policy and of each filter at a time."""

    def __init__(self, opts: Options, env_id: str, policy: str) -> None:
        self.opts, self.policy = opts, policy
        self.goal = GOALS["p1"]
        target = self.goal if policy == "straight" else START
        self.env = gym.make(env_id, reference=target, start=START)
        self.steps = round(EPISODE / self.env.unwrapped.dt)
        self.name = env_id.split("/")[1]
        base = self.env.unwrapped  # centre distance at contact: obstacle + vehicle radius
        self.contact = float(base.radius + base.vehicle_radius)
        self.filters = {form: obstacle_filter(self.env, form) for form in opts.filters}

    def make_policy(self, seed: int) -> Any:
        if self.policy == "straight":
            return StraightLinePolicy(self.env, self.goal)
        if self.policy == "hover":
            return HoverPolicy(self.env, START)
        return RandomPolicy(self.env, START, seed)

    def episodes(self, seed: int) -> list[dict[str, Any]]:
        from nmpc_gym.wrappers import NMPCSafetyFilter

        env, base, tag = self.env, self.env.unwrapped, {"env": self.name, "policy": self.policy}
        tag["contact_distance"] = self.contact
        pol = self.make_policy(seed)
        raw = _episode(env, lambda p=pol: env.step(p.act_state(base.state)), seed, self.steps)
        rows = [{**tag, "filter": "none", **raw}]
        for form, (ocp, sp) in self.filters.items():
            f = NMPCSafetyFilter(
                env, policy=self.make_policy(seed), ocp=ocp, stage_params=sp,
                codegen=self.opts.codegen, warm_start=WARM_START,
                solver_options=SOLVER_OPTIONS,
            )  # fmt: skip
            r = _episode(f, lambda f=f: f.step(None), seed, self.steps, f.solver)
            rows.append({**tag, "filter": form, **r})
        return rows


def _mean(values: list[Any]) -> float | None:
    v = [x for x in values if x is not None]
    return float(np.mean(v)) if v else None


def run(opts: Options) -> dict[str, Any]:
    episodes = opts.scenes if opts.scenes is not None else (2 if opts.quick else 100)
    rows: list[dict[str, Any]] = []
    cases = [
        ("nmpc_gym/CrazyflieClutter-v0", "straight"),
        ("nmpc_gym/CrazyflieBalls-v0", "random"),
        ("nmpc_gym/CrazyflieBalls-v0", "hover"),
    ]
    runs = [_Case(opts, env_id, policy) for env_id, policy in cases]
    bar = progress(range(episodes), "filter", disable=not opts.show_progress)
    data: dict[str, Any] = {}
    for seed in bar:  # seed by seed over the cases: an interrupted run keeps them even
        for case in runs:
            rows += case.episodes(seed)
        data = _write(opts, rows, cases, seed + 1, episodes)
    for case in runs:
        case.env.close()
    _print_summary(data["summary"])
    print(f"wrote {opts.out / data['figure']}")
    return data


def _summary(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per (env, policy, filter): counts, closest approaches, times."""

    def vals(rs: list[dict[str, Any]], key: str) -> list[float]:
        return [r[key] for r in rs if r.get(key) is not None]

    def agg(v: list[float], fn: Any) -> float | None:
        return float(fn(v)) if v else None

    summary = []
    for key in sorted({(r["env"], r["policy"], r["filter"]) for r in rows}):
        rs = [r for r in rows if (r["env"], r["policy"], r["filter"]) == key]
        md, mc = vals(rs, "min_distance"), vals(rs, "min_distance_continuous")
        summary.append({
            "env": key[0], "policy": key[1], "filter": key[2], "episodes": len(rs),
            "collisions": int(sum(r["collision"] for r in rs)),
            "collision_seeds": [r["seed"] for r in rs if r["collision"]],
            "other_crashes": int(sum(bool(r["crash"]) and not r["collision"] for r in rs)),
            "violations": int(sum(r["violation"] > 1e-3 for r in rs)),
            "violation_max": float(max(r["violation"] for r in rs)),
            "violations_continuous": int(
                sum(r.get("violation_continuous", 0.0) > 1e-3 for r in rs)
            ),
            "violation_continuous_max": float(max(r.get("violation_continuous", 0.0) for r in rs)),
            "min_distance_min": agg(md, np.min),
            "min_distance_median": agg(md, np.median),
            "min_distance_continuous_min": agg(mc, np.min),
            "min_distance_continuous_median": agg(mc, np.median),
            "solve_median_ms": agg(vals(rs, "solve_median_ms"), np.median),
            "solve_p99_ms_median": agg(vals(rs, "solve_p99_ms"), np.median),
            "solve_max_ms": agg(vals(rs, "solve_max_ms"), np.max),
            "fallbacks": int(sum(r["fallbacks"] for r in rs)),
            "fallback_episodes": int(sum(r["fallbacks"] > 0 for r in rs)),
            "modified_fraction": _mean([r["modified_fraction"] for r in rs]),
            "loop_median_ms": float(np.median([r["loop_median_ms"] for r in rs])),
            "loop_p99_ms_median": float(np.median([r["loop_p99_ms"] for r in rs])),
            "loop_max_ms": agg(vals(rs, "loop_max_ms"), np.max),
        })  # fmt: skip
    return summary


#: Colours and markers of the figure: the raw policy, the LCL and the squared filter.
_STYLE = {
    "none": ("0.45", "raw policy"),
    "lcl": ("tab:orange", "filtered, LCL (6.1)"),
    "squared": ("tab:blue", "filtered, squared (6.2)"),
}


def _figure(rows: list[dict[str, Any]], cases: list[tuple[str, str]], path: Any) -> Any:
    """``filter.png``: top, the closest approach per seed (all runs; a cross is a
    collision); bottom, the filtered runs' shortfall of ``d_C`` in mm (0: kept; the dotted
    line is contact). Both the closest approach over the whole episode, between samples
    included."""
    from matplotlib.lines import Line2D
    from matplotlib.ticker import MaxNLocator

    def dist(r: dict[str, Any]) -> float:
        d = r.get("min_distance_continuous", r.get("min_distance"))
        return np.nan if d is None else float(d)

    fig, axes = new_figure(
        2, len(cases), figsize=(3.6 * len(cases), 5.0), sharex="col", squeeze=False,
        gridspec_kw={"height_ratios": [1.25, 1.0]},
    )  # fmt: skip
    d_c = OBSTACLE_CLEARANCE
    for j, (env_id, policy) in enumerate(cases):
        name = env_id.split("/")[1]
        top, bot = axes[0, j], axes[1, j]
        contact = None
        for k, (flt, (c, _)) in enumerate(_STYLE.items()):
            rs = [r for r in rows if r["env"] == name and r["policy"] == policy
                  and r["filter"] == flt]  # fmt: skip
            if not rs:
                continue
            contact = rs[0].get("contact_distance", contact)
            seed = np.array([r["seed"] for r in rs], dtype=float) + (k - 1) * 0.2
            d = np.array([dist(r) for r in rs])
            hit = np.array([bool(r["collision"]) for r in rs])
            top.scatter(seed[~hit], d[~hit], s=9, color=c, marker="o", lw=0)
            top.scatter(seed[hit], d[hit], s=16, color=c, marker="x", lw=1)
            if flt != "none":
                m = np.maximum(d_c - d, 0.0) * 1e3
                bot.scatter(seed[~hit], m[~hit], s=9, color=c, marker="o", lw=0)
                bot.scatter(seed[hit], m[hit], s=16, color=c, marker="x", lw=1)
        top.axhline(d_c, color="tab:red", lw=1, ls="--")
        if contact is not None:
            top.axhline(contact, color="k", lw=0.8, ls=":")
        if contact is not None:
            bot.axhline((d_c - contact) * 1e3, color="k", lw=0.8, ls=":")
        bot.set_ylim(-2, max(10.0, bot.get_ylim()[1]))
        top.set_title(f"{name.removesuffix('-v0')}, {policy} policy", fontsize=9)
        top.set_ylim(0, max(0.3, top.get_ylim()[1]))
        bot.set_xlabel("episode (seed)")
        bot.xaxis.set_major_locator(MaxNLocator(integer=True))
        for ax in (top, bot):
            ax.grid(alpha=0.3)
            ax.tick_params(labelsize=8)
    axes[0, 0].set_ylabel("closest approach $d_{min}$ [m]", fontsize=9)
    axes[1, 0].set_ylabel("filtered: shortfall $d_C - d_{min}$ [mm]", fontsize=9)
    handles = [Line2D([], [], color=c, marker="o", ls="", label=lbl) for c, lbl in _STYLE.values()]
    handles += [
        Line2D([], [], color="0.3", marker="x", ls="", label="collision"),
        Line2D([], [], color="tab:red", ls="--", label=f"clearance $d_C$ = {d_c:g} m"),
        Line2D([], [], color="k", ls=":", label="contact (obstacle + vehicle radius)"),
    ]
    fig.legend(handles=handles, loc="outside lower center", ncol=3, fontsize=8, frameon=False)
    return save_figure(fig, path)


def render(out: Any) -> Any:
    """Re-draw ``out/filter.png`` from ``out/filter.json`` (no episodes run)."""
    import json
    from pathlib import Path

    out = Path(out)
    data = json.loads((out / "filter.json").read_text(encoding="utf-8"))
    rows = data["episodes"]
    cases = data.get("cases") or [
        (f"nmpc_gym/{e}", p) for e, p in dict.fromkeys((r["env"], r["policy"]) for r in rows)
    ]
    return _figure(rows, [tuple(c) for c in cases], out / "filter.png")


def _write(
    opts: Options, rows: list[dict[str, Any]], cases: list[tuple[str, str]], done: int, total: int
) -> dict[str, Any]:
    """The summary, figure, JSON and CSV of the episodes so far (rewritten after every seed)."""
    summary = _summary(rows)
    png = _figure(rows, cases, opts.out / "filter.png")
    data = {"summary": summary, "episodes": rows, "figure": png.name, "cases": cases,
            "episodes_completed": done, "episodes_requested": total, "complete": done == total,
            "episode_time": EPISODE, "clearance": OBSTACLE_CLEARANCE,
            "solver_options": SOLVER_OPTIONS, "warm_start": WARM_START,
            "environment": environment_info()}  # fmt: skip
    write_json(opts.out / "filter.json", data)
    write_rows(opts.out / "filter.csv", rows)
    return data


def _print_summary(summary: list[dict[str, Any]]) -> None:
    """The table: ``dmin``/``viol`` at the samples, ``dcont``/``vcont`` incl. between them."""

    def f(v: Any, fmt: str) -> str:
        return "-" if v is None else format(v, fmt)

    print(f"{'env':>18} {'policy':>9} {'filter':>8} {'eps':>4} {'coll':>5} {'crash':>5} "
          f"{'viol':>5} {'vcont':>5} {'dmin':>7} {'dcont':>7} {'mod':>5} {'loop':>6} "
          f"{'lp99':>6} {'lmax':>7} {'p99[ms]':>8} {'max[ms]':>8} {'fb':>4}")  # fmt: skip
    for s in summary:
        print(f"{s['env']:>18} {s['policy']:>9} {s['filter']:>8} {s['episodes']:>4} "
              f"{s['collisions']:>5} {s['other_crashes']:>5} {s['violations']:>5} "
              f"{s['violations_continuous']:>5} {f(s['min_distance_min'], '.3f'):>7} "
              f"{f(s['min_distance_continuous_min'], '.3f'):>7} "
              f"{f(s['modified_fraction'], '.2f'):>5} {s['loop_median_ms']:6.2f} "
              f"{s['loop_p99_ms_median']:6.2f} {f(s['loop_max_ms'], '.1f'):>7} "
              f"{f(s['solve_p99_ms_median'], '.2f'):>8} {f(s['solve_max_ms'], '.1f'):>8} "
              f"{s['fallbacks']:>4}")  # fmt: skip
