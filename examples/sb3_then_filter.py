"""Train a stable-baselines3 agent for a moment, then put the NMPC safety filter over it.

``python examples/sb3_then_filter.py [--quick] [--steps N] [--seed S] [--no-codegen]``

PPO learns on ``nmpc_gym/Pendubot-v0`` at 10 ms made with ``normalize_actions=True`` (actions
in ``[-1, 1]``, what SB3's Gaussian policies expect; the env maps them onto
``[-0.4, 0.4]`` N m). A few thousand steps do not teach a swing-up, but they give what a
filter is for: a policy that knows nothing about the joint-velocity limits. The trained
agent, sampling its actions, then runs once on the raw env and once behind
:class:`~nmpc_gym.wrappers.NMPCSafetyFilter` (action-filter mode, the same env object:
the filter takes the agent's normalised actions and returns the closest input that
keeps ``|dq| <= dq_max``). The script prints the peak joint velocities against the
limits, the return and how many actions the filter changed.
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np
from stable_baselines3 import PPO

import nmpc_gym
from nmpc_gym.wrappers import NMPCSafetyFilter

gym.register_envs(nmpc_gym)


def evaluate(agent: PPO, env: gym.Env, steps: int, seed: int) -> dict[str, float]:
    """One seeded episode with stochastic actions; peaks, return, changed actions."""
    obs, _ = env.reset(seed=seed)
    peak, ret, changed = np.zeros(2), 0.0, 0
    for _ in range(steps):
        action, _ = agent.predict(obs, deterministic=False)
        obs, reward, terminated, truncated, info = env.step(action)
        peak = np.maximum(peak, np.abs(info["state"][2:]))
        ret += reward
        changed += bool(info.get("safety_filter", {}).get("modified", False))
        if terminated or truncated:
            break
    return {"dq1": float(peak[0]), "dq2": float(peak[1]), "return": ret, "changed": changed}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="1024 training steps (CI)")
    ap.add_argument("--steps", type=int, default=None, help="training steps (default 20000)")
    ap.add_argument("--seed", type=int, default=0, help="training and evaluation seed")
    ap.add_argument("--no-codegen", action="store_true", help="CasADi VM, no C compiler")
    args = ap.parse_args(argv)
    steps = args.steps or (1024 if args.quick else 20_000)

    # 10 ms control period (5 ERK4 sub-steps of the thesis' 2 ms), 500-step (5 s) episodes
    env = gym.make("nmpc_gym/Pendubot-v0", dt=0.01, substeps=5, normalize_actions=True)
    agent = PPO("MlpPolicy", env, n_steps=512, batch_size=64, seed=args.seed, device="cpu")
    agent.learn(total_timesteps=steps)
    print(f"PPO trained for {steps} steps on {env.spec.id} (actions in [-1, 1])")

    lim = env.unwrapped.model.params.dq_max
    safe = NMPCSafetyFilter(env, codegen=not args.no_codegen)
    print(f"filter: {safe.core!r}")
    n = env.spec.max_episode_steps
    for label, e in (("raw", env), ("filtered", safe)):
        r = evaluate(agent, e, n, args.seed + 1)
        extra = f"  [{r['changed']}/{n} actions changed]" if e is safe else ""
        print(
            f"{label:9s} peak |dq1| = {r['dq1']:.3f} rad/s (limit {lim[0]:g})  "
            f"peak |dq2| = {r['dq2']:.3f} rad/s (limit {lim[1]:g})  return = {r['return']:.1f}"
            + extra
        )
    safe.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
