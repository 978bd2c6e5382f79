"""Pendubot recovery from arbitrary states (issue 11): uptime under repeated random resets.

``nmpc-gym recovery`` runs each controller for ``--duration`` seconds (60) at the
thesis' 2 ms period, starting at down-down; at seeded times (about every 3.5 s) the
arm is reset to uniformly random angles at rest and held there for 0.2 s (15 resets).
"Up" is the end effector above 90 % of its full height ``l1 + l2``
(:func:`~nmpc_gym.presets.pendubot_swingup.up_mask`). Every controller runs alone and
behind the NMPC safety filter (:class:`~nmpc_gym.safety.SafetyFilter` in action mode
with the preset's OCP: ``|u| <= u_max`` hard, ``|dq| <= dq_max`` soft -- the chapter-4
limits of the robot's parameters).

The physical limit ``U*`` of each seeded run is the uptime if every swing-up were
time-optimal: per interval between resets, the hold (up only if the reset state is) and
then the fastest swing-up to up-up at rest from the reset state
(:func:`~nmpc_gym.presets.pendubot_swingup.fastest_swingup`, IPOPT, offline; under the
velocity limits too for the filtered variants), up from the time it stays up. The
table reports the uptime, ``uptime / U*``, swing-ups, velocities, costs and the
per-step compute time (median / p99); ``metrics.json`` / ``runs.csv`` also hold, per
interval, the measured time to up (``first_up``, ``up_from``: from when it stays up) and
the falls (``drops``) next to ``U*``'s ``t_up_star`` (:func:`interval_times`).

``--rank-checkpoints RUN`` ranks a training run's checkpoints by their uptime as
``ddpg-global`` on other seeds' schedules (:func:`rank_checkpoints`): the checkpoint
selection of the shipped ``pendubot-ddpg-global`` (its card's ``recovery_ranking``).

Controllers (all built from the robot's parameters, ``--params``):

* ``lqr`` -- the balancing LQR inside its hysteresis switch, zero torque outside;
* ``ddpg`` -- the shipped ``pendubot-ddpg`` policy with the LQR switch (ch. 4);
* ``library`` -- the swing-up library tracker
  (:func:`~nmpc_gym.presets.pendubot_swingup.library_tracker`) with the LQR switch;
* ``ddpg-global`` -- the shipped ``pendubot-ddpg-global`` (or ``--policy``) with the LQR
  switch, when it loads (skipped with a note otherwise). The policy acts every 20 ms
  (its training period, held over 10 plant steps); the LQR takes over inside the
  preset's switch box. Its v2 (fine-tuned on the recovery's rest starts, chosen by
  recovery uptime) gets up within 0.75 s of the time optimum and no longer swings
  through the top: the v1 lost its uptime to both (seed 0: up to stay 0.96-1.40 s later
  than ``U*`` from 4 of the 16 starts, 12 falls after reaching up in 6).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from nmpc_gym.experiments.common import (
    environment_info,
    new_figure,
    output_dir,
    progress,
    save_figure,
    write_json,
    write_rows,
)
from nmpc_gym.models.base import wrap_angle
from nmpc_gym.models.pendubot import Pendubot
from nmpc_gym.presets.pendubot_swingup import (
    UP_FRACTION,
    SwingUp,
    SwingUpLibrary,
    fastest_swingup,
    shipped_library,
    swingup_trajectory,
    tip_height,
    up_mask,
)

__all__ = [
    "CONTROLLERS",
    "DT",
    "Schedule",
    "checkpoint_policy",
    "format_table",
    "interval_times",
    "main",
    "make_schedule",
    "parse_params",
    "rank_checkpoints",
    "run_controller",
    "run_metrics",
    "ustar",
]

#: The thesis' sampling time [s]: plant, controllers and filter.
DT = 0.002
#: Controllers of the experiment (``ddpg-global`` only when shipped).
CONTROLLERS = ("lqr", "ddpg", "library", "ddpg-global")
GLOBAL_POLICY = "pendubot-ddpg-global"
#: Seconds an "up" episode must last to count as a swing-up.
SWINGUP_MIN = 0.5


@dataclass
class Schedule:
    """Seeded resets: times ``t`` [s], states ``x`` ``(n, 4)``, hold [s], duration [s]."""

    t: np.ndarray
    x: np.ndarray
    hold: float
    duration: float
    x_start: np.ndarray

    def intervals(self) -> list[tuple[float, float, np.ndarray, float]]:
        """``(start, end, state, hold)`` of every interval: from 0 (``x_start``, no hold)
        and from each reset."""
        starts = [0.0, *self.t.tolist()]
        ends = [*self.t.tolist(), self.duration]
        xs = [self.x_start, *list(self.x)]
        holds = [0.0] + [self.hold] * len(self.t)
        return list(zip(starts, ends, xs, holds, strict=True))


def make_schedule(
    seed: int,
    duration: float = 60.0,
    resets: int = 15,
    spacing: float = 3.5,
    jitter: float = 0.5,
    hold: float = 0.2,
    x_start: Sequence[float] = (-math.pi, 0.0, 0.0, 0.0),
) -> Schedule:
    """Reset times ``spacing (i + 1) + U(-jitter, jitter)`` and states with angles
    ``U(-pi, pi)`` at rest, from ``numpy.random.default_rng(seed)``."""
    if resets < 0 or duration <= 0 or spacing <= 0 or not 0 <= jitter < spacing / 2:
        raise ValueError(
            "make_schedule: need resets >= 0, duration > 0, spacing > 0, 0 <= jitter < spacing/2"
        )
    rng = np.random.default_rng(seed)
    t = spacing * (np.arange(resets) + 1) + rng.uniform(-jitter, jitter, resets)
    if resets and t[-1] + hold >= duration:
        raise ValueError(f"make_schedule: the last reset at {t[-1]:.2f} s is past the duration")
    x = np.zeros((resets, 4))
    x[:, :2] = rng.uniform(-math.pi, math.pi, (resets, 2))
    return Schedule(np.round(t / DT) * DT, x, hold, duration, np.asarray(x_start, dtype=float))


def parse_params(text: str | None) -> dict[str, Any]:
    """``--params``: a JSON object or the path of a JSON file (``None``: ``{}``)."""
    if text is None:
        return {}
    p = Path(text)
    raw = p.read_text() if p.exists() else text
    try:
        d = json.loads(raw)
    except json.JSONDecodeError as exc:
        raise ValueError(f"recovery --params: not a JSON object or file: {text!r} ({exc})") from exc
    if not isinstance(d, dict):
        raise ValueError(f"recovery --params: expected a JSON object, got {type(d).__name__}")
    return d


# ----------------------------------------------------------------------------- U*
def ustar(
    model: Pendubot,
    schedule: Schedule,
    velocity_limits: bool,
    cache: dict[str, Any] | None = None,
    library: SwingUpLibrary | None = None,
    bar: Any = None,
) -> dict[str, Any]:
    """The physical limit ``U*`` of a seeded run (see the module docstring).

    Returns ``{"U": fraction, "t_up": [per interval, None if no swing-up found],
    "failed": count, "ideal": [ideal up time per interval, s]}``. An interval without a
    swing-up found (under hard velocity limits: possibly none exists -- released at rest
    the arm may have to exceed them) counts with its hold only. ``cache`` (a dict, e.g.
    read from JSON) keeps solved states across runs, keyed by the robot's parameters,
    the limits and the state.
    """
    p = model.params
    pkey = json.dumps({k: getattr(p, k) for k in p.__dataclass_fields__}, sort_keys=True)
    total = 0.0
    t_ups: list[float | None] = []
    ideal: list[float] = []
    failed = 0
    cache = {} if cache is None else cache
    for s, e, x, hold in schedule.intervals():
        key = json.dumps([pkey, bool(velocity_limits), np.round(x, 12).tolist()])
        if key in cache:
            t_up = cache[key]["t_up"]
        else:
            guesses = []
            if library is not None and library.entries:
                starts = SwingUpLibrary(
                    [SwingUp(e.t[:1], e.x[:1], e.u[:1], 0.0, True, "") for e in library.entries], {}
                )
                k, _, _ = starts.nearest(x)  # the entry whose start is nearest
                guesses.append(library.entries[k])
            targets = None
            free = cache.get(json.dumps([pkey, False, np.round(x, 12).tolist()]))
            if velocity_limits and free is not None and free.get("target") is not None:
                # the branch of the fastest free swing-up, and the nearest one
                targets = [free["target"], [*(np.asarray(x[:2]) - wrap_angle(x[:2])), 0, 0]]
            r = fastest_swingup(
                model,
                x,
                velocity_limits=velocity_limits,
                guesses=guesses,
                targets=targets,
                N=40,
                steps=3,
                max_iter=300,
                tol=1e-6,
                T_guesses=(1.5,),
            )
            if not r.success and velocity_limits:
                # homotopy: a slow swing-up inside the limits, then min-time from it
                T_long = 2.5 * (free["T"] if free is not None and free.get("T") else 1.0) + 0.5
                tgt = targets[0] if targets else None
                sm = swingup_trajectory(
                    model,
                    x,
                    T_long,
                    N=50,
                    velocity_limits=True,
                    tol=1e-6,
                    guess=guesses[0] if guesses else None,
                    target=tgt,
                )
                if sm.success:
                    r = fastest_swingup(
                        model,
                        x,
                        velocity_limits=True,
                        guesses=[sm],
                        targets=[sm.x[-1]],
                        N=40,
                        steps=3,
                        max_iter=300,
                        tol=1e-6,
                        T_guesses=(),
                    )
            t_up = r.t_up if r.success else None
            cache[key] = {
                "t_up": t_up,
                "T": r.T if r.success else None,
                "target": r.info.get("target") if r.success else None,
            }
        if bar is not None:
            bar.update(1)
        t_ups.append(t_up)
        D = e - s
        up_hold = hold if bool(up_mask(p, x)) else 0.0
        if t_up is None:
            failed += 1
            ideal.append(up_hold)
        else:
            ideal.append(up_hold + max(0.0, D - hold - t_up))
        total += ideal[-1]
    return {"U": total / schedule.duration, "t_up": t_ups, "failed": failed, "ideal": ideal}


# ----------------------------------------------------------------------------- controllers
class _LQROnly:
    """The balancing LQR inside its switch, zero torque outside."""

    def __init__(self, lqr: Any, switch: Any) -> None:
        self.lqr, self.switch = lqr, switch

    @property
    def active(self) -> bool:
        return bool(self.switch.active)

    def reset(self) -> None:
        self.switch.reset()

    def __call__(self, x: np.ndarray) -> np.ndarray:
        if self.switch.update(x):
            return np.asarray(self.lqr(x), dtype=float)
        return np.zeros(1)


def build_controller(
    name: str,
    model: Pendubot,
    dt: float,
    *,
    filtered: bool,
    libraries: dict[bool, SwingUpLibrary],
    codegen: bool = True,
    global_policy: Any = GLOBAL_POLICY,
) -> Any:
    """The controller ``name`` of :data:`CONTROLLERS` for ``model`` at period ``dt``;
    ``ddpg-global`` runs ``global_policy`` (a shipped name or a training run directory,
    e.g. one retrained for this robot with ``nmpc-gym train ddpg --params ...``, or a
    loaded :class:`~nmpc_gym.policies.ReferencePolicy`, e.g. a training checkpoint)."""
    from nmpc_gym.experiments.swingup import _SwingUpController
    from nmpc_gym.policies import load_policy
    from nmpc_gym.presets.pendubot import pendubot_lqr, pendubot_switch
    from nmpc_gym.presets.pendubot_swingup import library_tracker

    lqr, switch = pendubot_lqr(dt, model=model), pendubot_switch()
    if name == "lqr":
        return _LQROnly(lqr, switch)
    if name in ("ddpg", "ddpg-global"):
        src = "pendubot-ddpg" if name == "ddpg" else global_policy
        pol = load_policy(src, model=model, codegen=codegen) if isinstance(src, str) else src
        hold = round(pol.dt / dt) if pol.dt else 1
        return _SwingUpController(pol, lqr, switch, hold=max(1, hold))
    if name == "library":
        return library_tracker(
            libraries[filtered], model, dt, velocity_limits=filtered, codegen=codegen
        )
    raise ValueError(f"recovery: unknown controller {name!r}; choose from {list(CONTROLLERS)}")


@dataclass
class Run:
    """One controller (alone or filtered) over one seeded schedule."""

    controller: str
    filtered: bool
    seed: int
    t: np.ndarray = field(repr=False)
    x: np.ndarray = field(repr=False)
    u: np.ndarray = field(repr=False)
    step_us: np.ndarray = field(repr=False)
    cpu_us: np.ndarray = field(repr=False)
    fallbacks: int = 0

    @property
    def name(self) -> str:
        return self.controller + (" +filter" if self.filtered else "")


def run_controller(
    name: str,
    model: Pendubot,
    schedule: Schedule,
    seed: int,
    *,
    filtered: bool,
    libraries: dict[bool, SwingUpLibrary],
    dt: float = DT,
    codegen: bool = True,
    bar: Any = None,
    global_policy: Any = GLOBAL_POLICY,
) -> Run:
    """Simulate ``name`` (behind the safety filter if ``filtered``) over ``schedule``.

    The plant is the model's ERK4 map over ``dt`` (one step, the env's default), the
    torque saturated at ``u_max``. During a hold the state stays at the reset state; the
    controller is still called (and timed), its torque not applied.
    """
    from nmpc_gym.safety import SafetyFilter, filter_ocp

    ctrl = build_controller(
        name, model, dt, filtered=filtered, libraries=libraries, codegen=codegen,
        global_policy=global_policy,
    )  # fmt: skip
    filt = None
    if filtered:
        filt = SafetyFilter(
            model,
            filter_ocp(model, dt, mode="action"),
            period=dt,
            warm_start="auto",
            codegen=codegen,
        )
    sim = model.simulator(dt, 1)
    u_max = float(model.params.u_max)
    n = round(schedule.duration / dt)
    reset_at = {round(t / dt): i for i, t in enumerate(schedule.t)}
    hold_n = round(schedule.hold / dt)
    X = np.empty((n + 1, 4))
    U = np.zeros(n)
    T_us = np.empty(n)
    C_us = np.empty(n)
    x = schedule.x_start.copy()
    X[0] = x
    held = 0
    fallbacks = 0
    if hasattr(ctrl, "reset"):
        ctrl.reset()
    for k in range(n):
        if k in reset_at:
            x = schedule.x[reset_at[k]].copy()
            X[k] = x
            held = hold_n
        t0, c0 = time.perf_counter(), time.thread_time()
        u = np.asarray(ctrl(x), dtype=float).reshape(1)
        if filt is not None:
            u, rep = filt(x, u)
            fallbacks += int(rep["fallback"])
        T_us[k] = (time.perf_counter() - t0) * 1e6
        C_us[k] = (time.thread_time() - c0) * 1e6
        u = np.clip(np.where(np.isfinite(u), u, 0.0), -u_max, u_max)
        if held > 0:
            held -= 1
            U[k] = 0.0
        else:
            U[k] = u[0]
            x = np.array(sim(x, u)[0], dtype=float)
            if not np.all(np.isfinite(x)):  # never expected; keep the run going
                x = X[k].copy()
        X[k + 1] = x
        if bar is not None and k % 500 == 499:
            bar.update(500)
    if bar is not None:
        bar.update(n % 500)
    return Run(name, filtered, seed, dt * np.arange(n + 1), X, U, T_us, C_us, fallbacks)


def run_metrics(
    run: Run,
    model: Pendubot,
    U_star: float | None,
    schedule: Schedule | None = None,
    limit: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Uptime, swing-ups, velocities, costs and compute times of a run.

    With the ``schedule`` and its :func:`ustar` ``limit``, also ``ratio_found``: the
    uptime over the intervals with a time-optimal swing-up found, divided by their ideal
    uptime (the intervals without one count as lost in ``U*``, which flatters ``ratio``).
    """
    p = model.params
    up = up_mask(p, run.x[:-1])
    dt = float(run.t[1] - run.t[0])
    ratio_found = None
    if schedule is not None and limit is not None:
        got = want = 0.0
        for (s, e, _, _), tu, ide in zip(
            schedule.intervals(), limit["t_up"], limit["ideal"], strict=True
        ):
            if tu is not None:
                got += float(up[round(s / dt) : round(e / dt)].sum()) * dt
                want += ide
        ratio_found = got / want if want > 0 else None
    # swing-ups: "up" episodes lasting at least SWINGUP_MIN
    edges = np.diff(np.concatenate([[0], up.astype(int), [0]]))
    starts, ends = np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]
    swingups = int(np.sum((ends - starts) * dt >= SWINGUP_MIN))
    dq = run.x[:-1, 2:]
    dq_max = np.asarray(p.dq_max)
    viol = np.maximum(np.abs(dq) - dq_max, 0.0).max(axis=0)
    uptime = float(up.mean())
    times = interval_times(run, model, schedule) if schedule is not None else None
    return {
        "controller": run.controller,
        "filtered": run.filtered,
        "seed": run.seed,
        "uptime": uptime,
        "U_star": U_star,
        "ratio": None if not U_star else uptime / U_star,
        "ratio_found": ratio_found,
        "swingups": swingups,
        "max_dq1": float(np.abs(dq[:, 0]).max()),
        "max_dq2": float(np.abs(dq[:, 1]).max()),
        "max_violation_dq1": float(viol[0]),
        "max_violation_dq2": float(viol[1]),
        "torque_cost": float(np.mean(run.u**2)),
        "velocity_cost": float(np.mean(np.sum(dq**2, axis=1))),
        "step_us_median": float(np.median(run.step_us)),
        "step_us_p99": float(np.percentile(run.step_us, 99)),
        "step_us_max": float(np.max(run.step_us)),
        "cpu_us_median": float(np.median(run.cpu_us)),
        "cpu_us_p99": float(np.percentile(run.cpu_us, 99)),
        "fallbacks": run.fallbacks,
        "up_from": None if times is None else times["up_from"],
        "first_up": None if times is None else times["first_up"],
        "drops": None if times is None else times["drops"],
        "t_up_star": None if limit is None else limit["t_up"],
    }


