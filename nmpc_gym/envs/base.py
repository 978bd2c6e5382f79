"""Shared machinery of the environments: a Gymnasium env around a ``Model``.

:class:`ModelEnv` integrates the robot's raw dynamics with the model's own ERK4 map in
its parametric form, ``model.discretize_p(dt, substeps)`` with the plant's parameter
vector ``p`` as an input (one buffered CasADi call per control period; bit-for-bit
the same numbers as ``plant.discretize(dt, substeps)`` and as ``substeps`` calls of
``plant.discretize(dt / substeps, 1)``, which ``tests/test_envs.py`` checks). Model-plant
mismatch and domain randomisation therefore only change ``p``: no CasADi function is
built per reset. The env saturates actions like a real actuator and nothing else, and
offers the conventions every env of the package shares:

* ``env.unwrapped.model`` (the nominal model, what a controller should use),
  ``env.unwrapped.plant_params`` / ``plant_p`` (the simulated plant's parameters and
  their vector ``p``: the nominal ones unless model-plant mismatch or randomisation
  is configured), ``env.unwrapped.plant`` (a :class:`~nmpc_gym.models.Model` of those
  parameters, built only when asked for), ``env.unwrapped.state`` (a copy of the raw
  state) and ``env.unwrapped.dt`` (control period, s);
* ``reset(seed=..., options={"state": x})`` starts from a given raw state;
* ``info["action_saturated"]`` / ``info["applied_action"]`` report the saturation;
* seeded measurement noise on the observation (``obs_noise_std``) and seeded
  domain randomisation of the plant (``randomize``), both off by default.

Reliability (README "Guarantees"): every argument and option is validated before any
state changes (``TypeError`` for a wrong type, ``ValueError`` naming the argument and its
range), so a rejected call leaves the env usable. States are validated against the
model's :attr:`~nmpc_gym.models.Model.state_range`; if a step ever produces a state that
is non-finite or outside that range, the env keeps the last valid state, terminates the
episode, sets ``info["nonfinite_state"]`` / ``info["state_out_of_range"]`` and warns
(``gym.logger.warn``): observations and rewards are always finite. Actions are saturated
at bounds that lie inside both the model's limits and the float32 ``action_space``
(float32 rounding of a limit such as 0.1285 N m never lets the applied float64 action
leave the declared space).

The step is written for speed (it is the inner loop of RL training): actions are
checked and saturated on Python floats, the whole control period is one CasADi
call into preallocated buffers, and no numpy reductions run on the hot path.
"""

from __future__ import annotations

import dataclasses
import math
from abc import ABC, abstractmethod
from collections.abc import Mapping
from typing import Any, ClassVar

import casadi as ca
import gymnasium as gym
import numpy as np

from nmpc_gym._casadi import BufferedFunction
from nmpc_gym._rebuild import Rebuildable
from nmpc_gym._validate import as_finite_float, as_int, as_mapping, as_vector
from nmpc_gym.models.base import MAX_DT, MAX_SUBSTEPS, Model
from nmpc_gym.protocols import ObservationMap

__all__ = ["ModelEnv"]

_isfinite = math.isfinite

#: Shortest control period accepted [s] (1 us; the render rate is 1 / dt).
MIN_DT = 1e-6
#: Largest measurement-noise standard deviation accepted (state units).
MAX_OBS_NOISE = 1e6
#: Largest relative standard deviation of domain randomisation.
MAX_RANDOMIZE = 10.0


