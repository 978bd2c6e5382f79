"""Pendubot swing-up environment (thesis chapter 4)."""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from nmpc_gym.envs.base import ModelEnv
from nmpc_gym.models.pendubot import Pendubot, PendubotParams

__all__ = ["PendubotEnv", "wrap_angle"]


def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    """Wrap angles to ``[-pi, pi)``."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


class PendubotEnv(ModelEnv):
    """Swing the Pendubot up from down-down and balance it at up-up.

    ## Description
    The Quanser Pendubot of thesis sec. 3.1 (Table 3.1): two links, actuated at the
    shoulder. The env integrates the raw dynamics (3.8) with ERK4 (``substeps`` per
    control period) and enforces nothing but the actuator's torque saturation; the
    chapter-4 joint-velocity limits are *reported* in ``info``, never enforced, so a
    safety filter (``nmpc_gym.wrappers.NMPCSafetyFilter``) can be judged against them.

    ## Action Space
    ``Box(-u_max, u_max, (1,))``: shoulder torque [N m] (default ``u_max = 0.4``).
    Larger actions are saturated and flagged in ``info["action_saturated"]``.

    ## Observation Space
    ``Box((6,))``, float32:

    | idx | observation | unit |
    |-----|-------------|------|
    | 0, 1 | cos q1, sin q1 (q1 from the upward vertical) | - |
    | 2, 3 | cos q2, sin q2 (q2 relative to link 1) | - |
    | 4 | dq1, clipped to +-100 | rad/s |
    | 5 | dq2, clipped to +-100 | rad/s |

    The raw state ``(q1, q2, dq1, dq2)`` is ``env.unwrapped.state`` and ``info["state"]``.

    ## Rewards
    Per step ``r = cos q1 + cos(q1 + q2) - w_dq (dq1^2 + dq2^2) - w_u (u/u_max)^2
    - w_lim sum_i max(|dq_i| - dq_max_i, 0)``: the normalised tip height (2 at
    up-up, -2 at down-down) minus small velocity and torque penalties and, if
    ``limit_penalty > 0``, a penalty on exceeding the chapter-4 velocity limits
    (used to train references that respect them).

    ## Starting State
    Down-down ``(-pi, 0, 0, 0)`` plus ``U(-init_noise, init_noise)`` on every
    component, drawn from ``np_random``; or ``reset(options={"state": x})``.

    ## Episode End
    No termination: the time limit (``max_episode_steps=500``, 10 s at the default
    20 ms period) is set at registration.

    ## Arguments
    ``gym.make("nmpc_gym/Pendubot-v0", dt=0.02, substeps=10, u_max=0.4, ...)``:

    * ``dt``: control period [s] (thesis: 2 ms; 20 ms is easier for RL);
    * ``substeps``: ERK4 sub-steps per period (default keeps the 2 ms thesis step);
    * ``u_max``: actuator torque limit [N m];
    * ``dq_max``: reported joint-velocity limits [rad/s], default (7.8, 5);
    * ``velocity_penalty``, ``torque_penalty``, ``limit_penalty``: reward weights;
    * ``init_noise``: half-width of the initial-state noise;
    * ``params``: :class:`PendubotParams` of the nominal model;
    * ``plant_params``, ``randomize``, ``obs_noise_std``: model-plant mismatch and
      measurement noise (see :class:`~nmpc_gym.envs.base.ModelEnv`).

    ## Version History
    * v0: initial version.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 50}  # noqa: RUF012
    #: Velocity entries of the observation are clipped to +-this [rad/s]; far beyond the
    #: Pendubot's range (reachable only by pumping energy for many seconds).
    VEL_OBS_MAX = 100.0

    def __init__(
        self,
        dt: float = 0.02,
        substeps: int = 10,
        u_max: float = 0.4,
        dq_max: tuple[float, float] = (7.8, 5.0),
        velocity_penalty: float = 1e-3,
        torque_penalty: float = 1e-2,
        limit_penalty: float = 0.0,
        init_noise: float = 0.05,
        params: PendubotParams | None = None,
        plant_params: PendubotParams | None = None,
        randomize: dict[str, float] | None = None,
        obs_noise_std: float | np.ndarray = 0.0,
        render_mode: str | None = None,
    ) -> None:
        params = params if params is not None else PendubotParams()
        if u_max != params.u_max:
            params = PendubotParams(**{**params.__dict__, "u_max": float(u_max)})
        model = Pendubot(params)
        if plant_params is not None and plant_params.u_max != params.u_max:
            plant_params = PendubotParams(**{**plant_params.__dict__, "u_max": params.u_max})
        super().__init__(model, dt, substeps, plant_params, randomize, obs_noise_std, render_mode)
        self.metadata = {**self.metadata, "render_fps": round(1.0 / self.dt)}
        self.dq_max = np.asarray(dq_max, dtype=np.float64).reshape(2)
        if np.any(self.dq_max <= 0):
            raise ValueError(f"PendubotEnv: dq_max must be positive, got {dq_max}")
        for name, w in (("velocity_penalty", velocity_penalty), ("torque_penalty", torque_penalty),
                        ("limit_penalty", limit_penalty), ("init_noise", init_noise)):  # fmt: skip
            if not np.isfinite(w) or w < 0:
                raise ValueError(f"PendubotEnv: {name} must be >= 0, got {w}")
        self.velocity_penalty = float(velocity_penalty)
        self.torque_penalty = float(torque_penalty)
        self.limit_penalty = float(limit_penalty)
        self.init_noise = float(init_noise)
        um = float(params.u_max)
        self.action_space = spaces.Box(-um, um, shape=(1,), dtype=np.float32)
        high = np.array([1, 1, 1, 1, self.VEL_OBS_MAX, self.VEL_OBS_MAX], dtype=np.float32)
        self.observation_space = spaces.Box(-high, high, dtype=np.float32)
        self._obs = np.zeros(6, dtype=np.float32)

    def _sample_initial_state(self, options: dict[str, Any]) -> np.ndarray:
        noise = self.np_random.uniform(-self.init_noise, self.init_noise, size=4)
        return self.model.down_down + noise

    def _get_obs(self) -> np.ndarray:
        x = self._measured_state()
        obs = self._obs
        obs[0] = np.cos(x[0])
        obs[1] = np.sin(x[0])
        obs[2] = np.cos(x[1])
        obs[3] = np.sin(x[1])
        obs[4] = min(max(x[2], -self.VEL_OBS_MAX), self.VEL_OBS_MAX)
        obs[5] = min(max(x[3], -self.VEL_OBS_MAX), self.VEL_OBS_MAX)
        return obs.copy()

    def _reward_and_done(self, x_prev: np.ndarray, u: np.ndarray, x: np.ndarray) -> tuple[float, bool]:
        q1, q2, dq1, dq2 = x
        r = np.cos(q1) + np.cos(q1 + q2)
        r -= self.velocity_penalty * (dq1 * dq1 + dq2 * dq2)
        un = u[0] / self.model.params.u_max
        r -= self.torque_penalty * un * un
        if self.limit_penalty > 0:
            excess = np.maximum(np.abs(x[2:4]) - self.dq_max, 0.0)
            r -= self.limit_penalty * float(excess.sum())
        return float(r), False

    def _extra_info(self) -> dict[str, Any]:
        excess = np.maximum(np.abs(self._x[2:4]) - self.dq_max, 0.0)
        return {
            "dq_max": self.dq_max.copy(),
            "velocity_violation": excess,
            "velocity_limit_exceeded": bool(np.any(excess > 0)),
            "upright": bool(self.is_upright(self._x)),
        }

    @staticmethod
    def is_upright(x: np.ndarray, tol: float = 0.1) -> bool:
        """Both links within ``tol`` rad of up-up (angles wrapped)."""
        return bool(abs(wrap_angle(x[0])) < tol and abs(wrap_angle(x[1])) < tol)
