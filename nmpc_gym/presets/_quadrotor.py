"""Flight limits shared by the quadrotor presets: tilt, body rates, speed, floor, geofence.

Each quadrotor preset names where its state keeps position, body velocity and body rates
and how tall its attitude is (``model.up_z``, the cosine of the tilt, from the model's
own rotation); this module turns those into the soft constraints of the safety filter's
OCP, on top of the model's own input bounds (hard) and state limits (soft):

* tilt: ``up_z(x) >= cos(tilt_max)`` (nonlinear);
* speed: ``|v_b|^2 <= speed_max^2`` (nonlinear; ``|v_b| = |v|``, rotations keep length);
* body rates: ``|omega_i| <= rate_max_i`` (box);
* floor and geofence: ``z >= floor``, ``lo <= p <= hi`` (box);
* stopping point (nonlinear, on every node incl. the terminal one): the point where the
  vehicle would come to rest if it started braking now, ``s = p + t_r v + v |v| / (2 a)``
  (per inertial axis, ``v = R(x) v_b``), stays inside the fence and above the floor.

Why the stopping point: the filter looks ahead N = 10 x 15 ms = 150 ms, 0.2 m at the
speed limit, while a quadrotor needs ~0.5 m to stop from it (it must first rotate
against its motion). Position bounds alone come into view too late to be kept: measured
on main at 5273394 (``nmpc-gym bench filter``), 2/100 random-proposal Crazyflie episodes
flew into the fence at ~1.4 m/s, crossed it and left the arena. The stopping-point rows
make the envelope (nearly) recursively feasible with the short horizon: a state whose
stopping point is inside the fence can always brake without leaving it (the terminal
set of the predictive safety filter, Wabersich & Zeilinger 2021, in its simplest form:
a braking manoeuvre as the backup controller).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import casadi as ca
import numpy as np

from nmpc_gym.models.quadrotor import Quadrotor
from nmpc_gym.nmpc.ocp import OCP
from nmpc_gym.presets import Preset

__all__ = ["FlightLimits", "QuadrotorPreset", "flight_limit_options"]


@dataclass(frozen=True)
class FlightLimits:
    """The operational envelope a quadrotor filter keeps (soft constraints).

    The filter looks ahead N = 10 intervals of the env's 15 ms (150 ms, 0.2 m at the
    speed limit), less than a quadrotor needs to stop; the stopping point
    (:meth:`stopping`, ``brake_fraction``) carries the braking distance into every node
    instead (see the module docstring). ``margin = 0.5`` m from the arena walls is the
    room left for the soft rows' excess and the model error. Measured with
    ``nmpc-gym bench filter --robots crazyflie mikrokopter --episodes 100`` (uniformly
    random proposals, 10 s): without the stopping point 2/100 Crazyflie episodes left
    the arena (the speed row gave way to 2.45 m/s next to the fence and the floor);
    with it 0/100 on each robot, and the speed, tilt, floor and fence rows are never
    exceeded at a sample (the body rates by up to 2.2 rad/s on the Crazyflie, whose
    random rotor speeds spin it up within one 15 ms step).

    Attributes:
        tilt_max: largest tilt of the body z-axis from the vertical [rad] (default 45 deg).
        rate_max: largest body rates ``|omega|`` [rad/s] about x, y, z.
        speed_max: largest speed [m/s].
        floor: lowest altitude [m] (the envs' ground is ``z = 0``).
        geofence: ``((xlo, xhi), (ylo, yhi), (zlo, zhi))`` [m] or ``None``; the safety
            filter fills it from the env's ``arena`` (less :attr:`margin`) when ``None``.
        margin: distance [m] kept from the env's arena walls and ceiling.
        rho: exact (L1) penalty of violating a comfort limit (body rates, speed) by its
            own scale (``rate_max_i``, ``speed_max^2``): the penalties are normalised, so
            a limit in kHz weighs as much as one in rad/s.
        rho_crash: the same for the limits whose violation is a crash or loss of control
            (floor, geofence, tilt, the model's own state limits such as rotor speeds),
            per unit of their scale (1 m; the tilt row's ``1 - cos(tilt_max)``; the
            state limit's magnitude); set it above ``rho`` to resolve conflicts in their
            favour. Measured (``nmpc-gym bench filter``): with penalties per *raw* unit a
            stalled rotor (0.02 kHz) weighed less than 0.5 rad/s of body rate (MikroKopter
            7/20 stalls); normalised (and without the stopping point), 98/100
            random-proposal episodes flew on each robot.
        brake_fraction: the fraction of the largest braking deceleration that the
            stopping point assumes (:meth:`stopping`); ``0`` drops the stopping-point
            rows. Below 1 it leaves thrust for holding altitude and attitude while
            braking, and covers braking along two axes at once (each axis is checked on
            its own).
    """

    tilt_max: float = np.pi / 4
    rate_max: tuple[float, float, float] = (6.0, 6.0, 3.0)
    speed_max: float = 1.5
    floor: float = 0.15
    geofence: tuple[tuple[float, float], ...] | None = None
    margin: float = 0.5
    rho: float = 1e4
    rho_crash: float = 1e4
    brake_fraction: float = 0.5

    def __post_init__(self) -> None:
        if not (0 < self.tilt_max < np.pi / 2):
            raise ValueError(f"FlightLimits.tilt_max must be in (0, pi/2) rad, got {self.tilt_max}")
        rates = np.asarray(self.rate_max, dtype=float)
        if rates.shape != (3,) or not np.all(np.isfinite(rates)) or np.any(rates <= 0):
            raise ValueError(
                f"FlightLimits.rate_max must be 3 positive numbers, got {self.rate_max}"
            )
        for name in ("speed_max", "rho", "rho_crash"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"FlightLimits.{name} must be positive and finite, got {v}")
        for name in ("floor", "margin"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"FlightLimits.{name} must be >= 0 and finite, got {v}")
        if not (np.isfinite(self.brake_fraction) and 0 <= self.brake_fraction <= 1):
            raise ValueError(
                f"FlightLimits.brake_fraction must be in [0, 1], got {self.brake_fraction}"
            )
        if self.geofence is not None:
            g = np.asarray(self.geofence, dtype=float)
            if g.shape != (3, 2) or not np.all(np.isfinite(g)) or np.any(g[:, 0] >= g[:, 1]):
                raise ValueError(
                    f"FlightLimits.geofence must be ((xlo, xhi), (ylo, yhi), (zlo, zhi)) with "
                    f"lo < hi, got {self.geofence}"
                )

    def with_arena(self, arena: Sequence[Sequence[float]] | None) -> FlightLimits:
        """These limits with the geofence set to ``arena`` less the margin from the walls
        and the ceiling (if not set); the fence's lower side is the arena's floor plus
        :attr:`floor` (the margin does not apply downwards: the envs start from 0.3-0.4 m,
        and a fence above the start state would be violated from the first step)."""
        if self.geofence is not None or arena is None:
            return self
        a = np.asarray(arena, dtype=float)
        fence = [(float(lo + self.margin), float(hi - self.margin)) for lo, hi in a]
        fence[2] = (float(a[2, 0] + self.floor), float(a[2, 1] - self.margin))
        return FlightLimits(**{**self.__dict__, "geofence": tuple(fence)})

    def stopping(
        self, g: float, thrust_to_weight: float, lag: float = 0.0
    ) -> tuple[float, np.ndarray]:
        """``(t_r, a)``: reaction time [s] and braking decelerations ``(a_x, a_y, a_z)``
        [m/s^2] of the stopping point ``s = p + t_r v + v |v| / (2 a)``.

        From the vehicle's own numbers: gravity ``g``, the thrust-to-weight ratio at the
        rotor-speed bound (thrust ``C_T Omega^2``: ``(Omega_max / Omega_hover)^2``) and
        the actuator ``lag`` (the MikroKopter's rotor time constant).

        * horizontal: braking at constant altitude tilted by ``theta`` needs the thrust
          ``g / cos(theta)`` and gives ``g tan(theta)``; within the tilt limit and the
          thrust, ``a_h = brake_fraction * g * min(tan(tilt_max), sqrt(T/W^2 - 1))``;
        * vertical: a descent is stopped by the excess thrust ``(T/W - 1) g``, a climb by
          gravity (rotors idle): ``a_z = brake_fraction * g * min(T/W - 1, 1)``;
        * reaction: before braking the vehicle may have to turn from the tilt limit
          towards the wall to the braking tilt against it, at the roll/pitch rate limit:
          ``t_r = lag + (tilt_max + atan(a_h / g)) / min(rate_max_x, rate_max_y)``.

        Crazyflie (T/W = 1.94): ``a_h = 4.9``, ``a_z = 4.6`` m/s^2, ``t_r = 0.21`` s, i.e.
        0.54 m to stop from the 1.5 m/s speed limit.
        """
        if not (np.isfinite(thrust_to_weight) and thrust_to_weight > 1):
            raise ValueError(
                f"FlightLimits.stopping: thrust_to_weight must be > 1, got {thrust_to_weight}"
            )
        f = self.brake_fraction
        a_h = f * g * min(np.tan(self.tilt_max), np.sqrt(thrust_to_weight**2 - 1.0))
        a_z = f * g * min(thrust_to_weight - 1.0, 1.0)
        t_r = float(lag) + (self.tilt_max + np.arctan(a_h / g)) / min(self.rate_max[:2])
        return float(t_r), np.array([a_h, a_h, a_z])


def flight_limit_options(
    model: Quadrotor,
    limits: FlightLimits,
    *,
    vel_idx: Sequence[int],
    rate_idx: Sequence[int],
    pos_idx: Sequence[int] = (0, 1, 2),
    stopping: tuple[float, Any] | None = None,
) -> dict[str, Any]:
    """OCP options for the model's state limits plus ``limits``, all soft with L1 penalties
    normalised by each limit's scale (see :class:`FlightLimits`).

    ``stopping``: ``(t_r, a)`` of :meth:`FlightLimits.stopping`; if given (and
    ``limits.brake_fraction > 0``), the stopping point is kept inside the geofence (x, y:
    when there is one) and above the floor, on every stage and at the terminal node,
    with the crash-class penalty per metre. Without it the options hold no terminal
    nonlinear rows (the obstacle filter stacks its own there)."""
    lim = model.state_limits
    idx, lb, ub = list(lim.idx), list(lim.lb), list(lim.ub)
    # per box: (scale, penalty) -- the model's limits by their magnitude, crash class
    scale = [max(abs(lo), abs(hi)) if np.isfinite(max(abs(lo), abs(hi))) else 1.0
             for lo, hi in zip(lb, ub, strict=True)]  # fmt: skip
    rho = [limits.rho_crash] * len(idx)

    def bound(i: int, lo: float, hi: float, sc: float, r: float) -> None:
        if i in idx:
            j = idx.index(i)
            lb[j], ub[j] = max(lb[j], lo), min(ub[j], hi)
            scale[j], rho[j] = min(scale[j], sc), max(rho[j], r)
        else:
            idx.append(int(i))
            lb.append(float(lo))
            ub.append(float(hi))
            scale.append(float(sc))
            rho.append(float(r))

    for i, r in zip(rate_idx, limits.rate_max, strict=True):
        bound(i, -r, r, float(r), limits.rho)
    fence = limits.geofence
    if fence is not None:
        for i, (lo, hi) in zip(pos_idx, fence, strict=True):
            bound(i, lo, hi, 1.0, limits.rho_crash)
    bound(pos_idx[2], limits.floor, np.inf, 1.0, limits.rho_crash)
    v = [int(i) for i in vel_idx]
    pos = [int(i) for i in pos_idx]
    up_z, rot = model.up_z, model.body_to_inertial
    lh = [float(np.cos(limits.tilt_max)), 0.0]
    # the tilt row's upper side 1 + 1e-9: up_z <= 1 always holds, but its linearisation
    # does not; the side keeps the QP's attitude step where the linearisation is valid
    # (without it, Crazyflie random proposals: largest body-rate excess per episode
    # 0.09 -> 0.70 rad/s median, 0.86 -> 3.25 worst; the obstacles helper saw the Riccati
    # IPM break down on this side at N = 50, not seen here: 0 dense QPs in 66,700 steps)
    uh = [1.0 + 1e-9, float(limits.speed_max) ** 2]
    w_h = [
        limits.rho_crash / (1.0 - np.cos(limits.tilt_max)),
        limits.rho / float(limits.speed_max) ** 2,
    ]
    # stopping-point rows: the axes with a finite side (x, y: the fence; z: the floor,
    # and the fence's ceiling)
    axes: list[int] = []
    if stopping is not None and limits.brake_fraction > 0:
        lo_s = [-np.inf, -np.inf, float(limits.floor)]
        hi_s = [np.inf, np.inf, np.inf]
        if fence is not None:
            for k, (lo, hi) in enumerate(fence):
                lo_s[k], hi_s[k] = max(lo_s[k], float(lo)), float(hi)
        axes = [k for k in range(3) if np.isfinite(lo_s[k]) or np.isfinite(hi_s[k])]
        t_r, a_brake = float(stopping[0]), np.asarray(stopping[1], dtype=float).reshape(3)
        lh += [lo_s[k] for k in axes]
        uh += [hi_s[k] for k in axes]
        w_h += [limits.rho_crash] * len(axes)

    def rows(x: ca.SX) -> ca.SX:
        vb = ca.vertcat(*[x[i] for i in v])
        out = [up_z(x), ca.dot(vb, vb)]
        if axes:
            vi = rot(x) @ vb  # inertial velocity
            for k in axes:
                out.append(x[pos[k]] + t_r * vi[k] + vi[k] * ca.fabs(vi[k]) / (2 * a_brake[k]))
        return ca.vertcat(*out)

    def h(x: ca.SX, u: ca.SX, p: ca.SX) -> ca.SX:
        return rows(x)

    nb, nh = len(idx), len(lh)
    w_box = np.asarray(rho) / np.asarray(scale)
    w = np.concatenate([w_box, w_h])
    z = np.zeros(nb + nh)
    opts: dict[str, Any] = {
        "idxbx": idx,
        "lbx": np.asarray(lb, dtype=float),
        "ubx": np.asarray(ub, dtype=float),
        "idxsbx": list(range(nb)),
        "con_h_expr": h,
        "lh": lh,
        "uh": uh,
        "idxsh": list(range(nh)),
        "Zl": z,
        "Zu": z.copy(),
        "zl": w,
        "zu": w.copy(),
        "Zl_e": np.zeros(nb),
        "Zu_e": np.zeros(nb),
        "zl_e": w_box.copy(),
        "zu_e": w_box.copy(),
    }
    if axes:  # the terminal node: every nonlinear row (tilt, speed, stopping point)
        opts.update({
            "con_h_expr_e": lambda x, p: rows(x),
            "lh_e": list(lh),
            "uh_e": list(uh),
            "idxsh_e": list(range(nh)),
            "Zl_e": z.copy(),
            "Zu_e": z.copy(),
            "zl_e": w.copy(),
            "zu_e": w.copy(),
        })  # fmt: skip
    return opts


class QuadrotorPreset(Preset):
    """What the quadrotor presets share: a hover reference, the flight envelope (soft,
    exact L1) on top of the model's input bounds and state limits, the env's arena as
    geofence, and per mode the weights of :meth:`weights`.

    Subclasses set the state indices (:attr:`POS_IDX`, :attr:`VEL_IDX`, :attr:`RATE_IDX`)
    and :meth:`weights`; ``limits=False`` in :meth:`ocp` drops the envelope.

    Args:
        limits: the default envelope (a :class:`FlightLimits`).
    """

    POS_IDX: tuple[int, int, int] = (0, 1, 2)
    VEL_IDX: tuple[int, int, int]
    RATE_IDX: tuple[int, int, int]
    #: Gauss-Newton iterations per sample of the action filter (1: the thesis' RTI).
    #: Two by default: with rotor speeds as inputs (Crazyflie) a random proposal lies
    #: 10+ krpm from the linearisation point and the moments go with ``Omega^2``, so one
    #: RTI iteration mispredicts the next body rate by up to ~3 rad/s. ``nmpc-gym bench
    #: filter --episodes 100``, Crazyflie, uniformly random proposals: largest body-rate
    #: excess per episode 0.48 -> 0.09 rad/s median, 2.15 -> 0.86 rad/s worst; loop
    #: 1.0 -> 1.2 ms median; 0 crashes, 0 fallbacks with either. The MikroKopter, whose
    #: torques act through its rotor lag, keeps one (0.007 rad/s).
    ACTION_SQP_ITERS: ClassVar[int] = 2

    def __init__(self, limits: FlightLimits | None = None) -> None:
        self.limits = FlightLimits() if limits is None else limits

    def filter_settings(self, mode: str, period: float) -> dict[str, Any]:
        """The generic settings (``"auto"`` warm start in action mode) with
        :attr:`ACTION_SQP_ITERS` Gauss-Newton iterations per action-filter sample."""
        settings = super().filter_settings(mode, period)
        if mode == "action" and self.ACTION_SQP_ITERS > 1:
            settings["solver_options"] = {"sqp_iters": int(self.ACTION_SQP_ITERS)}
        return settings

    def env_options(self, env: Any) -> dict[str, Any]:
        arena = getattr(env, "arena", None)
        return {} if arena is None else {"arena": np.asarray(arena, dtype=float)}

    def weights(self, model: Quadrotor, mode: str) -> dict[str, Any]:
        """``W`` / ``W_e`` for ``mode`` (none: the generic identity weights)."""
        return {}

    def rotor_speed_max(self, model: Quadrotor) -> float:
        """The largest rotor speed (units of ``model.hover_speed``): the input bound,
        the inputs being rotor speeds (Crazyflie); subclasses with rotor-speed states
        override it."""
        return float(np.min(model.u_max))

    def actuator_lag(self, model: Quadrotor) -> float:
        """Time [s] the thrust takes to follow the input (0: rotor speeds are inputs)."""
        return 0.0

    def stopping(self, model: Quadrotor, limits: FlightLimits) -> tuple[float, np.ndarray]:
        """``(t_r, a)`` of the stopping point (:meth:`FlightLimits.stopping`) from the
        model's gravity, rotor-speed bound, hover speed and actuator lag."""
        tw = (self.rotor_speed_max(model) / model.hover_speed) ** 2
        return limits.stopping(float(model.params.g), tw, self.actuator_lag(model))

    def envelope_options(self, model: Quadrotor, limits: FlightLimits) -> dict[str, Any]:
        """The OCP options of ``limits`` for ``model`` (subclasses may tighten them)."""
        return flight_limit_options(
            model, limits, vel_idx=self.VEL_IDX, rate_idx=self.RATE_IDX, pos_idx=self.POS_IDX,
            stopping=self.stopping(model, limits),
        )  # fmt: skip

    def ocp(  # type: ignore[override]
        self,
        model: Quadrotor,
        *,
        position: Any = (0.0, 0.0, 0.0),
        mode: str = "reference",
        limits: FlightLimits | bool | None = None,
        arena: Any = None,
        **kw: Any,
    ) -> OCP:
        x_eq, u_eq = model.hover(tuple(position))
        for k, v in self.weights(model, mode).items():
            kw.setdefault(k, v)
        kw.setdefault("yref", np.concatenate([x_eq, u_eq]))
        kw.setdefault("yref_e", x_eq)
        if limits is not False:
            env_limits = (self.limits if limits in (None, True) else limits).with_arena(arena)
            for k, v in self.envelope_options(model, env_limits).items():
                kw.setdefault(k, v)
        return super().ocp(model, mode=mode, **kw)
