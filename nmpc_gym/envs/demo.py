"""Scripted demo: make every environment, reset it with seed 0, print a few raw states.

Run with ``python -m nmpc_gym.envs.demo [--steps N]``. Each env receives a fixed,
physically meaningful action (Pendubot: a constant shoulder torque of 0.1 N m;
quadrotors: their hover input), and the demo prints the raw state
``env.unwrapped.state`` after reset and after every step, with the reward and the
termination flags.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

import gymnasium as gym
import numpy as np

import nmpc_gym
from nmpc_gym._registration import ENV_IDS

__all__ = ["main"]

gym.register_envs(nmpc_gym)


def _demo_action(env: gym.Env) -> np.ndarray:
    model = env.unwrapped.model
    u_eq = model.equilibrium()[1]
    # the input of the operating point (hover), or a quarter torque where that is zero
    u = u_eq if np.any(u_eq) else 0.25 * model.u_max
    return np.asarray(u, dtype=np.float32)


def _fmt(values: Sequence[float]) -> str:
    return " ".join(f"{v:+8.4f}" for v in values)


def main(steps: int = 5) -> None:
    """Print ``steps`` steps of every registered ``nmpc_gym`` environment."""
    np.set_printoptions(precision=4, suppress=True)
    for env_id in ENV_IDS:
        env = gym.make(env_id)
        try:
            _, _ = env.reset(seed=0)
            base = env.unwrapped
            model = base.model
            u = _demo_action(env)
            names = [n.split(" ")[0] for n in model.state_names]
            print(
                f"== {env_id}: {type(base).__name__}, dt = {base.dt * 1e3:g} ms x "
                f"{base.substeps} ERK4 sub-steps"
            )
            print(f"   action {', '.join(model.input_names)} = {_fmt(u)}")
            print(f"   {'t [s]':>6} {'reward':>8}  " + " ".join(f"{n:>8}" for n in names))
            print(f"   {0.0:6.3f} {'':>8}  {_fmt(base.state)}")
            for _ in range(steps):
                _, reward, terminated, truncated, info = env.step(u)
                print(f"   {info['time']:6.3f} {reward:+8.4f}  {_fmt(base.state)}")
                if terminated or truncated:
                    print(f"   episode ended (terminated={terminated}, truncated={truncated})")
                    break
        finally:
            env.close()


def _cli(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=5, help="steps per environment (default 5)")
    args = parser.parse_args(argv)
    if args.steps < 0:
        parser.error("--steps must be >= 0")
    main(steps=args.steps)


if __name__ == "__main__":
    _cli()