def interval_times(run: Run, model: Pendubot, schedule: Schedule) -> dict[str, list[Any]]:
    """Per interval of ``schedule`` (from the end of its hold to the next reset): the time
    [s] to the first "up" (``first_up``), the time from which it stays up to the interval's
    end (``up_from``; ``None`` for either if never), and the number of falls from up
    (``drops``) -- the measured counterparts of :func:`ustar`'s time-optimal ``t_up``."""
    up = up_mask(model.params, run.x[:-1])
    dt = float(run.t[1] - run.t[0])
    first: list[float | None] = []
    stay: list[float | None] = []
    drops: list[int] = []
    for s, e, _, hold in schedule.intervals():
        u = up[round((s + hold) / dt) : round(e / dt)]
        first.append(float(np.argmax(u) * dt) if u.any() else None)
        down = np.nonzero(~u)[0]
        stay.append(
            None if not u.size or not u[-1] else float((down[-1] + 1) * dt if down.size else 0.0)
        )
        drops.append(int(np.sum(np.diff(u.astype(int)) == -1)))
    return {"first_up": first, "up_from": stay, "drops": drops}


def checkpoint_policy(zip_path: str | Path, model: Pendubot, codegen: bool = False) -> Any:
    """A training checkpoint ``RUN/checkpoints/step_*.zip`` as a
    :class:`~nmpc_gym.policies.ReferencePolicy` on ``model``: torque range and period from
    the run's env (``run.json``'s ``env_id`` and ``env_kwargs``, built as in training)."""
    from nmpc_gym.policies import ReferencePolicy, observation_for
    from nmpc_gym.train.env_util import make_train_env

    zp = Path(zip_path)
    run = zp.parent.parent
    src = run / "policy.json" if (run / "policy.json").exists() else run / "run.json"
    rec = json.loads(src.read_text())
    hp = rec.get("hyperparameters") or rec.get("config") or {}
    env = make_train_env(hp["env_id"], hp.get("env_kwargs") or {})
    try:
        base = env.unwrapped
        low, high, dt = base.action_space.low, base.action_space.high, float(base.dt)
    finally:
        env.close()
    return ReferencePolicy.from_zip(
        str(zp), action_low=low, action_high=high, observe=observation_for(hp["env_id"]),
        model=model, dt=dt, name=zp.stem, codegen=codegen,
    )  # fmt: skip


