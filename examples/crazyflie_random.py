"""The Crazyflie behind the NMPC safety filter, flown by a random policy.

``python examples/crazyflie_random.py [--quick] [--episodes E] [--seconds T] [--no-codegen]``

A policy that draws every rotor speed uniformly at random (in ``[-1, 1]``, the env made
with ``normalize_actions=True``, so ``-1`` is 0 krpm and ``1`` is 22 krpm) flips the
Crazyflie 2.1 within a second. :class:`~nmpc_gym.wrappers.NMPCSafetyFilter` over the
same env, with no configuration, keeps it inside the preset's flight envelope (tilt
<= 45 deg, body rates, speed <= 2 m/s, floor 0.15 m, the arena less 0.3 m; soft, exact
L1) by changing the proposals as little as it can. The script prints, for the raw and
the filtered env over the same seeded episodes: crashes (and why), the peak tilt and
speed, the lowest altitude and how many proposals the filter changed.
"""

from __future__ import annotations

import argparse
import math

import gymnasium as gym
import numpy as np

import nmpc_gym
from nmpc_gym.wrappers import NMPCSafetyFilter

gym.register_envs(nmpc_gym)


def tilt_deg(q: np.ndarray) -> float:
    """Angle between the body z-axis and the vertical [deg] (quaternion ``(qw, qx, qy, qz)``)."""
    _, x, y, _ = q / np.linalg.norm(q)
    return math.degrees(math.acos(min(1.0, max(-1.0, 1.0 - 2.0 * (x * x + y * y)))))


def fly(env: gym.Env, episodes: int, steps: int) -> dict[str, float | str]:
    """Seeded episodes under uniformly random actions; crash count, peaks, changed inputs."""
    crashes, tilt, speed, z_min, changed, total = [], 0.0, 0.0, math.inf, 0, 0
    for ep in range(episodes):
        env.reset(seed=ep)
        env.action_space.seed(ep)
        for _ in range(steps):
            _, _, terminated, truncated, info = env.step(env.action_space.sample())
            x = info["state"]
            tilt = max(tilt, tilt_deg(x[3:7]))
            speed = max(speed, float(np.linalg.norm(x[7:10])))
            z_min = min(z_min, float(x[2]))
            total += 1
            if "safety_filter" in info:
                changed += bool(info["safety_filter"]["modified"])
            if terminated or truncated:
                if info["crash"]:
                    crashes.append(info["crash"])
                break
    why = ", ".join(sorted(set(crashes))) or "-"
    return {"crashes": len(crashes), "why": why, "tilt": tilt, "speed": speed,
            "z_min": z_min, "changed": changed, "steps": total}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="2 episodes of 1.5 s (CI)")
    ap.add_argument("--episodes", type=int, default=None, help="seeded episodes (default 10)")
    ap.add_argument("--seconds", type=float, default=None, help="episode length (default 5 s)")
    ap.add_argument("--no-codegen", action="store_true", help="CasADi VM, no C compiler")
    args = ap.parse_args(argv)
    episodes = args.episodes or (2 if args.quick else 10)

    raw = gym.make("nmpc_gym/Crazyflie-v0", normalize_actions=True)  # 15 ms, hover at (0, 0, 1)
    steps = round((args.seconds or (1.5 if args.quick else 5.0)) / raw.unwrapped.dt)
    safe = NMPCSafetyFilter(raw, codegen=not args.no_codegen)
    print(f"Crazyflie, {episodes} episodes x {steps} steps of {raw.unwrapped.dt * 1e3:g} ms, "
          f"uniformly random rotor speeds in [0, 22] krpm")  # fmt: skip
    print(f"filter: {safe.core!r}")
    for label, env in (("raw", raw), ("filtered", safe)):
        r = fly(env, episodes, steps)
        changed = f"changed {r['changed']}/{r['steps']} inputs" if env is safe else ""
        print(
            f"{label:9s} crashed {r['crashes']}/{episodes} ({r['why']})  "
            f"peak tilt = {r['tilt']:.1f} deg  peak speed = {r['speed']:.2f} m/s  "
            f"min z = {r['z_min']:.2f} m  {changed}"
        )
    safe.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
