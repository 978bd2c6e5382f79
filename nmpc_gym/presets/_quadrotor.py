"""Flight limits shared by the quadrotor presets: tilt, body rates, speed, floor, geofence.

Each quadrotor preset names where its state keeps position, body velocity and body rates
and how tall its attitude is (``model.up_z``, the cosine of the tilt, from the model's
own rotation); this module turns those into the soft constraints of the safety filter's
OCP, on top of the model's own input bounds (hard) and state limits (soft):

* tilt: ``up_z(x) >= cos(tilt_max)`` (nonlinear);
* speed: ``|v_b|^2 <= speed_max^2`` (nonlinear; ``|v_b| = |v|``, rotations keep length);
* body rates: ``|omega_i| <= rate_max_i`` (box);
* floor and geofence: ``z >= floor``, ``lo <= p <= hi`` (box).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from nmpc_gym.models.quadrotor import Quadrotor
from nmpc_gym.nmpc.ocp import OCP
from nmpc_gym.presets import Preset

__all__ = ["FlightLimits", "QuadrotorPreset", "flight_limit_options"]


@dataclass(frozen=True)
class FlightLimits:
    """The operational envelope a quadrotor filter keeps (soft constraints).

    The defaults are sized to the filter's look-ahead (N = 10 intervals of the env's
    15 ms, 150 ms): from ``speed_max = 1.5`` m/s both quadrotors stop within the
    ``margin = 0.5`` m kept from the arena (``nmpc-gym bench filter``: with 2 m/s and
    0.3 m, 1 of 20 random-proposal episodes per robot left the arena; longer horizons
    made the exact-penalty QPs fail more often than they helped).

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
            7/20 stalls); normalised, 98/100 random-proposal episodes fly on each robot
            (the remaining 1-2 % vary with these settings: ``rho = 1e3`` left the
            Crazyflie's speed unheld on seed 96, ``rho_crash = 1e5`` made the QPs fail
            more often).
    """

    tilt_max: float = np.pi / 4
    rate_max: tuple[float, float, float] = (6.0, 6.0, 3.0)
    speed_max: float = 1.5
    floor: float = 0.15
    geofence: tuple[tuple[float, float], ...] | None = None
    margin: float = 0.5
    rho: float = 1e4
    rho_crash: float = 1e4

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


def flight_limit_options(
    model: Quadrotor,
    limits: FlightLimits,
    *,
    vel_idx: Sequence[int],
    rate_idx: Sequence[int],
    pos_idx: Sequence[int] = (0, 1, 2),
) -> dict[str, Any]:
    """OCP options for the model's state limits plus ``limits``, all soft with L1 penalties
    normalised by each limit's scale (see :class:`FlightLimits`)."""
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
    up_z = model.up_z

    def h(x: ca.SX, u: ca.SX, p: ca.SX) -> ca.SX:
        vb = ca.vertcat(*[x[i] for i in v])
        return ca.vertcat(up_z(x), ca.dot(vb, vb))

    nb = len(idx)
    w_box = np.asarray(rho) / np.asarray(scale)
    w_h = np.array([
        limits.rho_crash / (1.0 - np.cos(limits.tilt_max)),
        limits.rho / float(limits.speed_max) ** 2,
    ])  # fmt: skip
    w = np.concatenate([w_box, w_h])
    z = np.zeros(nb + 2)
    return {
        "idxbx": idx,
        "lbx": np.asarray(lb, dtype=float),
        "ubx": np.asarray(ub, dtype=float),
        "idxsbx": list(range(nb)),
        "con_h_expr": h,
        "lh": [float(np.cos(limits.tilt_max)), 0.0],
        "uh": [1.0 + 1e-9, float(limits.speed_max) ** 2],
        "idxsh": [0, 1],
        "Zl": z,
        "Zu": z.copy(),
        "zl": w,
        "zu": w.copy(),
        "Zl_e": np.zeros(nb),
        "Zu_e": np.zeros(nb),
        "zl_e": w_box.copy(),
        "zu_e": w_box.copy(),
    }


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

    def __init__(self, limits: FlightLimits | None = None) -> None:
        self.limits = FlightLimits() if limits is None else limits

    def env_options(self, env: Any) -> dict[str, Any]:
        arena = getattr(env, "arena", None)
        return {} if arena is None else {"arena": np.asarray(arena, dtype=float)}

    def weights(self, model: Quadrotor, mode: str) -> dict[str, Any]:
        """``W`` / ``W_e`` for ``mode`` (none: the generic identity weights)."""
        return {}

    def envelope_options(self, model: Quadrotor, limits: FlightLimits) -> dict[str, Any]:
        """The OCP options of ``limits`` for ``model`` (subclasses may tighten them)."""
        return flight_limit_options(
            model, limits, vel_idx=self.VEL_IDX, rate_idx=self.RATE_IDX, pos_idx=self.POS_IDX
        )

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