def rank_checkpoints(
    run_dir: str | Path,
    seeds: Sequence[int],
    model: Pendubot | None = None,
    bar: Any = None,
) -> dict[str, Any]:
    """Checkpoint selection on the recovery task: the uptime of every
    ``RUN/checkpoints/step_*.zip`` run as ``ddpg-global`` (with the LQR switch, no filter)
    over the full seeded schedules ``seeds`` -- use seeds other than the reported ones.

    Returns ``{"seeds", "uptime": {step: [per seed]}, "mean": {step: mean}, "best_step"}``
    (the largest mean uptime; ties: the later step).

    Raises:
        FileNotFoundError: if the run has no checkpoints.
    """
    model = Pendubot() if model is None else model
    cks = sorted(
        Path(run_dir).glob("checkpoints/step_*.zip"), key=lambda q: int(q.stem.split("_")[1])
    )
    if not cks:
        raise FileNotFoundError(f"rank_checkpoints: no checkpoints/step_*.zip in {run_dir}")
    schedules = {s: make_schedule(s) for s in seeds}
    ups: dict[int, list[float]] = {}
    for ck in cks:
        pol = checkpoint_policy(ck, model)
        step = int(ck.stem.split("_")[1])
        ups[step] = []
        for s in seeds:
            r = run_controller(
                "ddpg-global", model, schedules[s], s, filtered=False, libraries={},
                codegen=False, global_policy=pol,
            )  # fmt: skip
            ups[step].append(float(up_mask(model.params, r.x[:-1]).mean()))
        if bar is not None:
            bar.update(1)
    mean = {k: float(np.mean(v)) for k, v in ups.items()}
    best = max(mean, key=lambda k: (mean[k], k))
    return {"seeds": list(seeds), "uptime": ups, "mean": mean, "best_step": best}


