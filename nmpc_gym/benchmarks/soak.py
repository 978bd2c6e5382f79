"""Soak benchmark: long runs of the envs and the safety filter, memory, determinism.

Three parts (issue 14):

1. **Env soak** — ``--env-steps`` (default 1e6) ``env.step`` calls, round-robin over the
   raw envs (``gym.make``-wrapped, as in training), seeded random actions (uniform on the
   action space, up to 2x beyond it to exercise saturation; the quadrotors get their
   hover input plus 5 % noise), resets at episode ends. Checked on every step:
   observation and reward finite, applied action inside the float32 ``action_space``.
2. **Filter soak** — ``--filter-steps`` (default 1e5) steps of ``NMPCSafetyFilter`` over
   the Pendubot (thesis 2 ms period) with adversarial proposals (uniform in +-2 u_max):
   applied input finite and inside the bounds, fallbacks counted.
3. **Determinism** — a seeded trajectory of every env and of the filter is hashed
   (SHA-256 of observations, rewards and applied actions) in two fresh subprocesses;
   the hashes must agree.

The resident set size (RSS, from ``/proc/self/statm``) is sampled every
``--rss-every`` steps; reported: RSS at start and end, its maximum and the growth over
the second half of the run (a leak shows there; the first half includes warm-up
allocations). Steps per second are wall-clock over the whole soak.

Usage::

    nmpc-gym bench soak                        # 1e6 env steps, 1e5 filter steps
    nmpc-gym bench soak --quick                # 2e4 / 2e3 (a smoke test)
    nmpc-gym bench soak --json results/soak.json
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import resource
import subprocess
import sys
import time
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from nmpc_gym._json import dumps as json_dumps

__all__ = ["determinism", "env_soak", "filter_soak", "main", "rss_mb", "trajectory_hash"]

ENV_IDS = ("nmpc_gym/Pendubot-v0", "nmpc_gym/Crazyflie-v0", "nmpc_gym/MikroKopter-v0")


def rss_mb() -> float:
    """Resident set size of this process [MB] (``/proc/self/statm``; else the peak RSS)."""
    try:
        with open("/proc/self/statm") as f:
            pages = int(f.read().split()[1])
        return pages * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError, IndexError):  # pragma: no cover - not Linux
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _action_sampler(env: Any, rng: np.random.Generator, n: int) -> np.ndarray:
    """``n`` pre-drawn actions for ``env`` (float32, like an agent's)."""
    m = env.unwrapped.model
    if hasattr(m, "hover"):
        u = m.hover()[1] + 0.05 * (m.u_max - m.u_min) * rng.uniform(-1, 1, (n, m.nu))
    else:
        u = 2.0 * rng.uniform(m.u_min, m.u_max, (n, m.nu))
    return u.astype(np.float32)


def _rss_summary(samples: list[tuple[int, float]]) -> dict[str, float]:
    rss = [r for _, r in samples]
    half = samples[len(samples) // 2 :]
    return {
        "rss_start_mb": rss[0],
        "rss_end_mb": rss[-1],
        "rss_max_mb": max(rss),
        "rss_growth_second_half_mb": half[-1][1] - half[0][1] if len(half) > 1 else 0.0,
    }


def env_soak(steps: int, seed: int = 0, rss_every: int = 50_000) -> dict[str, Any]:
    """``steps`` env steps round-robin over :data:`ENV_IDS`; returns the figures."""
    import gymnasium as gym

    import nmpc_gym

    gym.register_envs(nmpc_gym)
    rng = np.random.default_rng(seed)
    envs = [gym.make(i) for i in ENV_IDS]
    block = 10_000
    acts = [_action_sampler(e, rng, block) for e in envs]
    highs = [e.action_space.high.astype(np.float64) for e in envs]
    lows = [e.action_space.low.astype(np.float64) for e in envs]
    for k, e in enumerate(envs):
        e.reset(seed=seed + k)
    bad_obs = bad_action = episodes = invalid_states = 0
    samples = [(0, rss_mb())]
    t0 = time.perf_counter()
    for n in range(steps):
        k = n % len(envs)
        env = envs[k]
        i = (n // len(envs)) % block
        obs, r, term, trunc, info = env.step(acts[k][i])
        if not (np.all(np.isfinite(obs)) and np.isfinite(r)):
            bad_obs += 1
        ap = info["applied_action"]
        if np.any(ap > highs[k]) or np.any(ap < lows[k]):
            bad_action += 1
        if info["nonfinite_state"] or info["state_out_of_range"]:
            invalid_states += 1
        if term or trunc:
            episodes += 1
            env.reset()
        if (n + 1) % rss_every == 0:
            samples.append((n + 1, rss_mb()))
    wall = time.perf_counter() - t0
    for e in envs:
        e.close()
    return {
        "steps": steps,
        "envs": list(ENV_IDS),
        "steps_per_s": steps / wall,
        "wall_s": wall,
        "episodes": episodes,
        "nonfinite_obs_or_reward": bad_obs,
        "applied_outside_space": bad_action,
        "invalid_state_terminations": invalid_states,
        **_rss_summary(samples),
        "rss_samples": samples,
    }


def _pendubot_filter(codegen: bool = True) -> Any:
    import gymnasium as gym

    import nmpc_gym
    from nmpc_gym.wrappers import NMPCSafetyFilter

    gym.register_envs(nmpc_gym)
    raw = gym.make("nmpc_gym/Pendubot-v0", dt=0.002, substeps=1, max_episode_steps=5000)
    return NMPCSafetyFilter(raw, codegen=codegen)


def filter_soak(steps: int, seed: int = 0, rss_every: int = 10_000) -> dict[str, Any]:
    """``steps`` safety-filter steps on the Pendubot under adversarial proposals."""
    env = _pendubot_filter()
    rng = np.random.default_rng(seed)
    m = env.unwrapped.model
    props = 2.0 * rng.uniform(m.u_min, m.u_max, (steps, m.nu))
    lo, hi = env.ocp.lbu, env.ocp.ubu
    env.reset(seed=seed)
    fallbacks = bad = modified = episodes = 0
    worst_excess = 0.0
    dq_max = np.asarray(m.params.dq_max)
    samples = [(0, rss_mb())]
    t0 = time.perf_counter()
    for n in range(steps):
        obs, r, term, trunc, info = env.step(props[n])
        rep = info["safety_filter"]
        a = rep["applied"]
        if not (np.all(np.isfinite(a)) and np.all(a >= lo) and np.all(a <= hi)):
            bad += 1
        if not (np.all(np.isfinite(obs)) and np.isfinite(r)):
            bad += 1
        fallbacks += bool(rep["fallback"])
        modified += bool(rep["modified"])
        worst_excess = max(worst_excess, float(np.max(np.abs(info["state"][2:]) - dq_max)))
        if term or trunc:
            episodes += 1
            env.reset()
        if (n + 1) % rss_every == 0:
            samples.append((n + 1, rss_mb()))
    wall = time.perf_counter() - t0
    env.close()
    return {
        "steps": steps,
        "env": "NMPCSafetyFilter(nmpc_gym/Pendubot-v0, dt=0.002, substeps=1)",
        "steps_per_s": steps / wall,
        "wall_s": wall,
        "episodes": episodes,
        "applied_or_output_bad": bad,
        "fallbacks": fallbacks,
        "modified": modified,
        "max_velocity_excess_rad_s": worst_excess,
        **_rss_summary(samples),
        "rss_samples": samples,
    }


def trajectory_hash(steps: int = 2000, seed: int = 123) -> dict[str, str]:
    """SHA-256 per env (and the filter) of a seeded trajectory: observations, rewards and
    applied actions, bit for bit."""
    import gymnasium as gym

    import nmpc_gym

    gym.register_envs(nmpc_gym)
    out = {}
    for env_id in ENV_IDS:
        env = gym.make(env_id)
        rng = np.random.default_rng(seed)
        acts = _action_sampler(env, rng, steps)
        h = hashlib.sha256()
        obs, _ = env.reset(seed=seed)
        h.update(np.asarray(obs).tobytes())
        for a in acts:
            obs, r, term, trunc, info = env.step(a)
            h.update(np.asarray(obs).tobytes())
            h.update(np.float64(r).tobytes())
            h.update(np.asarray(info["applied_action"]).tobytes())
            if term or trunc:
                obs, _ = env.reset()
                h.update(np.asarray(obs).tobytes())
        out[env_id] = h.hexdigest()
    env = _pendubot_filter()
    m = env.unwrapped.model
    rng = np.random.default_rng(seed)
    h = hashlib.sha256()
    env.reset(seed=seed)
    for a in 2.0 * rng.uniform(m.u_min, m.u_max, (steps // 4, m.nu)):
        obs, r, term, trunc, info = env.step(a)
        h.update(np.asarray(obs).tobytes())
        h.update(np.asarray(info["safety_filter"]["applied"]).tobytes())
    out["NMPCSafetyFilter(Pendubot)"] = h.hexdigest()
    return out


def determinism(steps: int = 2000, seed: int = 123) -> dict[str, Any]:
    """:func:`trajectory_hash` in two fresh subprocesses; ``identical`` if they agree."""
    cmd = [sys.executable, "-m", "nmpc_gym.benchmarks.soak", "--hash-only",
           "--hash-steps", str(steps), "--seed", str(seed)]  # fmt: skip
    runs = []
    for _ in range(2):
        res = subprocess.run(cmd, capture_output=True, text=True, check=True)
        runs.append(json.loads(res.stdout.strip().splitlines()[-1]))
    return {"steps": steps, "identical": runs[0] == runs[1], "hashes": runs}


def main(argv: Sequence[str] | None = None, prog: str | None = None) -> int:
    """Command-line entry point (``nmpc-gym bench soak``)."""
    p = argparse.ArgumentParser(
        prog=prog or "python -m nmpc_gym.benchmarks.soak", description=__doc__.split("\n\n")[0]
    )
    p.add_argument("--env-steps", type=int, default=1_000_000, help="env steps (default 1e6)")
    p.add_argument(
        "--filter-steps", type=int, default=100_000, help="safety-filter steps (default 1e5)"
    )
    p.add_argument(
        "--hash-steps", type=int, default=2000,
        help="steps per env of the determinism check (default %(default)s)",
    )  # fmt: skip
    p.add_argument("--seed", type=int, default=0, help="seed of the trajectories")
    p.add_argument("--quick", action="store_true", help="2e4 env / 2e3 filter steps")
    p.add_argument("--hash-only", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--json", default=None, help="write the results to this JSON file")
    a = p.parse_args(argv)
    warnings.filterwarnings("ignore", module="gymnasium")
    if a.hash_only:  # a determinism worker: print the hashes as one JSON line
        print(json.dumps(trajectory_hash(a.hash_steps, a.seed)))
        return 0
    if a.quick:
        a.env_steps, a.filter_steps, a.hash_steps = 20_000, 2_000, 500
    print(
        f"soak on {platform.processor() or platform.machine()}, Python {platform.python_version()}"
    )
    res: dict[str, Any] = {}
    res["env"] = e = env_soak(a.env_steps, a.seed, rss_every=max(a.env_steps // 20, 1))
    print(
        f"env soak: {e['steps']:.0f} steps over {len(ENV_IDS)} envs, {e['steps_per_s']:.0f} "
        f"steps/s, {e['episodes']} episodes; non-finite obs/reward {e['nonfinite_obs_or_reward']}, "
        f"applied outside space {e['applied_outside_space']}, invalid-state terminations "
        f"{e['invalid_state_terminations']}; RSS {e['rss_start_mb']:.1f} -> "
        f"{e['rss_end_mb']:.1f} MB (max {e['rss_max_mb']:.1f}, second half "
        f"{e['rss_growth_second_half_mb']:+.2f} MB)"
    )
    res["filter"] = f = filter_soak(a.filter_steps, a.seed, rss_every=max(a.filter_steps // 20, 1))
    print(
        f"filter soak: {f['steps']:.0f} steps, {f['steps_per_s']:.0f} steps/s, "
        f"{f['episodes']} episodes; bad applied/outputs {f['applied_or_output_bad']}, "
        f"fallbacks {f['fallbacks']}, modified {f['modified']}, max |dq| excess "
        f"{f['max_velocity_excess_rad_s']:.3g} rad/s; RSS {f['rss_start_mb']:.1f} -> "
        f"{f['rss_end_mb']:.1f} MB (max {f['rss_max_mb']:.1f}, second half "
        f"{f['rss_growth_second_half_mb']:+.2f} MB)"
    )
    res["determinism"] = d = determinism(a.hash_steps, a.seed + 123)
    print(
        f"determinism: seeded trajectories ({a.hash_steps} steps per env, "
        f"{a.hash_steps // 4} filter steps) hashed in two subprocesses: "
        f"{'identical' if d['identical'] else 'DIFFERENT'}"
    )
    for k, v in d["hashes"][0].items():
        print(f"  {k:<32} {v[:16]}")
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json_dumps(res))
    return 0 if d["identical"] and not e["nonfinite_obs_or_reward"] else 1


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
