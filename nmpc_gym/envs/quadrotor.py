"""Quadrotor position-tracking environments: Crazyflie 2.1 and MikroKopter (thesis ch. 5, 7).

Both envs share :class:`QuadrotorEnv`: start from hover at ``start``, track a
position reference (a fixed point, a function of time, or a sampled trajectory),
end the episode on a crash (ground, arena walls, flipped attitude, non-finite
state). They integrate the raw dynamics of :mod:`nmpc_gym.models.quadrotor` with
ERK4 and enforce nothing but the actuator saturation.

>>> import gymnasium as gym
>>> import nmpc_gym
>>> env = gym.make("nmpc_gym/Crazyflie-v0", reference=(0.0, 0.0, 1.0))
>>> obs, info = env.reset(seed=0)
>>> u_hover = env.unwrapped.model.hover()[1]
>>> obs, reward, terminated, truncated, info = env.step(u_hover)
>>> bool(terminated)
False
"""

from __future__ import annotations

import math
from abc import abstractmethod
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from typing import Any, ClassVar

import casadi as ca
import numpy as np
from gymnasium import spaces

from nmpc_gym._validate import as_finite_float, as_vector
from nmpc_gym.envs.base import ModelEnv
from nmpc_gym.models.base import ERK4_STABILITY_REAL, MAX_DT
from nmpc_gym.models.quadrotor import (
    Crazyflie,
    CrazyflieParams,
    MikroKopter,
    MikroKopterParams,
    Quadrotor,
    euler_to_quat,
)
from nmpc_gym.references import PositionReference, helix_reference, position_reference

__all__ = ["CrazyflieEnv", "MikroKopterEnv", "QuadrotorEnv", "Reference", "helix_reference"]

#: A position reference: a point ``(3,)``, a callable ``t -> (3,)``, or samples ``(T, 3)``.
Reference = Sequence[float] | np.ndarray | Callable[[float], Any]

_sqrt = math.sqrt