def format_table(rows: Sequence[dict[str, Any]]) -> str:
    """One line per controller variant (averaged over seeds)."""
    head = (
        f"{'controller':<22}{'uptime':>8}{'U*':>7}{'ratio':>7}{'ratio*':>7}{'swing-ups':>10}"
        f"{'max dq1':>9}{'max dq2':>9}{'u^2 cost':>10}{'dq^2 cost':>10}{'wall med/p99 [us]':>19}"
        f"{'cpu med/p99 [us]':>19}"
    )
    lines = [head, "-" * len(head)]
    for r in rows:
        ratio = "-" if r["ratio"] is None else f"{r['ratio']:.2f}"
        us = "-" if r["U_star"] is None else f"{r['U_star']:.3f}"
        rf = "-" if r.get("ratio_found") is None else f"{r['ratio_found']:.2f}"
        lines.append(
            f"{r['variant']:<22}{r['uptime']:>8.3f}{us:>7}{ratio:>7}{rf:>7}{r['swingups']:>10.1f}"
            f"{r['max_dq1']:>9.1f}{r['max_dq2']:>9.1f}{r['torque_cost']:>10.4f}"
            f"{r['velocity_cost']:>10.1f}{r['step_us_median']:>9.0f}/{r['step_us_p99']:<9.0f}"
            f"{r['cpu_us_median']:>9.0f}/{r['cpu_us_p99']:<9.0f}"
        )
    lines.append(
        "ratio = uptime / U*; ratio* = the same over the intervals where IPOPT found a "
        "time-optimal swing-up (the others count as lost in U*); wall / cpu: per-step "
        "controller (+ filter) time, wall clock and thread CPU time"
    )
    return "\n".join(lines)


