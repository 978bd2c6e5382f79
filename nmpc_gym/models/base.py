"""Common machinery of the robot models: one symbolic source, everything derived.

Each robot writes its continuous-time dynamics ``xdot = f(x, u)`` exactly once,
as a CasADi SX expression (:meth:`Model._build`). From that single expression
this base class derives

* ``f``: the named :class:`casadi.Function` ``(x, u) -> xdot``;
* :meth:`Model.discretize`: the ERK4 map ``F(x, u)`` over one shooting interval
  with ``steps`` sub-steps (thesis sec. 2.2.1, lines 580-645);
* :meth:`Model.jacobians` / :meth:`Model.discrete_jacobians`: continuous and
  discrete Jacobians, built symbolically once;
* :meth:`Model.simulator`: a :class:`~nmpc_gym._casadi.BufferedFunction` of ``F``
  for sub-microsecond calls from numpy (used by the environments).

Nothing downstream (environments, NMPC, LQR, rollouts) writes the equations again.
"""

from __future__ import annotations

import dataclasses
import math
from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from functools import cached_property
from typing import Any, ClassVar

import casadi as ca
import numpy as np

from nmpc_gym._casadi import BufferedFunction

__all__ = ["Model", "StateLimits", "erk4", "wrap_angle"]

_TWO_PI = 2.0 * math.pi


def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    """Wrap angles to ``[-pi, pi)`` (floats stay floats; arrays are wrapped elementwise)."""
    if isinstance(a, float | int):
        return (a + math.pi) % _TWO_PI - math.pi
    return (np.asarray(a, dtype=float) + np.pi) % _TWO_PI - np.pi


@dataclasses.dataclass(frozen=True)
class StateLimits:
    """Operational state limits of a robot: ``lb <= x[idx] <= ub``.

    Not enforced by the dynamics (an env only reports them); controllers and safety
    filters enforce them, usually as soft constraints.

    Attributes:
        idx: indices of the bounded state components.
        lb, ub: the bounds, one per index (``-inf`` / ``inf`` for one-sided bounds).
    """

    idx: tuple[int, ...] = ()
    lb: tuple[float, ...] = ()
    ub: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if not (len(self.idx) == len(self.lb) == len(self.ub)):
            raise ValueError(
                f"StateLimits: idx, lb and ub need equal lengths, got "
                f"{len(self.idx)}, {len(self.lb)}, {len(self.ub)}"
            )
        for lo, hi in zip(self.lb, self.ub, strict=True):
            if math.isnan(lo) or math.isnan(hi) or lo > hi:
                raise ValueError(f"StateLimits: need lb <= ub, got lb={self.lb}, ub={self.ub}")

    def __len__(self) -> int:
        return len(self.idx)

    def violation(self, x: np.ndarray) -> np.ndarray:
        """``max(lb - x[idx], x[idx] - ub, 0)`` per bounded component (shape of ``x[..., idx]``)."""
        z = np.asarray(x, dtype=float)[..., list(self.idx)]
        return np.maximum(np.maximum(np.asarray(self.lb) - z, z - np.asarray(self.ub)), 0.0)


def erk4(f: ca.Function, x: ca.SX, u: ca.SX, dt: float | ca.SX, steps: int = 1) -> ca.SX:
    """Classic explicit Runge-Kutta 4 with ``steps`` equal sub-steps over ``dt``.

    Args:
        f: continuous dynamics ``(x, u) -> xdot``.
        x: state expression at the start of the interval.
        u: input, held constant over the interval (zero-order hold).
        dt: interval length in seconds (number or symbol).
        steps: number of equal sub-steps (>= 1).

    Returns:
        The state expression at the end of the interval.
    """
    if int(steps) != steps or steps < 1:
        raise ValueError(f"erk4: steps must be a positive integer, got {steps!r}")
    h = dt / steps
    for _ in range(int(steps)):
        k1 = f(x, u)
        k2 = f(x + h / 2 * k1, u)
        k3 = f(x + h / 2 * k2, u)
        k4 = f(x + h * k3, u)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