class QuadrotorEnv(ModelEnv):
    """Common base of :class:`CrazyflieEnv` and :class:`MikroKopterEnv` (see their manuals).

    Subclasses provide the model-specific pieces: the hover state, the initial
    attitude perturbation, the observation of attitude / rotors, the body-to-inertial
    rotation (rendering, flip test) and the largest stable ERK4 sub-step.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["human", "rgb_array"], "render_fps": 67}
    #: Control period [s]: the thesis' sampling time of chapters 5-7 (15 ms). The one
    #: source of that period; controllers and experiments read it from the env.
    DEFAULT_DT: ClassVar[float] = 0.015
    DEFAULT_SUBSTEPS: ClassVar[int] = 3
    DEFAULT_MAX_TILT: ClassVar[float] = math.pi / 2
    #: Body rates are divided by this [rad/s] in the observation.
    RATE_SCALE: ClassVar[float] = 10.0
    #: Bound of the unbounded (scaled) observation entries; they are clipped to +-this.
    OBS_MAX: ClassVar[float] = 100.0
    #: Largest |coordinate| of the arena and of ``start`` [m] (the models' position range).
    MAX_POSITION: ClassVar[float] = 1e6
    #: Largest reward weight accepted (keeps every reward finite).
    MAX_WEIGHT: ClassVar[float] = 1e6
    #: Rotor positions in the body frame, in units of ``params.l`` (rendering).
    ROTOR_LAYOUT: ClassVar[np.ndarray]
    #: Number of attitude entries (quaternion: 4; sin/cos of Euler angles: 6).
    N_ATT_OBS: ClassVar[int]
    #: Parameters that set the stiffest mode (named when the ERK4 sub-step is unstable).
    STIFF_PARAMS: ClassVar[tuple[str, ...]] = ()

    def __init__(
        self,
        model: Quadrotor,
        dt: float | None = None,
        substeps: int | None = None,
        reference: Reference | None = (1.0, -1.0, 1.0),
        reference_dt: float | None = None,
        start: Sequence[float] = (0.0, 0.0, 1.0),
        init_noise: float = 0.01,
        arena: Sequence[Sequence[float]] = ((-3.0, 3.0), (-3.0, 3.0), (0.0, 3.0)),
        max_tilt: float | None = None,
        input_penalty: float = 0.01,
        crash_penalty: float = 100.0,
        alive_bonus: float = 0.0,
        plant_params: Any = None,
        randomize: dict[str, float] | None = None,
        obs_noise_std: float | np.ndarray = 0.0,
        render_mode: str | None = None,
        normalize_actions: bool = False,
    ) -> None:
        name = type(self).__name__
        substeps = self.DEFAULT_SUBSTEPS if substeps is None else substeps
        dt = self.DEFAULT_DT if dt is None else dt
        super().__init__(
            model, dt, substeps, plant_params, randomize, obs_noise_std, render_mode,
            normalize_actions=normalize_actions,
        )  # fmt: skip
        self.metadata = {**self.metadata, "render_fps": round(1.0 / self.dt)}
        arena_msg = (
            f"{name}: arena must be ((xmin, xmax), (ymin, ymax), (zmin, zmax)) [m], finite, "
            f"within +-{self.MAX_POSITION:g}, with min < max, got {arena!r}"
        )
        if arena is None or isinstance(arena, str | bytes | Mapping):
            raise TypeError(arena_msg)
        try:
            arena_arr = np.array(arena, dtype=np.float64)
        except (TypeError, ValueError, OverflowError) as exc:
            raise ValueError(arena_msg) from exc
        if (
            arena_arr.shape != (3, 2)
            or not np.all(np.isfinite(arena_arr))
            or np.any(np.abs(arena_arr) > self.MAX_POSITION)
            or np.any(arena_arr[:, 0] >= arena_arr[:, 1])
        ):
            raise ValueError(arena_msg)
        self.arena = arena_arr
        self._arena_list = arena_arr.ravel().tolist()
        self.start = self._check_point(start, "start")
        if np.any(self.start <= arena_arr[:, 0]) or np.any(self.start >= arena_arr[:, 1]):
            raise ValueError(
                f"{name}: start {self.start.tolist()} must lie strictly inside the arena "
                f"{arena_arr.tolist()}"
            )
        if max_tilt is None:
            max_tilt = self.DEFAULT_MAX_TILT
        max_tilt = as_finite_float("max_tilt", max_tilt, 0.0, math.pi, lo_open=True, where=name)
        self.max_tilt = max_tilt
        self._cos_max_tilt = math.cos(max_tilt)
        w = self.MAX_WEIGHT
        self.init_noise = as_finite_float("init_noise", init_noise, 0.0, 1.0, where=name)
        self.input_penalty = as_finite_float("input_penalty", input_penalty, 0.0, w, where=name)
        self.crash_penalty = as_finite_float("crash_penalty", crash_penalty, 0.0, w, where=name)
        self.alive_bonus = as_finite_float("alive_bonus", alive_bonus, -w, w, where=name)
        if reference_dt is not None:
            reference_dt = as_finite_float(
                "reference_dt", reference_dt, 0.0, MAX_DT, lo_open=True, where=name
            )
        self.reference_dt = self.dt if reference_dt is None else reference_dt
        self._set_reference(self.start if reference is None else reference)

        u_hover = model.hover()[1]
        self.u_hover = np.asarray(u_hover, dtype=np.float64)
        self._u_hover_list = self.u_hover.tolist()
        self._inv_range2 = [1.0 / (h - l) ** 2 for l, h in zip(self._u_lo_list, self._u_hi_list)]  # noqa: B905
        self.action_space = spaces.Box(
            self._u_lo.astype(np.float32), self._u_hi.astype(np.float32), dtype=np.float32
        )
        n_obs = 3 + self.N_ATT_OBS + 6 + self._n_rotor_obs
        high = np.full(n_obs, self.OBS_MAX, dtype=np.float32)
        high[3 : 3 + self.N_ATT_OBS] = 1.0
        self.observation_space = spaces.Box(-high, high, dtype=np.float32)
        self._obs_lo = -high
        self._obs_hi = high
        self._ref = self._ref_next = self._reference_at(0.0)
        self._crash = ""
        self._trail: deque[np.ndarray] = deque(maxlen=300)

    _n_rotor_obs: ClassVar[int] = 0

    # ---------------------------------------------------------------- reference
    def _check_point(self, p: Any, what: str) -> np.ndarray:
        m = self.MAX_POSITION
        return as_vector(what, p, 3, -m, m, where=type(self).__name__, labels=("x", "y", "z"))

    def _set_reference(self, reference: Reference) -> None:
        """Validate and store a reference (point, callable or ``(T, 3)`` samples)."""
        self._ref_of: PositionReference = position_reference(
            reference, self.reference_dt, f"{type(self).__name__}: reference"
        )

    def _reference_at(self, t: float) -> np.ndarray:
        """Reference position at time ``t`` [s] (samples: interpolated linearly, then held)."""
        return self._ref_of(t)

    @property
    def reference(self) -> np.ndarray:
        """The current reference position [m] (a copy)."""
        return np.array(self._ref, dtype=np.float64)

    def reference_at(self, t: float) -> np.ndarray:
        """The reference position [m] at time ``t`` [s] since reset (a copy)."""
        return np.array(self._reference_at(float(t)), dtype=np.float64)

    # ---------------------------------------------------------------- plant / reset hooks
    def _build_plant(self, params: Any) -> None:
        super()._build_plant(params)
        self._up_z_next = self._step_extra[0]  # up_z of the simulated next state
        h = self.dt / self.substeps
        h_max = self.model.max_stable_step(params)
        if h > h_max:
            raise ValueError(
                f"{type(self).__name__}: ERK4 sub-step dt/substeps = {h:.4g} s is unstable for "
                f"this plant (largest stable sub-step {h_max:.4g} s, set by its parameters "
                f"{self.STIFF_PARAMS}); use at least substeps={math.ceil(self.dt / h_max)} "
                f"or a less stiff plant"
            )

    def sample_initial_state(self, options: dict[str, Any]) -> np.ndarray:
        rng = self.np_random
        e = self.init_noise
        pos = self.start + rng.uniform(-e, e, 3)
        angles = rng.uniform(-e, e, 3)
        vel = rng.uniform(-e, e, 3)
        rates = rng.uniform(-e, e, 3)
        return self._compose_state(pos, angles, vel, rates)

    def check_reset_options(self, options: dict[str, Any]) -> dict[str, Any]:
        checked: dict[str, Any] = {}
        if "reference" in options:  # validated (incl. its value at t = 0) before any change
            ref = position_reference(
                options.pop("reference"), self.reference_dt, f"{type(self).__name__}: reference"
            )
            checked["reference"] = (ref, ref(0.0))
        # a subclass accepts a reset option `key` by defining a pure validator
        # `_check_<key>(value) -> value` (e.g. the obstacle envs' "scene")
        extra = sorted(
            k
            for k in options
            if callable(getattr(self, f"_check_{k}", None))
            and not hasattr(QuadrotorEnv, f"_check_{k}")  # not the base classes' own checks
        )
        for key in extra:
            checked[key] = getattr(self, f"_check_{key}")(options.pop(key))
        if options:
            raise ValueError(
                f"{type(self).__name__}.reset: unknown option(s) {sorted(options)}; "
                f"known: {['reference', 'state', *extra]}"
            )
        return checked

    def on_reset(self, options: dict[str, Any]) -> None:
        if "reference" in options:
            self._ref_of, ref0 = options["reference"]
            self._ref = ref0
        else:
            self._ref = self._reference_at(0.0)  # validated when the reference was set
        self._ref_next = self._ref
        self._crash = self._crash_reason(self._x)
        self._trail.clear()
        self._trail.append(self._x[0:3].copy())

    # ---------------------------------------------------------------- step hooks
    def _step_outputs(self) -> list[ca.Function]:
        # the tilt of the next state, computed in the step's CasADi call (hot path)
        return [self.model.up_z]

    def _crash_reason(self, x: np.ndarray, up_z: float | None = None) -> str:
        """Why ``x`` counts as a crash (``""``: it does not); ``up_z``: the model's
        :attr:`~nmpc_gym.models.quadrotor.Quadrotor.up_z` of ``x`` if already known."""
        px, py, pz = x[0:3].tolist()
        if not _isfinite_all(x):
            return "non-finite"
        xmin, xmax, ymin, ymax, zmin, zmax = self._arena_list
        if pz < zmin:
            return "ground"
        if not (xmin <= px <= xmax and ymin <= py <= ymax and pz <= zmax):
            return "arena"
        if (self.model.up_z_numpy(x) if up_z is None else up_z) < self._cos_max_tilt:
            return "flipped"
        return self._extra_crash_reason(x)

    def _extra_crash_reason(self, x: np.ndarray) -> str:
        return ""

    def pre_step(self, t_next: float) -> None:
        # the reference at the end of the step, validated before the env changes
        self._ref_next = self._reference_at(t_next)

    def reward_and_done(
        self, x_prev: np.ndarray, u: np.ndarray, x: np.ndarray
    ) -> tuple[float, bool]:
        self._ref = ref = self._ref_next
        if self._nonfinite or self._out_of_range:  # x is the last valid state (kept)
            crash = "non-finite" if self._nonfinite else "out-of-range"
        else:
            crash = self._crash_reason(x, self._up_z_next.item())  # x: the simulator's output
        self._crash = crash
        if self.render_mode is not None:
            self._trail.append(x[0:3].copy())
        ex, ey, ez = (x[0:3] - ref).tolist()
        du = 0.0
        for ui, uh, w in zip(u.tolist(), self._u_hover_list, self._inv_range2):  # noqa: B905
            d = ui - uh
            du += d * d * w
        r = self.alive_bonus - _sqrt(ex * ex + ey * ey + ez * ez) - self.input_penalty * du
        if crash:
            r -= self.crash_penalty
            if not math.isfinite(r):
                r = -self.crash_penalty - self.OBS_MAX
        return r, bool(crash)

    def get_obs(self) -> np.ndarray:
        x = self._measured_state()
        obs = self._observe(x, x[0:3] - self._ref).astype(np.float32)
        if self._crash == "non-finite":
            np.nan_to_num(obs, copy=False, nan=0.0, posinf=self.OBS_MAX, neginf=-self.OBS_MAX)
        return obs.clip(self._obs_lo, self._obs_hi, out=obs)

    def extra_info(self) -> dict[str, Any]:
        ex, ey, ez = (self._x[0:3] - self._ref).tolist()
        return {
            "reference": np.array(self._ref, dtype=np.float64),
            "position_error": _sqrt(ex * ex + ey * ey + ez * ez),
            "crash": self._crash,
        }

    # ---------------------------------------------------------------- model-specific
    @abstractmethod
    def _compose_state(
        self, pos: np.ndarray, angles: np.ndarray, vel: np.ndarray, rates: np.ndarray
    ) -> np.ndarray:
        """The raw state from position, attitude angles, body velocity and rates."""

    @abstractmethod
    def _observe(self, x: np.ndarray, pos_err: np.ndarray) -> np.ndarray:
        """The observation of raw state ``x`` with position error ``pos_err``."""

    def body_to_inertial(self, x: np.ndarray | None = None) -> np.ndarray:
        """Rotation matrix body -> inertial of state ``x`` (default: current state), from
        the model's :attr:`~nmpc_gym.models.quadrotor.Quadrotor.body_to_inertial`."""
        return self.model.body_to_inertial_numpy(self._x if x is None else x)

    # ---------------------------------------------------------------- rendering
    #: Frame size [px] of ``render()``: two square panels side by side.
    RENDER_PANEL = 400
    #: Drawn arm length [px] (the vehicle is drawn enlarged, not to arena scale; the
    #: scale bar gives the arena's scale).
    RENDER_ARM_PX = 30.0
    #: Border around the arena in each panel, a fraction of the larger arena span.
    RENDER_MARGIN = 0.08
    #: ``(state index u, state index v, label)`` of the two panels.
    RENDER_VIEWS = ((0, 1, "top view (x-y)"), (0, 2, "side view (x-z)"))

    def render_viewports(self) -> list[Any]:
        """The :class:`~nmpc_gym.envs.rendering.Viewport` of each panel of
        :meth:`render_frame` (world metres -> pixels), for drawing on top of a frame."""
        from nmpc_gym.envs.rendering import Viewport

        n, m = self.RENDER_PANEL, self.RENDER_MARGIN
        return [
            Viewport(tuple(self.arena[ia]), tuple(self.arena[ib]), (k * n, 0, n, n), margin=m)
            for k, (ia, ib, _) in enumerate(self.RENDER_VIEWS)
        ]

    def render_frame(self) -> np.ndarray:
        """Top view (x-y) and side view (x-z) of the arena, 800 x 400 px.

        Each panel is labelled and has a scale bar; the vehicle is drawn enlarged (arms
        ``RENDER_ARM_PX`` long, rotor 1 red, the body z-axis green), with its trail, the
        reference (green circle) and, for a moving reference, its next 5 s (light
        green). The simulated time is printed bottom right, a crash in red bottom left
        (and the frame gets a red border).
        """
        from nmpc_gym.envs.rendering import Canvas, nice_length

        n = self.RENDER_PANEL
        cv = Canvas(2 * n, n, background=(250, 250, 250))
        x = self._x
        finite = _isfinite_all(x)
        R = self.body_to_inertial(x) if finite else np.eye(3)
        rotors_b = self.ROTOR_LAYOUT
        trail = np.array(self._trail) if self._trail else x[None, 0:3]
        ref = np.asarray(self._ref)
        future = self._future_reference()
        ink, grey = (40, 40, 40), (120, 120, 120)
        for k, ((ia, ib, label), view) in enumerate(
            zip(self.RENDER_VIEWS, self.render_viewports())  # noqa: B905
        ):
            (amin, amax), (bmin, bmax) = self.arena[ia], self.arena[ib]
            c0, r0 = view(amin, bmax)
            c1, r1 = view(amax, bmin)
            cv.rect(c0, r0, c1, r1, (255, 255, 255))
            cv.rect(c0, r0, c1, r1, (170, 170, 170), width=1.5)
            cv.text((k * n + n / 2, 6), label, ink, scale=2, anchor="center")
            names = "xyz"
            cv.text((c1 - 4, r1 + 4), names[ia], grey, scale=2, anchor="right")
            cv.text((c0 - 4, r0 + 2), names[ib], grey, scale=2, anchor="right")
            if ib == 2:  # ground
                cv.line(view(amin, bmin), view(amax, bmin), (130, 90, 50), width=3)
            # scale bar, bottom left (inside the top view's arena, under the side view's)
            bar = nice_length(amax - amin)
            y_bar = r1 - 12 if ib != 2 else min(r1 + 44, n - 30)
            cv.scale_bar((c0 + 12, y_bar), bar * view.scale, f"{bar:g} m", ink, scale=2)
            if future is not None:
                cv.polyline([view(p[ia], p[ib]) for p in future], (150, 200, 150), width=1.5)
            cv.polyline([view(p[ia], p[ib]) for p in trail], (120, 160, 230), width=2)
            rc = view(ref[ia], ref[ib])
            cv.circle(rc, 9, (40, 160, 60), width=2.5)
            cv.cross(rc, 5, (40, 160, 60), width=2.5)
            if not finite:
                continue
            c = view(x[ia], x[ib])
            arm = self.RENDER_ARM_PX
            for j, rb in enumerate(rotors_b):
                d = R @ rb  # unit arm direction, inertial
                tip = (c[0] + arm * d[ia], c[1] - arm * d[ib])
                cv.line(c, tip, (60, 60, 60), width=4)
                color = (210, 60, 50) if j == 0 else (70, 70, 200)
                cv.circle(tip, 8, color, width=2.5)
                cv.circle(tip, 3, color)
            up = R[:, 2]
            cv.line(c, (c[0] + 0.9 * arm * up[ia], c[1] - 0.9 * arm * up[ib]), (40, 160, 60), 3)
            cv.circle(c, 5, (20, 20, 20))
        cv.line((n, 0), (n, n), (120, 120, 120), width=2)
        cv.text((2 * n - 10, n - 24), f"t = {self._t:.2f} s", ink, scale=2, anchor="right")
        if self._crash:
            cv.text((n + 10, n - 24), f"crash: {self._crash}", (220, 30, 30), scale=2)
            cv.rect(1, 1, 2 * n - 1, n - 1, (220, 30, 30), width=4)
        return cv.image

    def _future_reference(self) -> np.ndarray | None:
        """Reference samples for drawing (none for a fixed point)."""
        ref = self._ref_of
        if ref.point is not None:
            return None
        if ref.samples is not None:
            return ref.samples[:: max(len(ref.samples) // 200, 1)]
        ts = self._t + np.linspace(0.0, 5.0, 60)
        return np.array([self._reference_at(float(t)) for t in ts])


def _isfinite_all(x: np.ndarray) -> bool:
    # A finite sum implies finite entries; an overflowing sum falls back to the exact test.
    return math.isfinite(x.sum()) or bool(np.all(np.isfinite(x)))


# ============================================================================= Crazyflie
class CrazyflieEnv(QuadrotorEnv):
    """Fly the Crazyflie 2.1 nano-quadrotor from hover to a position reference.

    ## Description
    The Crazyflie model of thesis eq. (3.33) (Table 3.2, mass 0.033 kg: see
    :class:`~nmpc_gym.models.CrazyflieParams`), 13 states, inputs the four propeller
    speeds. The env integrates the raw dynamics with ERK4 (``substeps`` per control
    period, default 3 x 5 ms in the thesis' 15 ms period of chapter 5) and enforces
    only the 0..22 krpm saturation. The quaternion is *not* renormalised by the env:
    the model's own norm-correction term (``params.quat_gain``) keeps it at unit norm,
    so ``env.step`` equals the model's ERK4 map exactly (tested to 1e-9 over minutes).

    ## Action Space
    ``Box(0, 22, (4,), float32)``: propeller speeds ``Omega_1..Omega_4`` [krpm]
    (X configuration of eq. 3.27). Hover: ``model.hover()[1]`` = 15.78 krpm each.
    Out-of-range actions are saturated and flagged in ``info["action_saturated"]``.

    ## Observation Space
    ``Box((13,), float32)``:

    | idx | observation | unit / scale |
    |-----|-------------|--------------|
    | 0-2 | ``p - p_ref(t)``: position error, inertial (North-West-Up) | m |
    | 3-6 | attitude quaternion ``(qw, qx, qy, qz)`` (Hamilton, state convention of the model) | - |
    | 7-9 | body-frame linear velocity ``v_b`` | m/s |
    | 10-12 | body rates ``omega / 10`` | 10 rad/s |

    Unbounded entries are clipped to +-100, the quaternion to +-1 (only matters with
    measurement noise). The raw state is ``env.unwrapped.state`` / ``info["state"]``.

    ## Rewards
    ``r = alive_bonus - ||p - p_ref(t)||_2 - input_penalty * sum_i ((u_i - u_hover) / 22)^2``
    per step (the distance in m after the step; the input term penalises deviation
    from hover thrust, normalised by the actuator range), minus ``crash_penalty`` on
    the step that crashes. With the default ``alive_bonus = 0`` the reward is always
    negative, so for RL set ``alive_bonus`` above the typical distance (e.g. 2) or a
    large ``crash_penalty``, or crashing early becomes attractive.

    ## Starting State
    Hover at ``start`` (default ``(0, 0, 1)`` m) with level attitude, plus
    ``U(-init_noise, init_noise)`` on position [m], roll/pitch/yaw [rad] (converted
    to the quaternion), body velocity [m/s] and body rates [rad/s]; or
    ``reset(options={"state": x})`` (validated). ``options={"reference": ref}`` swaps
    the reference for the episode.

    ## Episode End
    Terminated on a crash, reported in ``info["crash"]``: ``"ground"`` (``z`` below
    the arena floor, default 0), ``"arena"`` (outside ``arena``, default
    ``|x|, |y| <= 3``, ``z <= 3`` m), ``"flipped"`` (tilt of the body z-axis above
    ``max_tilt``, default 90 deg), ``"non-finite"`` or ``"out-of-range"`` (the
    integration left the valid states, ``model.state_range``: the last valid state is
    kept, ``info["nonfinite_state"]`` / ``info["state_out_of_range"]`` say which, a
    warning is logged). Truncated by the time limit
    (``max_episode_steps=1000``, 15 s at 15 ms) set at registration.

    ## Arguments
    ``gym.make("nmpc_gym/Crazyflie-v0", dt=0.015, substeps=3, reference=(1, -1, 1), ...)``:

    * ``dt``: control period [s] (thesis ch. 5: 15 ms); ``substeps``: ERK4 sub-steps;
      a sub-step beyond the stability limit raises ``ValueError``;
    * ``reference``: a fixed point ``(3,)`` [m] (default ``(1, -1, 1)``, the thesis'
      step target ``p^d``), a callable ``t -> (3,)`` of the time since reset
      (e.g. :func:`helix_reference`), or samples ``(T, 3)`` spaced ``reference_dt``
      (default ``dt``), interpolated linearly and held after the last one;
      ``None``: hold ``start``;
    * ``start``: hover position at reset [m]; ``init_noise``: its noise half-width;
    * ``arena``: ``((xmin, xmax), (ymin, ymax), (zmin, zmax))`` [m], ``zmin`` is the ground;
    * ``max_tilt``: flip threshold [rad];
    * ``input_penalty``, ``crash_penalty``, ``alive_bonus``: reward weights;
    * ``params``: :class:`~nmpc_gym.models.CrazyflieParams` of the nominal model;
    * ``plant_params``, ``randomize``, ``obs_noise_std``: model-plant mismatch and
      measurement noise (see :class:`~nmpc_gym.envs.base.ModelEnv`);
    * ``normalize_actions``: ``True`` for actions in ``[-1, 1]`` mapped affinely onto the
      physical box (``info`` then also has ``action_low`` / ``action_high``; see
      :class:`~nmpc_gym.envs.base.ModelEnv`); default ``False``: physical units;
    * ``render_mode``: ``"rgb_array"`` (800x400x3 ``uint8``: labelled top view x-y and
      side view x-z with scale bars, arena, trail, reference marker, vehicle drawn
      enlarged with rotor 1 red, simulated time and crash reason; numpy only) or
      ``"human"`` (pygame window, ``pip install "nmpc_gym[viz]"``).

    ## Info
    ``state``, ``time``, ``applied_action``, ``action_saturated``, ``reference`` (current
    reference position), ``position_error`` [m], ``crash`` (``""`` or the reason).

    ## Version History
    * v0: initial version.
    """

    DEFAULT_SUBSTEPS = 3
    DEFAULT_MAX_TILT = math.pi / 2
    N_ATT_OBS = 4
    STIFF_PARAMS = ("quat_gain",)
    # Rotor positions / l from the moments of eq. (3.27): M_x = sum y_i F_i, M_y = -sum x_i F_i.
    ROTOR_LAYOUT = np.array(
        [[1.0, -1.0, 0.0], [-1.0, -1.0, 0.0], [-1.0, 1.0, 0.0], [1.0, 1.0, 0.0]]
    ) / math.sqrt(2)

    def __init__(self, *, params: CrazyflieParams | None = None, **kwargs: Any) -> None:
        super().__init__(Crazyflie(params), **kwargs)

    def _compose_state(self, pos, angles, vel, rates):  # type: ignore[no-untyped-def]
        x, _ = self.model.hover(tuple(pos))
        x[3:7] = euler_to_quat(*angles)
        x[7:10] = vel
        x[10:13] = rates
        return x

    def _observe(self, x: np.ndarray, pos_err: np.ndarray) -> np.ndarray:
        obs = np.empty(13)
        obs[0:3] = pos_err
        obs[3:10] = x[3:10]
        obs[10:13] = x[10:13] * (1.0 / self.RATE_SCALE)
        return obs


# ============================================================================= MikroKopter
class MikroKopterEnv(QuadrotorEnv):
    """Fly the MikroKopter quadrotor (with rotor dynamics) from hover to a position reference.

    ## Description
    The MikroKopter model of thesis eq. (3.35) (Table 3.3 in the unit system of
    :class:`~nmpc_gym.models.MikroKopterParams`: rotor speeds in kHz, torques in N m),
    16 states including the four rotor speeds; inputs the four rotor torques. The env
    integrates the raw dynamics with ERK4, default 3 sub-steps of 5 ms in the 15 ms
    period of chapter 7 (Table 7.1: 0.75 s / 50); the rotor mode's eigenvalue at the
    speed bound is ``-28.75 /s``, so a sub-step uses 5 % of ERK4's stability range,
    and a user choice above ``model.max_stable_step()`` (97 ms) raises ``ValueError``.
    Only the torque saturation ``|tau| <= 0.1285 N m`` is enforced; the Table-7.1 rotor
    speed bound ``0 <= Omega <= 0.09 kHz`` is reported in ``info``, not enforced.

    ## Action Space
    ``Box(-0.1285, 0.1285, (4,), float32)``: rotor torques ``tau_1..tau_4`` [N m]
    (+ configuration of eq. 3.28). Hover: ``model.hover()[1]`` = 0.0756 N m each.

    ## Observation Space
    ``Box((19,), float32)``:

    | idx | observation | unit / scale |
    |-----|-------------|--------------|
    | 0-2 | ``p - p_ref(t)``: position error, inertial (North-West-Up) | m |
    | 3-5 | ``sin(phi), sin(theta), sin(psi)`` (Z-Y-X Euler angles) | - |
    | 6-8 | ``cos(phi), cos(theta), cos(psi)`` | - |
    | 9-11 | body-frame linear velocity ``v_b`` | m/s |
    | 12-14 | body rates ``omega / 10`` | 10 rad/s |
    | 15-18 | ``(Omega_i - Omega_hover) / (omega_max - Omega_hover)`` | 0: hover, 1: 0.09 kHz |

    Unbounded entries are clipped to +-100.

    ## Rewards
    As :class:`CrazyflieEnv`: ``r = alive_bonus - ||p - p_ref(t)||_2 - input_penalty *
    sum_i ((tau_i - tau_hover) / 0.257)^2``, minus ``crash_penalty`` on a crash.

    ## Starting State
    Hover at ``start`` (default ``(0, 0, 1)`` m): level, rotors at the hover speed
    0.0655 kHz, plus ``U(-init_noise, init_noise)`` on position, Euler angles, body
    velocity and rates; or ``reset(options={"state": x})`` (validated; rotor speeds
    that make the ERK4 sub-step unstable raise ``ValueError``).

    ## Episode End
    As :class:`CrazyflieEnv` (``"ground"``, ``"arena"``, ``"flipped"``, ``"non-finite"``;
    the default ``max_tilt`` is 85 deg, away from the Euler-angle singularity at
    ``theta = 90 deg``), plus ``"rotor-stall"``: a rotor speed below 0. Eq. (3.31) with
    thrust ``C_T Omega^2`` and drag ``C_D Omega^2`` is only valid for ``Omega >= 0``
    (a reversed rotor would still lift, and its speed diverges in finite time under
    negative torque), so a stalled rotor ends the episode like a crash.

    ## Arguments
    As :class:`CrazyflieEnv`, with ``params``: :class:`~nmpc_gym.models.MikroKopterParams`.

    ## Info
    As :class:`CrazyflieEnv`, plus ``omega_max`` [kHz], ``rotor_speed_violation``
    (``max(Omega - omega_max, 0, -Omega)`` per rotor [kHz]) and ``rotor_limit_exceeded``.

    ## Version History
    * v0: initial version.
    """

    DEFAULT_SUBSTEPS = 3
    DEFAULT_MAX_TILT = math.radians(85.0)
    N_ATT_OBS = 6
    STIFF_PARAMS = ("J_m", "C_D", "D", "omega_max")
    _n_rotor_obs = 4
    # Rotor positions / l from the moments of eq. (3.28): rotor 1 on +x, 2 on +y, 3 on -x, 4 on -y.
    ROTOR_LAYOUT = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])

    def __init__(self, *, params: MikroKopterParams | None = None, **kwargs: Any) -> None:
        model = MikroKopter(params)
        self._omega_hover = model.hover_speed
        self._omega_max = float(model.params.omega_max)
        self._rotor_scale = 1.0 / (self._omega_max - self._omega_hover)
        super().__init__(model, **kwargs)

    def check_initial_state(self, x: np.ndarray) -> None:
        om = float(np.max(np.abs(x[12:16])))
        h = self.dt / self.substeps
        h_max = self.model.max_stable_step(self._plant_params, omega=om)
        if h > h_max:
            z = ERK4_STABILITY_REAL * h / h_max
            raise ValueError(
                f"MikroKopterEnv.reset: rotor speed {om:.4g} kHz makes the ERK4 sub-step {h:.4g} s "
                f"unstable (|lambda| h = {z:.3g} > {ERK4_STABILITY_REAL:.4g}); use more substeps"
            )

    def _compose_state(self, pos, angles, vel, rates):  # type: ignore[no-untyped-def]
        x, _ = self.model.hover(tuple(pos))
        x[3:6] = angles
        x[6:9] = vel
        x[9:12] = rates
        return x

    def _observe(self, x: np.ndarray, pos_err: np.ndarray) -> np.ndarray:
        obs = np.empty(19)
        obs[0:3] = pos_err
        g = x[3:6]
        obs[3:6] = np.sin(g)
        obs[6:9] = np.cos(g)
        obs[9:12] = x[6:9]
        obs[12:15] = x[9:12] * (1.0 / self.RATE_SCALE)
        obs[15:19] = (x[12:16] - self._omega_hover) * self._rotor_scale
        return obs

    def _extra_crash_reason(self, x: np.ndarray) -> str:
        return "rotor-stall" if min(x[12:16].tolist()) < 0.0 else ""

    def extra_info(self) -> dict[str, Any]:
        info = super().extra_info()
        om = self._x[12:16]
        viol = np.maximum(np.maximum(om - self._omega_max, -om), 0.0)
        info["omega_max"] = self._omega_max
        info["rotor_speed_violation"] = viol
        info["rotor_limit_exceeded"] = bool(viol.any())
        return info
