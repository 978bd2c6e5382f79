"""RTI benchmark: per-step median / p99 microseconds, per QP backend.

Pendubot OCP (4.1) and Crazyflie OCP (5.1) at N in {10, 20, 30, 40, 50}, each run in a
simulated closed loop (warm starts as in operation), plus a converged IPOPT solve of
the same OCP in the same process as the baseline (column ``ratio`` = IPOPT / RTI
median). Usage::

    nmpc-gym bench rti [--quick] [--compare] [--robot {pendubot,crazyflie,all}] [--json PATH]

``--compare`` also runs the condensed backends with the condensing the engine used
before the C kernel (``casadi`` below ``SX_CONDENSING_LIMIT``, else ``numpy``), in
the same process, as the baseline. Multithreaded BLAS ruins the p99 on small
matrices: ``nmpc-gym`` defaults to one thread; with ``python -m`` set
``OMP_NUM_THREADS=1``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from nmpc_gym.models import Crazyflie, Pendubot
from nmpc_gym.nmpc import OCP, RTISolver, solve_ocp_ipopt
from nmpc_gym.nmpc.condensing import sx_condensing_ops
from nmpc_gym.nmpc.solver import SX_CONDENSING_LIMIT
from nmpc_gym.presets.crazyflie import crazyflie_ocp
from nmpc_gym.presets.pendubot import pendubot_ocp

__all__ = ["BACKENDS", "bench_crazyflie", "bench_pendubot", "main", "run_loop"]

BACKENDS = ("daqp_condensed", "osqp_condensed", "osqp_sparse")
_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def _configs(ocp: OCP, backends: Sequence[str], compare: bool) -> list[tuple[str, str]]:
    """(backend, condensing) pairs: the default, plus the pre-kernel baseline if ``compare``."""
    out = []
    for qp in backends:
        out.append((qp, "auto"))
        if compare and qp != "osqp_sparse":
            ng, ng_e = ocp.nbx + ocp.nh, ocp.nbx + ocp.nh_e
            ops = sx_condensing_ops(ocp.N, ocp.nx, ocp.nu, ng, ng_e)
            out.append((qp, "casadi" if ops <= SX_CONDENSING_LIMIT[True] else "numpy"))
    return out


def _stats(vals: list[float]) -> tuple[float, float]:
    a = np.asarray(vals)
    return float(np.median(a)), float(np.percentile(a, 99))


def run_loop(
    solver: RTISolver,
    x: np.ndarray,
    sim: Callable,
    steps: int,
    ref_fn: Callable[[RTISolver, int], None],
) -> dict[str, Any]:
    """Close the loop for ``steps`` RTI steps; the step-time statistics in microseconds."""
    tot, prep, fb, qp, fails = [], [], [], [], 0
    for k in range(steps):
        ref_fn(solver, k)
        t0 = time.perf_counter()
        r = solver.step(x)
        t = (time.perf_counter() - t0) * 1e6
        tot.append(t)
        prep.append(r.time_prep)
        fb.append(r.time_feedback)
        qp.append(r.time_qp)
        fails += r.fallback
        x = sim(x, r.u0)[0].copy()
    m, p99 = _stats(tot)
    return {
        "median_us": m,
        "p99_us": p99,
        "prep_us": _stats(prep)[0],
        "feedback_us": _stats(fb)[0],
        "qp_us": _stats(qp)[0],
        "fallbacks": fails,
        "final_state": x.tolist(),
    }


def bench_pendubot(
    steps: int, backends: Sequence[str] = BACKENDS, compare: bool = False
) -> list[dict[str, Any]]:
    """Pendubot OCP (4.1) from a perturbed upright state; IPOPT on the same OCP."""
    model = Pendubot()
    ocp = pendubot_ocp(model)
    sim = model.simulator(0.002)
    x0 = np.array([0.15, -0.2, 1.0, -0.5])  # perturbed upright
    out = []
    for qp, cond in _configs(ocp, backends, compare):
        s = RTISolver(ocp, qp_solver=qp, codegen=True, condensing=cond)
        r = run_loop(s, x0.copy(), sim, steps, lambda s, k: None)
        r.update(
            robot="pendubot",
            N=ocp.N,
            backend=qp,
            condensing=s.condensing,
            compile_s=s.compile_time + s.kernel_compile_time,
        )
        out.append(r)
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
    sim = model.simulator(0.015)
    x_h, u_h = model.hover()
    x_goal, _ = model.hover((0.5, -0.5, 0.5))
    out = []
    for N in Ns:
        ocp = crazyflie_ocp(N=N, model=model)
        yref = np.tile(np.concatenate([x_goal, u_h]), (N, 1))

        def ref_fn(s: RTISolver, k: int, yref: np.ndarray = yref) -> None:
            if k == 0:
                s.set_reference(yref, x_goal)  # position step at t = 0

        cfgs = _configs(ocp, backends, compare)
        for qp, cond in cfgs:
            s = RTISolver(ocp, qp_solver=qp, codegen=True, condensing=cond)
            s.reset(x_h, u_h)
            r = run_loop(s, x_h.copy(), sim, steps, ref_fn)
            r.update(
                robot="crazyflie",
                N=N,
                backend=qp,
                condensing=s.condensing,
                compile_s=s.compile_time + s.kernel_compile_time,
            )
            out.append(r)
        ip = solve_ocp_ipopt(ocp, x_h, yref=yref, yref_e=x_goal, tol=1e-8)
        for r in out[-len(cfgs) :]:
            r["ipopt_us"] = ip.time_solve * 1e6
    return out


def _print_table(rows: list[dict[str, Any]]) -> None:
    hdr = (
        f"{'robot':10s} {'N':>3s} {'backend':15s} {'cond':6s} {'median':>8s} {'p99':>8s} "
        f"{'prep':>7s} {'fdbk':>7s} {'qp':>7s} {'fb#':>4s} {'ipopt':>9s} "
        f"{'ratio':>6s} {'cc[s]':>6s}"
    )
    print(hdr)
    print("-" * len(hdr))
    for r in rows:
        print(
            f"{r['robot']:10s} {r['N']:3d} {r['backend']:15s} {r['condensing']:6s} "
            f"{r['median_us']:8.1f} {r['p99_us']:8.1f} {r['prep_us']:7.1f} "
            f"{r['feedback_us']:7.1f} {r['qp_us']:7.1f} {r['fallbacks']:4d} "
            f"{r['ipopt_us']:9.0f} {r['ipopt_us'] / r['median_us']:6.0f} {r['compile_s']:6.2f}"
        )
    print(
        "times in microseconds per RTI step (prepare + feedback, from Python); "
        "ratio = IPOPT / RTI median"
    )


def main(argv: Sequence[str] | None = None, prog: str | None = None) -> int:
    """Command-line entry point (``nmpc-gym bench rti``)."""
    ap = argparse.ArgumentParser(
        prog=prog or "python -m nmpc_gym.benchmarks.rti",
        description=__doc__.split("\n\n")[0],
        epilog="Prints one row per (robot, N, backend); ratio = IPOPT time / RTI median.",
    )
    ap.add_argument("--quick", action="store_true", help="fewer steps and N in {10, 50}")
    ap.add_argument(
        "--robot", choices=("pendubot", "crazyflie", "all"), default="all", help="default: all"
    )
    ap.add_argument(
        "--backends", nargs="+", choices=BACKENDS, default=list(BACKENDS), metavar="QP",
        help=f"QP backends (default: all of {', '.join(BACKENDS)})",
    )  # fmt: skip
    ap.add_argument("--steps", type=int, default=None, help="RTI steps per run (default 1500)")
    ap.add_argument("--json", type=str, default=None, help="write the results to this file")
    ap.add_argument("--compare", action="store_true", help="also run the pre-C-kernel condensing")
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
    rows: list[dict[str, Any]] = []
    if args.robot in ("pendubot", "all"):
        rows += bench_pendubot(steps, args.backends, args.compare)
    if args.robot in ("crazyflie", "all"):
        cf_steps = args.steps or (200 if args.quick else 1500)
        rows += bench_crazyflie(cf_steps, Ns, args.backends, args.compare)
    _print_table(rows)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(rows, fh, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
