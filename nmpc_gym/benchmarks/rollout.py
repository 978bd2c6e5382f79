"""Benchmark: cost of a reference-policy rollout, numpy/CasADi vs SB3 ``predict``.

``nmpc-gym bench rollout [--policy pendubot-ddpg] [--n-steps 10] [--dt 0.002]``
prints the median (and p10) time per call of

* one SB3 ``predict(deterministic=True)`` (the baseline) and a ``n_steps`` rollout
  through it (``predict`` + the model's buffered ERK4 step, per step);
* one numpy evaluation of the policy;
* the ``n_steps`` rollout with each :meth:`ReferencePolicy.rollout` backend,

all in this process, with ratios against the SB3 rollout. Timings depend on the
machine and its load; run it on an idle machine (the CPU-time column is less
sensitive to other processes sharing the cores).
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

__all__ = ["benchmark_rollout", "main"]


def _time(fn: Callable[[], Any], number: int, repeat: int) -> dict[str, float]:
    fn()
    wall, cpu = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(number):
            fn()
        wall.append((time.perf_counter() - t0) / number * 1e6)
        cpu.append((time.process_time() - c0) / number * 1e6)
    w, c = np.array(wall), np.array(cpu)
    return {
        "median_us": float(np.median(w)),
        "p10_us": float(np.percentile(w, 10)),
        "cpu_median_us": float(np.median(c)),
    }


def benchmark_rollout(
    name: str = "pendubot-ddpg",
    n_steps: int = 10,
    dt: float = 0.002,
    number: int = 200,
    repeat: int = 25,
) -> dict[str, Any]:
    """Time the rollouts; returns ``{label: {"median_us", "p10_us"}}`` plus settings."""
    import torch
    from stable_baselines3 import DDPG

    from nmpc_gym.policies.registry import load_policy, policy_path

    torch.set_num_threads(1)
    pi = load_policy(name)
    sb = DDPG.load(policy_path(name), device="cpu")
    model = pi.model
    x0 = model.down_down + np.array([0.05, -0.03, 0.2, 0.1])
    sim = pi.simulator(dt)
    lo, hi = pi.action_low, pi.action_high
    obs = pi.observe(x0)

    def sb3_rollout() -> None:
        x = x0.copy()
        for _ in range(n_steps):
            a = sb.predict(pi.observe(x), deterministic=True)[0]
            x = sim(x, lo + (a + 1) / 2 * (hi - lo))[0].copy()

    res: dict[str, Any] = {"policy": name, "n_steps": n_steps, "dt": dt}
    res["sb3_predict"] = _time(lambda: sb.predict(obs, deterministic=True), number, repeat)
    res["sb3_rollout"] = _time(sb3_rollout, max(1, number // n_steps), repeat)
    res["numpy_call"] = _time(lambda: pi(obs), number, repeat)
    for backend in ("numpy", "casadi", "compiled"):
        try:
            pi.rollout(x0, n_steps, dt, backend=backend)
        except (RuntimeError, ValueError) as exc:
            res[f"rollout_{backend}"] = {"error": str(exc)}
            continue
        res[f"rollout_{backend}"] = _time(
            lambda b=backend: pi.rollout(x0, n_steps, dt, backend=b), number, repeat
        )
    return res


def main(argv: Sequence[str] | None = None, prog: str | None = None) -> int:
    """Command-line entry point (``nmpc-gym bench rollout``)."""
    p = argparse.ArgumentParser(
        prog=prog or "python -m nmpc_gym.benchmarks.rollout",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument("--policy", default="pendubot-ddpg", help="shipped policy (default %(default)s)")
    p.add_argument("--n-steps", type=int, default=10, help="rollout length (default %(default)s)")
    p.add_argument("--dt", type=float, default=0.002, help="rollout step [s] (default %(default)s)")
    p.add_argument("--number", type=int, default=200, help="calls per timing (default %(default)s)")
    p.add_argument("--repeat", type=int, default=25, help="timings per row (default %(default)s)")
    p.add_argument("--json", default=None, help="write the results to this JSON file")
    a = p.parse_args(argv)
    res = benchmark_rollout(a.policy, a.n_steps, a.dt, a.number, a.repeat)
    base = res["sb3_rollout"]["median_us"]
    print(
        f"{a.policy}: {a.n_steps}-step rollout at dt = {a.dt} s "
        "(wall median / wall p10 / CPU-time median per call)"
    )
    for k, v in res.items():
        if isinstance(v, dict) and "median_us" in v:
            ratio = (
                f"  x{base / v['median_us']:.1f} vs SB3 rollout" if k.startswith("rollout") else ""
            )
            print(
                f"  {k:18s} {v['median_us']:9.1f} us {v['p10_us']:9.1f} us "
                f"{v['cpu_median_us']:9.1f} us{ratio}"
            )
        elif isinstance(v, dict):
            print(f"  {k:18s} unavailable: {v['error']}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
