"""Swing-up evaluation: success rate, peak joint velocities and time to swing up.

The success criterion is the one of the chapter-4 experiment as the package states
it everywhere: *both* Pendubot angles (wrapped) within ``tol`` = 0.1 rad of up-up,
held continuously for ``hold`` = 2 s at some point of the episode. The swing-up time
is the start of the first such interval.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

__all__ = ["EpisodeResult", "SwingUpEvaluation", "evaluate_swingup", "swingup_metrics"]


def _wrap(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


@dataclass
class EpisodeResult:
    """Figures of one evaluated episode.

    Attributes:
        seed: the ``reset(seed=...)`` of the episode.
        success: upright (both angles within ``tol``) held for ``hold`` seconds.
        swingup_time: start [s] of the first upright interval lasting ``hold``
            seconds, ``None`` without success.
        peak_dq1, peak_dq2: largest ``|dq1|``, ``|dq2|`` over the episode [rad/s].
        max_violation_dq1, max_violation_dq2: largest excess over the velocity
            limits ``dq_max`` [rad/s] (0 when respected).
        episode_return: sum of the env rewards.
        length: number of steps.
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


@dataclass
class SwingUpEvaluation:
    """Aggregate of :class:`EpisodeResult` over seeded episodes.

    Attributes:
        success_rate: fraction of successful episodes.
        n_episodes: number of episodes.
        mean_return: mean episode return.
        peak_dq1, peak_dq2: largest ``|dq|`` over all episodes [rad/s].
        median_peak_dq1, median_peak_dq2: median over episodes of the per-episode peak.
        max_violation_dq1, max_violation_dq2: largest excess over the velocity limits.
        median_swingup_time, max_swingup_time: over the successful episodes [s]
            (``None`` if none succeeded).
        wall_time: seconds the evaluation took.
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
    episodes: list[EpisodeResult] = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        """The aggregate figures without the per-episode list (JSON-ready)."""
        d = asdict(self)
        d.pop("episodes")
        return d

    def to_dict(self) -> dict[str, Any]:
        """Everything, JSON-ready."""
        return asdict(self)


def swingup_metrics(
    states: np.ndarray,
    dt: float,
    dq_max: np.ndarray | tuple[float, float] = (7.8, 5.0),
    tol: float = 0.1,
    hold: float = 2.0,
) -> dict[str, Any]:
    """Success, swing-up time and velocity peaks of one state trajectory.

    Args:
        states: array ``(T, 4)`` of Pendubot states ``(q1, q2, dq1, dq2)`` after each step
            (the initial state may be included as the first row).
        dt: time between rows [s].
        dq_max: joint-velocity limits [rad/s].
        tol: upright tolerance on both wrapped angles [rad].
        hold: how long the upright must be held [s].

    Returns:
        ``{"success", "swingup_time", "peak_dq1", "peak_dq2", "max_violation_dq1",
        "max_violation_dq2"}``.
    """
    states = np.asarray(states, dtype=float)
    if states.ndim != 2 or states.shape[1] != 4:
        raise ValueError(f"swingup_metrics: states must have shape (T, 4), got {states.shape}")
    up = (np.abs(_wrap(states[:, 0])) < tol) & (np.abs(_wrap(states[:, 1])) < tol)
    need = int(np.ceil(hold / dt - 1e-9))  # consecutive upright rows spanning `hold` seconds
    run, start, t_up = 0, 0, None
    for i, flag in enumerate(up):
        if flag:
            if run == 0:
                start = i
            run += 1
            if run > need:  # rows start..i span (run - 1) * dt >= hold
                t_up = start * dt
                break
        else:
            run = 0
    peaks = np.abs(states[:, 2:4]).max(axis=0) if len(states) else np.zeros(2)
    viol = np.maximum(peaks - np.asarray(dq_max, dtype=float), 0.0)
    return {
        "success": t_up is not None,
        "swingup_time": t_up,
        "peak_dq1": float(peaks[0]),
        "peak_dq2": float(peaks[1]),
        "max_violation_dq1": float(viol[0]),
        "max_violation_dq2": float(viol[1]),
    }


def evaluate_swingup(
    policy: Callable[[np.ndarray], Any],
    env: gym.Env | str = "nmpc_gym/Pendubot-v0",
    n_episodes: int = 20,
    seed: int = 10_000,
    env_kwargs: Mapping[str, Any] | None = None,
    tol: float = 0.1,
    hold: float = 2.0,
    max_steps: int | None = None,
    state_feedback: bool = False,
) -> SwingUpEvaluation:
    """Run ``n_episodes`` seeded episodes of ``policy`` and measure the swing-up.

    Args:
        policy: callable ``obs -> action`` in the action space of ``env`` (for an env
            wrapped in ``RescaleAction`` that is the normalised action).
        env: a Pendubot env (possibly wrapped) or an env id made with ``env_kwargs``.
        n_episodes: number of episodes; episode ``i`` is reset with ``seed + i``, so
            the initial states are reproducible and identical across policies.
        seed: first reset seed.
        env_kwargs: keyword arguments of ``gym.make`` when ``env`` is an id.
        tol: upright tolerance [rad] on both wrapped angles.
        hold: upright hold time [s] required for success.
        max_steps: cut episodes after this many steps (default: the env's time limit).
        state_feedback: call ``policy(raw_state)`` instead of ``policy(obs)`` (e.g. a
            :class:`~nmpc_gym.policies.SwitchingController`); a ``reset()`` method of
            the policy is called at every episode start.

    Returns:
        The aggregate :class:`SwingUpEvaluation`.
    """
    own = isinstance(env, str)
    if own:
        env = gym.make(env, **dict(env_kwargs or {}))
    base = env.unwrapped
    if not hasattr(base, "state") or getattr(base, "model", None) is None or base.model.nx != 4:
        raise TypeError(f"evaluate_swingup needs a Pendubot env, got {type(base).__name__}")
    dt = float(base.dt)
    dq_max = np.asarray(getattr(base, "dq_max", (7.8, 5.0)), dtype=float)
    t0 = time.perf_counter()
    results: list[EpisodeResult] = []
    try:
        for i in range(n_episodes):
            obs, _ = env.reset(seed=seed + i)
            if hasattr(policy, "reset"):
                policy.reset()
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
            m = swingup_metrics(np.array(states), dt, dq_max, tol, hold)
            results.append(EpisodeResult(seed=seed + i, episode_return=ret, length=n, **m))
    finally:
        if own:
            env.close()
    ok = [r.swingup_time for r in results if r.success]
    return SwingUpEvaluation(
        success_rate=float(np.mean([r.success for r in results])) if results else 0.0,
        n_episodes=len(results),
        mean_return=float(np.mean([r.episode_return for r in results])) if results else 0.0,
        peak_dq1=max((r.peak_dq1 for r in results), default=0.0),
        peak_dq2=max((r.peak_dq2 for r in results), default=0.0),
        median_peak_dq1=float(np.median([r.peak_dq1 for r in results])) if results else 0.0,
        median_peak_dq2=float(np.median([r.peak_dq2 for r in results])) if results else 0.0,
        max_violation_dq1=max((r.max_violation_dq1 for r in results), default=0.0),
        max_violation_dq2=max((r.max_violation_dq2 for r in results), default=0.0),
        median_swingup_time=float(np.median(ok)) if ok else None,
        max_swingup_time=float(np.max(ok)) if ok else None,
        wall_time=time.perf_counter() - t0,
        episodes=results,
    )
