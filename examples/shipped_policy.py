"""Load a shipped DDPG policy, run it alone and behind the NMPC safety filter.

``python examples/shipped_policy.py [--quick] [--name NAME] [--seconds T] [--no-codegen]``

``nmpc_gym.policies.load_policy(name)`` returns the stable-baselines3 actor that ships
in the wheel as a numpy :class:`~nmpc_gym.policies.ReferencePolicy`: ``pi(obs)`` is the
physical action (N m) and equals SB3's own ``predict`` (checked below on the first
observation). The policy swings the Pendubot up from down-down at the thesis' 2 ms once
alone and once as the *reference* of :class:`~nmpc_gym.wrappers.NMPCSafetyFilter`
(thesis ch. 4, OCP (4.1): the policy is rolled out on the model every step and the
NMPC tracks that rollout within the limits). The script prints, for each run, the
time at which both links first come within 0.1 rad of upright and the peak joint
velocities against the limits ``|dq| <= dq_max`` of the model (7.8 and 5 rad/s).
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np
from stable_baselines3 import DDPG

import nmpc_gym
from nmpc_gym.policies import available_policies, load_policy, policy_path
from nmpc_gym.wrappers import NMPCSafetyFilter

gym.register_envs(nmpc_gym)


def run(env: gym.Env, steps: int, pi=None) -> dict[str, float]:
    """One seeded episode; with ``pi`` the action is ``pi(obs)``, else the filter's."""
    obs, info = env.reset(seed=0)
    peak, t_up = np.zeros(2), None
    for _ in range(steps):
        obs, _, terminated, truncated, info = env.step(pi(obs) if pi is not None else None)
        peak = np.maximum(peak, np.abs(info["state"][2:]))
        if t_up is None and info["upright"]:
            t_up = info["time"]
        if terminated or truncated:
            break
    return {"t_up": t_up, "dq1": float(peak[0]), "dq2": float(peak[1])}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="1.5 s episodes (CI)")
    ap.add_argument("--name", default="pendubot-ddpg-unshaped", help="shipped policy name")
    ap.add_argument("--seconds", type=float, default=None, help="episode length (default 3 s)")
    ap.add_argument("--no-codegen", action="store_true", help="CasADi VM, no C compiler")
    args = ap.parse_args(argv)
    codegen = not args.no_codegen
    print("shipped policies:", ", ".join(available_policies()))

    pi = load_policy(args.name, codegen=codegen)
    command = pi.card["command"].split(" --note")[0]  # the card: how it was trained
    print(f"{args.name}: {pi.card['steps']} steps of `{command}`")
    env = gym.make("nmpc_gym/Pendubot-v0", dt=0.002, substeps=1)  # the thesis' 2 ms
    steps = round((args.seconds or (1.5 if args.quick else 3.0)) / env.unwrapped.dt)

    # the numpy policy is the SB3 actor: same action as predict() (physical units)
    obs, _ = env.reset(seed=0)
    sb3 = DDPG.load(policy_path(args.name), device="cpu")
    a_sb3, _ = sb3.predict(obs, deterministic=True)
    low, high = pi.action_low, pi.action_high  # SB3 acts in [-1, 1] (RescaleAction)
    a_sb3 = low + (np.asarray(a_sb3) + 1.0) / 2.0 * (high - low)
    print(f"|pi(obs) - SB3 predict| = {float(np.max(np.abs(pi(obs) - a_sb3))):.1e} N m")

    lim = env.unwrapped.model.params.dq_max
    filt = NMPCSafetyFilter(env, policy=pi, codegen=codegen)
    for label, e, p in (("policy", env, pi), ("filtered", filt, None)):
        r = run(e, steps, p)
        up = "never" if r["t_up"] is None else f"{r['t_up']:.3f} s"
        print(
            f"{label:9s} upright at {up:8s}  peak |dq1| = {r['dq1']:.3f} rad/s (limit {lim[0]:g})"
            f"  peak |dq2| = {r['dq2']:.3f} rad/s (limit {lim[1]:g})"
        )
    filt.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
