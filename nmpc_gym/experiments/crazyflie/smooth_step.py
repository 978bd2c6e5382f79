"""Sec. 5.5.5: the dynamically feasible smooth step (IPOPT, T = 6 s, N = 400), tracked at
RTT = 60 ms with / without the predictor."""

from __future__ import annotations

from typing import Any

import numpy as np

from nmpc_gym.experiments.crazyflie.harness import QUICK_TARGET, START, TARGET, Options, make_env
from nmpc_gym.experiments.crazyflie.tracking import track
from nmpc_gym.presets.crazyflie import smooth_step

__all__ = ["run"]


def run(opts: Options) -> dict[str, Any]:
    """Optimise the smooth step on the env's nominal model, check it, then track it."""
    T, Nr = (1.5, 100) if opts.quick else (6.0, 400)
    target = QUICK_TARGET if opts.quick else TARGET
    env = make_env(START, 1.0, dt=opts.period)
    model = env.unwrapped.model
    env.close()
    res = smooth_step(START, target, T=T, N=Nr, model=model)
    ref = res.trajectory
    ref.save(opts.out / "smooth_step_reference.npz")
    ref.save(opts.out / "smooth_step_reference.csv")
    F = model.discretize(T / Nr, 1)
    defect = max(
        float(np.max(np.abs(np.array(F(res.x[k], res.u[k])).ravel() - res.x[k + 1])))
        for k in range(Nr)
    )
    ipopt = {
        "status": res.status,
        "success": res.success,
        "iterations": res.iterations,
        "build_s": res.time_build,
        "solve_s": res.time_solve,
        "cost": res.cost,
        "max_dynamics_defect": defect,
        "u_min": float(res.u.min()),
        "u_max": float(res.u.max()),
        "model_u_bounds": [float(model.u_min.min()), float(model.u_max.max())],
    }
    print(
        f"smooth step IPOPT: {res.status}, {res.iterations} it, build {res.time_build:.2f} s, "
        f"solve {res.time_solve:.2f} s, max defect {defect:.2e}, "
        f"u in [{res.u.min():.2f}, {res.u.max():.2f}] krpm "
        f"(bounds [{model.u_min.min():g}, {model.u_max.max():g}])"
    )
    return track(opts, "smooth-step", ref, {"ipopt": ipopt}, step=True)
