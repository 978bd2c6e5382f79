"""Swing-up evaluation: success, time to swing up, peak joint velocities, limit violations.

The success criterion of the chapter-4 experiment, the one definition the trainer and
the experiment share: the robot's goal test (its preset's ``upright(x, tol)``; for the
Pendubot :meth:`~nmpc_gym.models.Pendubot.is_upright`, both wrapped angles within
``tol`` = 0.1 rad of up-up) holds continuously for ``hold`` = 2 s at some point of the
episode. The swing-up time is the start of the first such interval. Velocity and
input limits are the model's (:attr:`~nmpc_gym.models.Model.state_limits`,
``model.u_min`` / ``model.u_max``), never restated here.

:class:`UprightHold` is the detector, fed one state per period (the experiment uses it
to end an episode at success); :func:`swingup_metrics` runs it over a recorded
trajectory; :func:`evaluate_swingup` runs seeded episodes of a policy in an env. Every
result is JSON-ready without NaN: a quantity that does not exist (no swing-up, no
recorded inputs) is ``None``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from nmpc_gym.models.base import Model

__all__ = [
    "HOLD",
    "TOL",
    "EpisodeResult",
    "SwingUpEvaluation",
    "UprightHold",
    "evaluate_swingup",
    "swingup_metrics",
    "upright_test",
]

#: Chapter 4: upright tolerance on the wrapped angles [rad].
TOL = 0.1
#: Chapter 4: how long the upright must be held to count as a swing-up [s].
HOLD = 2.0


def upright_test(model: Model) -> Callable[..., Any]:
    """The goal test ``upright(x, tol)`` of ``model``'s robot preset.

    Raises:
        TypeError: if the robot's preset defines no ``upright`` (not a swing-up robot).
    """
    from nmpc_gym.presets import preset_for

    preset = preset_for(model)
    fn = getattr(preset, "upright", None)
    if not callable(fn):
        raise TypeError(
            f"swing-up evaluation needs a robot whose preset defines upright(x, tol); "
            f"{type(model).__name__} has {preset!r}"
        )
    return fn


class UprightHold:
    """The swing-up success detector, fed the states of a trajectory ``dt`` apart.

    Row ``k`` (the ``k``-th :meth:`update`) is the state at ``t = k dt``; feed the
    initial state first. Success: the goal test holds on consecutive rows spanning at
    least ``hold`` seconds; :attr:`swingup_time` is the time of the first of them.

    Args:
        model: the robot (its preset supplies the goal test, see :func:`upright_test`).
        dt: time between rows [s].
        tol: goal tolerance [rad] passed to the goal test.
        hold: required hold time [s].

    Raises:
        TypeError: for a robot without a goal test.
        ValueError: for a non-positive ``dt`` or ``tol``, or a negative ``hold``.
    """

    def __init__(self, model: Model, dt: float, tol: float = TOL, hold: float = HOLD) -> None:
        self._upright = upright_test(model)
        dt, tol, hold = float(dt), float(tol), float(hold)
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"UprightHold: dt must be positive and finite, got {dt}")
        if not (math.isfinite(tol) and tol > 0):
            raise ValueError(f"UprightHold: tol must be positive and finite, got {tol}")
        if not (math.isfinite(hold) and hold >= 0):
            raise ValueError(f"UprightHold: hold must be >= 0 and finite, got {hold}")
        self.dt, self.tol, self.hold = dt, tol, hold
        #: consecutive upright rows after the first one needed (rows span (n - 1) dt)
        self._need = math.ceil(hold / dt - 1e-9)
        self.reset()

    def reset(self) -> None:
        """Start a new trajectory."""
        self._k = 0
        self._run = 0
        self._start = 0
        self.swingup_time: float | None = None

    @property
    def success(self) -> bool:
        """Whether the hold has been completed."""
        return self.swingup_time is not None

    def update(self, x: Sequence[float] | np.ndarray) -> bool:
        """Take the next row; returns :attr:`success` (unchanged once reached)."""
        if self.swingup_time is None:
            if self._upright(x, self.tol):
                if self._run == 0:
                    self._start = self._k
                self._run += 1
                if self._run > self._need:
                    self.swingup_time = self._start * self.dt
            else:
                self._run = 0
        self._k += 1
        return self.swingup_time is not None


@dataclass
class EpisodeResult:
    """Figures of one swing-up episode.

    Attributes:
        seed: the ``reset(seed=...)`` of the episode.
        success: upright (the robot's goal test with ``tol``) held for ``hold`` seconds.
        swingup_time: start [s] of the first upright interval lasting ``hold`` seconds,
            ``None`` without success.
        peak_dq1, peak_dq2: largest ``|dq1|``, ``|dq2|`` over the episode [rad/s] (the
            two components of ``model.state_limits``).
        max_violation_dq1, max_violation_dq2: largest excess over the model's velocity
            limits [rad/s] (0 when respected).
        episode_return: sum of the env rewards.
        length: number of steps.
        max_input_violation: largest excess of the recorded inputs over the model's
            input bounds [N m]; ``None`` if the inputs were not recorded.
    """

    seed: int
    success: bool
    swingup_time: float | None
    peak_dq1: float
    peak_dq2: float
    max_violation_dq1: float
    max_violation_dq2: float
    episode_return: float
    length: int
    max_input_violation: float | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (no NaN: missing values are ``None``)."""
        return asdict(self)


def _median(values: Sequence[float]) -> float | None:
    return float(np.median(values)) if len(values) else None


@dataclass
class SwingUpEvaluation:
    """Aggregate of :class:`EpisodeResult` over seeded episodes.

    Attributes:
        success_rate: fraction of successful episodes.
        n_episodes: number of episodes.
        mean_return: mean episode return.
        peak_dq1, peak_dq2: largest ``|dq|`` over all episodes [rad/s].
        median_peak_dq1, median_peak_dq2: median over episodes of the per-episode peak.
        max_violation_dq1, max_violation_dq2: largest excess over the velocity limits
            [rad/s].
        median_swingup_time, max_swingup_time: over the successful episodes [s]
            (``None`` if none succeeded).
        wall_time: seconds the evaluation took.
        mean_violation_dq1, mean_violation_dq2: mean over episodes of the per-episode
            largest excess [rad/s].
        max_input_violation: largest input-bound excess [N m] (``None``: not recorded).
        episodes: the per-episode results.
    """

    success_rate: float
    n_episodes: int
    mean_return: float
    peak_dq1: float
    peak_dq2: float
    median_peak_dq1: float
    median_peak_dq2: float
    max_violation_dq1: float
    max_violation_dq2: float
    median_swingup_time: float | None
    max_swingup_time: float | None
    wall_time: float
    mean_violation_dq1: float = 0.0
    mean_violation_dq2: float = 0.0
    max_input_violation: float | None = None
    episodes: list[EpisodeResult] = field(default_factory=list)

    @classmethod
    def from_episodes(
        cls, episodes: Sequence[EpisodeResult], wall_time: float = 0.0
    ) -> SwingUpEvaluation:
        """The aggregate of ``episodes`` (zeros, and ``None`` times, for none)."""
        eps = list(episodes)

        def col(name: str) -> list[float]:
            return [getattr(e, name) for e in eps]

        def mean(name: str) -> float:
            return float(np.mean(col(name))) if eps else 0.0

        ok = [e.swingup_time for e in eps if e.success and e.swingup_time is not None]
        u_viol = [e.max_input_violation for e in eps if e.max_input_violation is not None]
        return cls(
            success_rate=float(np.mean(col("success"))) if eps else 0.0,
            n_episodes=len(eps),
            mean_return=mean("episode_return"),
            peak_dq1=max(col("peak_dq1"), default=0.0),
            peak_dq2=max(col("peak_dq2"), default=0.0),
            median_peak_dq1=_median(col("peak_dq1")) or 0.0,
            median_peak_dq2=_median(col("peak_dq2")) or 0.0,
            max_violation_dq1=max(col("max_violation_dq1"), default=0.0),
            max_violation_dq2=max(col("max_violation_dq2"), default=0.0),
            median_swingup_time=_median(ok),
            max_swingup_time=max(ok) if ok else None,
            wall_time=float(wall_time),
            mean_violation_dq1=mean("max_violation_dq1"),
            mean_violation_dq2=mean("max_violation_dq2"),
            max_input_violation=max(u_viol) if u_viol else None,
            episodes=eps,
        )

    def summary(self) -> dict[str, Any]:
        """The aggregate figures without the per-episode list (JSON-ready, no NaN)."""
        d = asdict(self)
        d.pop("episodes")
        return d

    def to_dict(self) -> dict[str, Any]:
        """Everything, JSON-ready (no NaN)."""
        return asdict(self)


def swingup_metrics(
    states: np.ndarray,
    dt: float,
    model: Model | None = None,
    tol: float = TOL,
    hold: float = HOLD,
    *,
    inputs: np.ndarray | None = None,
) -> dict[str, Any]:
    """Success, swing-up time, velocity peaks and limit violations of one trajectory.

    Args:
        states: array ``(T, nx)`` of states one ``dt`` apart, the first at ``t = 0``
            (include the initial state: row ``k`` is at ``k dt``).
        dt: time between rows [s].
        model: the robot; its ``state_limits`` (two joint velocities) and input bounds
            are the limits, its preset's goal test the upright test. Default: a
            :class:`~nmpc_gym.models.Pendubot` with default parameters.
        tol: goal tolerance [rad].
        hold: how long the goal must be held [s].
        inputs: optional ``(T', nu)`` inputs applied during the trajectory, measured
            against ``model.u_min`` / ``model.u_max``.

    Returns:
        The :class:`EpisodeResult` fields ``success``, ``swingup_time`` (``None``
        without success), ``peak_dq1``, ``peak_dq2``, ``max_violation_dq1``,
        ``max_violation_dq2`` and ``max_input_violation`` (``None`` without ``inputs``).

    Raises:
        ValueError: for states that are not ``(T, nx)`` or a model without two
            state limits.
        TypeError: for a robot without a goal test (:func:`upright_test`).
    """
    if model is None:
        from nmpc_gym.models.pendubot import Pendubot

        model = Pendubot()
    X = np.asarray(states, dtype=float)
    if X.ndim != 2 or X.shape[1] != model.nx:
        raise ValueError(f"swingup_metrics: states must have shape (T, {model.nx}), got {X.shape}")
    det = UprightHold(model, dt, tol, hold)
    lim = model.state_limits
    if len(lim) != 2:
        raise ValueError(
            "swingup_metrics: reports two limited joint velocities (dq1, dq2); "
            f"{type(model).__name__}.state_limits has {len(lim)}"
        )
    for x in X:
        if det.update(x):
            break
    if len(X):
        peaks = np.abs(X[:, list(lim.idx)]).max(axis=0)
        viol = lim.violation(X).max(axis=0)
    else:
        peaks = viol = np.zeros(2)
    u_viol = None
    if inputs is not None:
        U = np.asarray(inputs, dtype=float).reshape(-1, model.nu)
        excess = np.maximum(np.maximum(model.u_min - U, U - model.u_max), 0.0)
        u_viol = float(excess.max()) if excess.size else 0.0
    return {
        "success": det.success,
        "swingup_time": det.swingup_time,
        "peak_dq1": float(peaks[0]),
        "peak_dq2": float(peaks[1]),
        "max_violation_dq1": float(viol[0]),
        "max_violation_dq2": float(viol[1]),
        "max_input_violation": u_viol,
    }


def evaluate_swingup(
    policy: Callable[[np.ndarray], Any],
    env: gym.Env | str = "nmpc_gym/Pendubot-v0",
    n_episodes: int = 20,
    seed: int = 10_000,
    env_kwargs: Mapping[str, Any] | None = None,
    tol: float = TOL,
    hold: float = HOLD,
    max_steps: int | None = None,
    state_feedback: bool = False,
) -> SwingUpEvaluation:
    """Run ``n_episodes`` seeded episodes of ``policy`` and measure the swing-up.

    Args:
        policy: callable ``obs -> action`` in the action space of ``env`` (for an env
            wrapped in ``RescaleAction`` that is the normalised action).
        env: a swing-up env (possibly wrapped; its unwrapped env has ``model`` and
            ``state``) or an env id made with ``env_kwargs``.
        n_episodes: number of episodes; episode ``i`` is reset with ``seed + i``, so
            the initial states are reproducible and identical across policies.
        seed: first reset seed.
        env_kwargs: keyword arguments of ``gym.make`` when ``env`` is an id.
        tol: goal tolerance [rad].
        hold: hold time [s] required for success.
        max_steps: cut episodes after this many steps (default: the env's time limit).
        state_feedback: call ``policy(raw_state)`` instead of ``policy(obs)`` (e.g. a
            :class:`~nmpc_gym.policies.SwitchingController`); a ``reset()`` method of
            the policy is called at every episode start.

    Returns:
        The aggregate :class:`SwingUpEvaluation` (limits: the env model's).

    Raises:
        TypeError: for an env without a model and state, or a robot without a goal test.
    """
    own = isinstance(env, str)
    if own:
        env = gym.make(env, **dict(env_kwargs or {}))
    try:
        base = env.unwrapped
        model = getattr(base, "model", None)
        if not isinstance(model, Model) or not hasattr(base, "state"):
            raise TypeError(
                "evaluate_swingup needs an env whose unwrapped env has a `model` and a "
                f"`state`, got {type(base).__name__}"
            )
        upright_test(model)  # fail before running episodes
        dt = float(base.dt)
        reset = getattr(policy, "reset", None)
        t0 = time.perf_counter()
        results: list[EpisodeResult] = []
        for i in range(n_episodes):
            obs, _ = env.reset(seed=seed + i)
            if reset is not None:
                reset()
            states = [base.state]
            ret, n = 0.0, 0
            while True:
                act = policy(base.state) if state_feedback else policy(obs)
                obs, r, terminated, truncated, _ = env.step(act)
                states.append(base.state)
                ret += float(r)
                n += 1
                if terminated or truncated or (max_steps is not None and n >= max_steps):
                    break
            m = swingup_metrics(np.array(states), dt, model, tol, hold)
            results.append(EpisodeResult(seed=seed + i, episode_return=ret, length=n, **m))
    finally:
        if own:
            env.close()
    return SwingUpEvaluation.from_episodes(results, time.perf_counter() - t0)
