"""The safety filter core in a plain control loop: no Gymnasium, no env.

``python examples/external_loop.py [--quick] [--seconds T] [--no-codegen]``

:class:`nmpc_gym.safety.SafetyFilter` is a function ``(x, proposal) -> (u, report)``;
here it sits between an energy-pumping bang-bang controller and a Pendubot simulated
with the model's own ERK4 map (``model.simulator(dt)``), the way it would sit between a
policy and a robot driver. The loop runs without a filter, with the thesis' OCP (4.1)
and with a longer look-ahead, and prints the peak joint velocities against the model's
limits ``|dq| <= dq_max`` (``PendubotParams.dq_max``, thesis ch. 4: 7.8 and 5 rad/s).

Bang-bang pumping is far more aggressive than a swing-up policy: OCP (4.1) looks 20 ms
ahead, too short to stop the pumping before a swing through the bottom is too fast.
Ten 2 ms intervals followed by thirty of 20 ms (0.62 s; a non-uniform grid, so the
limits are checked finely where the state is about to go), an exact L1 penalty and a
shifted warm start hold them. That filter is not real-time at 2 ms (its condensed QP,
40 inputs plus two slacks per softened bound, takes about 5 ms with DAQP on a 2-core
machine): the example shows the API and the look-ahead a limit needs, not a timing.
"""

from __future__ import annotations

import argparse

import numpy as np

from nmpc_gym.models import Pendubot
from nmpc_gym.safety import SafetyFilter, filter_ocp

DT = 0.002  # loop period [s] (the thesis' 2 ms)
TOL = 0.01  # relative excess of a soft limit still reported as held


def bang_bang(x: np.ndarray, u_max: float) -> np.ndarray:
    """Full torque in the direction of the shoulder's motion (pumps energy in)."""
    return np.array([u_max if x[2] >= 0.0 else -u_max])


def loop(model: Pendubot, steps: int, filt: SafetyFilter | None) -> dict[str, float]:
    """``steps`` periods from just off down-down; peak ``|dq1|``, ``|dq2|`` and filter use."""
    sim = model.simulator(DT)  # the model's ERK4 map, (x, u) -> x_next
    x = model.equilibrium("down-down")[0] + np.array([0.05, 0.0, 0.0, 0.0])
    u_max = float(model.u_max[0])
    peak, changed, times = np.zeros(2), 0, [0.0]
    if filt is not None:
        filt.reset()
    for _ in range(steps):
        proposal = bang_bang(x, u_max)
        if filt is None:
            u = proposal
        else:
            u, report = filt(x, proposal)
            changed += report["modified"]
            times.append(report["loop_time_us"])
        x = sim(x, u)[0].copy()
        peak = np.maximum(peak, np.abs(x[2:]))
    return {"dq1": float(peak[0]), "dq2": float(peak[1]), "changed": changed,
            "us": float(np.median(times))}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="3 s of simulated time (CI)")
    ap.add_argument("--seconds", type=float, default=None, help="simulated time (default 10)")
    ap.add_argument("--no-codegen", action="store_true", help="CasADi VM, no C compiler")
    args = ap.parse_args(argv)
    seconds = args.seconds or (3.0 if args.quick else 10.0)
    steps = round(seconds / DT)

    model = Pendubot()
    lim = model.params.dq_max
    codegen = not args.no_codegen
    # The preset's OCP (4.1) for a loop of period DT: N = 10 intervals of 2 ms.
    thesis = SafetyFilter(model, filter_ocp(model, DT), codegen=codegen)
    # The same preset with a 0.62 s look-ahead: 10 x 2 ms then 30 x 20 ms (ERK4 sub-steps
    # of the loop's 2 ms throughout), exact L1 penalty (rho above the constraints'
    # multipliers: 1e3, not the 40 of (4.1)), warm start from the last solution.
    grid = np.array([DT] * 10 + [0.02] * 30)
    long = SafetyFilter(
        model, filter_ocp(model, DT, N=grid.size, dt=grid, slack="l1", rho=1e3),
        warm_start="shift", codegen=codegen,
    )  # fmt: skip
    print(f"Pendubot, {steps} steps of {DT * 1e3:g} ms, bang-bang +-{model.u_max[0]:g} N m")
    print(f"limits: |dq1| <= {lim[0]:g} rad/s, |dq2| <= {lim[1]:g} rad/s")
    runs = (("raw", None), ("ocp-4.1", thesis), ("lookahead", long))
    for label, f in runs:
        r = loop(model, steps, f)
        held = r["dq1"] <= lim[0] * (1 + TOL) and r["dq2"] <= lim[1] * (1 + TOL)
        extra = f"  [{r['changed']}/{steps} inputs changed, median call {r['us']:.0f} us]"
        print(
            f"{label:10s} peak |dq1| = {r['dq1']:.4f} rad/s (limit {lim[0]:g})  "
            f"peak |dq2| = {r['dq2']:.4f} rad/s (limit {lim[1]:g})  "
            f"{'held' if held else 'VIOLATED'}" + (extra if f is not None else "")
        )
    for _, f in runs[1:]:
        print(f"{_:10s} {f!r}")
        f.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