class Model(ABC):
    """Base class of a robot model with symbolic CasADi dynamics.

    Subclasses set the class attributes and implement :meth:`_build`, returning the
    state derivative as an SX expression of ``self.x`` and ``self.u``.

    Attributes:
        name: short identifier of the robot.
        nx, nu: state and input dimensions.
        state_names, input_names: labels (with units) of each component.
        u_min, u_max: physical actuator limits (numpy, in the model's input units).
        params: the frozen parameter dataclass the model was built from.
        x, u: the CasADi SX symbols of state and input.
        f_expl_expr: the SX expression of the continuous dynamics (acados naming).
        f: ``casadi.Function("f", [x, u], [xdot], ["x", "u"], ["xdot"])``.
    """

    name: ClassVar[str] = "model"
    nx: ClassVar[int]
    nu: ClassVar[int]
    state_names: ClassVar[tuple[str, ...]]
    input_names: ClassVar[tuple[str, ...]]
    params_cls: ClassVar[type]

    def __init__(self, params: Any = None, **overrides: Any) -> None:
        self.params = self.make_params(params, **overrides)
        self.x = ca.SX.sym("x", self.nx)
        self.u = ca.SX.sym("u", self.nu)
        self.f_expl_expr = self._build(self.x, self.u)
        self.f = ca.Function(
            "f_" + self.name, [self.x, self.u], [self.f_expl_expr], ["x", "u"], ["xdot"]
        )
        self._F_cache: dict[tuple[float, int], ca.Function] = {}
        self._sim_cache: dict[tuple[float, int], BufferedFunction] = {}

    @classmethod
    def make_params(cls, params: Any = None, **overrides: Any) -> Any:
        """The robot's parameter dataclass from ``None`` (defaults), an instance or a plain
        mapping (e.g. parsed JSON), with ``overrides`` applied (``None`` values are ignored).

        Raises:
            TypeError: if ``params`` is of another type.
            ValueError: for unknown parameter names or invalid values.
        """
        where = cls.__name__
        names = {f.name for f in dataclasses.fields(cls.params_cls)}
        if isinstance(params, Mapping):
            params = {**params}
            overrides = {**params, **{k: v for k, v in overrides.items() if v is not None}}
            params = None
        if params is None:
            params = cls.params_cls()
        if not isinstance(params, cls.params_cls):
            raise TypeError(
                f"{where}: params must be a {cls.params_cls.__name__} or a mapping of its "
                f"fields, got {type(params).__name__}"
            )
        overrides = {k: v for k, v in overrides.items() if v is not None}
        unknown = sorted(set(overrides) - names)
        if unknown:
            raise ValueError(f"{where}: unknown parameter(s) {unknown}; known: {sorted(names)}")
        return dataclasses.replace(params, **overrides) if overrides else params

    # -- to be provided by each robot ------------------------------------------------
    @abstractmethod
    def _build(self, x: ca.SX, u: ca.SX) -> ca.SX:
        """The continuous dynamics ``xdot`` as an SX expression of ``x`` and ``u``."""

    @property
    @abstractmethod
    def u_min(self) -> np.ndarray:
        """Lower actuator limit (numpy copy)."""

    @property
    @abstractmethod
    def u_max(self) -> np.ndarray:
        """Upper actuator limit (numpy copy)."""

    @property
    def state_limits(self) -> StateLimits:
        """Operational state limits from the parameters (none by default)."""
        return StateLimits()

    @abstractmethod
    def equilibrium(self) -> tuple[np.ndarray, np.ndarray]:
        """The robot's default operating point ``(x_eq, u_eq)``, an equilibrium of ``f``.

        Called without arguments by generic code (LQR, predictors, demos); robots may
        accept optional arguments (``Pendubot.equilibrium("down-down")``,
        ``Crazyflie.equilibrium(position)``).
        """

    # -- derived -----------------------------------------------------------------------
    def discretize(self, dt: float, steps: int = 1) -> ca.Function:
        """ERK4 discretisation ``F(x, u) -> x_next`` over ``dt`` with ``steps`` sub-steps.

        Thesis sec. 2.2.1: one ERK4 integration per shooting interval. Cached per
        ``(dt, steps)``.
        """
        dt = float(dt)
        if not np.isfinite(dt) or dt <= 0:
            raise ValueError(f"{self.name}.discretize: dt must be positive and finite, got {dt}")
        key = (dt, int(steps))
        if key not in self._F_cache:
            xn = erk4(self.f, self.x, self.u, dt, steps)
            self._F_cache[key] = ca.Function(
                f"F_{self.name}", [self.x, self.u], [xn], ["x", "u"], ["x_next"]
            )
        return self._F_cache[key]

    def simulator(self, dt: float, steps: int = 1) -> BufferedFunction:
        """A buffered (fast, numpy) evaluation of :meth:`discretize`; outputs are views."""
        key = (float(dt), int(steps))
        if key not in self._sim_cache:
            self._sim_cache[key] = BufferedFunction(self.discretize(dt, steps))
        return self._sim_cache[key]

    @cached_property
    def jacobians(self) -> ca.Function:
        """``(x, u) -> (A, B)`` with ``A = df/dx``, ``B = df/du`` (continuous time)."""
        A = ca.jacobian(self.f_expl_expr, self.x)
        B = ca.jacobian(self.f_expl_expr, self.u)
        return ca.Function(f"jac_{self.name}", [self.x, self.u], [A, B], ["x", "u"], ["A", "B"])

    def discrete_jacobians(self, dt: float, steps: int = 1) -> ca.Function:
        """``(x, u) -> (x_next, A_d, B_d)``: ERK4 map and its exact sensitivities."""
        F = self.discretize(dt, steps)
        xn = F(self.x, self.u)
        return ca.Function(
            f"dF_{self.name}",
            [self.x, self.u],
            [xn, ca.jacobian(xn, self.x), ca.jacobian(xn, self.u)],
            ["x", "u"],
            ["x_next", "A", "B"],
        )

    def linearize(self, x: Sequence[float], u: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
        """Continuous-time ``(A, B)`` at ``(x, u)`` as numpy arrays."""
        A, B = self.jacobians(self.check_state(x), self.check_input(u))
        return np.array(A), np.array(B)

    def xdot(self, x: Sequence[float], u: Sequence[float]) -> np.ndarray:
        """Evaluate ``f`` at one point (numpy in, numpy out; not for hot loops)."""
        return np.array(self.f(self.check_state(x), self.check_input(u))).ravel()

    def check_state(self, x: Any, what: str = "state") -> np.ndarray:
        """Return ``x`` as a float array of shape ``(nx,)`` or raise ``ValueError``."""
        return _check_vector(x, self.nx, f"{self.name} {what}")

    def check_input(self, u: Any, what: str = "input") -> np.ndarray:
        """Return ``u`` as a float array of shape ``(nu,)`` or raise ``ValueError``."""
        return _check_vector(u, self.nu, f"{self.name} {what}")

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.params!r})"


def _check_vector(v: Any, n: int, what: str) -> np.ndarray:
    try:
        arr = np.asarray(v, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what}: expected {n} numbers, got {v!r}") from exc
    if arr.size != n or (arr.ndim > 1 and arr.squeeze().ndim > 1):
        raise ValueError(f"{what}: expected shape ({n},), got shape {arr.shape}")
    arr = arr.reshape(n)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what}: must be finite, got {arr.tolist()}")
    return arr
