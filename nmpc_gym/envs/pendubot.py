"""Pendubot swing-up environment (thesis chapter 4)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from gymnasium import spaces

from nmpc_gym._validate import as_finite_float, as_vector
from nmpc_gym.envs.base import ModelEnv
from nmpc_gym.models.pendubot import Pendubot, PendubotObservation, PendubotParams

__all__ = ["RESET_DISTRIBUTIONS", "REWARDS", "PendubotEnv", "velocity_scale_of"]

_cos = math.cos

#: Reward forms of :class:`PendubotEnv` (``reward=``).
REWARDS = ("default", "normalized")
#: Initial-state distributions of :class:`PendubotEnv` (``reset_distribution=``).
RESET_DISTRIBUTIONS = ("down", "uniform")
#: Default penalty weights of the ``"normalized"`` reward on ``(dq / v_scale)^2`` and
#: ``(u / u_max)^2``: on the thesis robot (``v_scale`` = (13.9, 17.2) rad/s) 0.2 is about the
#: default reward's 1e-3 rad^-2 s^2 on joint 1 (1e-3 * 13.9^2 = 0.19).
NORMALIZED_WEIGHTS = {"velocity_penalty": 0.2, "torque_penalty": 1e-2}


def velocity_scale_of(params: PendubotParams) -> tuple[float, float]:
    """Velocity scale ``(v1, v2)`` [rad/s] of a Pendubot, from the energy of the swing-up.

    ``v_i`` is the joint speed whose kinetic energy alone lifts what that joint moves from
    hanging to upright: ``v1 = sqrt(2 dV / M11(q2 = 0))`` with ``dV = V(up-up) - V(down-down)
    = 2 g (m1 a1 + m2 (l1 + a2))`` (the potential of eq. (3.5)) and ``M11(0)`` of eq. (3.3)
    (both links turning as one rigid body about the shoulder); ``v2 = sqrt(2 dV2 / M22)``
    with ``dV2 = 2 g m2 a2`` (link 2 alone about the elbow). Thesis Table 3.1:
    ``(13.9, 17.2)`` rad/s. Depends on masses, lengths and inertias only, not on the motor
    or friction: a swing-up reaches velocities of this order on any Pendubot, so penalties
    on ``(dq / v)^2`` weigh the same motion the same on every robot.
    """
    p = params
    dv = 2.0 * p.g * (p.m1 * p.a1 + p.m2 * (p.l1 + p.a2))
    m11 = p.m1 * p.a1**2 + p.m2 * (p.l1 + p.a2) ** 2 + p.J1 + p.J2 + p.Jm
    dv2 = 2.0 * p.g * p.m2 * p.a2
    m22 = p.m2 * p.a2**2 + p.J2
    v1 = math.sqrt(2.0 * dv / m11)
    if dv2 <= 0 or m22 <= 0:  # link 2 centred on the elbow (a2 = 0): link 1's scale
        return (v1, v1)
    return (v1, math.sqrt(2.0 * dv2 / m22))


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

    ``reward="normalized"`` scales the velocity penalty with the robot: ``w_dq ((dq1 /
    v1)^2 + (dq2 / v2)^2)`` with the velocity scale ``(v1, v2)`` of
    :func:`velocity_scale_of` (the joint speed whose kinetic energy alone lifts the links
    from down-down to up-up; thesis robot: (13.9, 17.2) rad/s), the torque penalty is on
    ``u / u_max`` in both forms. The default weights of the normalized form
    (``w_dq = 0.2``, ``w_u = 0.01``) equal the default reward's on the thesis robot
    (``1e-3 * 13.9^2 = 0.19``), so a thesis policy fine-tunes under it unchanged; for a new
    robot from scratch ``velocity_penalty=1`` is advisable: spinning at ``v`` averages
    the height 0, 2 above hanging, and costs ``w_dq (v / v1)^2``, so with ``w_dq = 1`` no
    spin faster than ``sqrt(2) v1`` pays against hanging still (with 0.2: ``3.2 v1``;
    the local optimum DDPG found with a 6 N m motor). The default reward is unchanged.

    ## Starting State
    Down-down ``(-pi, 0, 0, 0)`` plus ``U(-init_noise, init_noise)`` on every
    component, drawn from ``np_random`` (``reset_distribution="down"``, the default);
    ``reset_distribution="uniform"``: both angles ``U(-pi, pi)`` and both velocities
    ``U(-init_velocity, init_velocity)`` (default ``dq_max``: the whole operating range),
    for policies that must get up from anywhere; or ``reset(options={"state": x})``
    (validated: shape ``(4,)``, finite, inside ``model.state_range``: angles within
    1e6 rad, velocities within 500 rad/s). Other option keys raise ``ValueError``.

    ## Episode End
    No termination, except if the integration leaves the valid states (non-finite or
    outside ``model.state_range``, e.g. a single 20 ms ERK4 step above 100 rad/s): then the last
    valid state is kept, the episode terminates and ``info["nonfinite_state"]`` /
    ``info["state_out_of_range"]`` say so. The time limit (``max_episode_steps=500``,
    10 s at the default 20 ms period) is set at registration.

    ## Arguments
    ``gym.make("nmpc_gym/Pendubot-v0", dt=0.02, substeps=10, u_max=0.4, ...)``:

    * ``dt``: control period [s] (thesis: 2 ms; 20 ms is easier for RL);
    * ``substeps``: ERK4 sub-steps per period (default keeps the 2 ms thesis step);
    * ``u_max``: actuator torque limit [N m] (shorthand for ``params.u_max``, 0.4);
    * ``dq_max``: reported joint-velocity limits [rad/s] (shorthand for
      ``params.dq_max``, (7.8, 5)); a safety filter over the env enforces these;
    * ``velocity_penalty``, ``torque_penalty``, ``limit_penalty``: reward weights
      (each in ``[0, 1e6]``);
    * ``init_noise``: half-width of the initial-state noise (``[0, 10]``);
    * ``reward``: ``"default"`` or ``"normalized"`` (see Rewards); ``velocity_penalty`` /
      ``torque_penalty`` default to that form's weights;
    * ``velocity_scale``: ``(v1, v2)`` [rad/s] of the normalized reward (default
      :func:`velocity_scale_of` of ``params``);
    * ``reset_distribution``: ``"down"`` or ``"uniform"`` (see Starting State);
    * ``init_velocity``: velocity half-widths [rad/s] of the uniform starts (``[0, 500]``,
      default ``dq_max``);
    * ``params``: :class:`PendubotParams` of the nominal model, or a plain mapping of its
      fields (JSON-friendly);
    * ``plant_params``, ``randomize``, ``obs_noise_std``: model-plant mismatch and
      measurement noise (see :class:`~nmpc_gym.envs.base.ModelEnv`);
    * ``normalize_actions``: ``True`` for actions in ``[-1, 1]`` mapped affinely onto the
      physical box (``info`` then also has ``action_low`` / ``action_high``; see
      :class:`~nmpc_gym.envs.base.ModelEnv`); default ``False``: physical units;
    * ``render_mode``: ``"rgb_array"`` (500x500x3 ``uint8`` frames: both links, the
      dashed goal direction, a torque bar that turns red at saturation and a red
      border while a velocity limit is exceeded, the time, the joint speeds against their
      limits and the torque as text; numpy only) or ``"human"`` (the
      same frames in a pygame window, ``pip install "nmpc_gym[viz]"``).

    ## Info
    ``state`` (raw state), ``time`` [s], ``applied_action`` (after saturation),
    ``action_saturated``, ``nonfinite_state``, ``state_out_of_range``, ``dq_max``,
    ``velocity_violation`` (``max(|dq| - dq_max, 0)`` per joint),
    ``velocity_limit_exceeded``, ``upright`` (both links within 0.1 rad of up-up,
    :meth:`Pendubot.is_upright <nmpc_gym.models.Pendubot.is_upright>`).

    ## Version History
    * v0: initial version.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 50}  # noqa: RUF012
    #: Velocity entries of the observation are clipped to +-this [rad/s]; far beyond the
    #: Pendubot's range (reachable only by pumping energy for many seconds).
    VEL_OBS_MAX = 100.0
    #: Largest reward weight accepted (keeps every reward finite on the valid states).
    MAX_WEIGHT = 1e6

    def __init__(
        self,
        dt: float = 0.02,
        substeps: int = 10,
        u_max: float | None = None,
        dq_max: tuple[float, float] | None = None,
        velocity_penalty: float | None = None,
        torque_penalty: float | None = None,
        limit_penalty: float = 0.0,
        init_noise: float = 0.05,
        reward: str = "default",
        velocity_scale: tuple[float, float] | None = None,
        reset_distribution: str = "down",
        init_velocity: tuple[float, float] | None = None,
        params: PendubotParams | dict[str, Any] | None = None,
        plant_params: PendubotParams | dict[str, Any] | None = None,
        randomize: dict[str, float] | None = None,
        obs_noise_std: float | np.ndarray = 0.0,
        render_mode: str | None = None,
        normalize_actions: bool = False,
    ) -> None:
        if reward not in REWARDS:
            raise ValueError(f"PendubotEnv: reward must be one of {REWARDS}, got {reward!r}")
        if reset_distribution not in RESET_DISTRIBUTIONS:
            raise ValueError(
                f"PendubotEnv: reset_distribution must be one of {RESET_DISTRIBUTIONS}, "
                f"got {reset_distribution!r}"
            )
        defaults = (
            NORMALIZED_WEIGHTS
            if reward == "normalized"
            else {"velocity_penalty": 1e-3, "torque_penalty": 1e-2}
        )
        velocity_penalty = (
            defaults["velocity_penalty"] if velocity_penalty is None else velocity_penalty
        )
        torque_penalty = defaults["torque_penalty"] if torque_penalty is None else torque_penalty
        weights = {
            name: as_finite_float(name, w, 0.0, self.MAX_WEIGHT, where="PendubotEnv")
            for name, w in (
                ("velocity_penalty", velocity_penalty),
                ("torque_penalty", torque_penalty),
                ("limit_penalty", limit_penalty),
            )
        }
        init_noise = as_finite_float("init_noise", init_noise, 0.0, 10.0, where="PendubotEnv")
        # The limits are model parameters; u_max / dq_max here are shorthands for them.
        params = Pendubot.make_params(params, u_max=u_max, dq_max=dq_max)
        model = Pendubot(params)
        if plant_params is not None:
            # the actuator and the reported limits are the env's, whatever the plant's masses
            plant_params = Pendubot.make_params(
                plant_params, u_max=params.u_max, dq_max=params.dq_max
            )
        super().__init__(
            model, dt, substeps, plant_params, randomize, obs_noise_std, render_mode,
            normalize_actions=normalize_actions,
        )  # fmt: skip
        self.metadata = {**self.metadata, "render_fps": round(1.0 / self.dt)}
        self.velocity_penalty = weights["velocity_penalty"]
        self.torque_penalty = weights["torque_penalty"]
        self.limit_penalty = weights["limit_penalty"]
        self.init_noise = init_noise
        self.reward_form = reward
        self.reset_distribution = reset_distribution
        #: ``(v1, v2)`` [rad/s] of the ``"normalized"`` reward (:func:`velocity_scale_of`)
        self.velocity_scale = (
            velocity_scale_of(params)
            if velocity_scale is None
            else tuple(
                float(v)
                for v in as_vector(
                    "velocity_scale", velocity_scale, 2, 1e-6, 1e6, where="PendubotEnv"
                )
            )
        )
        #: velocity half-widths [rad/s] of the ``"uniform"`` reset (default ``dq_max``)
        self.init_velocity = (
            tuple(float(v) for v in params.dq_max)
            if init_velocity is None
            else tuple(
                float(v)
                for v in as_vector(
                    "init_velocity", init_velocity, 2, 0.0, 500.0, where="PendubotEnv"
                )
            )
        )
        self._w_v1 = self.velocity_penalty / self.velocity_scale[0] ** 2
        self._w_v2 = self.velocity_penalty / self.velocity_scale[1] ** 2
        self._u_max = float(params.u_max)
        self._dq_max_1, self._dq_max_2 = params.dq_max
        um = float(params.u_max)
        self.action_space = spaces.Box(-um, um, shape=(1,), dtype=np.float32)
        #: raw state -> observation; policies roll out through the same map
        self.observation_map = PendubotObservation(self.VEL_OBS_MAX)
        self._obs_buf = np.empty(self.observation_map.size)
        high = np.array([1, 1, 1, 1, self.VEL_OBS_MAX, self.VEL_OBS_MAX], dtype=np.float32)
        self.observation_space = spaces.Box(-high, high, dtype=np.float32)

    @property
    def dq_max(self) -> np.ndarray:
        """The joint-velocity limits [rad/s] (``model.params.dq_max``, a copy)."""
        return np.array(self.model.params.dq_max)

    def sample_initial_state(self, options: dict[str, Any]) -> np.ndarray:
        if self.reset_distribution == "uniform":
            q = self.np_random.uniform(-np.pi, np.pi, size=2)
            v = np.asarray(self.init_velocity)
            return np.concatenate([q, self.np_random.uniform(-v, v)])
        noise = self.np_random.uniform(-self.init_noise, self.init_noise, size=4)
        return self.model.down_down + noise

    def get_obs(self) -> np.ndarray:
        self.observation_map.into(self._measured_state(), self._obs_buf)
        return self._obs_buf.astype(np.float32)

    def reward_and_done(
        self, x_prev: np.ndarray, u: np.ndarray, x: np.ndarray
    ) -> tuple[float, bool]:
        q1, q2, dq1, dq2 = x.tolist()
        r = _cos(q1) + _cos(q1 + q2)
        if self.reward_form == "normalized":
            r -= self._w_v1 * dq1 * dq1 + self._w_v2 * dq2 * dq2
        else:
            r -= self.velocity_penalty * (dq1 * dq1 + dq2 * dq2)
        un = float(u[0]) / self._u_max
        r -= self.torque_penalty * un * un
        if self.limit_penalty > 0:
            e1 = abs(dq1) - self._dq_max_1
            e2 = abs(dq2) - self._dq_max_2
            r -= self.limit_penalty * ((e1 if e1 > 0 else 0.0) + (e2 if e2 > 0 else 0.0))
        return r, False

    def extra_info(self) -> dict[str, Any]:
        _, _, dq1, dq2 = self._x.tolist()
        e1 = abs(dq1) - self._dq_max_1
        e2 = abs(dq2) - self._dq_max_2
        e1 = e1 if e1 > 0 else 0.0
        e2 = e2 if e2 > 0 else 0.0
        return {
            "dq_max": self.dq_max.copy(),
            "velocity_violation": np.array([e1, e2]),
            "velocity_limit_exceeded": e1 > 0 or e2 > 0,
            "upright": Pendubot.is_upright(self._x),
        }

    #: :meth:`Pendubot.is_upright`: both links within ``tol`` (0.1) rad of up-up, wrapped.
    is_upright = staticmethod(Pendubot.is_upright)

    # ---------------------------------------------------------------- rendering
    #: Frame size [px] of ``render()``.
    RENDER_SIZE = 500

    def render_frame(self) -> np.ndarray:
        from nmpc_gym.envs.rendering import Canvas, Viewport

        n = self.RENDER_SIZE
        p = self.model.params
        reach = p.l1 + p.l2
        cv = Canvas(n, n, background=(255, 255, 255))
        view = Viewport((-reach, reach), (-reach, reach), (0, 0, n, n), margin=0.08)
        s = view.scale
        origin = view(0.0, 0.0)
        x = self._x
        (ex, ey), (tx, ty) = self.model.tip_positions(x)
        # workspace circle, goal direction, base
        cv.circle(origin, reach * s, (225, 225, 225), width=1.5)
        cv.dashed_line(origin, view(0.0, reach), (150, 190, 150), width=2.0)
        ox, oy = origin
        cv.rect(ox - 0.06 * n, oy + 0.01 * n, ox + 0.06 * n, oy + 0.035 * n, (120, 120, 120))
        # links and joints
        elbow, tip = view(ex, ey), view(tx, ty)
        cv.line(origin, elbow, (40, 70, 160), width=0.032 * n)
        cv.line(elbow, tip, (230, 130, 30), width=0.026 * n)
        cv.circle(origin, 0.018 * n, (20, 20, 20))
        cv.circle(elbow, 0.014 * n, (20, 20, 20))
        cv.circle(tip, 0.010 * n, (200, 40, 40))
        # torque bar (red when saturated), red frame when a velocity limit is exceeded
        un = float(self._last_u[0]) / self._u_max
        bar_c = (200, 40, 40) if abs(un) >= 1.0 else (60, 60, 60)
        y0 = 0.95 * n
        cv.rect(
            0.5 * n - 0.4 * n,
            y0 - 0.012 * n,
            0.5 * n + 0.4 * n,
            y0 + 0.012 * n,
            (200, 200, 200),
            width=1,
        )
        cv.rect(
            0.5 * n,
            y0 - 0.01 * n,
            0.5 * n + 0.4 * n * max(min(un, 1.0), -1.0),
            y0 + 0.01 * n,
            bar_c,
        )
        # labels: time, joint speeds against their limits, the torque against its bound
        ink, red = (40, 40, 40), (200, 30, 30)
        cv.text((10, 10), f"t = {self._t:.2f} s", ink, scale=2)
        for k, (v, lim) in enumerate(((x[2], self._dq_max_1), (x[3], self._dq_max_2))):
            label = f"|dq{k + 1}| {abs(v):4.1f} / {lim:g} rad/s"
            cv.text((n - 10, 10 + 20 * k), label, red if abs(v) > lim else ink, 2, "right")
        u_label = f"u = {float(self._last_u[0]):+.2f} n m (bound {self._u_max:g})"
        cv.text((0.5 * n, y0 - 0.012 * n - 20), u_label, bar_c, scale=2, anchor="center")
        if abs(x[2]) > self._dq_max_1 or abs(x[3]) > self._dq_max_2:
            cv.rect(1, 1, n - 1, n - 1, (220, 30, 30), width=4)
        return cv.image
