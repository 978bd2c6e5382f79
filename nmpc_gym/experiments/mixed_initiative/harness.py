"""Closed loop of ch. 7: a simulated pilot flies ``MikroKopterMixedInitiative-v0``; metrics."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from nmpc_gym.presets.mixed_initiative import MixedInitiativeParams, SimulatedPilot
from nmpc_gym.wrappers.mixed_initiative import MixedInitiativeWrapper, make_mixed_initiative_env

__all__ = ["Options", "Run", "episode_metrics", "make_env", "run_episode"]

#: The pilots, in plotting order, and their colours (Fig. 7.5: novice blue, experienced red).
PILOT_NAMES = ("novice", "experienced")
COLORS = {"novice": "tab:blue", "experienced": "tab:red", "human": "tab:green"}


@dataclass
class Options:
    """What every experiment of the command gets."""

    out: Path
    quick: bool
    codegen: bool
    show_progress: bool
    runs: int | None
    deadline: bool = True

    def n_runs(self, full: int, quick: int) -> int:
        return self.runs if self.runs is not None else (quick if self.quick else full)


@dataclass
class Run:
    """One episode's recorded signals (arrays over the steps) and its metrics."""

    pilot: str
    seed: int
    n_b: int
    t: np.ndarray
    p: np.ndarray
    ref: np.ndarray
    lam: np.ndarray
    dist: np.ndarray
    nu_ref: np.ndarray
    nu_cmd: np.ndarray
    omega: np.ndarray
    u: np.ndarray
    time_us: np.ndarray
    cpu_us: np.ndarray
    status: list[str]
    min_clearance: np.ndarray
    crash: str
    metrics: dict[str, Any]


def make_env(
    n_b: int = 10, codegen: bool = True, deadline: bool = True, **params: Any
) -> MixedInitiativeWrapper:
    """The MI env with the pilot's joystick command (sec. 7.5.1, Remark 3), ``N_b = n_b``;
    ``deadline``: the fallback of sec. 7.5.4 when a solve takes longer than the period."""
    mi_params = MixedInitiativeParams(n_b=n_b, **params)
    return make_mixed_initiative_env(
        command="joystick", params=mi_params, codegen=codegen, deadline=deadline
    )


def run_episode(
    env: MixedInitiativeWrapper, pilot: str, seed: int, codegen: bool = True,
    max_steps: int | None = None,
) -> Run:  # fmt: skip
    """Fly one episode: pilot ``pilot`` (seeded noise ``seed``) through the MI controller."""
    base = env.unwrapped
    mi = env.mi
    sim = SimulatedPilot(base.reference_at, pilot, dt=mi.params.dt, model=base.model, seed=seed,
                         codegen=codegen)  # fmt: skip
    _, info = env.reset(seed=seed)
    sim.reset(info["state"], seed=seed)
    n = len(base.reference_samples) - 1 if max_steps is None else max_steps
    keys = ("t", "p", "ref", "lam", "dist", "nu_ref", "nu_cmd", "omega", "u", "time_us",
            "cpu_us", "status", "clear")  # fmt: skip
    rec: dict[str, list[Any]] = {k: [] for k in keys}
    crash = ""
    x = info["state"]
    for _ in range(n):
        cmd = sim.joystick(x, base.time)
        _, _, term, _, info = env.step(cmd)
        x = info["state"]
        s = mi.last
        assert s is not None
        rec["t"].append(info["time"])
        rec["p"].append(x[0:3])
        rec["ref"].append(info["reference"])
        rec["lam"].append(s.lam)
        rec["dist"].append(info["distance_to_reference"])
        rec["nu_ref"].append(s.nu_ref)
        rec["nu_cmd"].append(s.nu_cmd)
        rec["omega"].append(x[12:16])
        rec["u"].append(s.u)
        rec["time_us"].append(s.time_us)
        rec["cpu_us"].append(s.cpu_us)
        rec["status"].append(s.status)
        rec["clear"].append(min(info["min_clearance"], info["step_min_clearance"]))
        if term:
            crash = info["crash"]
            break
    arr = {k: np.asarray(v) for k, v in rec.items() if k != "status"}
    run = Run(
        pilot, seed, mi.params.n_b, arr["t"], arr["p"], arr["ref"], arr["lam"], arr["dist"],
        arr["nu_ref"], arr["nu_cmd"], arr["omega"], arr["u"], arr["time_us"], arr["cpu_us"],
        rec["status"],
        arr["clear"], crash, {},
    )  # fmt: skip
    run.metrics = episode_metrics(run, env)
    return run


