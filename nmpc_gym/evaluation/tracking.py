"""Metrics of position-tracking runs (thesis ch. 5): RMSE, step response, solve times.

The metrics read a :class:`TrackedRun` - anything with the arrays of one closed-loop run
(``t``, ``p``, ``ref``, ``bound_violation``) and its crash flag, such as
:class:`nmpc_gym.experiments.crazyflie.harness.Run` - and return plain dicts (numbers,
``None`` where a number does not exist), ready for JSON and for table rows.

>>> import numpy as np
>>> from types import SimpleNamespace
>>> t = np.arange(1, 201) * 0.015
>>> p = np.zeros((200, 3)); p[:, 2] = 1.0 - np.exp(-t / 0.2)   # first-order step in z
>>> run = SimpleNamespace(t=t, p=p, ref=np.tile([0.0, 0.0, 1.0], (200, 1)),
...                       crashed=False, crash="", bound_violation=np.zeros(200))
>>> m = step_metrics(run, start=(0, 0, 0), target=(0, 0, 1))
>>> m["overshoot_pct"][2], round(m["settling_s"][2], 2), m["stable"]
(0.0, 0.79, True)
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np

__all__ = ["TrackedRun", "step_metrics", "timing_stats", "tracking_metrics"]


class TrackedRun(Protocol):
    """What the metrics read of a run (arrays over the control periods actually flown).

    Attributes:
        t: time after each step [s], ``(T,)``.
        p: position after each step [m], ``(T, 3)``.
        ref: reference position at the same times [m], ``(T, 3)``.
        crashed: the run ended early in a crash; ``crash``: the reason.
        bound_violation: per step, how far the *commanded* (pre-saturation) input left
            the actuator bounds (``max(u - u_max, u_min - u, 0)``, input units).
    """

    t: np.ndarray
    p: np.ndarray
    ref: np.ndarray
    crashed: bool
    crash: str
    bound_violation: np.ndarray


def tracking_metrics(run: TrackedRun, skip: float = 0.0) -> dict[str, Any]:
    """RMSE per axis and of the distance [m] after ``skip`` seconds, largest error, crash.

    Keys: ``rmse_x``, ``rmse_y``, ``rmse_z``, ``rmse``, ``max_error`` (``None`` if no sample
    lies after ``skip``), ``crashed``, ``crash``, ``flown_s``.
    """
    sel = run.t > skip
    e = run.p[sel] - run.ref[sel]
    has = bool(e.size)
    rmse = np.sqrt(np.mean(e**2, axis=0)) if has else [None] * 3
    return {
        "rmse_x": float(rmse[0]) if has else None,
        "rmse_y": float(rmse[1]) if has else None,
        "rmse_z": float(rmse[2]) if has else None,
        "rmse": float(np.sqrt(np.mean(np.sum(e**2, axis=1)))) if has else None,
        "max_error": float(np.max(np.linalg.norm(e, axis=1))) if has else None,
        "crashed": bool(run.crashed),
        "crash": run.crash,
        "flown_s": float(run.t[-1]) if run.t.size else 0.0,
    }


def step_metrics(
    run: TrackedRun,
    start: Sequence[float],
    target: Sequence[float],
    band: float = 0.02,
    stable_tol: float = 0.05,
    stable_window: float = 1.0,
) -> dict[str, Any]:
    """Step-response numbers of a run from ``start`` to ``target``.

    * ``overshoot_pct``: per axis, the largest excursion beyond the target against
      the step direction, in % of the step (axes with a step under 1 mm: ``None``);
      ``max_overshoot_pct`` over the axes;
    * ``settling_s``: per axis, the first time after which the error stays within
      ``band`` (2 %) of the step (``None`` if it never settles); ``settling_s_max``
      (``None`` unless every stepped axis settles);
    * ``oscillations``: per axis, how often the error crosses from one side of the
      band to the other (0: monotone or one overshoot that decays without crossing back);
      ``oscillations_total``;
    * ``stable``: no crash and the distance to the target stays below
      ``stable_tol`` (5 cm) over the last ``stable_window`` (1 s) of the run;
      ``final_error``: the last distance to the target [m];
    * the keys of :func:`tracking_metrics`, ``bound_violation_steps`` /
      ``max_bound_violation`` of the commanded input.
    """
    s0, s1 = np.asarray(start, float), np.asarray(target, float)
    step = s1 - s0
    out: dict[str, Any] = tracking_metrics(run)
    os_: list[float | None] = []
    st: list[float | None] = []
    osc: list[int | None] = []
    for j in range(step.size):
        a = abs(step[j])
        if a < 1e-3 or run.t.size == 0:
            os_.append(None)
            st.append(None)
            osc.append(None)
            continue
        e = (run.p[:, j] - s1[j]) * np.sign(step[j])  # > 0: beyond the target
        os_.append(max(float(np.max(e)) / a * 100.0, 0.0))
        outside = np.abs(e) > band * a
        if run.crashed or outside[-1]:
            st.append(None)
        else:
            idx = np.nonzero(outside)[0]
            st.append(float(run.t[idx[-1] + 1]) if idx.size else float(run.t[0]))
        side = np.where(e > band * a, 1, np.where(e < -band * a, -1, 0))
        side = side[side != 0]
        osc.append(int(np.sum(side[1:] != side[:-1])) if side.size else 0)
    out["overshoot_pct"] = os_
    vals = [v for v in os_ if v is not None]
    out["max_overshoot_pct"] = max(vals) if vals else None
    out["settling_s"] = st
    sv = [v for v in st if v is not None]
    out["settling_s_max"] = max(sv) if len(sv) == len(vals) and sv else None
    out["oscillations"] = osc
    out["oscillations_total"] = int(sum(v for v in osc if v is not None))
    tail = run.t > (run.t[-1] - stable_window) if run.t.size else np.zeros(0, bool)
    dist = np.linalg.norm(run.p - s1, axis=1)
    out["stable"] = bool(
        not run.crashed and run.t.size and dist[tail].size and float(dist[tail].max()) < stable_tol
    )
    out["final_error"] = float(dist[-1]) if dist.size else None
    v = np.asarray(run.bound_violation, dtype=float)
    out["bound_violation_steps"] = int(np.sum(v > 1e-9))
    out["max_bound_violation"] = float(v.max()) if v.size else 0.0
    return out


def timing_stats(us: np.ndarray | Sequence[float]) -> dict[str, float | None]:
    """Median, mean, p99 and max of times given in microseconds, returned in ms
    (``None`` for no samples)."""
    us = np.asarray(us, dtype=float)
    if us.size == 0:
        return {"median_ms": None, "mean_ms": None, "p99_ms": None, "max_ms": None}
    return {
        "median_ms": float(np.median(us)) / 1e3,
        "mean_ms": float(np.mean(us)) / 1e3,
        "p99_ms": float(np.percentile(us, 99)) / 1e3,
        "max_ms": float(np.max(us)) / 1e3,
    }
