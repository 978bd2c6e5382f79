"""RTI benchmark: per-step median / p99 microseconds, per QP backend and solve path.

Closed loops (warm starts as in operation) of

* the Pendubot OCP (4.1) from a perturbed upright state (the input bound is active on
  some steps);
* the Crazyflie OCP (5.1), a 0.5 m position step from hover, N in {10, 20, 30, 40, 50};
* soft-constraint cases (issue 9): a cart-pole (nx = 4) driven against soft track and
  speed limits (``|p| <= 1`` m, ``|dp| <= 1.5`` m/s, L2 ``Z = 1e3`` or L1 ``z = 1e2``)
  next to the same limits hard, N in {10, 40}; and the Crazyflie N = 50 with one soft
  nonlinear constraint per stage, a sphere of radius 0.12 m on its path (``|p - o| >=
  r``, L2 ``Z = 1e3``).

Each row reports all steps, and separately the steps the unconstrained Riccati shortcut
solved (``short``) and the others (``cons``: the Riccati active set or the dense QP),
plus a converged IPOPT solve of the same OCP in the same process as the baseline
(``ratio`` = IPOPT / RTI median). Usage::

    nmpc-gym bench rti [--quick] [--compare] [--robust] [--robot ROBOT] [--json PATH]

``pendubot-ref`` is chapter 4's reference mode as the side-by-side with acados timed it:
each step loads a reference rollout (the LQR's, from the current state) as stage
references and initial guess (``set_reference`` + ``init_trajectory``) and runs one RTI,
all inside the timed step.

``--compare`` also runs, in the same process and interleaved step by step with the
default: the step before the one-call step (``glue``: ``compiled_step=False``, the
preparation called and the result built from Python), and the engine's pre-issue-9 path
on the same solver build (``pre9``): the numpy shortcut checks (``c_glue=False``), no
Riccati active set (``riccati_iters=0``) and the full condensed QP of (2.58) with both
slack variables of every soft row and every row (``qp_options={"slacks": "columns",
"screen": False}``); it prints the before/after ratios. ``--robust`` flies the steep Crazyflie step
(0, 0, 0.4) -> (1, -1, 1) without the reference clamp for N = 10..50 with the RTI
robustness options. Multithreaded BLAS ruins the p99 on small matrices: ``nmpc-gym``
defaults to one thread; with ``python -m`` set ``OMP_NUM_THREADS=1``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

import casadi as ca
import numpy as np

from nmpc_gym._json import dumps as json_dumps
from nmpc_gym.envs.quadrotor import QuadrotorEnv
from nmpc_gym.models import Crazyflie, Pendubot
from nmpc_gym.nmpc import OCP, RTISolver, solve_ocp_ipopt
from nmpc_gym.presets.crazyflie import crazyflie_ocp
from nmpc_gym.presets.pendubot import pendubot_lqr, pendubot_ocp

__all__ = [
    "BACKENDS",
    "GLUE",
    "LEGACY",
    "bench_cartpole",
    "bench_crazyflie",
    "bench_pendubot",
    "bench_sphere",
    "bench_steep_step",
    "cartpole_ocp",
    "main",
    "run_loop",
    "sphere_ocp",
]

BACKENDS = ("daqp_condensed", "osqp_condensed", "osqp_sparse")
ROBOTS = ("pendubot", "crazyflie", "cartpole", "sphere")
_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
#: RTISolver options of the pre-issue-9 path (``--compare``), per backend.
LEGACY: dict[str, dict[str, Any]] = {
    "daqp_condensed": {
        "c_glue": False,
        "riccati_iters": 0,
        "ipm_iters": 0,
        "qp_options": {"slacks": "columns", "screen": False},
    },
}


#: RTISolver options of the step before the one-call step (``--compare``): the C glue
#: of the shortcut and the active set, preparation and result from Python.
GLUE: dict[str, dict[str, Any]] = {"daqp_condensed": {"compiled_step": False}}


def _configs(backends: Sequence[str], compare: bool) -> list[tuple[str, str, dict[str, Any]]]:
    """``(label, backend, RTISolver kwargs)``: the default, plus with ``compare`` the
    step with Python preparation / result (``glue``) and the pre-issue-9 path (``pre9``)."""
    out = []
    for qp in backends:
        out.append(("new", qp, {}))
        if compare and qp in GLUE:
            out.append(("glue", qp, GLUE[qp]))
        if compare and qp in LEGACY:
            out.append(("pre9", qp, LEGACY[qp]))
    return out


def _stats(vals: Sequence[float]) -> tuple[float, float]:
    if len(vals) == 0:
        return float("nan"), float("nan")
    a = np.asarray(vals)
    return float(np.median(a)), float(np.percentile(a, 99))


class _Loop:
    """One closed loop of a benchmark row: its solver, plant state and step log."""

    def __init__(self, solver: RTISolver, x: np.ndarray) -> None:
        self.solver, self.x = solver, np.asarray(x, dtype=float).copy()
        self.tot: list[float] = []
        self.prep: list[float] = []
        self.fb: list[float] = []
        self.qp: list[float] = []
        self.short: list[float] = []
        self.cons: list[float] = []
        self.fails = 0
        self.paths: dict[str, int] = {}
        self.last: Any = None

    def step(
        self,
        k: int,
        sim: Callable,
        ref_fn: Callable[[RTISolver, int], None],
        load_fn: Callable[[np.ndarray, int], tuple[np.ndarray, ...]] | None = None,
    ) -> None:
        solver = self.solver
        ref_fn(solver, k)
        if load_fn is not None:  # built untimed, loaded inside the timed step
            yref, yref_e, X, U = load_fn(self.x, k)
        t0 = time.perf_counter()
        if load_fn is not None:
            solver.set_reference(yref, yref_e)
            solver.init_trajectory(X, U)
        r = solver.step(self.x)
        t = (time.perf_counter() - t0) * 1e6
        self.last = r
        self.tot.append(t)
        path = solver.last_path
        self.paths[path] = self.paths.get(path, 0) + 1
        (self.short if path == "shortcut" else self.cons).append(t)
        self.prep.append(r.time_prep)
        self.fb.append(r.time_feedback)
        self.qp.append(r.time_qp)
        self.fails += r.fallback
        self.x = np.asarray(sim(self.x, r.u0)[0], dtype=float).reshape(-1).copy()

    def stats(self) -> dict[str, Any]:
        m, p99 = _stats(self.tot)
        sm, sp = _stats(self.short)
        cm, cp = _stats(self.cons)
        return {
            "median_us": m,
            "p99_us": p99,
            "short_median_us": sm,
            "short_p99_us": sp,
            "cons_median_us": cm,
            "cons_p99_us": cp,
            "n_short": len(self.short),
            "n_cons": len(self.cons),
            "paths": self.paths,
            "prep_us": _stats(self.prep)[0],
            "feedback_us": _stats(self.fb)[0],
            "qp_us": _stats(self.qp)[0],
            "fallbacks": self.fails,
            "final_state": self.x.tolist(),
        }


def run_loop(
    solver: RTISolver,
    x: np.ndarray,
    sim: Callable,
    steps: int,
    ref_fn: Callable[[RTISolver, int], None],
    load_fn: Callable[[np.ndarray, int], tuple[np.ndarray, ...]] | None = None,
) -> dict[str, Any]:
    """Close the loop for ``steps`` RTI steps; the step-time statistics in microseconds.

    ``short_*`` are the steps solved by the unconstrained Riccati shortcut, ``cons_*``
    the others (an inequality active: Riccati active set or dense QP); for the
    backends without the shortcut every step counts as ``cons``. ``load_fn(x, k) ->
    (yref, yref_e, X, U)`` (optional): references and initial guess built untimed and
    loaded (``set_reference`` + ``init_trajectory``) inside the timed step.
    """
    loop = _Loop(solver, x)
    for k in range(steps):
        loop.step(k, sim, ref_fn, load_fn)
    return loop.stats()


def _run_configs(
    case: str,
    ocp: OCP,
    cfgs: list[tuple[str, str, dict[str, Any]]],
    x0: np.ndarray,
    sim: Callable,
    steps: int,
    ref_fn: Callable[[RTISolver, int], None],
    reset: tuple[np.ndarray, np.ndarray] | None = None,
    load_fn: Callable[[np.ndarray, int], tuple[np.ndarray, ...]] | None = None,
) -> list[dict[str, Any]]:
    """Every configuration's closed loop, run in lock-step (one step of each in turn, the
    order reversed every other step), so load changes hit all rows alike."""
    loops = []
    for _, qp, kw in cfgs:
        s = RTISolver(ocp, qp_solver=qp, codegen=True, **kw)
        if reset is not None:
            s.reset(*reset)
        loops.append(_Loop(s, x0))
    for k in range(steps):
        for loop in loops if k % 2 == 0 else loops[::-1]:
            loop.step(k, sim, ref_fn, load_fn)
    out = []
    for (label, qp, _), loop in zip(cfgs, loops, strict=True):
        r = loop.stats()
        s = loop.solver
        r.update(
            robot=case,
            N=ocp.N,
            backend=qp,
            path=label,
            condensing=s.condensing,
            compile_s=s.compile_time + s.kernel_compile_time,
        )
        out.append(r)
    return out


def bench_pendubot(
    steps: int, backends: Sequence[str] = BACKENDS, compare: bool = False
) -> list[dict[str, Any]]:
    """Pendubot OCP (4.1) from a perturbed upright state; IPOPT on the same OCP."""
    model = Pendubot()
    ocp = pendubot_ocp(model)
    sim = model.simulator(0.002)
    x0 = np.array([0.15, -0.2, 1.0, -0.5])  # perturbed upright
    out = _run_configs(
        "pendubot", ocp, _configs(backends, compare), x0, sim, steps, lambda s, k: None
    )
    # chapter 4's reference mode, as the side-by-side with acados measured it: every step
    # loads a reference rollout (here of the LQR from the current state) as stage
    # references and initial guess, then one RTI (all three inside the timed step)
    lqr = pendubot_lqr(float(np.asarray(ocp.dt).reshape(-1)[0]), model=model)
    N, nx = ocp.N, ocp.nx

    def load(x: np.ndarray, k: int) -> tuple[np.ndarray, ...]:
        X = np.empty((N + 1, nx))
        U = np.empty((N, ocp.nu))
        X[0] = x
        for i in range(N):
            U[i] = lqr(X[i])
            X[i + 1] = np.asarray(sim(X[i], U[i])[0]).reshape(-1)
        return np.hstack([X[:N], U]), X[N].copy(), X, U

    out += _run_configs(
        "pendubot-ref", ocp, _configs(backends, compare), x0, sim, steps, lambda s, k: None,
        load_fn=load,
    )  # fmt: skip
    ip = solve_ocp_ipopt(ocp, x0, tol=1e-8)
    for r in out:
        r["ipopt_us"] = ip.time_solve * 1e6
        r["ipopt_total_us"] = (ip.time_build + ip.time_solve) * 1e6  # incl. building the NLP
    return out


def bench_crazyflie(
    steps: int,
    Ns: Sequence[int] = (10, 20, 30, 40, 50),
    backends: Sequence[str] = BACKENDS,
    compare: bool = False,
) -> list[dict[str, Any]]:
    """Crazyflie OCP (5.1), a 0.5 m position step from hover; IPOPT on the same OCP."""
    model = Crazyflie()
    sim = model.simulator(QuadrotorEnv.DEFAULT_DT)  # the env's period, as crazyflie_ocp
    x_h, u_h = model.hover()
    x_goal, _ = model.hover((0.5, -0.5, 0.5))
    out = []
    for N in Ns:
        ocp = crazyflie_ocp(N=N, model=model)
        yref = np.tile(np.concatenate([x_goal, u_h]), (N, 1))

        def ref_fn(s: RTISolver, k: int, yref: np.ndarray = yref) -> None:
            if k == 0:
                s.set_reference(yref, x_goal)  # position step at t = 0

        rows = _run_configs(
            "crazyflie", ocp, _configs(backends, compare), x_h, sim, steps, ref_fn, (x_h, u_h)
        )
        ip = solve_ocp_ipopt(ocp, x_h, yref=yref, yref_e=x_goal, tol=1e-8)
        for r in rows:
            r["ipopt_us"] = ip.time_solve * 1e6
        out += rows
    return out


def _cartpole_f() -> ca.Function:
    """Frictionless cart-pole, ``x = (p, phi, dp, dphi)``, ``phi`` from upright, force [N]."""
    x, u = ca.SX.sym("x", 4), ca.SX.sym("u", 1)
    M, m, l, g = 1.0, 0.1, 0.5, 9.81
    s, c = ca.sin(x[1]), ca.cos(x[1])
    den = M + m * s**2
    ddp = (u[0] - m * s * (l * x[3] ** 2 - g * c)) / den
    ddphi = (u[0] * c - m * l * x[3] ** 2 * s * c + (M + m) * g * s) / (l * den)
    return ca.Function("cartpole", [x, u], [ca.vertcat(x[2], x[3], ddp, ddphi)])


def cartpole_ocp(N: int, soft: str | None) -> OCP:
    """Cart-pole OCP whose reference (``p = 1.5`` m) lies beyond the track limit.

    ``soft``: ``None`` (the limits hard), ``"l2"`` (``Zl = Zu = 1e3``) or ``"l1"``
    (``zl = zu = 1e2``) on ``|p| <= 1``, ``|dp| <= 1.5``; ``|u| <= 10`` N hard.
    """
    kw: dict[str, Any] = dict(
        N=N, dt=0.02, W=[10, 10, 1, 1, 0.1], W_e=[10, 10, 1, 1], lbu=[-10.0], ubu=[10.0],
        idxbx=[0, 2], lbx=[-1.0, -1.5], ubx=[1.0, 1.5],
        yref=[1.5, 0, 0, 0, 0], yref_e=[1.5, 0, 0, 0], name="cartpole",
    )  # fmt: skip
    if soft is not None:
        w, z = ([1e3, 1e3], [0.0, 0.0]) if soft == "l2" else ([0.0, 0.0], [1e2, 1e2])
        kw.update(idxsbx=[0, 1], Zl=w, Zu=w, zl=z, zu=z)
    return OCP(_cartpole_f(), **kw)


def bench_cartpole(
    steps: int,
    Ns: Sequence[int] = (10, 40),
    backends: Sequence[str] = BACKENDS,
    compare: bool = False,
) -> list[dict[str, Any]]:
    """Cart-pole against its limits: hard, soft L2 and soft L1, from rest at the centre."""
    out = []
    for N in Ns:
        for soft in (None, "l2", "l1"):
            ocp = cartpole_ocp(N, soft)
            F = ocp.discrete_dynamics()

            def sim(x: np.ndarray, u: np.ndarray, F: ca.Function = F) -> tuple[np.ndarray]:
                return (np.asarray(F(x, u, np.zeros(0), 0.02)).reshape(-1),)

            x0 = np.zeros(4)
            rows = _run_configs(
                f"cartpole-{soft or 'hard'}", ocp, _configs(backends, compare), x0, sim,
                steps, lambda s, k: None, (x0, np.zeros(1)),
            )  # fmt: skip
            ip = solve_ocp_ipopt(ocp, x0, tol=1e-8)
            for r in rows:
                r["ipopt_us"] = ip.time_solve * 1e6
            out += rows
    return out


#: The sphere of :func:`sphere_ocp`: centre [m] (half-way along the 0.5 m step) and radius.
SPHERE = ((0.25, -0.25, 0.25), 0.12)


def sphere_ocp(N: int = 50, model: Crazyflie | None = None) -> OCP:
    """Crazyflie OCP (5.1) with one soft nonlinear constraint per stage: stay out of
    :data:`SPHERE` (``|p - o| >= r``, thesis ch. 6 form, L2 ``Z = 1e3``)."""
    o, r = np.asarray(SPHERE[0]), SPHERE[1]
    return crazyflie_ocp(
        N=N, model=model,
        con_h_expr=lambda x, u, p: ca.sqrt(ca.sumsqr(x[:3] - o) + 1e-9), lh=[r], uh=[1e3],
        idxsh=[0], Zl=[1e3], Zu=[1e3], zl=[0.0], zu=[0.0],
    )  # fmt: skip


def bench_sphere(
    steps: int, N: int = 50, backends: Sequence[str] = BACKENDS, compare: bool = False
) -> list[dict[str, Any]]:
    """The Crazyflie 0.5 m step past the soft sphere of :func:`sphere_ocp`."""
    model = Crazyflie()
    sim = model.simulator(QuadrotorEnv.DEFAULT_DT)  # the env's period, as crazyflie_ocp
    x_h, u_h = model.hover()
    x_goal, _ = model.hover((0.5, -0.5, 0.5))
    ocp = sphere_ocp(N, model)
    yref = np.tile(np.concatenate([x_goal, u_h]), (N, 1))

    def ref_fn(s: RTISolver, k: int) -> None:
        if k == 0:
            s.set_reference(yref, x_goal)

    rows = _run_configs(
        "sphere", ocp, _configs(backends, compare), x_h, sim, steps, ref_fn, (x_h, u_h)
    )
    ip = solve_ocp_ipopt(ocp, x_h, yref=yref, yref_e=x_goal, tol=1e-8)
    for r in rows:
        r["ipopt_us"] = ip.time_solve * 1e6
    return rows


#: RTI robustness options flown by ``--robust`` (label -> RTISolver kwargs).
ROBUST_OPTIONS: dict[str, dict[str, Any]] = {
    "plain RTI": {},
    "LM 0.1": {"levenberg_marquardt": 0.1},
    "LM 1": {"levenberg_marquardt": 1.0},
    "merit RTI": {"line_search": True},
    "SQP 3": {"sqp_iters": 3},
    "SQP 3 + merit": {"sqp_iters": 3, "line_search": True},
}


def bench_steep_step(
    Ns: Sequence[int] = (10, 20, 30, 40, 50),
    options: dict[str, dict[str, Any]] | None = None,
    duration: float = 6.0,
) -> list[dict[str, Any]]:
    """The steep step (0, 0, 0.4) -> (1, -1, 1) on ``nmpc_gym/Crazyflie-v0`` without the
    reference clamp (``PositionNMPC``'s plain thesis formulation) per RTI option and N.

    Reports whether it flies (the env's crash test: flipped, ground, ...), overshoot
    along the step [%], position RMSE [m] and the controller time per step [us].
    """
    import gymnasium as gym

    import nmpc_gym.envs  # noqa: F401 - registers the ids
    from nmpc_gym.presets.crazyflie import PositionNMPC

    start, target = np.array([0.0, 0.0, 0.4]), np.array([1.0, -1.0, 1.0])
    out = []
    for label, kw in (options or ROBUST_OPTIONS).items():
        for N in Ns:
            env = gym.make(
                "nmpc_gym/Crazyflie-v0", reference=tuple(target), start=tuple(start),
                init_noise=0.0,
            )  # fmt: skip
            base = env.unwrapped
            ctrl = PositionNMPC.for_env(env, tuple(target), N=N)
            ctrl.solver = RTISolver(ctrl.ocp, **kw)
            _, info = env.reset(seed=0)
            ts, ps, crash = [], [], ""
            for k in range(round(duration / base.dt)):
                t0 = time.perf_counter()
                u = ctrl(info["state"], k * base.dt)
                ts.append((time.perf_counter() - t0) * 1e6)
                _, _, term, _, info = env.step(u)
                ps.append(np.array(base.state[:3]))
                if term:
                    crash = f"{info.get('crash', 'crashed')} at {(k + 1) * base.dt:.2f} s"
                    break
            env.close()
            P = np.array(ps)
            d = (P - start) @ (target - start) / float((target - start) @ (target - start))
            m, p99 = _stats(ts)
            out.append({
                "option": label, "N": N, "flies": not crash, "crash": crash,
                "overshoot_pct": max(0.0, float(d.max()) - 1.0) * 100,
                "rmse_m": float(np.sqrt(np.mean(np.sum((P - target) ** 2, axis=1)))),
                "median_us": m, "p99_us": p99,
            })  # fmt: skip
    return out


def _print_steep(rows: list[dict[str, Any]]) -> None:
    hdr = (
        f"{'option':14s} {'N':>3s} {'result':26s} {'overshoot':>9s} {'rmse':>6s} "
        f"{'median':>8s} {'p99':>8s}"
    )
    print(hdr)
    print("-" * len(hdr))
    for r in rows:
        res = "flies" if r["flies"] else "FAILS: " + r["crash"]
        print(
            f"{r['option']:14s} {r['N']:3d} {res:26s} {r['overshoot_pct']:8.1f}% "
            f"{r['rmse_m']:6.3f} {r['median_us']:8.0f} {r['p99_us']:8.0f}"
        )
    print(
        "steep Crazyflie step (0,0,0.4) -> (1,-1,1), no reference clamp; times in us per "
        "step (controller call from Python)"
    )


def _print_table(rows: list[dict[str, Any]]) -> None:
    hdr = (
        f"{'robot':14s} {'N':>3s} {'backend':15s} {'path':4s} {'median':>8s} {'p99':>8s} "
        f"{'short':>7s} {'s.p99':>7s} {'cons':>8s} {'c.p99':>8s} {'#cons':>5s} {'fb#':>4s} "
        f"{'ipopt':>9s} {'ratio':>6s} {'cc[s]':>6s}"
    )
    print(hdr)
    print("-" * len(hdr))
    for r in rows:
        print(
            f"{r['robot']:14s} {r['N']:3d} {r['backend']:15s} {r['path']:4s} "
            f"{r['median_us']:8.1f} {r['p99_us']:8.1f} {r['short_median_us']:7.1f} "
            f"{r['short_p99_us']:7.1f} {r['cons_median_us']:8.1f} {r['cons_p99_us']:8.1f} "
            f"{r['n_cons']:5d} {r['fallbacks']:4d} {r['ipopt_us']:9.0f} "
            f"{r['ipopt_us'] / r['median_us']:6.0f} {r['compile_s']:6.2f}"
        )
    print(
        "times in microseconds per RTI step (prepare + feedback, from Python); short / cons: "
        "steps solved by the unconstrained Riccati shortcut / the others (an inequality "
        "active); path glue / pre9: the step before the one-call step / the pre-issue-9 path "
        "(--compare); "
        "ratio = IPOPT / RTI median"
    )


def _print_compare(rows: list[dict[str, Any]]) -> None:
    """Before/after ratios of the rows run with ``--compare`` (same process, same build,
    loops interleaved): ``glue`` (before the one-call step) and ``pre9`` against ``new``."""
    new = {(r["robot"], r["N"], r["backend"]): r for r in rows if r["path"] == "new"}
    for before in ("glue", "pre9"):
        pairs = [
            (new.get((r["robot"], r["N"], r["backend"])), r) for r in rows if r["path"] == before
        ]
        if not pairs:
            continue
        print()
        hdr = (
            f"{'robot':14s} {'N':>3s} {before + ' med':>9s} {'new med':>9s} {'x':>6s} "
            f"{before + ' short':>10s} {'new short':>10s} {'x':>6s} {before + ' cons':>10s} "
            f"{'new cons':>10s} {'x':>6s}"
        )
        print(hdr)
        print("-" * len(hdr))
        for a, b in pairs:
            if a is None:
                continue

            def x(key: str, a: dict[str, Any] = a, b: dict[str, Any] = b) -> float:
                return b[key] / a[key] if a[key] and np.isfinite(a[key]) else float("nan")

            print(
                f"{a['robot']:14s} {a['N']:3d} {b['median_us']:9.1f} {a['median_us']:9.1f} "
                f"{x('median_us'):6.2f} {b['short_median_us']:10.1f} "
                f"{a['short_median_us']:10.1f} {x('short_median_us'):6.2f} "
                f"{b['cons_median_us']:10.1f} {a['cons_median_us']:10.1f} "
                f"{x('cons_median_us'):6.2f}"
            )
        what = (
            "the step before the one-call step (Python preparation and result)"
            if before == "glue"
            else "the pre-issue-9 path"
        )
        print(f"x = {before} time / new time (medians, daqp_condensed, same process): {what}")


def main(argv: Sequence[str] | None = None, prog: str | None = None) -> int:
    """Command-line entry point (``nmpc-gym bench rti``)."""
    ap = argparse.ArgumentParser(
        prog=prog or "python -m nmpc_gym.benchmarks.rti",
        description=__doc__.split("\n\n")[0],
        epilog="Prints one row per (robot, N, backend, path); ratio = IPOPT time / RTI median.",
    )
    ap.add_argument("--quick", action="store_true", help="fewer steps and N in {10, 50}")
    ap.add_argument(
        "--robot", choices=(*ROBOTS, "all"), default="all",
        help="pendubot, crazyflie, cartpole (soft limits), sphere (Crazyflie N = 50 with a "
        "soft obstacle) or all (default)",
    )  # fmt: skip
    ap.add_argument(
        "--backends", nargs="+", choices=BACKENDS, default=list(BACKENDS), metavar="QP",
        help=f"QP backends (default: all of {', '.join(BACKENDS)})",
    )  # fmt: skip
    ap.add_argument("--steps", type=int, default=None, help="RTI steps per run (default 1500)")
    ap.add_argument("--json", type=str, default=None, help="write the results to this file")
    ap.add_argument(
        "--compare", action="store_true",
        help="also run the pre-issue-9 path (numpy glue, no Riccati active set, full slack "
        "QP) in the same process and print the before/after ratios",
    )  # fmt: skip
    ap.add_argument(
        "--robust", action="store_true",
        help="also fly the steep Crazyflie step without the clamp per robustness option",
    )  # fmt: skip
    args = ap.parse_args(argv)
    if args.steps is not None and args.steps < 1:
        ap.error("--steps must be >= 1")
    if not any(os.environ.get(v) == "1" for v in _THREAD_VARS):
        print(
            "note: BLAS may run multithreaded (p99 suffers); set OMP_NUM_THREADS=1 "
            "or run `nmpc-gym bench rti`",
            file=sys.stderr,
        )
    steps = args.steps or (300 if args.quick else 1500)
    Ns = (10, 50) if args.quick else (10, 20, 30, 40, 50)
    which = ROBOTS if args.robot == "all" else (args.robot,)
    rows: list[dict[str, Any]] = []
    if "pendubot" in which:
        rows += bench_pendubot(steps, args.backends, args.compare)
    if "crazyflie" in which:
        cf_steps = args.steps or (200 if args.quick else 1500)
        rows += bench_crazyflie(cf_steps, Ns, args.backends, args.compare)
    if "cartpole" in which:
        cp_steps = args.steps or (150 if args.quick else 400)
        # OSQP on the L1 slacks' tiny curvature is slow and inexact: DAQP only by default
        cp_backends = [b for b in args.backends if b == "daqp_condensed"] or args.backends
        rows += bench_cartpole(cp_steps, (10, 40), cp_backends, args.compare)
    if "sphere" in which:
        sp_steps = args.steps or (200 if args.quick else 600)
        sp_backends = [b for b in args.backends if b != "osqp_condensed"] or args.backends
        rows += bench_sphere(sp_steps, 50, sp_backends, args.compare)
    _print_table(rows)
    if args.compare:
        _print_compare(rows)
    steep: list[dict[str, Any]] = []
    if args.robust:
        print()
        steep = bench_steep_step((10, 50) if args.quick else (10, 20, 30, 40, 50))
        _print_steep(steep)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            fh.write(json_dumps(rows + [{"kind": "steep_step", **r} for r in steep]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
