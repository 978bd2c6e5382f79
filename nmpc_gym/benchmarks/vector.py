"""Benchmark: native vector envs vs ``SyncVectorEnv`` over the single env, env-steps per second.

For each robot and batch size ``n`` both vector envs are made with ``gym.make_vec``
(``vectorization_mode="vector_entry_point"``: :mod:`nmpc_gym.envs.vector`, one
compiled CasADi ``map`` call per step; ``"sync"``: ``n`` ``gym.make`` envs with their
standard wrappers, stepped one after the other), reset with seed 0 and stepped with the
same pre-drawn batched actions (uniform samples of the action space; the quadrotors'
hover input plus 2 % uniform noise, as ``bench envs``). A trial is ``max(--min-steps,
--env-steps // n)`` calls of ``step`` (autoresets included: they are part of a vector
env's step); one warm-up trial per env is discarded, then the two modes are timed
alternately, ``--trials`` trials each, in the same process. Reported: the median
env-steps per second (``n`` x steps / s) per mode and the median over trials of the
ratio native / sync (each native trial against the sync trial next to it).

Usage::

    nmpc-gym bench vector                          # 1, 8, 64, 256 envs, 5 trials
    nmpc-gym bench vector --sizes 64 --envs nmpc_gym/Pendubot-v0 --json vec.json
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
from nmpc_gym._registration import VECTOR_ENTRY_POINTS
from nmpc_gym.benchmarks import write_results

__all__ = ["DEFAULT_ENVS", "DEFAULT_SIZES", "bench_vector", "main"]

DEFAULT_ENVS = list(VECTOR_ENTRY_POINTS)
DEFAULT_SIZES = (1, 8, 64, 256)


def _actions(env: gym.vector.VectorEnv, steps: int, seed: int) -> np.ndarray:
    """Pre-drawn batched actions ``(steps, n, nu)`` (not timed)."""
    space = env.single_action_space
    n = env.num_envs
    rng = np.random.default_rng(seed)
    model = env.unwrapped.envs[0].unwrapped.model
    if hasattr(model, "hover"):
        u_hover = np.asarray(model.hover()[1], dtype=np.float64)
        span = model.u_max - model.u_min
        acts = u_hover + 0.02 * span * rng.uniform(-1.0, 1.0, (steps, n, model.nu))
    else:
        acts = rng.uniform(space.low, space.high, (steps, n, space.shape[0]))
    return acts.astype(space.dtype)


def _trial(env: gym.vector.VectorEnv, actions: np.ndarray) -> float:
    """Seconds for ``len(actions)`` batched steps."""
    step = env.step
    t0 = time.perf_counter()
    for a in actions:
        step(a)
    return time.perf_counter() - t0


def bench_vector(env_id: str, n: int, steps: int, trials: int, seed: int = 0) -> dict:
    """Time native and sync vector envs of ``n`` copies of ``env_id`` alternately."""
    envs = {
        mode: gym.make_vec(env_id, num_envs=n, vectorization_mode=mode)
        for mode in ("vector_entry_point", "sync")
    }
    actions = _actions(envs["sync"], steps, seed)
    for env in envs.values():
        env.reset(seed=seed)
        _trial(env, actions[: min(steps, 200)])  # warm-up: env checker, caches
    secs: dict[str, list[float]] = {m: [] for m in envs}
    for _ in range(trials):
        for mode, env in envs.items():
            env.reset(seed=seed)
            secs[mode].append(_trial(env, actions))
    native = envs["vector_entry_point"].unwrapped
    out = {
        "env": env_id,
        "num_envs": n,
        "steps": steps,
        "trials": trials,
        "compiled": bool(getattr(native, "compiled", False)),
        "batched": bool(getattr(native, "batched", False)),
    }
    for mode, label in (("vector_entry_point", "native"), ("sync", "sync")):
        rates = [n * steps / s for s in secs[mode]]
        out[f"{label}_env_steps_per_s"] = statistics.median(rates)
        out[f"{label}_env_steps_per_s_trials"] = rates
    out["ratio"] = statistics.median(
        s / v for s, v in zip(secs["sync"], secs["vector_entry_point"], strict=True)
    )
    for env in envs.values():
        env.close()
    return out


def main(argv: Sequence[str] | None = None, prog: str | None = None) -> int:
    """Command-line entry point (``nmpc-gym bench vector``)."""
    parser = argparse.ArgumentParser(
        prog=prog or "python -m nmpc_gym.benchmarks.vector",
        description="Env-steps per second of the native vector envs (one CasADi map call "
        "per step) vs SyncVectorEnv over the single env, ratio measured in the same run.",
    )
    parser.add_argument(
        "--envs", nargs="+", default=DEFAULT_ENVS, help="env ids with a vector entry point"
    )
    parser.add_argument(
        "--sizes", nargs="+", type=int, default=list(DEFAULT_SIZES), help="batch sizes"
    )
    parser.add_argument("--trials", type=int, default=5, help="timed trials per mode (default 5)")
    parser.add_argument(
        "--env-steps", type=int, default=20000, help="env-steps per trial (default 20000)"
    )
    parser.add_argument(
        "--min-steps", type=int, default=50, help="least vector steps per trial (default 50)"
    )
    parser.add_argument(
        "--json", type=Path, default=None, metavar="PATH", help="also write the results as JSON"
    )
    args = parser.parse_args(argv)
    if args.trials < 1 or args.env_steps < 1 or args.min_steps < 1:
        parser.error("--trials, --env-steps and --min-steps must be >= 1")
    if any(n < 1 for n in args.sizes):
        parser.error("--sizes must be >= 1")
    unknown = [e for e in args.envs if e not in VECTOR_ENTRY_POINTS]
    if unknown:
        parser.error(f"no vector entry point for {unknown}; known: {DEFAULT_ENVS}")
    gym.register_envs(nmpc_gym)
    results = []
    jobs = [(e, n) for e in args.envs for n in args.sizes]
    for k, (env_id, n) in enumerate(jobs, 1):
        steps = max(args.min_steps, args.env_steps // n)
        print(f"[{k}/{len(jobs)}] {env_id} x {n}: {args.trials} x {steps} steps per mode ...",
              file=sys.stderr, flush=True)  # fmt: skip
        results.append(bench_vector(env_id, n, steps, args.trials))
    print(f"env-steps per second, native vector env vs SyncVectorEnv (median of {args.trials} "
          "trials; ratio: median of paired trials)")  # fmt: skip
    header = f"{'env':<24} {'envs':>5} {'native/s':>11} {'sync/s':>10} {'ratio':>7}"
    print(header)
    print("-" * len(header))
    for r in results:
        flag = "" if r["compiled"] else "  (CasADi VM)"
        print(
            f"{r['env']:<24} {r['num_envs']:>5} {r['native_env_steps_per_s']:>11.0f} "
            f"{r['sync_env_steps_per_s']:>10.0f} {r['ratio']:>6.1f}x{flag}"
        )
    if args.json is not None:
        write_results(args.json, results)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
