"""Shared machinery of the environments: a Gymnasium env around a ``Model``.

:class:`ModelEnv` integrates the robot's raw dynamics with the model's own ERK4 map
(``model.discretize(dt_sub, 1)`` applied ``substeps`` times, via a buffered CasADi
call), saturates actions like a real actuator and nothing else, and offers the
conventions every env of the package shares:

* ``env.unwrapped.model`` (the nominal model, what a controller should use),
  ``env.unwrapped.plant`` (the simulated model: the nominal one unless model-plant
  mismatch is configured), ``env.unwrapped.state`` (a copy of the raw state) and
  ``env.unwrapped.dt`` (control period, s);
* ``reset(seed=..., options={"state": x})`` starts from a given raw state;
* ``info["action_saturated"]`` / ``info["applied_action"]`` report the saturation;
* seeded measurement noise on the observation (``obs_noise_std``) and seeded
  domain randomisation of the plant (``randomize``), both off by default.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from nmpc_gym.models.base import Model

__all__ = ["ModelEnv"]


class ModelEnv(gym.Env):
    """Base class: a Gymnasium environment simulating a :class:`~nmpc_gym.models.Model`.

    Subclasses define the observation (:meth:`_get_obs`), the reward and termination
    (:meth:`_reward_and_done`), the initial-state distribution (:meth:`_sample_initial_state`)
    and rendering.

    Args:
        model: the nominal model (exposed as ``unwrapped.model``).
        dt: control period [s].
        substeps: ERK4 sub-steps per control period.
        plant_params: parameters of the simulated plant if it differs from the
            nominal model (model-plant mismatch); ``None``: the plant is the model.
        randomize: relative domain randomisation, a mapping ``{param_name: rel_std}``;
            at every ``reset`` each listed plant parameter is multiplied by
            ``1 + rel_std * N(0, 1)`` (clipped to ``[0.5, 1.5]``) drawn from ``np_random``.
        obs_noise_std: standard deviation of additive Gaussian noise on the
            *raw-state* measurement the observation is computed from (scalar or
            per-state, in state units); 0 disables it.
        render_mode: ``None``, ``"human"`` or ``"rgb_array"``.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["human", "rgb_array"], "render_fps": 50}

    def __init__(
        self,
        model: Model,
        dt: float,
        substeps: int = 1,
        plant_params: Any = None,
        randomize: Mapping[str, float] | None = None,
        obs_noise_std: float | np.ndarray = 0.0,
        render_mode: str | None = None,
    ) -> None:
        if not np.isfinite(dt) or dt <= 0:
            raise ValueError(f"{type(self).__name__}: dt must be positive, got {dt}")
        if int(substeps) != substeps or substeps < 1:
            raise ValueError(f"{type(self).__name__}: substeps must be a positive integer, got {substeps}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"{type(self).__name__}: render_mode must be one of "
                f"{self.metadata['render_modes']} or None, got {render_mode!r}"
            )
        self.model = model
        self.dt = float(dt)
        self.substeps = int(substeps)
        self.render_mode = render_mode
        self._plant_params_nominal = plant_params if plant_params is not None else model.params
        if randomize:
            names = {f.name for f in dataclasses.fields(model.params)}
            unknown = sorted(set(randomize) - names)
            if unknown:
                raise ValueError(f"{type(self).__name__}: cannot randomize unknown parameter(s) {unknown}")
        self._randomize = dict(randomize or {})
        noise = np.broadcast_to(np.asarray(obs_noise_std, dtype=float), (model.nx,)).copy()
        if np.any(noise < 0) or not np.all(np.isfinite(noise)):
            raise ValueError(f"{type(self).__name__}: obs_noise_std must be finite and >= 0")
        self._obs_noise = noise
        self._build_plant(self._plant_params_nominal)
        self._u_lo = model.u_min.astype(np.float64)
        self._u_hi = model.u_max.astype(np.float64)
        self._x = np.zeros(model.nx)
        self._t = 0.0
        self._renderer: Any = None
        self._last_u = np.zeros(model.nu)

    # ---------------------------------------------------------------- plant handling
    def _build_plant(self, params: Any) -> None:
        if params is self.model.params:
            self.plant = self.model
        else:
            self.plant = type(self.model)(params)
        self._sim = self.plant.simulator(self.dt / self.substeps, 1)
        self._sim_x = self._sim.args[0]
        self._sim_u = self._sim.args[1]
        self._sim_out = self._sim.res[0]

    def _randomize_plant(self) -> None:
        if not self._randomize:
            return
        base = self._plant_params_nominal
        changes = {}
        for name, rel in self._randomize.items():
            factor = float(np.clip(1.0 + rel * self.np_random.standard_normal(), 0.5, 1.5))
            changes[name] = getattr(base, name) * factor
        self._build_plant(dataclasses.replace(base, **changes))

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
        super().reset(seed=seed)
        options = dict(options or {})
        self._randomize_plant()
        if "state" in options:
            x0 = self.model.check_state(options.pop("state"), what=f"{type(self).__name__}.reset state")
        else:
            x0 = self._sample_initial_state(options)
        self._x = np.array(x0, dtype=np.float64)
        self._t = 0.0
        self._last_u = np.zeros(self.model.nu)
        self._on_reset(options)
        if self.render_mode == "human":
            self.render()
        return self._get_obs(), self._info(saturated=False, applied=self._last_u)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        u = self._check_action(action)
        applied = np.minimum(np.maximum(u, self._u_lo), self._u_hi)
        saturated = bool(np.any(applied != u))
        x_prev = self._x
        self._x = self._integrate(x_prev, applied)
        self._t += self.dt
        self._last_u = applied
        reward, terminated = self._reward_and_done(x_prev, applied, self._x)
        if self.render_mode == "human":
            self.render()
        return self._get_obs(), float(reward), bool(terminated), False, self._info(saturated, applied)

    def _integrate(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        self._sim_u[:] = u
        self._sim_x[:] = x
        for _ in range(self.substeps):
            self._sim.eval()
            self._sim_x[:] = self._sim_out
        return self._sim_out.copy()

    def _check_action(self, action: Any) -> np.ndarray:
        name = type(self).__name__
        try:
            u = np.asarray(action, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{name}.step: action must be numeric of shape ({self.model.nu},), got {action!r}") from exc
        if u.shape != (self.model.nu,):
            if u.size == self.model.nu and u.ndim <= 2:
                u = u.reshape(self.model.nu)
            else:
                raise ValueError(
                    f"{name}.step: expected action of shape ({self.model.nu},), got shape {u.shape}"
                )
        if not np.all(np.isfinite(u)):
            raise ValueError(f"{name}.step: action must be finite, got {u.tolist()}")
        return u

    def _measured_state(self) -> np.ndarray:
        if np.any(self._obs_noise > 0):
            return self._x + self._obs_noise * self.np_random.standard_normal(self.model.nx)
        return self._x

    def _info(self, saturated: bool, applied: np.ndarray) -> dict[str, Any]:
        return {
            "state": self._x.copy(),
            "time": self._t,
            "applied_action": np.array(applied, dtype=np.float64),
            "action_saturated": saturated,
            **self._extra_info(),
        }

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # ---------------------------------------------------------------- hooks
    def _sample_initial_state(self, options: dict[str, Any]) -> np.ndarray:  # pragma: no cover
        raise NotImplementedError

    def _on_reset(self, options: dict[str, Any]) -> None:
        """Hook for scenario state (references, obstacles) after the state is set."""

    def _get_obs(self) -> np.ndarray:  # pragma: no cover
        raise NotImplementedError

    def _reward_and_done(self, x_prev: np.ndarray, u: np.ndarray, x: np.ndarray) -> tuple[float, bool]:
        raise NotImplementedError  # pragma: no cover

    def _extra_info(self) -> dict[str, Any]:
        return {}
