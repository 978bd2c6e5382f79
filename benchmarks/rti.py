"""RTI benchmark (issue 3): per-step median / p99 microseconds, per QP backend.

Pendubot OCP (4.1) and Crazyflie OCP (5.1) at N in {10, 20, 30, 40, 50}, each run in a
simulated closed loop (warm starts as in operation), plus a converged IPOPT solve of
the same OCP as baseline. Usage::

    python benchmarks/rti.py [--quick] [--compare] [--json PATH]

``--compare`` also runs the condensed backends with the condensing the engine used
before the C kernel (``casadi`` below ``SX_CONDENSING_LIMIT``, else ``numpy``), in
the same process, as the baseline.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "VECLIB_MAXIMUM_THREADS"):
    os.environ[_v] = "1"  # single-threaded BLAS: multithreading ruins the p99 on 2 cores

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from nmpc_gym.models import Crazyflie, Pendubot  # noqa: E402
from nmpc_gym.nmpc import RTISolver, solve_ocp_ipopt  # noqa: E402
from nmpc_gym.presets.crazyflie import crazyflie_ocp  # noqa: E402
from nmpc_gym.presets.pendubot import pendubot_ocp  # noqa: E402
from nmpc_gym.nmpc.condensing import sx_condensing_ops  # noqa: E402
from nmpc_gym.nmpc.solver import SX_CONDENSING_LIMIT  # noqa: E402

BACKENDS = ("daqp_condensed", "osqp_condensed", "osqp_sparse")
COMPARE = False


def _configs(ocp, backends):
    """(backend, condensing) pairs: the default, plus the pre-kernel baseline if COMPARE."""
    out = []
    for qp in backends:
        out.append((qp, "auto"))
        if COMPARE and qp != "osqp_sparse":
            ng, ng_e = ocp.nbx + ocp.nh, ocp.nbx + ocp.nh_e
            ops = sx_condensing_ops(ocp.N, ocp.nx, ocp.nu, ng, ng_e)
            out.append((qp, "casadi" if ops <= SX_CONDENSING_LIMIT[True] else "numpy"))
    return out


def _stats(vals: list[float]) -> tuple[float, float]:
    a = np.asarray(vals)
    return float(np.median(a)), float(np.percentile(a, 99))


def run_loop(solver: RTISolver, x: np.ndarray, sim, steps: int, ref_fn) -> dict:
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


def bench_pendubot(steps: int, backends) -> list[dict]:
    model = Pendubot()
    ocp = pendubot_ocp(model)
    sim = model.simulator(0.002)
    x0 = np.array([0.15, -0.2, 1.0, -0.5])  # perturbed upright
    out = []
    for qp, cond in _configs(ocp, backends):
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
    t0 = time.perf_counter()
    ip = solve_ocp_ipopt(ocp, x0, tol=1e-8)
    for r in out:
        r["ipopt_us"] = ip.time * 1e6
        r["ipopt_total_us"] = (time.perf_counter() - t0) * 1e6
    return out


def bench_crazyflie(steps: int, Ns, backends) -> list[dict]:
    model = Crazyflie()
    sim = model.simulator(0.015)
    x_h, u_h = model.hover()
    x_goal, _ = model.hover((0.5, -0.5, 0.5))
    out = []
    for N in Ns:
        ocp = crazyflie_ocp(N=N, model=model)
        yref = np.tile(np.concatenate([x_goal, u_h]), (N, 1))

        def ref_fn(s, k, yref=yref):
            if k == 0:
                s.set_reference(yref, x_goal)  # position step at t = 0

        cfgs = _configs(ocp, backends)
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
            r["ipopt_us"] = ip.time * 1e6
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="fewer steps and N in {10, 50}")
    ap.add_argument("--json", type=str, default=None, help="write the results to this file")
    ap.add_argument("--compare", action="store_true", help="also run the pre-C-kernel condensing")
    args = ap.parse_args()
    global COMPARE
    COMPARE = args.compare
    steps = 300 if args.quick else 1500
    Ns = (10, 50) if args.quick else (10, 20, 30, 40, 50)
    rows = bench_pendubot(steps, BACKENDS) + bench_crazyflie(
        steps if not args.quick else 200, Ns, BACKENDS
    )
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
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(rows, fh, indent=2)


if __name__ == "__main__":
    main()
