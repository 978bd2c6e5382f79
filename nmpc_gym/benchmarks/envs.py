"""Benchmark: environment steps per second, against Gymnasium's Acrobot-v1 and Pendulum-v1.

Every env is made with ``gym.make`` (so the standard wrappers of a registered env,
``TimeLimit``, ``OrderEnforcing`` and ``PassiveEnvChecker``, are part of the cost,
as in training), reset with seed 0 and stepped with pre-drawn actions: uniform
samples of the action space, except for the quadrotors, which receive their hover
input plus 2 % uniform noise (random actions crash them within a few steps). Only
``env.step`` is timed (two ``perf_counter_ns`` calls around each step, about 0.1 us,
the same for every env); resets after an episode end are not. One warm-up trial is
discarded, then ``--trials`` trials of ``--steps`` steps each.

Reported per env: the median over trials of the steps per second, the matching
us/step, the median and 99th percentile of the single-step times (pooled over the
trials), and the ratio of steps per second to Acrobot-v1 measured in the same run.

Usage::

    nmpc-gym bench envs                      # default: 7 trials x 5000 steps
    nmpc-gym bench envs --trials 11 --steps 20000 --json results/envs.json
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import gymnasium as gym
import numpy as np

import nmpc_gym
from nmpc_gym._registration import ENV_IDS
from nmpc_gym.benchmarks import write_results

__all__ = ["BASELINE", "DEFAULT_ENVS", "bench_env", "main"]

BASELINE = "Acrobot-v1"
DEFAULT_ENVS = [BASELINE, "Pendulum-v1", *ENV_IDS]


def _actions(env: gym.Env, n: int, seed: int) -> list:
    """Pre-drawn actions (so action sampling is not timed)."""
    space = env.action_space
    space.seed(seed)
    model = getattr(env.unwrapped, "model", None)
    if model is not None and hasattr(model, "hover"):
        rng = np.random.default_rng(seed)
        u_hover = np.asarray(model.hover()[1], dtype=np.float64)
        span = model.u_max - model.u_min
        acts = u_hover + 0.02 * span * rng.uniform(-1.0, 1.0, (n, model.nu))
        return [a.astype(space.dtype) for a in acts]
    return [space.sample() for _ in range(n)]


def _trial(env: gym.Env, actions: list) -> np.ndarray:
    """Step through ``actions``; return the single-step times [ns]."""
    clock = time.perf_counter_ns
    times = np.empty(len(actions), dtype=np.int64)
    step = env.step
    for i, a in enumerate(actions):
        t0 = clock()
        _, _, terminated, truncated, _ = step(a)
        times[i] = clock() - t0
        if terminated or truncated:
            env.reset()
    return times


def bench_env(env_id: str, steps: int, trials: int, seed: int = 0) -> dict:
    """Time ``trials`` runs of ``steps`` steps of ``env_id``; return the statistics."""
    env = gym.make(env_id)
    env.reset(seed=seed)
    actions = _actions(env, steps, seed)
    _trial(env, actions[: min(steps, 1000)])  # warm-up: env checker, caches
    rates, pooled = [], []
    for _ in range(trials):
        env.reset(seed=seed)
        t = _trial(env, actions)
        rates.append(len(t) / (t.sum() * 1e-9))
        pooled.append(t)
    env.close()
    allt = np.concatenate(pooled) * 1e-3  # us
    rate = statistics.median(rates)
    return {
        "env": env_id,
        "steps_per_s": rate,
        "us_per_step": 1e6 / rate,
        "median_step_us": float(np.median(allt)),
        "p99_step_us": float(np.percentile(allt, 99)),
        "steps_per_s_trials": rates,
        "trials": trials,
        "steps": steps,
    }


def main(argv: Sequence[str] | None = None, prog: str | None = None) -> int:
    """Command-line entry point (``nmpc-gym bench envs``)."""
    parser = argparse.ArgumentParser(
        prog=prog or "python -m nmpc_gym.benchmarks.envs",
        description="Steps per second of the nmpc_gym envs vs Gymnasium baselines "
        "(ratio against Acrobot-v1 measured in the same run).",
    )
    parser.add_argument("--steps", type=int, default=5000, help="steps per trial (default 5000)")
    parser.add_argument("--trials", type=int, default=7, help="timed trials per env (default 7)")
    parser.add_argument(
        "--envs", nargs="+", default=DEFAULT_ENVS, help="env ids (Acrobot-v1 is always included)"
    )
    parser.add_argument(
        "--json", type=Path, default=None, metavar="PATH", help="also write the results as JSON"
    )
    args = parser.parse_args(argv)
    if args.steps < 1 or args.trials < 1:
        parser.error("--steps and --trials must be >= 1")
    env_ids = list(dict.fromkeys([BASELINE, *args.envs]))
    gym.register_envs(nmpc_gym)

    results = []
    for k, env_id in enumerate(env_ids, 1):
        print(
            f"[{k}/{len(env_ids)}] {env_id}: {args.trials} x {args.steps} steps ...",
            file=sys.stderr,
            flush=True,
        )
        results.append(bench_env(env_id, args.steps, args.trials))
    base = next(r for r in results if r["env"] == BASELINE)["steps_per_s"]
    for r in results:
        r["ratio_vs_acrobot"] = r["steps_per_s"] / base

    print(
        f"env steps per second (gym.make-wrapped; median of {args.trials} trials "
        f"x {args.steps} steps)"
    )
    header = (
        f"{'env':<26} {'steps/s':>10} {'us/step':>9} {'median us':>10} {'p99 us':>8} "
        f"{'x Acrobot':>10}"
    )
    print(header)
    print("-" * len(header))
    for r in results:
        print(
            f"{r['env']:<26} {r['steps_per_s']:>10.0f} {r['us_per_step']:>9.2f} "
            f"{r['median_step_us']:>10.2f} {r['p99_step_us']:>8.2f} {r['ratio_vs_acrobot']:>10.2f}"
        )
    if args.json is not None:
        write_results(args.json, results, baseline=BASELINE)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
