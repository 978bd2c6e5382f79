"""Cart-pole behind the NMPC safety filter: a new robot from one model and one preset.

``python examples/cartpole/run.py [--quick] [--steps N] [--seed S] [--no-codegen]``

Builds a Gymnasium env for the cart-pole (:class:`CartPoleEnv`, a
:class:`nmpc_gym.envs.base.ModelEnv` subclass: observation map, reward, reset), drives
it with an aggressive bang-bang policy (full force, random dwell times) once raw and
once through :class:`nmpc_gym.wrappers.NMPCSafetyFilter`, and prints the peak cart
position and speed of each run against the limits ``|p| <= p_max``, ``|dp| <= v_max``
(model parameters): the raw env leaves the track, the filtered one stays on it.

Nothing in the package was told about the cart-pole: the filter reads the model, its
limits and the env's period from ``env.unwrapped`` and the OCP from the registered
preset.
"""

from __future__ import annotations

import argparse
import math
from typing import Any

import numpy as np
import preset  # noqa: F401  (registers CartPolePreset for CartPole)
from gymnasium import spaces
from model import CartPole, CartPoleObservation, CartPoleParams

from nmpc_gym.envs.base import ModelEnv
from nmpc_gym.wrappers import NMPCSafetyFilter

#: relative excess of a soft limit still reported as held
TOL = 0.01


class CartPoleEnv(ModelEnv):
    """Swing the pole up; the track and speed limits are reported, never enforced.

    Observation ``(p, cos phi, sin phi, dp, dphi)`` (``p`` and the rates clipped at 100);
    action: the force [N], saturated at ``u_max``; reward ``cos phi - 0.1 p^2 - 0.01
    (u/u_max)^2``; reset: pole hanging at the track centre plus ``U(-0.05, 0.05)`` noise;
    no termination (wrap it in a TimeLimit).
    ``info``: ``limit_violation`` (``max(|p| - p_max, 0)``, ``max(|dp| - v_max, 0)``).
    """

    def __init__(
        self,
        dt: float = 0.02,
        substeps: int = 4,
        params: CartPoleParams | dict[str, Any] | None = None,
        render_mode: str | None = None,
    ) -> None:
        model = CartPole(params)
        super().__init__(model, dt, substeps, render_mode=render_mode)
        um = float(model.params.u_max)
        self.action_space = spaces.Box(-um, um, shape=(1,), dtype=np.float32)
        self.observation_map = CartPoleObservation(clip=100.0)
        high = np.array([100.0, 1.0, 1.0, 100.0, 100.0], dtype=np.float32)
        self.observation_space = spaces.Box(-high, high, dtype=np.float32)
        self._limits = model.state_limits

    def sample_initial_state(self, options: dict[str, Any]) -> np.ndarray:
        x_down, _ = self.model.equilibrium("down")
        return x_down + self.np_random.uniform(-0.05, 0.05, size=4)

    def get_obs(self) -> np.ndarray:
        return self.observation_map(self.measured_state())

    def reward_and_done(self, x_prev, u, x) -> tuple[float, bool]:
        un = float(u[0]) / float(self.model.params.u_max)
        return math.cos(x[1]) - 0.1 * x[0] ** 2 - 0.01 * un * un, False

    def extra_info(self) -> dict[str, Any]:
        return {"limit_violation": self._limits.violation(self._x)}


def bang_bang(env, seed: int, steps: int) -> np.ndarray:
    """Proposals: 1.5 x the force limit, sign flipped after random dwells of 0.2-1.2 s."""
    rng = np.random.default_rng(seed)
    u_max = float(env.unwrapped.model.params.u_max)
    out, sign = [], 1.0
    while len(out) < steps:
        dwell = int(rng.uniform(0.2, 1.2) / env.unwrapped.dt)
        out += [sign * 1.5 * u_max] * dwell
        sign = -sign
    return np.array(out[:steps]).reshape(-1, 1)


def run(env, proposals: np.ndarray, seed: int) -> dict[str, float]:
    """Roll the proposals out: peak ``|p|``, ``|dp|`` of the plant, and how many inputs
    the filter changed beyond the actuator's own saturation."""
    env.reset(seed=seed)
    u_max = float(env.unwrapped.model.params.u_max)
    X, changed = [env.unwrapped.state], 0
    for a in proposals:
        _, _, _, _, info = env.step(a.astype(np.float32))
        X.append(info["state"])
        changed += abs(float(info["applied_action"][0]) - np.clip(a[0], -u_max, u_max)) > 1e-6
    X = np.array(X)
    return {"p": float(np.max(np.abs(X[:, 0]))), "v": float(np.max(np.abs(X[:, 2]))),
            "changed": int(changed)}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="3 s instead of 10 s (CI)")
    ap.add_argument("--steps", type=int, default=None, help="env steps (20 ms each)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-codegen", action="store_true", help="CasADi VM, no C compiler")
    args = ap.parse_args(argv)
    steps = args.steps or (150 if args.quick else 500)

    raw = CartPoleEnv()
    P = raw.model.params
    proposals = bang_bang(raw, args.seed, steps)
    safe = NMPCSafetyFilter(CartPoleEnv(), warm_start="shift", codegen=not args.no_codegen)
    print(f"cart-pole, {steps} steps of {raw.dt * 1e3:.0f} ms, bang-bang +-{1.5 * P.u_max:g} N")
    print(f"filter: {safe.core!r}")
    print(f"limits: |p| <= {P.p_max:g} m, |dp| <= {P.v_max:g} m/s")
    for label, env in (("raw", raw), ("filtered", safe)):
        r = run(env, proposals, args.seed)
        # soft constraints: the filter may exceed a limit slightly; 1 % counts as held
        held = r["p"] <= P.p_max * (1 + TOL) and r["v"] <= P.v_max * (1 + TOL)
        print(
            f"{label:9s} peak |p| = {r['p']:.4f} m (limit {P.p_max:g})  "
            f"peak |dp| = {r['v']:.4f} m/s (limit {P.v_max:g})  "
            f"{'held' if held else 'VIOLATED'}  "
            f"[{r['changed']}/{steps} inputs changed beyond saturation]"
        )
    safe.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
