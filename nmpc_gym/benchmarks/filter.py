"""Safety-filter stress test: does the filter keep its promise over any proposal?

``nmpc-gym bench filter [--episodes 100] [--steps 1000] [--robots pendubot crazyflie ...]``

Scenarios (seeded, every episode from the env's own reset):

* Pendubot (2 ms, the filter's defaults for the action filter): proposals uniform in
  ``[-1, 1]`` N m; bang-bang at amplitudes 0.4 / 1 / 1e3 N m with the sign redrawn every
  1, 25 or 50 steps; an adversary that pushes the velocity nearest its limit further.
  Reported: max velocity excess over the env's ``dq_max`` [rad/s], input violations (the
  env had to saturate the filter's input), fallbacks, loop time median / p99.
* Crazyflie and MikroKopter (15 ms): proposals uniform over the action space for 10 s.
  Reported: crashes (with reasons and seeds), modified fraction, fallbacks, the largest
  excess per constraint, loop time; and two hover scenarios: a hover-holding policy
  (an LQR at the start, :func:`hover_policy`), which must pass unchanged, and the hover
  input held open loop (which drifts: the filter corrects the drift once it heads for a
  limit).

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


#: Weights of the hover-holding LQR of :func:`hover_policy` (per robot; reduced coordinates
#: for the Crazyflie: position, rotation vector, body velocity, body rates; the MikroKopter
#: also has its 4 rotor speeds). Gentle on purpose: the action filter judges a proposal
#: *held* over its 150 ms look-ahead, and the inputs of the thesis' LQR (sec. 5.4.3,
#: position weight 1.2e4, R = 0.12) on the reset's 0.01 rad tilt, held that long, spin the
#: vehicle past the 6 rad/s rate limit (measured: 2-3 of 5 episodes fight the filter for
#: 100+ steps). Such a policy belongs in the filter's reference-policy mode (``policy=``).
HOVER_LQR_WEIGHTS = {
    "crazyflie": ((10.0,) * 3 + (1.0,) * 6 + (0.1,) * 3, 1.0),
    "mikrokopter": ((1.0,) * 9 + (0.1,) * 3 + (1e-3,) * 4, 100.0),
}


def hover_policy(env: gym.Env) -> Callable[[np.ndarray], np.ndarray]:
    """A hover-holding policy on raw states: an LQR at hover at the env's ``start``
    (:data:`HOVER_LQR_WEIGHTS`), designed at the env's period and sub-steps on its
    nominal model (closed-loop spectral radius: Crazyflie 0.985, MikroKopter 0.985).

    (The hover *input* held open loop is no hover-holding policy: hover is an unstable
    equilibrium, and the reset's 0.01 rad tilt grows into a drift.)
    """
    from nmpc_gym.models.quadrotor import Crazyflie
    from nmpc_gym.policies.lqr import LQR
    from nmpc_gym.presets.crazyflie import PositionLQR, crazyflie_lqr

    base = env.unwrapped
    model, start = base.model, tuple(float(v) for v in base.start)
    Q, R = HOVER_LQR_WEIGHTS[model.name]
    if isinstance(model, Crazyflie):
        gain = crazyflie_lqr(dt=base.dt, Q=Q, R=R, model=model, steps=base.substeps)
        pos = PositionLQR(start, lqr=gain)
        return lambda x: pos(x, 0.0)
    return LQR(model, base.dt, Q, R, *model.hover(start), steps=base.substeps)


def run_quadrotor(
    env_id: str,
    episodes: int,
    seconds: float = 10.0,
    filtered: bool = True,
    proposal: str = "uniform",
    seed0: int = 0,
    **filter_kwargs: Any,
) -> dict[str, Any]:
    """Proposals over ``env_id`` for ``seconds`` per episode (episodes seeded ``seed0,
    seed0 + 1, ...``).

    ``proposal``: ``"uniform"`` (uniformly random over the action space), ``"hover"``
    (the hover input held, open loop) or ``"hover-lqr"`` (:func:`hover_policy`, closed
    loop). Reported: crashes (reasons, and the crashed seeds), modified fraction and
    the largest ``|applied - proposed|``, fallbacks, QP paths, the largest excess per
    constraint over every episode (the filter's episode report, in each constraint's
    units), the largest distance from the start, the filter's loop time (wall clock)
    median / p99 and the CPU time of a whole ``step()`` (filter and plant; the thread's
    own time, unaffected by other processes on a loaded machine) median / p99.
    """
    from nmpc_gym.wrappers import NMPCSafetyFilter

    if proposal not in ("uniform", "hover", "hover-lqr"):
        raise ValueError(
            f"run_quadrotor: proposal must be 'uniform', 'hover' or 'hover-lqr', got {proposal!r}"
        )
    crashes: dict[str, int] = {}
    crashed_seeds: list[int] = []
    modified, fallbacks, loops, deviation, drift = [], 0, [], 0.0, 0.0
    first_modified: list[float] = []  # per episode: time [s] of the first modified step
    paths: dict[str, int] = {}
    excess: dict[str, float] = {}
    steps_done = steps_planned = 0
    cpus: list[float] = []
    for ep in range(seed0, seed0 + episodes):
        raw = gym.make(env_id, max_episode_steps=None)
        env = NMPCSafetyFilter(raw, **filter_kwargs) if filtered else raw
        base = raw.unwrapped
        rng = np.random.default_rng(ep)
        env.reset(seed=ep)
        lo, hi = raw.action_space.low, raw.action_space.high
        u_hover = np.asarray(base.model.equilibrium()[1], dtype=np.float32)
        policy = hover_policy(raw) if proposal == "hover-lqr" else None
        start = np.asarray(base.start, dtype=float)
        n = round(seconds / base.dt)
        steps_planned += n
        first: float | None = None
        for k in range(n):
            if proposal == "uniform":
                a = rng.uniform(lo, hi).astype(np.float32)
            elif policy is not None:
                a = np.clip(policy(base.state), lo, hi).astype(np.float32)
            else:
                a = u_hover
            t0, c1 = time.perf_counter(), time.thread_time()
            _, _, term, _, info = env.step(a)
            cpus.append((time.thread_time() - c1) * 1e6)
            steps_done += 1
            drift = max(drift, float(np.linalg.norm(base.state[0:3] - start)))
            if filtered:
                sf = info["safety_filter"]
                modified.append(bool(sf["modified"]))
                if first is None and sf["modified"]:
                    first = k * base.dt
                fallbacks += int(sf["fallback"])
                loops.append(sf["loop_time_us"])
                deviation = max(deviation, float(np.max(np.abs(sf["applied"] - a))))
                path = str(getattr(env.solver, "last_path", "") or "")
                if path:
                    paths[path] = paths.get(path, 0) + 1
            else:
                loops.append((time.perf_counter() - t0) * 1e6)
            if term:
                reason = str(info.get("crash", "terminated")) or "terminated"
                crashes[reason] = crashes.get(reason, 0) + 1
                crashed_seeds.append(ep)
                break
        if filtered:
            first_modified.append(np.inf if first is None else first)
            env.core.record_state(base.state)  # the last state counts too
            for key, value in env.episode_report()["max_excess"].items():
                excess[key] = max(excess.get(key, 0.0), float(value))
        env.close()
    label = {"uniform": "uniform random", "hover": "hover input", "hover-lqr": "hover LQR"}
    return {
        "scenario": f"{env_id.split('/')[-1]} {label[proposal]}",
        "filtered": filtered,
        "episodes": episodes,
        "seed0": seed0,
        "crashed": sum(crashes.values()),
        "crash_reasons": crashes,
        "crashed_seeds": crashed_seeds,
        "modified_fraction": float(np.mean(modified)) if modified else None,
        "max_deviation": deviation if filtered else None,
        "first_modified_s_median": float(np.median(first_modified)) if first_modified else None,
        "max_distance_from_start": drift,
        "fallbacks": fallbacks if filtered else None,
        "qp_paths": paths if filtered else None,
        "max_limit_excess": excess if filtered else None,
        "steps": steps_done,
        "steps_planned": steps_planned,
        "loop_median_us": float(np.median(loops)),
        "loop_p99_us": float(np.percentile(loops, 99)),
        "cpu_median_us": float(np.median(cpus)),
        "cpu_p99_us": float(np.percentile(cpus, 99)),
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
    p.add_argument("--seed0", type=int, default=0, help="first quadrotor episode seed")
    p.add_argument(
        "--hover-episodes", type=int, default=5, help="episodes of each quadrotor hover scenario"
    )
    p.add_argument("--no-raw", action="store_true", help="skip the unfiltered quadrotor baseline")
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
            mod = "" if r["modified_fraction"] is None else f"modified {r['modified_fraction']:.3f}"
            crashed = r["crashed_seeds"]
            seeds = f"seeds {crashed}" if len(crashed) <= 10 else f"seeds {crashed[:10]} ..."
            print(
                f"{tag} {r['scenario']:<34} crashed {r['crashed']:3d}/{r['episodes']} "
                f"{json.dumps(r['crash_reasons'])} {seeds}  {mod}  "
                f"fallbacks {r['fallbacks']}  loop {r['loop_median_us']:7.0f} / "
                f"{r['loop_p99_us']:7.0f} us (step cpu {r['cpu_median_us']:.0f} / "
                f"{r['cpu_p99_us']:.0f} us)",
                flush=True,
            )
            if r["filtered"]:
                worst = {k: round(v, 4) for k, v in r["max_limit_excess"].items() if v > 0}
                print(
                    f"       max |applied - proposed| {r['max_deviation']:.3g}, first "
                    f"modified at {r['first_modified_s_median']:.3g} s (median), largest "
                    f"distance from start {r['max_distance_from_start']:.3f} m, max excess "
                    f"{json.dumps(worst)}",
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
        eid, s0 = env_id[robot], a.seed0
        if not a.no_raw:
            show(run_quadrotor(eid, a.episodes, a.seconds, filtered=False, seed0=s0))
        show(run_quadrotor(eid, a.episodes, a.seconds, seed0=s0, **kw))
        for prop in ("hover", "hover-lqr"):
            show(run_quadrotor(eid, a.hover_episodes, a.seconds, proposal=prop, seed0=s0, **kw))
    if a.json:
        with open(a.json, "w", encoding="utf-8") as fh:
            fh.write(json_dumps(rows))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
