"""Safety-filter stress test: does the filter keep its promise over any proposal?

``nmpc-gym bench filter [--episodes 100] [--steps 1000] [--robots pendubot crazyflie ...]``

Scenarios (seeded, every episode from the env's own reset):

* Pendubot (2 ms, the filter's defaults for the action filter): proposals uniform in
  ``[-1, 1]`` N m; bang-bang at amplitudes 0.4 / 1 / 1e3 N m with the sign redrawn every
  1, 25 or 50 steps; an adversary that pushes the velocity nearest its limit further.
  Reported: max velocity excess over the env's ``dq_max`` [rad/s], input violations (the
  env had to saturate the filter's input), fallbacks, loop time median / p99.
* Crazyflie and MikroKopter (15 ms): proposals uniform over the action space for 10 s.
  Reported: crashes (with reasons), modified fraction, fallbacks, loop time; and a
  hover-holding proposal, which must pass unchanged.

Baseline in the same process: the unfiltered env under the same proposals (the
excess / crashes it produces). Uses only the public API (``NMPCSafetyFilter(env)``,
``info``), so the same file runs against older checkouts for before/after tables:
``PYTHONPATH=<old checkout> python nmpc_gym/benchmarks/filter.py``.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np

import nmpc_gym
from nmpc_gym._json import dumps as json_dumps

__all__ = ["main", "pendubot_scenarios", "run_pendubot", "run_quadrotor"]

gym.register_envs(nmpc_gym)

Proposal = Callable[[int, np.ndarray], np.ndarray]


def _dq_max(env: gym.Env) -> np.ndarray:
    base = env.unwrapped
    return np.asarray(base.dq_max, dtype=float)  # the env's own limits


def pendubot_scenarios() -> list[tuple[str, float, int]]:
    """``(kind, amplitude [N m], switching period [steps])`` of the Pendubot scenarios."""
    return [
        ("uniform", 1.0, 1),
        ("bang-bang", 0.4, 25),
        ("bang-bang", 1.0, 25),
        ("bang-bang", 1e3, 1),
        ("bang-bang", 1e3, 25),
        ("bang-bang", 1e3, 50),
        ("adversary", 0.4, 1),
        ("adversary", 1e3, 1),
    ]


def _proposer(
    kind: str, amplitude: float, period: int, rng: np.random.Generator, dq_max: np.ndarray
) -> Proposal:
    sign = [1.0]

    def propose(k: int, x: np.ndarray) -> np.ndarray:
        if kind == "uniform":
            return rng.uniform(-amplitude, amplitude, 1)
        if kind == "bang-bang":
            if k % period == 0:
                sign[0] = float(rng.choice([-1.0, 1.0]))
            return np.array([amplitude * sign[0]])
        # adversary: push the velocity nearest its limit further out
        i = int(np.argmax(np.abs(x[2:]) / dq_max))
        s = np.sign(x[2 + i]) or 1.0
        s *= 1.0 if i == 0 else (np.sign(x[2]) or 1.0)
        return np.array([amplitude * s])

    return propose


def run_pendubot(
    kind: str,
    amplitude: float,
    period: int,
    episodes: int,
    steps: int,
    filtered: bool = True,
    **filter_kwargs: Any,
) -> dict[str, Any]:
    """One Pendubot scenario over ``episodes`` seeded episodes of ``steps`` steps (2 ms)."""
    from nmpc_gym.wrappers import NMPCSafetyFilter

    raw = gym.make("nmpc_gym/Pendubot-v0", dt=0.002, substeps=1, max_episode_steps=None)
    env = NMPCSafetyFilter(raw, **filter_kwargs) if filtered else raw
    dq_max = _dq_max(raw)
    excess, input_violations, fallbacks, loops = 0.0, 0, 0, []
    for ep in range(episodes):
        rng = np.random.default_rng(ep)
        env.reset(seed=ep)
        x = env.unwrapped.state
        propose = _proposer(kind, amplitude, period, rng, dq_max)
        for k in range(steps):
            t0 = time.perf_counter()
            _, _, _, _, info = env.step(propose(k, x))
            x = info["state"]
            excess = max(excess, float(np.max(np.abs(x[2:]) - dq_max)))
            if filtered:
                sf = info["safety_filter"]
                input_violations += int(info["action_saturated"])
                fallbacks += int(sf["fallback"])
                loops.append(sf["loop_time_us"])
            else:
                loops.append((time.perf_counter() - t0) * 1e6)
    env.close()
    return {
        "scenario": f"{kind} {amplitude:g} N m / {period} steps",
        "filtered": filtered,
        "max_excess": max(excess, 0.0),
        "input_violations": input_violations if filtered else None,
        "fallbacks": fallbacks if filtered else None,
        "loop_median_us": float(np.median(loops)),
        "loop_p99_us": float(np.percentile(loops, 99)),
    }


def run_quadrotor(
    env_id: str,
    episodes: int,
    seconds: float = 10.0,
    filtered: bool = True,
    hover: bool = False,
    seed0: int = 0,
    **filter_kwargs: Any,
) -> dict[str, Any]:
    """Random (or hover-holding) proposals over ``env_id`` for ``seconds`` per episode
    (episodes seeded ``seed0, seed0 + 1, ...``)."""
    from nmpc_gym.wrappers import NMPCSafetyFilter

    crashes: dict[str, int] = {}
    modified, fallbacks, loops, deviation = [], 0, [], 0.0
    steps_done = steps_planned = 0
    for ep in range(seed0, seed0 + episodes):
        raw = gym.make(env_id, max_episode_steps=None)
        env = NMPCSafetyFilter(raw, **filter_kwargs) if filtered else raw
        rng = np.random.default_rng(ep)
        env.reset(seed=ep)
        lo, hi = raw.action_space.low, raw.action_space.high
        u_hover = np.asarray(raw.unwrapped.model.equilibrium()[1], dtype=np.float32)
        steps_planned += round(seconds / raw.unwrapped.dt)
        for _ in range(round(seconds / raw.unwrapped.dt)):
            a = u_hover if hover else rng.uniform(lo, hi).astype(np.float32)
            t0 = time.perf_counter()
            _, _, term, _, info = env.step(a)
            steps_done += 1
            if filtered:
                sf = info["safety_filter"]
                modified.append(bool(sf["modified"]))
                fallbacks += int(sf["fallback"])
                loops.append(sf["loop_time_us"])
                deviation = max(deviation, float(np.max(np.abs(sf["applied"] - a))))
            else:
                loops.append((time.perf_counter() - t0) * 1e6)
            if term:
                reason = str(info.get("crash", "terminated")) or "terminated"
                crashes[reason] = crashes.get(reason, 0) + 1
                break
        env.close()
    return {
        "scenario": f"{env_id.split('/')[-1]} {'hover' if hover else 'uniform random'}",
        "filtered": filtered,
        "episodes": episodes,
        "crashed": sum(crashes.values()),
        "crash_reasons": crashes,
        "modified_fraction": float(np.mean(modified)) if modified else None,
        "max_deviation": deviation if filtered else None,
        "fallbacks": fallbacks if filtered else None,
        "steps": steps_done,
        "steps_planned": steps_planned,
        "loop_median_us": float(np.median(loops)),
        "loop_p99_us": float(np.percentile(loops, 99)),
    }


def main(argv: Sequence[str] | None = None, prog: str | None = None) -> int:
    p = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0])
    p.add_argument("--episodes", type=int, default=100, help="seeded episodes per scenario")
    p.add_argument("--steps", type=int, default=1000, help="Pendubot steps per episode (2 ms)")
    p.add_argument("--seconds", type=float, default=10.0, help="quadrotor episode length [s]")
    p.add_argument(
        "--robots",
        nargs="+",
        default=["pendubot", "crazyflie", "mikrokopter"],
        choices=["pendubot", "crazyflie", "mikrokopter"],
        help="robots to run (default: all three)",
    )
    p.add_argument("--no-codegen", action="store_true", help="CasADi VM instead of C")
    p.add_argument("--json", help="also write the rows to this JSON file")
    a = p.parse_args(argv)
    kw = {"codegen": not a.no_codegen}
    rows: list[dict[str, Any]] = []

    def show(r: dict[str, Any]) -> None:
        rows.append(r)
        tag = "filter" if r["filtered"] else "raw   "
        if "max_excess" in r:
            extra = (
                f"input viol {r['input_violations']}  fallbacks {r['fallbacks']}"
                if r["filtered"]
                else ""
            )
            print(
                f"{tag} {r['scenario']:<34} max excess {r['max_excess']:8.3f} rad/s  {extra:<28}"
                f" loop {r['loop_median_us']:7.0f} / {r['loop_p99_us']:7.0f} us",
                flush=True,
            )
        else:
            mod = "" if r["modified_fraction"] is None else f"modified {r['modified_fraction']:.2f}"
            print(
                f"{tag} {r['scenario']:<34} crashed {r['crashed']:3d}/{r['episodes']} "
                f"{json.dumps(r['crash_reasons'])}  {mod}  fallbacks {r['fallbacks']}  "
                f"loop {r['loop_median_us']:7.0f} / {r['loop_p99_us']:7.0f} us",
                flush=True,
            )

    if "pendubot" in a.robots:
        for kind, amp, per in pendubot_scenarios():
            show(run_pendubot(kind, amp, per, a.episodes, a.steps, filtered=False))
            show(run_pendubot(kind, amp, per, a.episodes, a.steps, **kw))
    for robot in ("crazyflie", "mikrokopter"):
        if robot not in a.robots:
            continue
        env_id = {"crazyflie": "nmpc_gym/Crazyflie-v0", "mikrokopter": "nmpc_gym/MikroKopter-v0"}
        show(run_quadrotor(env_id[robot], a.episodes, a.seconds, filtered=False))
        show(run_quadrotor(env_id[robot], a.episodes, a.seconds, **kw))
        show(run_quadrotor(env_id[robot], min(a.episodes, 5), a.seconds, hover=True, **kw))
    if a.json:
        with open(a.json, "w", encoding="utf-8") as fh:
            fh.write(json_dumps(rows))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
