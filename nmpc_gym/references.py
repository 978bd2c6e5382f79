"""Position references shared by the envs and the controllers (a leaf module: numpy only).

Two things live here because both the quadrotor envs (which may import only models and
leaf modules) and the controllers of :mod:`nmpc_gym.control` / :mod:`nmpc_gym.presets`
need them:

* :func:`position_reference` - the one normaliser of a position reference: a point
  ``(3,)``, a callable ``t -> (3,)`` (e.g. a :class:`~nmpc_gym.control.Trajectory` or a
  :class:`Helix`) or samples ``(T, 3)`` spaced ``dt``, made a :class:`PositionReference`
  ``t -> (3,)``; a callable is validated at every evaluation (a finite ``(3,)``
  position within :data:`MAX_POSITION`), points and samples once;
* :class:`Helix` - the helix of thesis sec. 5.5.5, its parameters stated once. The
  sampled version for controllers and files is :func:`nmpc_gym.control.helix`.

>>> ref = position_reference(Helix())
>>> [round(float(v), 3) for v in ref(0.0)]
[0.0, -0.3, 0.38]
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from nmpc_gym._validate import as_finite_float, as_vector

__all__ = ["MAX_POSITION", "Helix", "PositionReference", "helix_reference", "position_reference"]

#: Largest |coordinate| of a position reference [m]: far beyond any arena, small enough
#: that distances and their squares stay finite.
MAX_POSITION = 1e6


@dataclass(frozen=True)
class Helix:
    """The helix of thesis sec. 5.5.5 as a position reference ``t -> (x, y, z)`` [m].

    The thesis gives radius 0.3 m, start height 0.38 m and a climb of 2 mm per 15 ms
    control period; it does not give the angular rate (``period``: 5 s per turn, i.e.
    three turns in the 15 s of the experiment, 0.38 m/s tangential speed) nor the
    start angle (``start_angle = -pi/2``: the helix starts at ``center + (0, -r)``, so a
    vehicle hovering at ``(0, 0, 0.4)`` needs a 0.3 m entry - the infeasible-at-the-start
    reference of the thesis' second experiment).

    Attributes:
        radius: [m].
        z0: height at ``t = 0`` [m].
        climb_rate: vertical speed [m/s].
        period: duration of one turn [s].
        center: horizontal centre ``(x, y)`` [m].
        start_angle: angle at ``t = 0`` [rad], counter-clockwise from the x axis.

    Raises:
        ValueError: for a non-finite parameter, a negative radius or a period <= 0.
    """

    radius: float = 0.3
    z0: float = 0.38
    climb_rate: float = 0.002 / 0.015
    period: float = 5.0
    center: tuple[float, float] = (0.0, 0.0)
    start_angle: float = -math.pi / 2

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", (float(self.center[0]), float(self.center[1])))
        for name in ("radius", "z0", "climb_rate", "period", "start_angle"):
            v = float(getattr(self, name))
            if not math.isfinite(v):
                raise ValueError(f"Helix: {name} must be finite, got {v}")
            object.__setattr__(self, name, v)
        if not all(math.isfinite(c) for c in self.center):
            raise ValueError(f"Helix: center must be finite, got {self.center}")
        if self.radius < 0 or self.period <= 0:
            raise ValueError(
                f"Helix: need radius >= 0 and period > 0, got {self.radius}, {self.period}"
            )

    def __call__(self, t: float | np.ndarray) -> np.ndarray:
        """Position at time(s) ``t`` [s]: shape ``(3,)`` for a scalar, ``(T, 3)`` for ``(T,)``."""
        w = 2 * math.pi / self.period
        cx, cy = self.center
        if np.ndim(t) == 0:
            a = self.start_angle + w * float(t)
            return np.array(
                [
                    cx + self.radius * math.cos(a),
                    cy + self.radius * math.sin(a),
                    self.z0 + self.climb_rate * float(t),
                ]
            )
        ts = np.asarray(t, dtype=float)
        a = self.start_angle + w * ts
        return np.stack(
            [
                cx + self.radius * np.cos(a),
                cy + self.radius * np.sin(a),
                self.z0 + self.climb_rate * ts,
            ],
            axis=-1,
        )

    def as_dict(self) -> dict[str, Any]:
        """The parameters (for result files)."""
        return asdict(self)


def helix_reference(**params: Any) -> Helix:
    """The thesis helix :class:`Helix` as a callable ``t -> (3,)`` (``params`` override its
    fields; the env-side name of the same object)."""
    return Helix(**params)


class PositionReference:
    """A validated position reference ``t -> (3,)`` [m]; build it with :func:`position_reference`.

    Attributes:
        point: the fixed point ``(3,)`` (read-only), or ``None``.
        samples: the samples ``(T, 3)`` (read-only), or ``None``.
        dt: the samples' spacing [s], or ``None``.
        function: the wrapped callable, or ``None``.
    """

    __slots__ = ("_what", "dt", "function", "point", "samples")

    def __init__(
        self,
        point: np.ndarray | None = None,
        samples: np.ndarray | None = None,
        dt: float | None = None,
        function: Callable[[float], Any] | None = None,
        what: str = "reference",
    ) -> None:
        self.point, self.samples, self.dt, self.function = point, samples, dt, function
        self._what = what

    @property
    def is_constant(self) -> bool:
        """``True`` for a fixed point."""
        return self.point is not None

    def __call__(self, t: float) -> np.ndarray:
        """The reference position at time ``t`` [s] (samples: linear interpolation, last held).

        A fixed point returns the same read-only array every time (no copy).

        Raises:
            TypeError: if ``t`` is not a real number.
            ValueError: if ``t`` is not finite, or a wrapped callable returns something else
                than a finite ``(3,)`` position within :data:`MAX_POSITION` at ``t``.
        """
        if self.point is not None:
            return self.point
        if not (type(t) is float and -1e300 < t < 1e300):  # fast path: finite floats
            t = as_finite_float("t", t, where=self._what)
        if self.samples is not None:
            s = self.samples
            k = t / self.dt  # type: ignore[operator]
            i = int(k)
            if i >= len(s) - 1:
                return s[-1]
            a = k - i
            return s[i] if a == 0.0 else (1.0 - a) * s[i] + a * s[i + 1]
        if self.function is None:  # pragma: no cover - the constructor sets one of the three
            raise ValueError(f"{self._what}: empty PositionReference")
        return _finite_point(self.function(t), f"{self._what}({t:.6g})", copy=False)

    def __repr__(self) -> str:
        if self.point is not None:
            return f"PositionReference(point={self.point.tolist()})"
        if self.samples is not None:
            return f"PositionReference(samples={self.samples.shape}, dt={self.dt})"
        return f"PositionReference(function={self.function!r})"


def _finite_point(p: Any, what: str, copy: bool = True) -> np.ndarray:
    """``p`` as a finite ``(3,)`` float array within :data:`MAX_POSITION` (read-only if
    ``copy``); ``ValueError`` naming ``what`` otherwise (``TypeError`` for non-numbers)."""
    if type(p) is np.ndarray and p.shape == (3,) and p.dtype == np.float64:
        arr = p.copy() if copy else p  # fast path: what Trajectory / Helix return
        if not (-MAX_POSITION <= arr[0] <= MAX_POSITION and -MAX_POSITION <= arr[1] <= MAX_POSITION
                and -MAX_POSITION <= arr[2] <= MAX_POSITION):  # fmt: skip
            arr = as_vector(what, arr, 3, -MAX_POSITION, MAX_POSITION, labels=("x", "y", "z"))
    else:
        arr = as_vector(what, p, 3, -MAX_POSITION, MAX_POSITION, labels=("x", "y", "z"))
        arr = arr if arr.ndim == 1 and np.ndim(p) == 1 else _exact_shape(arr, p, what)
    if copy:
        arr.setflags(write=False)
    return arr


def _exact_shape(arr: np.ndarray, p: Any, what: str) -> np.ndarray:
    if np.shape(p) != (3,):
        raise ValueError(f"{what} must be a (3,) position, got shape {np.shape(p)}")
    return arr


def position_reference(
    reference: PositionReference | Sequence[float] | np.ndarray | Callable[[float], Any],
    dt: float | None = None,
    what: str = "reference",
) -> PositionReference:
    """Normalise a position reference to a :class:`PositionReference` ``t -> (3,)``.

    Args:
        reference: a point ``(3,)``; a callable ``t -> (3,)`` (a
            :class:`~nmpc_gym.control.Trajectory`, a :class:`Helix`, a function); samples
            ``(T, 3)`` spaced ``dt`` seconds; or a :class:`PositionReference` (returned as is).
        dt: spacing of samples [s] (required for samples, ignored otherwise).
        what: name used in error messages (e.g. ``"CrazyflieEnv: reference"``).

    Raises:
        ValueError: for anything else, non-finite values, samples without a positive
            ``dt``, or a callable whose value at ``t = 0`` is not a finite ``(3,)`` position.
    """
    if isinstance(reference, PositionReference):
        return reference
    if callable(reference):
        _finite_point(reference(0.0), f"{what}(0.0)")
        return PositionReference(function=reference, what=what)
    expected = f"{what} must be a (3,) point, a (T, 3) array or a callable t -> (3,)"
    if reference is None or isinstance(reference, str | bytes | dict):
        raise TypeError(f"{expected}, got {reference!r}")
    try:
        arr = np.array(reference, dtype=np.float64)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ValueError(f"{expected}, got {reference!r}") from exc
    if arr.shape == (3,):
        return PositionReference(point=_finite_point(arr, what), what=what)
    if arr.ndim == 2 and arr.shape[1] == 3 and arr.shape[0] >= 1:
        if not np.all(np.isfinite(arr)) or np.any(np.abs(arr) > MAX_POSITION):
            raise ValueError(f"{what}: samples must be finite and within +-{MAX_POSITION:g} m")
        if dt is None:
            raise ValueError(f"{what}: samples need a positive spacing dt, got None")
        dt = as_finite_float("dt", dt, 0.0, 1e6, lo_open=True, where=f"{what} samples")
        arr.setflags(write=False)
        return PositionReference(samples=arr, dt=float(dt), what=what)
    raise ValueError(
        f"{what} must be a (3,) point, a (T, 3) array or a callable t -> (3,), "
        f"got shape {arr.shape}"
    )