def episode_metrics(run: Run, env: MixedInitiativeWrapper) -> dict[str, Any]:
    """The table's numbers of one episode."""
    p = env.unwrapped.model.params
    r = env.mi.params.r
    dt = env.unwrapped.dt
    om = run.omega
    rotor_viol = float(max(np.max(om - p.omega_max), np.max(-om), 0.0))
    torque_viol = float(max(np.max(np.abs(run.u)) - p.tau_max, 0.0))
    t = run.time_us
    return {
        "pilot": run.pilot,
        "seed": run.seed,
        "n_b": run.n_b,
        "steps": len(run.t),
        "completed": run.crash == "",
        "crash": run.crash,
        "collision": run.crash == "collision",
        "max_distance": float(run.dist.max()),
        "time_outside_ball": float(np.sum(run.dist > r) * dt),
        "max_ball_violation": float(max(run.dist.max() - r, 0.0)),
        "min_clearance": float(run.min_clearance.min()),
        "mean_lambda": float(run.lam.mean()),
        "rotor_speed_violation": rotor_viol,
        "torque_violation": torque_viol,
        "max_rotor_speed": float(om.max()),
        "solve_mean_us": float(t.mean()),
        "solve_median_us": float(np.median(t)),
        "solve_p99_us": float(np.percentile(t, 99)),
        "solve_max_us": float(t.max()),
        "fallbacks": int(sum(s != "success" for s in run.status)),
        "late_steps": int(np.sum(t > 1e6 * env.unwrapped.dt)),
        "pilot_tilt_rms": float(np.sqrt(np.mean(run.nu_ref[:, 0:2] ** 2))),
        "mi_tilt_rms": float(np.sqrt(np.mean(run.nu_cmd[:, 0:2] ** 2))),
    }


def summarize(rows: list[dict[str, Any]], r: float) -> dict[str, Any]:
    """Per-pilot aggregate over runs."""
    times = np.array([row["_times"] for row in rows], dtype=object)
    all_t = np.concatenate(list(times)) if len(times) else np.zeros(1)
    return {
        "runs": len(rows),
        "r": r,
        "max_distance": max(row["max_distance"] for row in rows),
        "max_distance_median": float(np.median([row["max_distance"] for row in rows])),
        "time_outside_ball_mean": float(np.mean([row["time_outside_ball"] for row in rows])),
        "time_outside_ball_max": max(row["time_outside_ball"] for row in rows),
        "runs_outside_ball": sum(row["time_outside_ball"] > 0 for row in rows),
        "collisions": sum(row["collision"] for row in rows),
        "crashes": sum(not row["completed"] for row in rows),
        "min_clearance": min(row["min_clearance"] for row in rows),
        "mean_lambda": float(np.mean([row["mean_lambda"] for row in rows])),
        "rotor_speed_violation": max(row["rotor_speed_violation"] for row in rows),
        "torque_violation": max(row["torque_violation"] for row in rows),
        "solve_mean_us": float(np.mean(all_t)),
        "solve_median_us": float(np.median(all_t)),
        "solve_p99_us": float(np.percentile(all_t, 99)),
        "solve_max_us": float(np.max(all_t)),
        "fallbacks": sum(row["fallbacks"] for row in rows),
        "late_steps": sum(row["late_steps"] for row in rows),
        "steps": int(sum(row["steps"] for row in rows)),
    }


def fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}" if math.isfinite(v) else "-"
    return str(v)
