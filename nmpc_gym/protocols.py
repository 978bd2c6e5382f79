"""The interfaces that cross layers, written down once as :class:`typing.Protocol` s.

Generic code (the safety filter, the LQR, the policies' rollouts, the training
evaluation) talks to robots and policies only through these; each is checked once, at
the boundary where an object enters (``as_observation_map``, ``NMPCSafetyFilter``),
never by ``hasattr`` in a hot loop.

* :class:`ObservationMap` — raw state ``x`` -> an env's observation; an env exposes
  its own as ``env.unwrapped.observation_map`` and the policies roll out through it.
* :class:`StatePolicy` — a reference policy acting on raw states, with a rollout on a
  model (what the safety filter tracks in reference-policy mode).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np

__all__ = ["ObservationMap", "StatePolicy", "as_observation_map"]


@runtime_checkable
class ObservationMap(Protocol):
    """Raw state -> observation, as an env computes it.

    Attributes:
        size: length of the observation.
    """

    size: int

    def __call__(self, x: Sequence[float] | np.ndarray, dtype: Any = np.float32) -> np.ndarray:
        """The observation of ``x`` as a new array of ``dtype``."""
        ...

    def into(self, x: np.ndarray, out: np.ndarray) -> None:
        """Write the observation of ``x`` into ``out[:size]`` (no allocation)."""
        ...


@runtime_checkable
class StatePolicy(Protocol):
    """A policy on raw states that can roll itself out on a model."""

    def act_state(self, x: Sequence[float] | np.ndarray) -> np.ndarray:
        """The physical input for the raw state ``x``."""
        ...

    def rollout(
        self,
        x0: Sequence[float] | np.ndarray,
        n_steps: int,
        dt_policy: float | None = None,
        substeps: int | None = None,
        out: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(X, U)``: ``n_steps`` closed-loop steps of ``dt_policy`` from ``x0`` (ERK4)."""
        ...


class _CallableObservation:
    """An :class:`ObservationMap` around a plain ``x -> obs`` callable."""

    def __init__(self, fn: Callable[[np.ndarray], Any], size: int | None) -> None:
        self.fn = fn
        self.size = -1 if size is None else int(size)

    def __call__(self, x: Sequence[float] | np.ndarray, dtype: Any = np.float32) -> np.ndarray:
        return np.asarray(self.fn(np.asarray(x, dtype=float)), dtype=dtype).ravel()

    def into(self, x: np.ndarray, out: np.ndarray) -> None:
        o = self(x, np.float64)
        out[: o.size] = o

    def __repr__(self) -> str:
        return f"_CallableObservation({self.fn!r})"


def as_observation_map(obj: Any, size: int | None = None) -> ObservationMap | None:
    """``obj`` as an :class:`ObservationMap`: returned as is if it is one, a plain callable
    ``x -> obs`` is adapted, ``None`` stays ``None`` (the policy takes raw states).

    Raises:
        TypeError: if ``obj`` is neither ``None``, an observation map nor callable.
    """
    if obj is None or isinstance(obj, ObservationMap):
        return obj
    if callable(obj):
        return _CallableObservation(obj, size)
    raise TypeError(
        f"observe: expected an ObservationMap or a callable x -> obs, got {type(obj).__name__}"
    )