def _aggregate(metrics: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    out = []
    keys: list[tuple[str, bool]] = []
    for m in metrics:
        if (m["controller"], m["filtered"]) not in keys:
            keys.append((m["controller"], m["filtered"]))
    for c, f in keys:
        ms = [m for m in metrics if m["controller"] == c and m["filtered"] == f]
        row: dict[str, Any] = {
            "variant": c + (" +filter" if f else ""),
            "controller": c,
            "filtered": f,
            "seeds": [m["seed"] for m in ms],
        }
        for k in (
            "uptime",
            "swingups",
            "torque_cost",
            "velocity_cost",
            "step_us_median",
            "cpu_us_median",
        ):
            row[k] = float(np.mean([m[k] for m in ms]))
        for k in (
            "max_dq1",
            "max_dq2",
            "max_violation_dq1",
            "max_violation_dq2",
            "step_us_p99",
            "step_us_max",
            "cpu_us_p99",
        ):
            row[k] = float(np.max([m[k] for m in ms]))
        us = [m["U_star"] for m in ms if m["U_star"]]
        row["U_star"] = float(np.mean(us)) if len(us) == len(ms) else None
        for k in ("ratio", "ratio_found"):
            vals = [m[k] for m in ms if m.get(k) is not None]
            row[k] = float(np.mean(vals)) if len(vals) == len(ms) else None
        row["fallbacks"] = int(sum(m["fallbacks"] for m in ms))
        out.append(row)
    return out


def plot(
    runs: Sequence[Run],
    rows: Sequence[dict[str, Any]],
    schedule: Schedule,
    model: Pendubot,
    path: Path,
) -> Path:
    """Timeline of the end-effector height per variant with the resets, plus the ratios."""
    p = model.params
    full = p.l1 + p.l2
    n = len(runs)
    fig, ax = new_figure(
        n + 1, 1, figsize=(11, 1.25 * n + 3.0), gridspec_kw={"height_ratios": [1.0] * n + [2.2]}
    )
    for a, r in zip(ax[:-1], runs, strict=True):
        step = max(1, len(r.t) // 6000)
        h = tip_height(p, r.x[::step]) / full
        a.plot(r.t[::step], h, lw=0.7, color="C0" if not r.filtered else "C1")
        a.axhline(UP_FRACTION, color="C2", lw=0.8, ls="--")
        for t in schedule.t:
            a.axvspan(t, t + schedule.hold, color="0.6", alpha=0.5, lw=0)
            a.axvline(t, color="r", lw=0.6, alpha=0.7)
        a.set_ylim(-1.08, 1.08)
        a.set_yticks([-1, 0, 1])
        a.set_xlim(0, schedule.duration)
        a.text(1.005, 0.5, r.name, transform=a.transAxes, fontsize="small", va="center")
        a.grid(alpha=0.3)
        a.tick_params(labelbottom=False)
    ax[0].set_title(
        f"end-effector height / (l1 + l2), seed {runs[0].seed}; red: resets (grey: 0.2 s hold), "
        f"green dashed: 'up' ({UP_FRACTION:.0%})",
        fontsize="medium",
    )
    ax[n - 1].tick_params(labelbottom=True)
    ax[n - 1].set_xlabel("time [s]")
    b = ax[-1]
    names = [r["variant"] for r in rows]
    ratios = [r["ratio"] if r["ratio"] is not None else 0.0 for r in rows]
    ups = [r["uptime"] for r in rows]
    xs = np.arange(len(rows))
    colors = ["C1" if r["filtered"] else "C0" for r in rows]
    b.bar(xs - 0.2, ratios, 0.4, color=colors, label="uptime / U*")
    b.bar(xs + 0.2, ups, 0.4, color=colors, alpha=0.4, hatch="//", label="uptime (absolute)")
    b.axhline(0.9, color="k", ls="--", lw=0.8, label="goal 0.9 U* (best)")
    b.axhline(0.8, color="k", ls=":", lw=0.8, label="goal 0.8 U* (filtered)")
    found = [r.get("ratio_found") for r in rows]
    fx = [xi - 0.2 for xi, f in zip(xs, found, strict=True) if f is not None]
    fy = [f for f in found if f is not None]
    b.plot(fx, fy, "kD", ms=5, label="ratio* (intervals with a swing-up found)")
    for xi, rv, uv, fv in zip(xs, ratios, ups, found, strict=True):
        top = max(rv, fv if fv is not None else 0.0)
        b.text(xi - 0.2, top + 0.035, f"{rv:.2f}", ha="center", fontsize="x-small")
        b.text(xi + 0.2, uv + 0.02, f"{uv:.2f}", ha="center", fontsize="x-small")
    b.set_xticks(xs, names, rotation=15, fontsize="small")
    b.set_ylim(0, 1.15)
    b.set_ylabel("fraction")
    from matplotlib.patches import Patch

    handles, _ = b.get_legend_handles_labels()
    handles += [
        Patch(color="C0", label="controller alone"),
        Patch(color="C1", label="behind the safety filter"),
    ]
    b.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small")
    b.grid(alpha=0.3, axis="y")
    return save_figure(fig, path)


def _advance(bar: Any) -> Any:
    """``progress(done, total)`` callback moving ``bar`` to ``done``."""
    return lambda done, total: bar.update(done - bar.n)


def _libraries(
    model: Pendubot, out: Path, grid: tuple[int, int], quick: bool, bar_disable: bool
) -> tuple[dict[bool, SwingUpLibrary], str]:
    """The shipped libraries if they match the robot, else built (and saved in ``out``)."""
    libs: dict[bool, SwingUpLibrary] = {}
    source = "shipped"
    for vl in (False, True):
        lib = None
        try:
            lib = shipped_library(vl)
        except (OSError, ValueError, KeyError):
            lib = None
        if lib is None or not lib.matches(model):
            source = "built"
            path = out / f"library_{'limited' if vl else 'free'}_{grid[0]}x{grid[1]}"
            try:
                lib = SwingUpLibrary.load(path)
                if not lib.matches(model):
                    lib = None
            except (OSError, ValueError, KeyError):
                lib = None
            if lib is None:
                bar = progress(
                    None,
                    f"swing-up library ({'limited' if vl else 'free'})",
                    total=grid[0] * grid[1],
                    disable=bar_disable,
                )
                with bar:
                    lib = SwingUpLibrary.build(
                        model, grid, velocity_limits=vl, progress=_advance(bar)
                    )
                lib.save(path)
        libs[vl] = lib
    return libs, source


def main(argv: Sequence[str] | None = None) -> int:
    """``nmpc-gym recovery``."""
    p = argparse.ArgumentParser(prog="nmpc-gym recovery", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="out/recovery", help="output folder (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="first seed of the reset schedule")
    p.add_argument("--seeds", type=int, default=1, help="number of seeded runs")
    p.add_argument("--duration", type=float, default=60.0, help="run length [s]")
    p.add_argument("--resets", type=int, default=15, help="resets per run")
    p.add_argument(
        "--controllers", nargs="+", default=list(CONTROLLERS), choices=CONTROLLERS,
        help="controllers to compare (default: all)",
    )  # fmt: skip
    p.add_argument("--no-filter", action="store_true", help="only the controllers alone")
    p.add_argument(
        "--params",
        default=None,
        help="Pendubot parameter overrides: a JSON object or a JSON file (Pendubot.make_params)",
    )
    p.add_argument(
        "--library-grid",
        type=int,
        nargs=2,
        default=(8, 8),
        metavar=("N1", "N2"),
        help="grid of a library built for --params (default: %(default)s)",
    )
    p.add_argument(
        "--policy",
        default=GLOBAL_POLICY,
        help="the learned policy run as `ddpg-global`: a shipped name or a training run "
        "directory (e.g. retrained for --params' robot); default: %(default)s",
    )
    p.add_argument(
        "--rank-checkpoints",
        default=None,
        metavar="RUN",
        help="instead of the experiment: rank a training run's checkpoints by their uptime "
        "as ddpg-global over the schedules of --seed .. --seed + --seeds - 1 (pick seeds "
        "other than the reported ones), write RUN/recovery_ranking.json and print the best "
        "step (for nmpc-gym train select RUN --step STEP)",
    )
    p.add_argument("--quick", action="store_true", help="a 7 s run with 2 resets (tests)")
    p.add_argument("--no-codegen", action="store_true", help="CasADi VM instead of compiled C")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bars")
    args = p.parse_args(argv)

    overrides = parse_params(args.params)
    model = Pendubot(Pendubot.make_params(overrides))
    if args.rank_checkpoints is not None:
        seeds = [args.seed + i for i in range(args.seeds)]
        n_ck = len(list(Path(args.rank_checkpoints).glob("checkpoints/step_*.zip")))
        with progress(None, "checkpoints", total=n_ck, disable=args.no_progress) as bar:
            rank = rank_checkpoints(args.rank_checkpoints, seeds, model, bar)
        for k, v in rank["mean"].items():
            print(f"step {k:>8}: uptime {v:.3f} " + " ".join(f"{u:.3f}" for u in rank["uptime"][k]))
        write_json(Path(args.rank_checkpoints) / "recovery_ranking.json", rank)
        print(f"best step {rank['best_step']} (mean uptime {rank['mean'][rank['best_step']]:.3f})")
        return 0
    out = output_dir(args.out)
    duration, resets = args.duration, args.resets
    grid = tuple(args.library_grid)
    if args.quick:
        duration, resets = min(duration, 7.0), min(resets, 2)
        grid = (4, 4) if overrides else grid
    notes: list[str] = []
    controllers = list(args.controllers)
    if "ddpg-global" in controllers:
        try:
            from nmpc_gym.policies import load_policy

            load_policy(args.policy, model=model, codegen=False)
        except (ValueError, OSError, KeyError) as exc:
            controllers.remove("ddpg-global")
            notes.append(f"{args.policy} skipped: not loadable ({type(exc).__name__})")
        else:
            if args.policy != GLOBAL_POLICY:
                notes.append(f"ddpg-global runs {args.policy}")
    variants = [(c, False) for c in controllers]
    if not args.no_filter:
        variants += [(c, True) for c in controllers]
    libs, lib_source = _libraries(model, out, grid, args.quick, args.no_progress)

    cache_path = out / "ustar_cache.json"
    cache: dict[str, Any] = json.loads(cache_path.read_text()) if cache_path.exists() else {}
    seeds = [args.seed + i for i in range(args.seeds)]
    spacing = min(3.5, duration / (resets + 1))  # 3.5 s for the full run; shorter in --quick
    schedules = {
        s: make_schedule(s, duration, resets, spacing=spacing, jitter=min(0.5, spacing / 4))
        for s in seeds
    }
    limits = [False] + ([] if args.no_filter else [True])
    bar = progress(
        None,
        "U* (min-time swing-ups, IPOPT)",
        total=len(seeds) * len(limits) * (resets + 1),
        disable=args.no_progress,
    )
    U: dict[tuple[int, bool], dict[str, Any]] = {}
    with bar:
        for s in seeds:
            for vl in limits:
                U[(s, vl)] = ustar(model, schedules[s], vl, cache, libs[vl], bar)
                cache_path.write_text(json.dumps(cache, allow_nan=False))
    n_steps = round(duration / DT)
    bar = progress(
        None,
        "recovery runs (2 ms steps)",
        total=len(seeds) * len(variants) * n_steps,
        disable=args.no_progress,
    )
    runs: list[Run] = []
    metrics = []
    with bar:
        for s in seeds:
            for c, f in variants:
                bar.set_postfix_str(c + (" +filter" if f else ""))
                r = run_controller(
                    c,
                    model,
                    schedules[s],
                    s,
                    filtered=f,
                    libraries=libs,
                    codegen=not args.no_codegen,
                    bar=bar,
                    global_policy=args.policy,
                )
                metrics.append(run_metrics(r, model, U[(s, f)]["U"], schedules[s], U[(s, f)]))
                runs.append(r)
    rows = _aggregate(metrics)
    table = format_table(rows)
    if notes:
        table += "\n" + "\n".join("note: " + n for n in notes)
    print(table)
    (out / "table.txt").write_text(table + "\n")
    write_rows(out / "runs.csv", metrics)
    write_json(
        out / "metrics.json",
        {
            "command": "nmpc-gym recovery " + " ".join(argv if argv is not None else []),
            "params_overrides": overrides,
            "params": {k: getattr(model.params, k) for k in model.params.__dataclass_fields__},
            "dt": DT,
            "duration": duration,
            "resets": resets,
            "hold": schedules[seeds[0]].hold,
            "up_fraction": UP_FRACTION,
            "library": {
                "source": lib_source,
                "entries": {str(k): len(v.entries) for k, v in libs.items()},
            },
            "schedules": {str(s): {"t": sc.t, "x": sc.x} for s, sc in schedules.items()},
            "U_star": {f"{s}{' limited' if vl else ''}": v for (s, vl), v in U.items()},
            "variants": rows,
            "runs": metrics,
            "notes": notes,
            "environment": environment_info(),
        },
    )
    png = plot(
        [r for r in runs if r.seed == seeds[0]],
        rows,
        schedules[seeds[0]],
        model,
        out / "recovery.png",
    )
    print(f"wrote {out / 'table.txt'}, {out / 'metrics.json'}, {out / 'runs.csv'}, {png}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
