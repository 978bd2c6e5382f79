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
  for sub-microsecond calls from numpy.

The same ``_build`` also yields the *parametric* form, with the dynamics parameters
as a CasADi input ``p`` instead of numbers (:attr:`Model.param_names` lists them,
:meth:`Model.param_vector` fills ``p`` from a parameter dataclass):

* :attr:`Model.f_p`: ``(x, u, p) -> xdot``;
* :meth:`Model.discretize_p` / :meth:`Model.simulator_p`: the ERK4 map ``F(x, u, p)``
  and a buffered evaluation of it (the environments simulate through it, so domain
  randomisation changes ``p``, not the CasADi graph).

These are built once per robot class, not per instance. Their numbers equal those of
a model built with the same parameters up to rounding (tested to 1e-15 relative).

Nothing downstream (environments, NMPC, LQR, rollouts) writes the equations again.
"""

from __future__ import annotations

import dataclasses
import inspect
import math
from abc import ABC, abstractmethod
from collections.abc import Iterable, Mapping, Sequence
from functools import cache, cached_property
from typing import Any, ClassVar

import casadi as ca
import numpy as np

from nmpc_gym._casadi import BufferedFunction
from nmpc_gym._rebuild import Rebuildable
from nmpc_gym._validate import as_finite_float, as_int, as_vector

__all__ = [
    "ERK4_STABILITY_REAL",
    "MAX_SUBSTEPS",
    "Model",
    "StateLimits",
    "SymbolicParams",
    "check_param_fields",
    "erk4",
    "is_symbolic",
    "wrap_angle",
]

_TWO_PI = 2.0 * math.pi

#: ERK4's stability limit on the negative real axis: ``lambda h`` real is stable iff
#: ``-ERK4_STABILITY_REAL <= lambda h <= 0``. It is the real root ``z = -2.78529...`` of
#: ``|R(z)| = 1`` with ``R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24``; there ``R(z) = +1``, so
#: ``z^3 + 4 z^2 + 12 z + 24 = 0`` (``R`` stays above 0.27 on the real axis, never -1).
ERK4_STABILITY_REAL = 2.785293563405282

#: Largest number of ERK4 sub-steps per interval accepted anywhere: the map is unrolled
#: into one CasADi graph, so this bounds the build (1000 Crazyflie sub-steps: about 11 s).
MAX_SUBSTEPS = 1000
#: Longest interval [s] accepted by :meth:`Model.discretize` and the envs' ``dt``.
MAX_DT = 10.0


#: Range of a parameter that must be positive / may be 0: wide enough for any robot in SI
#: units, narrow enough that products of a few parameters and states stay finite.
PARAM_RANGE_POSITIVE = (1e-12, 1e12)
PARAM_RANGE_NONNEG = (0.0, 1e12)


def check_param_fields(
    obj: Any,
    positive: Iterable[str] = (),
    nonneg: Iterable[str] = (),
    ranges: Mapping[str, tuple[float, float]] | None = None,
) -> None:
    """Validate numeric fields of a frozen parameter dataclass (in ``__post_init__``) and
    store them as Python floats: ``positive`` in :data:`PARAM_RANGE_POSITIVE`, ``nonneg``
    in :data:`PARAM_RANGE_NONNEG`, ``ranges`` in their own ``(lo, hi)``.

    Raises:
        TypeError: for a non-number (naming ``Class.field``).
        ValueError: for a non-finite or out-of-range value (naming it and the range).
    """
    where = type(obj).__name__
    spec = [(n, PARAM_RANGE_POSITIVE) for n in positive]
    spec += [(n, PARAM_RANGE_NONNEG) for n in nonneg]
    spec += list((ranges or {}).items())
    for name, (lo, hi) in spec:
        v = as_finite_float(name, getattr(obj, name), lo, hi, where=where)
        object.__setattr__(obj, name, v)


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


def erk4(
    f: ca.Function,
    x: ca.SX,
    u: ca.SX,
    dt: float | ca.SX,
    steps: int = 1,
    p: ca.SX | None = None,
) -> ca.SX:
    """Classic explicit Runge-Kutta 4 with ``steps`` equal sub-steps over ``dt``.

    Args:
        f: continuous dynamics ``(x, u) -> xdot``, or ``(x, u, p) -> xdot`` with ``p``.
        x: state expression at the start of the interval.
        u: input, held constant over the interval (zero-order hold).
        dt: interval length in seconds (number or symbol).
        steps: number of equal sub-steps (>= 1).
        p: parameters passed as ``f``'s third argument, held constant (``None``: ``f``
            takes two arguments).

    Returns:
        The state expression at the end of the interval.
    """
    steps = as_int("steps", steps, 1, MAX_SUBSTEPS, where="erk4")
    rhs = f if p is None else (lambda x_, u_: f(x_, u_, p))
    h = dt / steps
    for _ in range(int(steps)):
        k1 = rhs(x, u)
        k2 = rhs(x + h / 2 * k1, u)
        k3 = rhs(x + h / 2 * k2, u)
        k4 = rhs(x + h * k3, u)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


class SymbolicParams:
    """Stand-in for a parameter dataclass inside :meth:`Model._build`: each dynamics
    parameter (``param_names``) is the matching SX element of the parameter vector ``p``.

    Reading any other field raises ``AttributeError``: a field that ``_build`` uses
    must be listed in ``param_names`` (the parametric build is how that is checked).
    """

    def __init__(
        self, owner: str, names: Sequence[str], p: ca.SX, zeros: frozenset[str] = frozenset()
    ) -> None:
        self._owner = owner
        self._index = {n: i for i, n in enumerate(names)}
        self._p = p
        self._zeros = zeros

    def __getattr__(self, name: str) -> ca.SX | float:
        if name.startswith("_"):
            raise AttributeError(name)
        if name in self._zeros:
            return 0.0
        try:
            return self._p[self._index[name]]
        except KeyError:
            raise AttributeError(
                f"{self._owner}._build reads {name!r}, which is not in {self._owner}.param_names "
                f"{tuple(self._index)}: add it there (or keep it out of the dynamics)"
            ) from None


def is_symbolic(v: Any) -> bool:
    """True for CasADi symbols/expressions (the parametric build), False for numbers."""
    return isinstance(v, ca.SX | ca.MX)


@dataclasses.dataclass
class _Parametric:
    """The parametric functions of one robot class (built once, shared by its instances)."""

    x: ca.SX
    u: ca.SX
    p: ca.SX
    expr: ca.SX
    f_p: ca.Function
    F: dict[tuple[float, int], ca.Function] = dataclasses.field(default_factory=dict)


_PARAMETRIC: dict[tuple[type, frozenset[str]], _Parametric] = {}

_cse = getattr(ca, "cse", lambda e: e)  # merges the copies of p-only terms ERK4 makes


@cache
def _legacy_build(cls: type) -> bool:
    """Whether ``cls._build`` is the older ``_build(x, u)`` (reads ``self.params``)."""
    return len(inspect.signature(cls._build).parameters) == 3  # self, x, u


class Model(Rebuildable, ABC):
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
        param_names: the parameter fields that enter the dynamics, in the order of the
            parametric form's vector ``p`` (:meth:`param_vector`). Every numeric field
            that ``_build`` reads must be listed (the parametric build fails otherwise);
            actuator and operational limits (``u_max``, ``omega_max``, ...) and
            render-only fields are not in ``p``.
    """

    name: ClassVar[str] = "model"
    nx: ClassVar[int]
    nu: ClassVar[int]
    state_names: ClassVar[tuple[str, ...]]
    input_names: ClassVar[tuple[str, ...]]
    params_cls: ClassVar[type]
    param_names: ClassVar[tuple[str, ...]] = ()
    #: Valid range ``(lo, hi)`` of each state component, in state order (``None``: any
    #: finite value). Not an operational limit (see :attr:`state_limits`) but the box in
    #: which the model means something and its ERK4 map cannot overflow; states outside
    #: it are rejected by :meth:`check_state` (env resets, predictors), and an env whose
    #: plant leaves it ends the episode (``info["state_out_of_range"]``).
    STATE_RANGE: ClassVar[tuple[tuple[float, float], ...] | None] = None

    def __init__(self, params: Any = None, **overrides: Any) -> None:
        self.params = self.make_params(params, **overrides)
        self.x = ca.SX.sym("x", self.nx)
        self.u = ca.SX.sym("u", self.nu)
        if _legacy_build(type(self)):
            self.f_expl_expr = self._build(self.x, self.u)  # type: ignore[call-arg]
        else:
            self.f_expl_expr = self._build(self.x, self.u, self.params)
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
    def _build(self, x: ca.SX, u: ca.SX, p: Any) -> ca.SX:
        """The continuous dynamics ``xdot`` as an SX expression of ``x``, ``u`` and ``p``.

        ``p`` is either the parameter dataclass (numbers: the model's own ``f``) or a
        :class:`SymbolicParams` (SX elements: the parametric ``f_p``); the same code
        serves both, so it must read parameters from ``p`` only, never ``self.params``.
        Branches on parameter values need :func:`is_symbolic` (and must then give the
        same numbers symbolically).

        (A robot may still define the older ``_build(x, u)`` reading ``self.params``; it
        then has no parametric form, and envs build a model per parameter set.)
        """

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

    @property
    def state_range(self) -> tuple[np.ndarray, np.ndarray]:
        """``(lo, hi)``: the valid range of each state component (:attr:`STATE_RANGE`;
        ``(-inf, inf)`` where none is defined), new arrays of shape ``(nx,)``."""
        if self.STATE_RANGE is None:
            return np.full(self.nx, -np.inf), np.full(self.nx, np.inf)
        r = np.array(self.STATE_RANGE, dtype=np.float64)
        return r[:, 0].copy(), r[:, 1].copy()

    def in_state_range(self, x: np.ndarray) -> bool:
        """Whether ``x`` (shape ``(nx,)``) is finite and inside :attr:`state_range`."""
        lo, hi = self._range_arrays
        return bool(np.all((x >= lo) & (x <= hi))) and self._extra_state_ok(x)

    @cached_property
    def _range_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        return self.state_range

    @cached_property
    def state_valid(self) -> ca.Function:
        """``(x) -> 1`` if ``x`` is finite and valid (:meth:`in_state_range`), else ``0``
        (NaN compares false), as a CasADi function: the envs evaluate it in the same call
        as the step."""
        x = ca.SX.sym("x", self.nx)
        lo, hi = self._range_arrays
        ok = ca.SX(1)
        for i in range(self.nx):
            # x - x == 0 is false for inf and NaN: finiteness even without a range
            ok = ca.logic_and(ok, x[i] - x[i] == 0)
            if np.isfinite(lo[i]):
                ok = ca.logic_and(ok, x[i] >= lo[i])
            if np.isfinite(hi[i]):
                ok = ca.logic_and(ok, x[i] <= hi[i])
        extra = self._extra_state_ok_sx(x)
        if extra is not None:
            ok = ca.logic_and(ok, extra)
        return ca.Function(f"valid_{self.name}", [x], [ok], ["x"], ["valid"])

    def _extra_state_ok_sx(self, x: ca.SX) -> ca.SX | None:
        """:meth:`_extra_state_ok` as an SX expression (``None``: no extra condition)."""
        return None

    def _extra_state_ok(self, x: np.ndarray) -> bool:
        """Model-specific validity beyond the box (e.g. a quaternion's norm)."""
        return True

    def _extra_state_error(self, x: np.ndarray) -> str:
        """Why :meth:`_extra_state_ok` fails (a message), for :meth:`check_state`."""
        return "invalid state"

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
        dt = as_finite_float("dt", dt, 0.0, MAX_DT, lo_open=True, where=f"{self.name}.discretize")
        steps = as_int("steps", steps, 1, MAX_SUBSTEPS, where=f"{self.name}.discretize")
        key = (dt, steps)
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

    # -- parametric form (parameters as a CasADi input) -----------------------------------
    @property
    def has_parametric_form(self) -> bool:
        """False only for robots with the older ``_build(x, u)`` (no ``p``)."""
        return not _legacy_build(type(self))

    @property
    def n_params(self) -> int:
        """Length of the parameter vector ``p`` of the parametric form."""
        return len(self.param_names)

    def param_vector(self, params: Any = None) -> np.ndarray:
        """The parameter vector ``p`` (order :attr:`param_names`) of ``params``.

        Args:
            params: a parameter dataclass of this robot or a mapping of its fields
                (:meth:`make_params`); ``None``: the model's own :attr:`params`.
        """
        if params is None:
            params = self.params
        elif type(params) is not self.params_cls:
            params = self.make_params(params)
        return np.array([getattr(params, n) for n in self.param_names], dtype=np.float64)

    def _parametric(self, zeros: Iterable[str] = ()) -> _Parametric:
        cls = type(self)
        zeros = frozenset(zeros)
        par = _PARAMETRIC.get((cls, zeros))
        if par is None:
            if _legacy_build(cls):
                raise TypeError(
                    f"{cls.__name__} has no parametric form: its _build(x, u) reads self.params; "
                    f"write _build(x, u, p) reading p and list the fields in param_names"
                )
            fields = {f.name for f in dataclasses.fields(cls.params_cls)}
            unknown = [n for n in cls.param_names if n not in fields]
            if unknown or len(set(cls.param_names)) != len(cls.param_names):
                raise TypeError(
                    f"{cls.__name__}.param_names {cls.param_names} must be distinct fields of "
                    f"{cls.params_cls.__name__} (unknown: {unknown})"
                )
            if not zeros <= set(cls.param_names):
                raise ValueError(
                    f"{cls.__name__}: zeros {sorted(zeros - set(cls.param_names))} are not in "
                    f"param_names {cls.param_names}"
                )
            x = ca.SX.sym("x", self.nx)
            u = ca.SX.sym("u", self.nu)
            p = ca.SX.sym("p", len(cls.param_names))
            expr = self._build(x, u, SymbolicParams(cls.__name__, cls.param_names, p, zeros))
            f_p = ca.Function(f"f_{self.name}_p", [x, u, p], [expr], ["x", "u", "p"], ["xdot"])
            par = _PARAMETRIC[(cls, zeros)] = _Parametric(x, u, p, expr, f_p)
        return par

    @property
    def f_p(self) -> ca.Function:
        """``(x, u, p) -> xdot``: the dynamics with the parameters as an input ``p``.

        Built once per robot class from the same :meth:`_build` as :attr:`f`;
        ``f_p(x, u, model.param_vector(params))`` equals ``type(model)(params).f(x, u)``.
        """
        return self._parametric().f_p

    def discretize_p(self, dt: float, steps: int = 1, zeros: Iterable[str] = ()) -> ca.Function:
        """ERK4 map ``F(x, u, p) -> x_next`` of :attr:`f_p`: the parametric :meth:`discretize`.

        Args:
            dt, steps: as for :meth:`discretize`.
            zeros: parameters built as the number 0 (their entries of ``p`` are then
                ignored): terms they multiply drop out, like in a model built with them
                0 (e.g. the Pendubot's friction), which makes the map cheaper. Use it
                for parameters that stay 0 (the zeros of a :meth:`param_vector`).

        Cached per robot class, ``zeros`` and ``(dt, steps)``.
        """
        where = f"{self.name}.discretize_p"
        dt = as_finite_float("dt", dt, 0.0, MAX_DT, lo_open=True, where=where)
        steps = as_int("steps", steps, 1, MAX_SUBSTEPS, where=where)
        par = self._parametric(zeros)
        key = (dt, steps)
        if key not in par.F:
            xn = _cse(erk4(par.f_p, par.x, par.u, dt, steps, p=par.p))
            par.F[key] = ca.Function(
                f"F_{self.name}_p", [par.x, par.u, par.p], [xn], ["x", "u", "p"], ["x_next"]
            )
        return par.F[key]

    def simulator_p(
        self, dt: float, steps: int = 1, params: Any = None, zeros: Iterable[str] = ()
    ) -> BufferedFunction:
        """A *new* buffered evaluation of :meth:`discretize_p` (its buffers are the caller's).

        ``args[2]`` holds ``p``, preset to :meth:`param_vector` of ``params``; it keeps
        its value between calls, so ``sim.args[2][:] = p`` once re-parametrises it and
        ``sim.args[0][:] = x; sim.args[1][:] = u; sim.eval()`` then steps.
        """
        sim = BufferedFunction(self.discretize_p(dt, steps, zeros))
        sim.args[2][:] = self.param_vector(params)
        return sim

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

    def check_state(self, x: Any, what: str = "state", *, in_range: bool = True) -> np.ndarray:
        """Return ``x`` as a new float array of shape ``(nx,)``.

        Args:
            x: the state.
            what: its name in error messages.
            in_range: also require :attr:`state_range` (and model-specific validity such
                as a quaternion's norm).

        Raises:
            TypeError: for a non-numeric ``x`` (a string, a mapping, ``None``).
            ValueError: for a wrong shape, non-finite entries or, with ``in_range``, a
                component outside :attr:`state_range` (naming it and the range).
        """
        if in_range:
            lo, hi = self._range_arrays
            arr = as_vector(what, x, self.nx, lo, hi, where=self.name, labels=self.state_names)
            if not self._extra_state_ok(arr):
                raise ValueError(f"{self.name}: {what}: {self._extra_state_error(arr)}")
            return arr
        return as_vector(what, x, self.nx, where=self.name)

    def check_input(self, u: Any, what: str = "input") -> np.ndarray:
        """Return ``u`` as a new float array of shape ``(nu,)``; ``TypeError`` for a
        non-numeric ``u``, ``ValueError`` for a wrong shape or non-finite entries."""
        return as_vector(what, u, self.nu, where=self.name)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.params!r})"
