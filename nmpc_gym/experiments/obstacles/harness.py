"""The closed loop of thesis ch. 6: the RTI planner (6.3) on the obstacle envs, and its log.

* :class:`Planner` — :class:`~nmpc_gym.presets.crazyflie.PositionNMPC` with the options
  of OCP (6.3) (:func:`~nmpc_gym.presets.crazyflie.obstacle_ocp_options`: weights (6.6),
  penalties (6.5), the chosen formulation), tracking the IPOPT reference (6.7) with its
  states and inputs, obstacle centres predicted over the horizon as stage parameters
  every sample (:func:`~nmpc_gym.presets.crazyflie.obstacle_stage_params`);
* :func:`simulate` — one seeded scene, logged as a :class:`Run`;
* :func:`run_metrics` — the table's numbers of a run.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from nmpc_gym.obstacles import BallisticPredictor
from nmpc_gym.presets.crazyflie import (
    OBSTACLE_CLEARANCE,
    OBSTACLE_RICCATI_ITERS,
    PositionNMPC,
    obstacle_ocp_options,
    obstacle_stage_params,
)

__all__ = ["GOAL_TOL", "Options", "Planner", "Run", "run_metrics", "simulate"]

#: Radius [m] around the goal inside which the vehicle counts as arrived (time to goal).
GOAL_TOL = 0.05


@dataclass
class Options:
    """Options shared by the experiments (from the command line)."""

    out: Path
    quick: bool = False
    codegen: bool = True
    show_progress: bool = True
    scenes: int | None = None
    #: formulations of the filter experiment (``--filters``; default both)
    filters: tuple[str, ...] = ("lcl", "squared")


class Planner:
    """The RTI planner of NLP (6.3) for an obstacle env: ``planner(env) -> u``.

    Args:
        env: an obstacle env (``nmpc_gym/CrazyflieBalls-v0`` / ``CrazyflieClutter-v0``);
            its period, ERK4 sub-steps and nominal model are the OCP's.
        reference: the reference :class:`~nmpc_gym.control.Trajectory` (states and
            inputs tracked, (6.4)).
        formulation: ``"lcl"`` (6.1) or ``"squared"`` (6.2).
        capacity: obstacle slots of the OCP; with more obstacles present the nearest
            ``capacity`` are constrained (``overflow="nearest"``).
        N: horizon (thesis: 50).
        clearance: ``d_C`` [m] (thesis: 0.2).
        codegen: compile the OCP's functions.
        overflow: see :func:`~nmpc_gym.presets.crazyflie.obstacle_stage_params`.
        tighten_speed: vehicle speed bound [m/s] for the ``d_C`` tightening of 6.3.2
            (``None``: the thesis' node-only constraint).
        constraint_options: options of
            :func:`~nmpc_gym.presets.crazyflie.obstacle_constraints` (``penalty="l1"``:
            the thesis' exact L1 rows; default the real-time L2 band).
        solver_options: :class:`~nmpc_gym.nmpc.RTISolver` options (default
            ``riccati_iters = OBSTACLE_RICCATI_ITERS``).
        predictor: obstacle predictor (default: ballistic with the model's gravity,
            exact for the env's balls); e.g. ``BallisticPredictor(0.0)`` predicts
            constant velocity (a coarse prediction, corrected every sample).

    With more obstacles than slots, each stage constrains the ones nearest to the
    shifted plan at that stage (:func:`~nmpc_gym.presets.crazyflie.obstacle_stage_params`).
    """

    def __init__(
        self,
        env: Any,
        reference: Any,
        formulation: str = "lcl",
        capacity: int = 2,
        N: int = 50,
        clearance: float = OBSTACLE_CLEARANCE,
        codegen: bool = True,
        overflow: str = "nearest",
        tighten_speed: float | None = None,
        constraint_options: dict[str, Any] | None = None,
        solver_options: dict[str, Any] | None = None,
        predictor: Any = None,
    ) -> None:
        base = env.unwrapped
        opts, self.constraints = obstacle_ocp_options(
            capacity, formulation, clearance, N, **(constraint_options or {})
        )
        self.formulation = formulation
        self.clearance = float(clearance)
        self.nmpc = PositionNMPC.for_env(
            env, reference, N=N, steps=int(base.substeps), codegen=codegen, **opts
        )
        solver_options = {"riccati_iters": OBSTACLE_RICCATI_ITERS, **(solver_options or {})}
        from nmpc_gym.nmpc import RTISolver

        # the same OCP with the obstacle preset's solver options (e.g. time_budget_us)
        self.nmpc.solver = RTISolver(self.nmpc.ocp, codegen=codegen, **solver_options)
        self.node_times = self.nmpc.dt * np.arange(N + 1)
        self._planned = False
        self.stage_params = obstacle_stage_params(
            self.constraints, predictor, overflow=overflow, tighten_speed=tighten_speed
        )

    def reset(self) -> None:
        self.nmpc.reset()
        self._planned = False

    def __call__(self, env: Any) -> np.ndarray:
        base = env.unwrapped
        solver = self.nmpc.solver
        # per-stage nearest obstacles along the plan (from the 2nd sample on)
        plan = solver.X[:, 0:3] if self._planned else None
        solver.set_params(self.stage_params(env, self.node_times, plan))
        self._planned = True
        return self.nmpc(base.state, base.time)


@dataclass
class Run:
    """The log of one closed-loop run (``steps`` samples)."""

    label: str
    seed: int
    scene: dict[str, Any]
    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    distance: np.ndarray  # (T+1, M) centre distances, inf for absent obstacles
    step_distance: np.ndarray  # (T,) closest approach within each period
    centres: np.ndarray  # (T+1, M, 3)
    solve_us: np.ndarray
    fallback: np.ndarray
    max_slack: np.ndarray
    qp_iter: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    # (T, M) closest distance of each RTI's *planned* trajectory to each obstacle's
    # predicted path (inf: absent), the generated trajectories of Figs. 6.4-6.5
    plan_distance: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    # per RTI: the QP path (RTISolver.last_path) and the CPU time of the planner call [us]
    # (obstacle prediction, parameters, reference window, RTI): unlike the wall times it
    # does not count the time the process waits for a CPU on a shared machine
    path: np.ndarray = field(default_factory=lambda: np.zeros(0, str))
    cpu_us: np.ndarray = field(default_factory=lambda: np.zeros(0))
    crash: str = ""
    goal: np.ndarray = field(default_factory=lambda: np.zeros(3))


def simulate(env: Any, planner: Planner, seed: int, steps: int, label: str, goal: Any) -> Run:
    """Fly one seeded scene (``env.reset(seed=seed)``) with ``planner`` for ``steps`` samples
    (or until a crash/collision)."""
    _, info = env.reset(seed=seed)
    planner.reset()
    base = env.unwrapped
    xs, us, ds, cs, sd, st, fb, sl, qi = [info["state"]], [], [], [], [], [], [], [], []
    pdist, paths, cpu = [], [], []
    predict = BallisticPredictor(base.model.params.g)
    ds.append(info["obstacle_distance"])
    cs.append(info["obstacles"]["centre"])
    crash = info["crash"]
    for _ in range(steps):
        if crash:
            break
        obs = base.obstacles
        c0 = time.process_time()
        u = planner(env)
        cpu.append((time.process_time() - c0) * 1e6)
        paths.append(planner.nmpc.solver.last_path)
        res = planner.nmpc.last
        pd = np.full(len(obs), np.inf)
        if obs.n_active:
            C = predict(obs, planner.node_times)  # (T, M_active, 3), the env's truth
            gap = np.linalg.norm(C - res.x[:, None, 0:3], axis=2).min(axis=0)
            pd[obs.active] = gap
        pdist.append(pd)
        _, _, _, trunc, info = env.step(u)
        xs.append(info["state"])
        us.append(info["applied_action"])
        ds.append(info["obstacle_distance"])
        cs.append(info["obstacles"]["centre"])
        sd.append(info["step_min_obstacle_distance"])
        st.append(res.time_total)
        fb.append(res.fallback)
        qi.append(res.qp_iter)
        sl.append(max(np.max(res.sl, initial=0.0), np.max(res.su, initial=0.0)))
        crash = info["crash"]
        if trunc:
            break
    n = len(xs)
    return Run(
        label, int(seed), base.scene, base.dt * np.arange(n), np.array(xs), np.array(us),
        np.array(ds), np.array(sd), np.array(cs), np.array(st), np.array(fb, bool),
        np.array(sl), np.array(qi, int),
        np.array(pdist) if pdist else np.zeros((0, len(base.obstacles))),
        np.array(paths, dtype=str), np.array(cpu), crash, np.asarray(goal, float),
    )  # fmt: skip


def run_metrics(run: Run, clearance: float) -> dict[str, Any]:
    """The table of sec. 6.4.3 for one run.

    ``min_distance``: closest centre distance at the samples [m]; ``violation``:
    ``max(0, d_C - min_distance)`` [m] (thesis: none); ``min_distance_between``: the
    closest approach within the periods (relative motion linear, sec. 6.3.2);
    ``path_length`` [m]; ``time_to_goal``: first time after which the vehicle stays
    within :data:`GOAL_TOL` of the goal [s] (``None``: never); ``final_error`` [m];
    solve times of the RTIs (mean / p99 / max / median, ms); fallbacks (QP failures).
    """
    d = run.distance
    dmin = float(np.min(d, initial=np.inf))
    dstep = float(np.min(run.step_distance, initial=np.inf))
    p = run.x[:, 0:3]
    err = np.linalg.norm(p - run.goal, axis=1)
    outside = np.nonzero(err > GOAL_TOL)[0]
    if outside.size == 0:
        ttg: float | None = 0.0
    elif outside[-1] + 1 < len(err):
        ttg = float(run.t[outside[-1] + 1])
    else:
        ttg = None
    s = run.solve_us * 1e-3
    finite = np.isfinite(dmin)
    return {
        "label": run.label,
        "seed": run.seed,
        "min_distance": dmin if finite else None,
        "violation": max(0.0, clearance - dmin) if finite else 0.0,
        "min_distance_between": dstep if np.isfinite(dstep) else None,
        "violation_between": max(0.0, clearance - dstep) if np.isfinite(dstep) else 0.0,
        "collision": run.crash == "collision",
        "crash": run.crash,
        "path_length": float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1))),
        "time_to_goal": ttg,
        "final_error": float(err[-1]),
        "solve_mean_ms": float(s.mean()) if s.size else None,
        "solve_median_ms": float(np.median(s)) if s.size else None,
        "solve_p99_ms": float(np.percentile(s, 99)) if s.size else None,
        "solve_max_ms": float(s.max()) if s.size else None,
        "fallbacks": int(run.fallback.sum()),
        "max_slack": float(run.max_slack.max(initial=0.0)),
        "first_plan_distance": _first_plan_distance(run),
    }


def _first_plan_distance(run: Run) -> float | None:
    """The smallest distance the *first* plan after an obstacle appears keeps from it [m]
    (minimum over the obstacles that appear during the run; ``None``: none appears).

    The first RTI that sees a new obstacle linearises at a plan made without it —
    possibly straight through it — the situation of Proposition 1 where (6.2) is more
    conservative than (6.1); later RTIs linearise near the clearance boundary, where the
    two half-spaces coincide.
    """
    D = run.plan_distance
    if D.size == 0:
        return None
    vals = []
    for j in range(D.shape[1]):
        seen = np.nonzero(np.isfinite(D[:, j]))[0]
        if seen.size:
            vals.append(float(D[seen[0], j]))
    return min(vals) if vals else None
