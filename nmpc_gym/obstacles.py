"""Obstacles and their predictions over a horizon (thesis ch. 6), a leaf module.

The obstacles of ch. 6 are point masses with a clearance: static spheres and balls
in ballistic flight. This module holds the one source of their kinematics — the
envs (:mod:`nmpc_gym.envs.obstacles`) simulate with it, the controllers predict with it:

* :class:`ObstacleSet` — the state of every obstacle at one instant: centres
  ``(M, 3)`` [m], velocities ``(M, 3)`` [m/s], radii ``(M,)`` [m] and whether each is
  present (``active``: thrown and not yet landed, for balls). ``info["obstacles"]`` of
  the obstacle envs.
* :func:`ballistic` — free flight under gravity, ``o(t) = o + v t - g t^2 / 2 e_z``.
* Predictors ``predict(obstacles, times) -> (len(times), M_active, 3)``: the active
  obstacles' centres at ``times`` from now: :class:`StaticPredictor` (hold),
  :class:`BallisticPredictor` (free flight, exact for the env's balls, also between
  the nodes) and :class:`CallablePredictor` (any user function).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

__all__ = [
    "BallisticPredictor",
    "CallablePredictor",
    "ObstacleSet",
    "Predictor",
    "StaticPredictor",
    "ballistic",
]


def ballistic(centre: Any, velocity: Any, t: Any, g: float) -> np.ndarray:
    """Centres of balls in free flight after ``t`` [s]: ``o + v t - (0, 0, g t^2 / 2)``.

    Args:
        centre, velocity: ``(..., 3)`` [m], [m/s].
        t: times ``(T,)`` or a scalar [s].
        g: gravitational acceleration [m/s^2] (the model's ``params.g``).

    Returns:
        ``(T, ..., 3)`` for an array ``t``, ``(..., 3)`` for a scalar.
    """
    o = np.asarray(centre, dtype=float)
    v = np.asarray(velocity, dtype=float)
    ts = np.asarray(t, dtype=float)
    shape = ts.shape + (1,) * o.ndim
    tt = ts.reshape(shape)
    out = o + v * tt
    out[..., 2] -= 0.5 * g * tt[..., 0] ** 2
    return out


@dataclass
class ObstacleSet:
    """The obstacles at one instant (copies; ``info["obstacles"]`` of the obstacle envs).

    Attributes:
        centre: ``(M, 3)`` centres [m] (inertial, z up).
        velocity: ``(M, 3)`` velocities [m/s].
        radius: ``(M,)`` radii [m].
        active: ``(M,)`` which obstacles are present (a ball not thrown yet or landed is
            not); predictors return the active ones, in order.
        ballistic: ``(M,)`` which obstacles are in free flight (gravity acts on them;
            a static or actuated obstacle is not). Default: none.
    """

    centre: np.ndarray
    velocity: np.ndarray = field(default=None)  # type: ignore[assignment]
    radius: np.ndarray = field(default=None)  # type: ignore[assignment]
    active: np.ndarray = field(default=None)  # type: ignore[assignment]
    ballistic: np.ndarray = field(default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        c = np.array(self.centre, dtype=float).reshape(-1, 3)
        M = c.shape[0]
        self.centre = c
        self.velocity = (
            np.zeros((M, 3)) if self.velocity is None else np.array(self.velocity, float)
        ).reshape(M, 3)
        self.radius = (
            np.zeros(M) if self.radius is None else np.broadcast_to(self.radius, (M,)).astype(float)
        )
        self.active = (
            np.ones(M, bool)
            if self.active is None
            else np.broadcast_to(self.active, (M,)).astype(bool)
        )
        self.ballistic = (
            np.zeros(M, bool)
            if self.ballistic is None
            else np.broadcast_to(self.ballistic, (M,)).astype(bool)
        )

    def __len__(self) -> int:
        return self.centre.shape[0]

    @property
    def n_active(self) -> int:
        """Number of obstacles present."""
        return int(self.active.sum())

    def as_dict(self) -> dict[str, list[Any]]:
        """JSON-ready lists."""
        return {
            "centre": self.centre.tolist(),
            "velocity": self.velocity.tolist(),
            "radius": self.radius.tolist(),
            "active": self.active.tolist(),
            "ballistic": self.ballistic.tolist(),
        }


@runtime_checkable
class Predictor(Protocol):
    """``predict(obstacles, times) -> (len(times), M_active, 3)``: predicted centres."""

    def __call__(self, obstacles: ObstacleSet, times: np.ndarray) -> np.ndarray: ...


class StaticPredictor:
    """Obstacles stay where they are (the clutter of Fig. 6.5)."""

    def __call__(self, obstacles: ObstacleSet, times: Any) -> np.ndarray:
        ts = np.asarray(times, dtype=float).reshape(-1)
        c = obstacles.centre[obstacles.active]
        return np.broadcast_to(c, (ts.size, *c.shape)).copy()


class BallisticPredictor:
    """Free flight under gravity from the current centre and velocity (sec. 6.4.3:
    "the obstacle's movement between two shooting nodes is ballistic") for the
    obstacles flagged ``ballistic``; the others move on with constant velocity (a
    static sphere stays put).

    Args:
        g: gravitational acceleration [m/s^2] (read it from the model, ``params.g``).
    """

    def __init__(self, g: float) -> None:
        if not (np.isfinite(g) and g >= 0):
            raise ValueError(f"BallisticPredictor: g must be finite and >= 0, got {g!r}")
        self.g = float(g)

    def __call__(self, obstacles: ObstacleSet, times: Any) -> np.ndarray:
        ts = np.asarray(times, dtype=float).reshape(-1)
        a = obstacles.active
        out = ballistic(obstacles.centre[a], obstacles.velocity[a], ts, 0.0)
        free = obstacles.ballistic[a]
        out[:, free, 2] -= 0.5 * self.g * ts[:, None] ** 2
        return out


class CallablePredictor:
    """A user predictor ``fn(obstacles, times) -> (len(times), M_active, 3)``, shape-checked."""

    def __init__(self, fn: Callable[[ObstacleSet, np.ndarray], Any]) -> None:
        if not callable(fn):
            raise TypeError(f"CallablePredictor: expected a callable, got {type(fn).__name__}")
        self.fn = fn

    def __call__(self, obstacles: ObstacleSet, times: Any) -> np.ndarray:
        ts = np.asarray(times, dtype=float).reshape(-1)
        out = np.asarray(self.fn(obstacles, ts), dtype=float)
        expected = (ts.size, obstacles.n_active, 3)
        if out.shape != expected:
            raise ValueError(
                f"CallablePredictor: the predictor returned shape {out.shape}, expected {expected}"
            )
        return out