class ModelEnv(Rebuildable, gym.Env, ABC):
    """Base class: a Gymnasium environment simulating a :class:`~nmpc_gym.models.Model`.

    The base class owns the simulation (integration with the model's ERK4 map, actuator
    saturation, argument validation, seeding, plant randomisation, measurement noise,
    the ``info`` keys every env shares, the pygame window). A robot or a scenario is a
    subclass that sets ``action_space`` and ``observation_space`` in its ``__init__``
    (after calling ``super().__init__``) and fills in the hooks below. Three are
    required (abstract): :meth:`sample_initial_state`, :meth:`get_obs` and
    :meth:`reward_and_done`; :meth:`render_frame` is needed for ``render_mode``; the
    others have defaults that do nothing. ``examples/cartpole/run.py`` is a complete
    subclass.

    When each hook runs::

        reset(seed=..., options=...)
          validate seed and options           (nothing has changed yet)
            check_initial_state(x)            only if options["state"] is given
            check_reset_options(options)      every option other than "state"
          seed np_random, randomise the plant (from here on the env changes)
          sample_initial_state({})            only if options["state"] is not given
          set state, time = 0
          on_reset(checked)                   what check_reset_options returned
          get_obs(), extra_info()             the returned observation and info

        step(action)
          validate (and, with normalize_actions, map) the action
          pre_step(t + dt)                    may raise: the env is unchanged
          saturate, integrate one period
          reward_and_done(x_prev, u, x)
          get_obs(), extra_info()

        render()  ->  render_frame()          "rgb_array" returns it, "human" shows it

    Every hook that validates must raise *before* the env changes (``TypeError`` for a
    wrong type, ``ValueError`` naming the argument and its accepted range); the order
    above guarantees that a rejected ``reset`` or ``step`` leaves the env as it was.
    Randomness in hooks comes from ``self.np_random`` only, so ``reset(seed=s)`` fixes
    the episode.

    Args:
        model: the nominal model (exposed as ``unwrapped.model``).
        dt: control period [s].
        substeps: ERK4 sub-steps per control period.
        plant_params: parameters of the simulated plant if it differs from the
            nominal model (model-plant mismatch); ``None``: the plant is the model.
        randomize: relative domain randomisation, a mapping ``{param_name: rel_std}``;
            at every ``reset`` each listed plant parameter is multiplied by
            ``1 + rel_std * N(0, 1)`` (clipped to ``[0.5, 1.5]``) drawn from ``np_random``.
            Fields outside ``model.param_names`` (limits such as ``u_max``) do not enter
            the dynamics: randomising them changes only ``plant_params``.
        obs_noise_std: standard deviation of additive Gaussian noise on the
            *raw-state* measurement the observation is computed from (scalar or
            per-state, in state units); 0 disables it.
        render_mode: ``None``, ``"human"`` or ``"rgb_array"``.
        normalize_actions: ``False`` (default): actions in physical units (N m, krpm,
            ...), ``action_space`` is the model's input box. ``True``: ``action_space``
            is ``Box(-1, 1)`` and an action ``a`` is mapped affinely onto the physical
            box, ``u = (lo + hi) / 2 + a (hi - lo) / 2`` (``a = -1`` is exactly ``lo``,
            ``a = 1`` exactly ``hi``; beyond +-1 the actuator saturates as usual), which
            is what SB3's Gaussian policies expect (0 is the middle of the box, not
            0 krpm). The physical box stays available as :attr:`physical_action_space`,
            and ``info`` gains ``"action_low"`` / ``"action_high"`` (physical bounds)
            next to the physical ``"applied_action"``. Reward, dynamics and ``info``
            are otherwise identical. :class:`~nmpc_gym.wrappers.NMPCSafetyFilter` over
            such an env takes normalised proposals too.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["human", "rgb_array"], "render_fps": 50}
    #: Raw state -> observation (:class:`~nmpc_gym.protocols.ObservationMap`), if the
    #: observation is a function of the raw state alone; policies trained on the env
    #: are rolled out on the model through it.
    observation_map: ObservationMap | None = None

    def __init__(
        self,
        model: Model,
        dt: float,
        substeps: int = 1,
        plant_params: Any = None,
        randomize: Mapping[str, float] | None = None,
        obs_noise_std: float | np.ndarray = 0.0,
        render_mode: str | None = None,
        normalize_actions: bool = False,
    ) -> None:
        where = type(self).__name__
        if not isinstance(normalize_actions, bool | np.bool_):
            raise TypeError(
                f"{where}: normalize_actions must be True or False, got {normalize_actions!r}"
            )
        dt = as_finite_float("dt", dt, MIN_DT, MAX_DT, where=where)
        substeps = as_int("substeps", substeps, 1, MAX_SUBSTEPS, where=where)
        modes = self.metadata["render_modes"]
        if render_mode is not None and not isinstance(render_mode, str):
            raise TypeError(
                f"{where}: render_mode must be one of {modes} or None, got {render_mode!r}"
            )
        if render_mode is not None and render_mode not in modes:
            raise ValueError(
                f"{where}: render_mode must be one of {modes} or None, got {render_mode!r}"
            )
        # a mapping (JSON) or a dataclass of the robot's parameters, validated by the model
        plant_params = model.params if plant_params is None else model.make_params(plant_params)
        randomize = as_mapping("randomize", randomize, where=where)
        fields = {f.name: getattr(model.params, f.name) for f in dataclasses.fields(model.params)}
        unknown = sorted(set(randomize) - set(fields))
        if unknown:
            raise ValueError(
                f"{where}: randomize: cannot randomize unknown parameter(s) {unknown}; "
                f"known: {sorted(k for k, v in fields.items() if isinstance(v, float | int))}"
            )
        for name in list(randomize):
            if not isinstance(fields[name], float | int) or isinstance(fields[name], bool):
                raise ValueError(
                    f"{where}: randomize[{name!r}]: only scalar numeric parameters can be "
                    f"randomized, {name} is {fields[name]!r}"
                )
            randomize[name] = as_finite_float(
                f"randomize[{name!r}]", randomize[name], 0.0, MAX_RANDOMIZE, where=where
            )
        noise = as_vector(
            "obs_noise_std", obs_noise_std, model.nx, 0.0, MAX_OBS_NOISE, broadcast=True,
            where=where,
        )  # fmt: skip
        self.model = model
        self.dt = dt
        self.substeps = substeps
        self.render_mode = render_mode
        self._plant_params_nominal = plant_params
        self._randomize = randomize
        self._obs_noise = noise
        self._noisy = bool(np.any(noise > 0))
        self._sim: BufferedFunction | None = None
        self._plant: Model | None = None
        self._build_plant(self._plant_params_nominal)
        # Saturation bounds inside both the model's limits and their float32 images (the
        # action_space): float32(0.1285) = 0.12849999964 < 0.1285 is the MikroKopter's
        # bound, float32(0.4) = 0.40000000596 > 0.4 leaves the Pendubot's at 0.4.
        lo64, hi64 = model.u_min.astype(np.float64), model.u_max.astype(np.float64)
        self._u_lo = np.maximum(lo64, lo64.astype(np.float32).astype(np.float64))
        self._u_hi = np.minimum(hi64, hi64.astype(np.float32).astype(np.float64))
        self._u_lo_list = self._u_lo.tolist()
        self._u_hi_list = self._u_hi.tolist()
        self._u_shape = (model.nu,)
        #: actions in [-1, 1] mapped onto [_u_lo, _u_hi] (see ``normalize_actions``)
        self.normalize_actions = bool(normalize_actions)
        self._u_mid_list = ((self._u_lo + self._u_hi) / 2.0).tolist()
        self._u_half_list = ((self._u_hi - self._u_lo) / 2.0).tolist()
        self._physical_action_space: gym.spaces.Box | None = None
        self._normalized_action_space = gym.spaces.Box(
            -1.0, 1.0, shape=(model.nu,), dtype=np.float32
        )
        self._x = np.zeros(model.nx)
        self._t = 0.0
        self._renderer: Any = None
        self._last_u = np.zeros(model.nu)
        self._nonfinite = False
        self._out_of_range = False

    #: not restored by pickling / deepcopy (a copy opens its own window on render)
    _rebuild_transient = ("_renderer",)

    def _after_restore(self) -> None:
        """After unpickling / ``deepcopy`` (:mod:`nmpc_gym._rebuild`): simulate the plant
        the original simulated (a randomised one included)."""
        params = self._plant_params
        if params == self.model.params:
            params = self.model.params
        self._build_plant(params)

    # ---------------------------------------------------------------- plant handling
    def _build_plant(self, params: Any) -> None:
        """Simulate a plant with parameters ``params``: sets ``p`` of the simulator only.

        The simulator (the env's one CasADi function) is made on the first call; later
        calls (domain randomisation at ``reset``) just write the new parameter vector.
        Parameters that are 0 in the first call are built as 0 (so e.g. the Pendubot's
        friction costs nothing when absent); they stay 0 under the multiplicative
        randomisation, and a later ``params`` that makes one nonzero rebuilds the simulator.
        """
        self._plant_params = params
        if not self.model.has_parametric_form:
            # a robot with the older _build(x, u): a model and a simulator per parameter set
            self._plant = self.model if params is self.model.params else type(self.model)(params)
            self._set_simulator(self._make_simulator([]))
            return
        p = self.model.param_vector(params)
        pl = p.tolist()
        if self._sim is None or any(pl[i] != 0 for i in self._sim_zeros):
            self._sim_zeros = [i for i, v in enumerate(pl) if v == 0]
            names = self.model.param_names
            self._set_simulator(self._make_simulator([names[i] for i in self._sim_zeros]))
        self._sim_p[:] = p
        self._plant = self.model if params is self.model.params else None

    def _set_simulator(self, sim: BufferedFunction) -> None:
        self._sim = sim
        self._sim_x, self._sim_u, self._sim_p = sim.args
        self._sim_out = sim.res[0]
        #: 1.0 if the next state is finite and inside the model's state range
        self._sim_valid = sim.res[1]
        #: values of :meth:`_step_outputs` at the state of the last simulator call
        self._step_extra = sim.res[2:]

    def _make_simulator(self, zeros: list[str]) -> BufferedFunction:
        """``(x, u, p) -> (x_next, *g(x_next))``: one control period of ERK4 with
        ``substeps`` sub-steps of the parametric dynamics, plus the :meth:`_step_outputs`
        (``zeros``: parameters built as 0, see :meth:`Model.discretize_p`); the first
        extra output is the model's :attr:`~nmpc_gym.models.Model.state_valid`."""
        extra = [self.model.state_valid, *self._step_outputs()]
        if self.model.has_parametric_form:
            F = self.model.discretize_p(self.dt, self.substeps, zeros)
            x, u, p = (ca.SX.sym(n, F.size1_in(i)) for i, n in enumerate(("x", "u", "p")))
            xn = F(x, u, p)
        else:  # the plant's own map, with an empty p
            x, u, p = (
                ca.SX.sym(n, k) for n, k in (("x", self.model.nx), ("u", self.model.nu), ("p", 0))
            )
            xn = self.plant.discretize(self.dt, self.substeps)(x, u)
        return BufferedFunction(
            ca.Function(f"step_{self.model.name}", [x, u, p], [xn, *(g(xn) for g in extra)])
        )

    def _step_outputs(self) -> list[ca.Function]:
        """Functions ``g(x) -> (n, 1)`` of the next state evaluated in the same CasADi call
        as the step (hot-path quantities derived from the model's own expressions, e.g.
        the quadrotors' tilt); after a step their values are ``self._step_extra``. None
        by default."""
        return []

    @property
    def plant_params(self) -> Any:
        """Parameters of the simulated plant (changed by ``randomize`` at each reset)."""
        return self._plant_params

    @property
    def plant_p(self) -> np.ndarray:
        """The parameter vector ``p`` the plant is simulated with (a copy)."""
        return self._sim_p.copy()

    @property
    def plant(self) -> Model:
        """A :class:`~nmpc_gym.models.Model` of :attr:`plant_params` (the nominal model
        without mismatch). The env never needs it (it simulates through ``p``); it is
        built on first access after each randomised reset, for callers that want the
        plant's own CasADi functions."""
        if self._plant is None:
            self._plant = type(self.model)(self._plant_params)
        return self._plant

    def _randomize_plant(self) -> None:
        if not self._randomize:
            return
        base = self._plant_params_nominal
        changes = {}
        for name, rel in self._randomize.items():
            factor = min(max(1.0 + rel * float(self.np_random.standard_normal()), 0.5), 1.5)
            changes[name] = getattr(base, name) * factor
        self._build_plant(dataclasses.replace(base, **changes))

    # ---------------------------------------------------------------- actions
    @property
    def action_space(self) -> gym.spaces.Space:  # type: ignore[override]
        """The action space the agent sees: ``Box(-1, 1)`` with ``normalize_actions``,
        else :attr:`physical_action_space` (what the subclass assigned)."""
        if self.normalize_actions:
            return self._normalized_action_space
        return self._physical_action_space

    @action_space.setter
    def action_space(self, space: gym.spaces.Space) -> None:
        # subclasses assign the physical box; the normalised one derives from it
        self._physical_action_space = space

    @property
    def physical_action_space(self) -> gym.spaces.Space:
        """The action space in physical units (the model's input box, float32)."""
        return self._physical_action_space

    def to_physical(self, action: Any) -> np.ndarray:
        """A normalised action in ``[-1, 1]`` mapped onto the physical box (no saturation;
        +-1 map exactly onto the bounds). Defined whatever ``normalize_actions`` is."""
        a = np.asarray(action, dtype=np.float64).reshape(self.model.nu)
        u = np.asarray(self._u_mid_list) + a * np.asarray(self._u_half_list)
        return np.where(a == 1.0, self._u_hi, np.where(a == -1.0, self._u_lo, u))

    def to_normalized(self, u: Any) -> np.ndarray:
        """The inverse of :meth:`to_physical`: a physical input mapped into ``[-1, 1]``
        (the bounds exactly onto +-1)."""
        u = np.asarray(u, dtype=np.float64).reshape(self.model.nu)
        half = np.asarray(self._u_half_list)
        a = (u - np.asarray(self._u_mid_list)) / np.where(half > 0, half, 1.0)
        return np.where(u == self._u_hi, 1.0, np.where(u == self._u_lo, -1.0, a))

    # ---------------------------------------------------------------- API
    @property
    def state(self) -> np.ndarray:
        """The raw plant state (a copy)."""
        return self._x.copy()

    @property
    def time(self) -> float:
        """Simulated time since the last reset [s]."""
        return self._t

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        # validate everything first: a rejected reset leaves the env as it was
        where = f"{type(self).__name__}.reset"
        if seed is not None:
            seed = as_int("seed", seed, 0, 2**63 - 1, where=where)
        options = as_mapping("options", options, where=where)
        x_given = None
        if "state" in options:
            x_given = self.model.check_state(options.pop("state"), what="reset state")
            self.check_initial_state(x_given)
        checked = self.check_reset_options(options)
        # ---- mutation from here on
        super().reset(seed=seed)
        self._randomize_plant()
        x0 = x_given if x_given is not None else self.sample_initial_state({})
        self._x = np.array(x0, dtype=np.float64)
        self._t = 0.0
        self._last_u = np.zeros(self.model.nu)
        self._nonfinite = self._out_of_range = False
        self.on_reset(checked)
        if self.render_mode == "human":
            self.render()
        return self.get_obs(), self._info(False, self._last_u.copy())

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        vals = self._check_action(action)
        if self.normalize_actions:  # [-1, 1] -> physical, +-1 exactly onto the bounds
            vals = [
                hi if a == 1.0 else (lo if a == -1.0 else m + a * h)
                for a, m, h, lo, hi in zip(  # noqa: B905
                    vals, self._u_mid_list, self._u_half_list, self._u_lo_list, self._u_hi_list
                )
            ]
        self.pre_step(self._t + self.dt)  # may reject (e.g. a reference gone NaN)
        # Actuator saturation on Python floats (nu <= 4: faster than numpy ufuncs).
        applied = [
            lo if v < lo else (hi if v > hi else v)
            for v, lo, hi in zip(vals, self._u_lo_list, self._u_hi_list)  # noqa: B905
        ]
        saturated = applied != vals
        x_prev = self._x
        self._sim_x[:] = x_prev
        self._sim_u[:] = applied
        self._sim.eval()
        if self._sim_valid[0] != 1.0:
            # non-finite or outside the model's range: keep the last valid state, end
            self._invalid_step(x_prev)
            x = x_prev.copy()
        else:
            x = self._sim_out.copy()
        self._x = x
        self._t += self.dt
        u = np.array(applied)
        self._last_u = u
        reward, terminated = self.reward_and_done(x_prev, u, x)
        if self._nonfinite or self._out_of_range:
            terminated = True
        if self.render_mode == "human":
            self.render()
        return self.get_obs(), float(reward), bool(terminated), False, self._info(saturated, u)

    def _invalid_step(self, x_prev: np.ndarray) -> None:
        """Record (flags, warning) that the last simulator call left the valid states."""
        x_bad = self._sim_out
        self._nonfinite = not bool(np.all(np.isfinite(x_bad)))
        self._out_of_range = not self._nonfinite
        what = "a non-finite state" if self._nonfinite else "a state outside model.state_range"
        gym.logger.warn(
            f"{type(self).__name__}.step: the integration produced {what} at t = "
            f"{self._t + self.dt:.6g} s; the episode is terminated and the last valid state "
            f"kept (info['nonfinite_state'] / info['state_out_of_range'])"
        )

    def _integrate(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """One control period of the plant from ``x`` under constant ``u`` (no saturation)."""
        self._sim_x[:] = x
        self._sim_u[:] = u
        self._sim.eval()
        return self._sim_out.copy()

    def _check_action(self, action: Any) -> list[float]:
        """Validate an action; return it as a list of ``nu`` finite Python floats.

        Raises:
            TypeError: for a non-numeric action (string, mapping, ``None``, objects).
            ValueError: for a wrong shape or non-finite entries.
        """
        if (
            type(action) is np.ndarray
            and action.shape == self._u_shape
            and action.dtype.kind == "f"
        ):
            vals = action.tolist()  # fast path: what every agent sends
        else:
            vals = self._coerce_action(action)
        for v in vals:
            if not _isfinite(v):
                raise ValueError(
                    f"{type(self).__name__}.step: action must be finite, got {vals} "
                    f"(expected shape ({self.model.nu},))"
                )
        return vals

    def _coerce_action(self, action: Any) -> list[float]:
        name = type(self).__name__
        nu = self.model.nu
        expected = f"a numeric array of shape ({nu},)"
        if action is None or isinstance(action, (str, bytes, Mapping)):
            raise TypeError(f"{name}.step: action must be {expected}, got {action!r}")
        try:
            u = np.asarray(action)
        except Exception as exc:  # ragged sequences and the like
            raise ValueError(f"{name}.step: action must be {expected}, got {action!r}") from exc
        if u.dtype.kind == "O":  # e.g. Python ints beyond float range
            u = as_vector("action", u, nu, allow_inf=True, where=f"{name}.step")
        elif u.dtype.kind not in "biuf":
            raise TypeError(
                f"{name}.step: action must be {expected}, got {action!r} (dtype {u.dtype})"
            )
        # Accept singleton axes around the nu entries ((1, nu), (nu, 1), scalar for nu = 1).
        core = tuple(d for d in u.shape if d != 1)
        if not (core == (nu,) or (nu == 1 and core == ())):
            raise ValueError(f"{name}.step: expected action of shape ({nu},), got shape {u.shape}")
        return u.astype(np.float64).reshape(nu).tolist()

    def measured_state(self) -> np.ndarray:
        """The raw state as measured, for :meth:`get_obs`: plus seeded Gaussian noise of
        ``obs_noise_std`` (from ``np_random``; each call draws anew) if configured, else
        the env's own state array (read it, do not modify it)."""
        if self._noisy:
            return self._x + self._obs_noise * self.np_random.standard_normal(self.model.nx)
        return self._x

    _measured_state = measured_state  # the name the built-in envs use

    def _info(self, saturated: bool, applied: np.ndarray) -> dict[str, Any]:
        info = {
            "state": self._x.copy(),
            "time": self._t,
            "applied_action": applied,
            "action_saturated": saturated,
            "nonfinite_state": self._nonfinite,
            "state_out_of_range": self._out_of_range,
        }
        if self.normalize_actions:
            info["action_low"] = self._u_lo.copy()
            info["action_high"] = self._u_hi.copy()
        info.update(self.extra_info())
        return info

    # ---------------------------------------------------------------- rendering
    def render(self) -> np.ndarray | None:
        """``"rgb_array"``: an ``HxWx3`` ``uint8`` frame; ``"human"``: show it in a window."""
        if self.render_mode is None:
            gym.logger.warn(
                f"{type(self).__name__}.render() called without a render_mode; pass "
                f'render_mode="rgb_array" or "human" to gym.make.'
            )
            return None
        frame = self.render_frame()
        if self.render_mode == "rgb_array":
            return frame
        if self._renderer is None:
            from nmpc_gym.envs.rendering import Window

            self._renderer = Window(type(self).__name__, frame.shape[1], frame.shape[0])
        self._renderer.show(frame, self.metadata.get("render_fps", 50))
        return None

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # ---------------------------------------------------------------- hooks
    @abstractmethod
    def sample_initial_state(self, options: dict[str, Any]) -> np.ndarray:
        """Draw the raw initial state of an episode (required hook).

        Called by :meth:`reset` after ``super().reset(seed=...)`` and the plant
        randomisation, only when ``options`` has no ``"state"`` entry.

        Args:
            options: always an empty dict (scenario options reach :meth:`on_reset`
                through :meth:`check_reset_options`); kept for subclasses that call
                it themselves.

        Returns:
            The raw state, shape ``(model.nx,)``, float, inside ``model.state_range``
            (it is not validated again). Draw randomness from ``self.np_random`` only,
            so that ``reset(seed=s)`` repeats the episode.
        """

    def check_reset_options(self, options: dict[str, Any]) -> dict[str, Any]:
        """Validate the ``reset`` options other than ``"state"`` (hook).

        Called by :meth:`reset` *before* anything changes (before seeding), with a copy of
        ``options`` without ``"state"``. Override it to accept scenario options (a
        reference, an obstacle layout); call ``super().check_reset_options(rest)`` with
        the options you did not consume so unknown names are still rejected.

        Returns:
            The validated, converted options, handed unchanged to :meth:`on_reset`.

        Raises:
            ValueError: an unknown option or a value outside its range (name both).
            TypeError: a value of the wrong type.

        The default knows no option other than ``"state"``: any option raises
        ``ValueError`` listing the known ones.
        """
        if options:
            raise ValueError(
                f"{type(self).__name__}.reset: unknown option(s) {sorted(options)}; "
                "known: ['state']"
            )
        return {}

    def pre_step(self, t_next: float) -> None:
        """Prepare and validate what the coming step needs (hook; default: nothing).

        Called by :meth:`step` after the action has been validated and before the env
        changes (no saturation, integration or time update yet).

        Args:
            t_next: the simulated time at the end of the step, ``time + dt`` [s]; e.g. the
                time at which a scenario evaluates its reference.

        Raises:
            ValueError: to reject the step (e.g. a callable reference that returned
                NaN); the env is left exactly as before the call.
        """

    def check_initial_state(self, x: np.ndarray) -> None:
        """Model-specific checks of a reset state given as ``options["state"]`` (hook).

        Called by :meth:`reset` before anything changes, after the generic check (shape,
        finite, inside ``model.state_range``). Default: nothing more.

        Args:
            x: the given raw state, shape ``(model.nx,)`` (a float64 copy).

        Raises:
            ValueError: the state is not a valid start for this env (e.g. a quadrotor
                outside its arena); the message names the offending entries.
        """

    def on_reset(self, options: dict[str, Any]) -> None:
        """Set up the scenario of a new episode (hook; default: nothing).

        Called by :meth:`reset` after the state and the time (0) are set and before the
        first observation is taken: place references, obstacles, counters here. It must
        not raise for options that :meth:`check_reset_options` accepted (the env has
        already changed).

        Args:
            options: what :meth:`check_reset_options` returned.
        """

    @abstractmethod
    def get_obs(self) -> np.ndarray:
        """The observation of the current state (required hook).

        Called at the end of :meth:`reset` and of every :meth:`step`. Compute it from
        :meth:`measured_state` (the raw state plus the configured measurement noise)
        or, for a noise-free observation, from ``self._x``.

        Returns:
            An array inside ``observation_space`` (its dtype and shape; finite): clip
            unbounded entries to the space.
        """

    @abstractmethod
    def reward_and_done(
        self, x_prev: np.ndarray, u: np.ndarray, x: np.ndarray
    ) -> tuple[float, bool]:
        """The reward and termination of one transition (required hook).

        Called by :meth:`step` after the integration, once per step.

        Args:
            x_prev: raw state before the step.
            u: the applied (saturated, physical) input.
            x: raw state after the step (if the integration left the valid states this
                is ``x_prev`` again and the base class terminates the episode itself).

        Returns:
            ``(reward, terminated)``: a finite float and a bool. Truncation (time limits)
            is not the env's business: ``gym.make`` adds ``TimeLimit`` from the
            registration's ``max_episode_steps``.
        """

    def extra_info(self) -> dict[str, Any]:
        """Env-specific ``info`` entries (hook; default: none).

        Called at the end of :meth:`reset` and of every :meth:`step`; the returned keys
        are added to the shared ones (``state``, ``time``, ``applied_action``,
        ``action_saturated``, ``nonfinite_state``, ``state_out_of_range``) and may
        override them. Return fresh objects (copies), not views of internal buffers.
        """
        return {}

    def render_frame(self) -> np.ndarray:  # pragma: no cover
        """Draw the current state (hook for rendering; the default raises).

        Called by :meth:`render` (``render_mode="rgb_array"`` returns the frame,
        ``"human"`` shows it in a window, also after every ``reset`` and ``step``).
        :class:`~nmpc_gym.envs.rendering.Canvas` and
        :class:`~nmpc_gym.envs.rendering.Viewport` draw with numpy only.

        Returns:
            An ``(H, W, 3)`` ``uint8`` image; every frame of an env has the same size.

        Raises:
            gymnasium.error.Error: the env does not implement rendering (default).
        """
        raise gym.error.Error(f"{type(self).__name__} does not implement rendering")
