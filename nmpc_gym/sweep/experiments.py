"""The sweepable experiments: one Python call per (configuration, seed) cell.

Each entry of :data:`EXPERIMENTS` is a :class:`SweepExperiment`: ``run(config, seed)``
calls the experiment's public API for one seed and returns a flat row of JSON scalars
(numbers, booleans, strings, ``None``); ``summarize(rows)`` (optional) aggregates the
rows of one configuration the way the experiment's own command does, so a sweep's
summary can be compared with the serial command's table. Configuration keys are
validated against ``options`` before anything runs.

* ``swingup`` — thesis ch. 4: one swing-up episode of a
  :data:`~nmpc_gym.experiments.swingup.VARIANTS` variant
  (:func:`~nmpc_gym.experiments.swingup.run_variant` on ``[seed]``); summary:
  :class:`~nmpc_gym.evaluation.swingup.SwingUpEvaluation` (the ``nmpc-gym swingup`` table);
* ``crazyflie-tracking`` — thesis sec. 5.5.5: the Crazyflie NMPC tracking the helix behind
  a round-trip delay, with or without the predictor (the
  :func:`~nmpc_gym.experiments.crazyflie.harness.simulate` of ``nmpc-gym crazyflie helix``);
  the seed drives the delay jitter;
* ``pendubot-random`` — a Pendubot episode under uniform random torques (milliseconds per
  cell: the smoke test of a sweep setup).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

__all__ = ["EXPERIMENTS", "SweepExperiment", "get_experiment"]

Row = dict[str, Any]


@dataclass(frozen=True)
class SweepExperiment:
    """A sweepable experiment.

    Attributes:
        name: its name in sweep configs.
        description: one line.
        run: ``(config, seed) -> row``; ``config`` holds only keys of ``options``.
        options: accepted configuration keys -> their default (``...``: required).
        summarize: rows of one configuration -> summary figures (default: medians).
        metrics: the columns the summary plot shows: ``(column, label)`` or
            ``(column, label, yscale)`` (``"symlog"`` for figures spanning decades).
    """

    name: str
    description: str
    run: Callable[[dict[str, Any], int], Row]
    options: Mapping[str, Any]
    summarize: Callable[[Sequence[Row]], dict[str, Any]] | None = None
    metrics: tuple[tuple[str, ...], ...] = field(default=())

    def check(self, config: Mapping[str, Any], where: str) -> dict[str, Any]:
        """``config`` with the defaults filled in; ``ValueError`` for unknown / missing keys."""
        unknown = sorted(set(config) - set(self.options))
        if unknown:
            raise ValueError(
                f"{where}: unknown option(s) {unknown} for experiment {self.name!r}; "
                f"known: {sorted(self.options)}"
            )
        missing = sorted(k for k, v in self.options.items() if v is ... and k not in config)
        if missing:
            raise ValueError(f"{where}: experiment {self.name!r} needs option(s) {missing}")
        return {**{k: v for k, v in self.options.items() if v is not ...}, **config}


def _median_summary(rows: Sequence[Row]) -> dict[str, Any]:
    """Median of every numeric column (booleans: the fraction of ``True``)."""
    out: dict[str, Any] = {}
    for key in rows[0] if rows else ():
        vals = [r.get(key) for r in rows]
        if all(isinstance(v, bool) for v in vals):
            out[f"{key}_rate"] = sum(vals) / len(vals)
        elif all(isinstance(v, int | float) and not isinstance(v, bool) for v in vals):
            finite = sorted(float(v) for v in vals if math.isfinite(v))
            out[f"{key}_median"] = _median(finite)
    return out


def _median(vals: Sequence[float]) -> float | None:
    if not vals:
        return None
    s = sorted(vals)
    k = len(s) // 2
    return s[k] if len(s) % 2 else 0.5 * (s[k - 1] + s[k])


# ----------------------------------------------------------------------------- swing-up
def _swingup_run(config: dict[str, Any], seed: int) -> Row:
    from nmpc_gym.experiments.swingup import run_variant

    run = run_variant(
        config["variant"],
        [seed],
        policy=config["policy"],
        t_max=config["t_max"],
        dt=config["dt"],
        codegen=config["codegen"],
        overrides=config["overrides"] or None,
    )
    row = run.rows()[0]
    row.pop("variant", None)
    loop = run.loops[0]
    row["solve_us_median"] = _median(loop.solve_us)
    row["loop_us_median"] = _median(loop.loop_us)
    return row


def _swingup_summary(rows: Sequence[Row]) -> dict[str, Any]:
    """The ``nmpc-gym swingup`` figures (:meth:`SwingUpEvaluation.summary`) of the rows."""
    from dataclasses import fields

    from nmpc_gym.evaluation.swingup import EpisodeResult, SwingUpEvaluation

    names = [f.name for f in fields(EpisodeResult)]
    episodes = [EpisodeResult(**{k: r[k] for k in names}) for r in rows]
    summary = SwingUpEvaluation.from_episodes(episodes, 0.0).summary()
    summary.pop("wall_time_s", None)
    summary["fallbacks"] = sum(int(r.get("fallbacks") or 0) for r in rows)
    return summary


# ----------------------------------------------------------------------------- Crazyflie
def _crazyflie_run(config: dict[str, Any], seed: int) -> Row:
    from nmpc_gym.control import helix
    from nmpc_gym.envs.quadrotor import QuadrotorEnv
    from nmpc_gym.evaluation.tracking import timing_stats, tracking_metrics
    from nmpc_gym.experiments.crazyflie.harness import nmpc, simulate
    from nmpc_gym.experiments.crazyflie.tracking import RTT_PERIODS

    period = QuadrotorEnv.DEFAULT_DT if config["dt"] is None else float(config["dt"])
    if config["reference"] != "helix":
        raise ValueError(
            f"crazyflie-tracking: reference must be 'helix', got {config['reference']!r}"
        )
    ref = helix(duration=float(config["duration"]), dt=period)
    rtt = RTT_PERIODS if config["rtt_periods"] is None else config["rtt_periods"]
    r = simulate(
        nmpc(ref, int(config["N"]), codegen=bool(config["codegen"])),
        ref,
        ref.duration + float(config["hold"]),
        dt=period,
        rtt_periods=rtt,
        compensate=bool(config["compensate"]),
        jitter=float(config["jitter"]),
        seed=seed,
        plant_mass_factor=float(config["plant_mass_factor"]),
    )
    m = tracking_metrics(r)
    m1 = tracking_metrics(r, skip=1.0)
    s = timing_stats(r.solve_us)
    return {
        **m,
        "rmse_after_1s": m1["rmse"],
        "solve_median_ms": s.get("median_ms"),
        "solve_p99_ms": s.get("p99_ms"),
        "fallbacks": int(r.fallbacks),
    }


# ----------------------------------------------------------------------------- random
def _random_run(config: dict[str, Any], seed: int) -> Row:
    import gymnasium as gym
    import numpy as np

    from nmpc_gym.envs.pendubot import PendubotEnv

    env = gym.wrappers.TimeLimit(PendubotEnv(dt=float(config["dt"])), int(config["steps"]))
    env.reset(seed=seed)
    env.action_space.seed(seed)
    ret, peak, n = 0.0, 0.0, 0
    done = False
    while not done:
        _, r, term, trunc, info = env.step(env.action_space.sample())
        ret += float(r)
        peak = max(peak, float(np.max(np.abs(info["state"][2:4]))))
        n += 1
        done = term or trunc
    env.close()
    return {"episode_return": ret, "peak_velocity": peak, "length": n}


EXPERIMENTS: dict[str, SweepExperiment] = {
    e.name: e
    for e in (
        SweepExperiment(
            "swingup",
            "thesis ch. 4: one swing-up episode of a variant (nmpc-gym swingup)",
            _swingup_run,
            {
                "variant": ...,
                "policy": "pendubot-ddpg-unshaped",
                "t_max": 10.0,
                "dt": 0.002,
                "codegen": True,
                "overrides": {},
            },
            _swingup_summary,
            (
                ("success", "success"),
                ("swingup_time", "swing-up time [s]"),
                ("max_violation_dq1", "max excess over dq1 limit [rad/s]", "symlog"),
                ("max_violation_dq2", "max excess over dq2 limit [rad/s]", "symlog"),
            ),
        ),
        SweepExperiment(
            "crazyflie-tracking",
            "thesis sec. 5.5.5: Crazyflie NMPC on the helix behind a round-trip delay",
            _crazyflie_run,
            {
                "reference": "helix",
                "duration": 15.0,
                "hold": 1.5,
                "N": 50,
                "rtt_periods": None,
                "compensate": True,
                "jitter": 0.0,
                "plant_mass_factor": 1.0,
                "dt": None,
                "codegen": True,
            },
            None,
            (
                ("rmse", "RMSE [m]", "log"),
                ("max_error", "max error [m]", "log"),
                ("crashed", "crashed"),
                ("solve_median_ms", "RTI median [ms]"),
            ),
        ),
        SweepExperiment(
            "pendubot-random",
            "a Pendubot episode under uniform random torques (smoke test, ms per cell)",
            _random_run,
            {"steps": 200, "dt": 0.02},
            None,
            (("episode_return", "episode return"), ("peak_velocity", "peak |dq| [rad/s]")),
        ),
    )
}


def get_experiment(name: str) -> SweepExperiment:
    """The experiment called ``name`` (``ValueError`` listing the known ones)."""
    if not isinstance(name, str) or name not in EXPERIMENTS:
        raise ValueError(f"sweep: unknown experiment {name!r}; known: {sorted(EXPERIMENTS)}")
    return EXPERIMENTS[name]


def summarize(experiment: SweepExperiment, rows: Sequence[Row]) -> dict[str, Any]:
    """The experiment's summary of ``rows`` (medians if it defines none)."""
    if not rows:
        return {}
    fn = experiment.summarize or _median_summary
    return fn(rows)
