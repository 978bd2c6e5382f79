"""Pendubot preset (thesis ch. 4): OCP (4.1), the balancing LQR, its switch box, filter settings.

Every limit is read from the model (``PendubotParams.u_max``, ``PendubotParams.dq_max``),
every period from the caller (the env's ``dt``): a retargeted Pendubot (other masses, a
6 N m motor, other velocity limits) gets its own limits enforced.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from nmpc_gym.models.pendubot import Pendubot
from nmpc_gym.nmpc.ocp import OCP
from nmpc_gym.policies.lqr import LQR, HysteresisSwitch
from nmpc_gym.presets import Preset, register_preset

__all__ = [
    "PENDUBOT_Q",
    "PENDUBOT_R",
    "PendubotPreset",
    "pendubot_lqr",
    "pendubot_ocp",
    "pendubot_switch",
]

#: OCP (4.1): stage weight on ``(q1, q2, dq1, dq2, u)`` and terminal weight on the state.
W_STAGE = (3.0, 3.0, 1.0, 1.0, 5.0)
W_TERMINAL = (3.0, 3.0, 1.0, 1.0)
#: OCP (4.1): penalty of the soft velocity bounds.
RHO = 40.0
#: OCP (4.1): number of shooting intervals.
N_HORIZON = 10
#: Shortest shooting interval [s] of the action filter's default OCP and their number:
#: a ~0.6 s look-ahead, each of these intervals one ERK4 step (velocity error vs the
#: plant's five 2 ms steps <= 5e-5 rad/s over the operating range, measured).
#: Measured (``nmpc-gym bench filter``, bang-bang 1e3 N m held 50 steps, 100 episodes,
#: the proposal as first-input reference): 0.3 s (30 intervals) let 11 of 100 episodes
#: break a limit by up to 2.9 rad/s -- the state had left the viable set before the
#: horizon saw it (checked with a 1.5 s IPOPT viability problem); 0.1 s, 13 rad/s.
ACTION_INTERVAL = 0.01
ACTION_N = 59
#: Penalty of the optional soft terminal set ``|dq_N| <= c dq_max`` (``terminal_speed=c``
#: of :meth:`PendubotPreset.ocp`, e.g. ``NMPCSafetyFilter(env, terminal_speed=0.25)``)
#: relative to the path limits' (0.01 was too weak to matter, 1.0 made the filter trade
#: path violations for it). Off by default: with a benign proposal it modifies the input
#: whenever the arm moves faster than ``c dq_max`` at the end of the look-ahead (the free
#: swing under gravity); the default filter keeps the limits without it.
TERMINAL_WEIGHT = 0.1
ACTION_LOOKAHEAD = ACTION_N * ACTION_INTERVAL


def pendubot_ocp(
    model: Pendubot | None = None,
    N: int = N_HORIZON,
    dt: float = 0.002,
    rho: float = RHO,
    slack: str = "l2",
    steps: int = 1,
    **options: Any,
) -> OCP:
    """OCP (4.1) of the Pendubot swing-up (thesis ch. 4, lines 1470-1490).

    ``W = diag(3, 3, 1, 1, 5)``, ``W_N = diag(3, 3, 1, 1)``, ``|u| <= u_max`` hard and
    ``|dq| <= dq_max`` soft on stages ``1..N`` with penalty ``rho`` (40): ``slack="l2"``
    puts it on ``Zl = Zu`` (the thesis' quadratic penalty), ``"l1"`` on ``zl = zu``
    (exact penalty). ``u_max`` and ``dq_max`` are the model's parameters (thesis: 0.4 N m,
    (7.8, 5) rad/s). The shooting interval is not given in ch. 4; 2 ms (the thesis'
    sampling time) is the default here, the safety filter passes its env's period.
    Extra ``options`` are passed to :class:`~nmpc_gym.nmpc.OCP` (e.g. ``yref``).
    """
    model = Pendubot() if model is None else model
    return PendubotPreset().ocp(model, N=N, dt=dt, rho=rho, slack=slack, steps=steps, **options)


#: LQR weights of :func:`pendubot_lqr` on ``(q1, q2, dq1, dq2)`` and the torque.
PENDUBOT_Q = (10.0, 10.0, 1.0, 1.0)
PENDUBOT_R = 1.0


def pendubot_lqr(
    dt: float = 0.002,
    Q: Any = PENDUBOT_Q,
    R: Any = PENDUBOT_R,
    model: Pendubot | None = None,
    steps: int = 1,
) -> LQR:
    """The chapter-4 balancing controller: LQR at up-up, angles wrapped.

    Args:
        dt: sampling period [s]; the thesis runs LQR and NMPC at 2 ms.
        Q: state weight on ``(q1, q2, dq1, dq2)``; default ``diag(10, 10, 1, 1)``.
        R: input weight on the torque [N m]; default 1.
        model: the Pendubot model (default parameters of Table 3.1).
        steps: ERK4 sub-steps of the discretisation.

    Returns:
        An :class:`~nmpc_gym.policies.LQR` at ``(0, 0, 0, 0)`` with zero equilibrium
        torque, saturated at the model's ``+-u_max``.

    Example:
        >>> lqr = pendubot_lqr()
        >>> bool(lqr.closed_loop_spectral_radius() < 1)
        True
    """
    model = model if model is not None else Pendubot()
    coulomb = ("fc1", "fc2", "fa1", "fa2", "fs1", "fs2")
    if any(getattr(model.params, k) for k in coulomb):
        # the smoothed Coulomb friction linearises at dq = 0 into a damping fc / fc_eps
        # that the robot has only within fc_eps of rest: designed with it the LQR relies
        # on damping that is not there and loses the arm (0/40 catches, measured); the
        # design model drops it (viscous friction, rotors and limits are kept)
        model = Pendubot(dataclasses.replace(model.params, **dict.fromkeys(coulomb, 0.0)))
    x_eq, u_eq = model.equilibrium("up-up")
    return LQR(model, dt, Q, R, x_eq, u_eq, steps=steps, angle_indices=(0, 1))


def pendubot_switch(
    entry: Sequence[float] = (0.1, 0.1, 1.0, 1.0),
    exit: Sequence[float] = (0.3, 0.3, 3.0, 3.0),
) -> HysteresisSwitch:
    """Hysteresis switch around up-up for the Pendubot (angles wrapped).

    The defaults (entry: 0.1 rad on both angles -- the success tolerance -- and 1 rad/s
    on both velocities; exit: three times that) come from the region the default
    :func:`pendubot_lqr` (2 ms, ``|u| <= 0.4`` N m saturation) catches: from 99 of 100
    uniform samples of the entry box and all samples of its half-size box it
    converges to up-up (the tests check the half-size box). With 0.4 N m the
    saturated LQR cannot catch much more: 0.2 rad / 2 rad/s boxes succeed in ~77 %.
    """
    return HysteresisSwitch(entry, exit, np.zeros(4), angle_indices=(0, 1))


#: Filter settings of ``nmpc_gym/PendubotFiltered-v0``: one RTI per 20 ms env step,
#: 10 shooting intervals of 20 ms (a 200 ms look-ahead), ERK4 with 4 sub-steps (5 ms,
#: as accurate as the plant's 2 ms steps for this motion), a stiff L2 slack penalty and
#: the plain RTI and the proposal held over the horizon as the reference (the filter the
#: shipped ``pendubot-ddpg-filtered`` was trained through; not the action filter's damped
#: iterations for slow loops nor its first-input reference, which needs its 0.6 s
#: look-ahead: with 60 ms it lets the velocities through).
FILTERED = {
    "N": 10, "steps": 4, "slack": "l2", "rho": 1e4, "warm_start": "shift", "solver_options": {},
    "proposal_reference": "held",
}  # fmt: skip

#: Filter settings of ``nmpc_gym/PendubotFilteredShort-v0``: those of :data:`FILTERED`
#: with a 3-interval (60 ms) look-ahead. In action-filter mode the reference is the
#: proposed torque *held* over the whole horizon; a policy does not hold its torque for
#: 200 ms, so with N = 10 the filter reacts to violations the policy would never cause
#: and blunts the energy pumping (the shipped swing-up policies succeed 0/20 through
#: ``PendubotFiltered-v0``, 20/20 through this env; the cliff lies between N = 6 and
#: N = 7, measured). The velocity bounds are kept just the same.
FILTERED_SHORT = {**FILTERED, "N": 3}


def _states_at(idx: list[int], x: Any, p: Any) -> Any:
    """``x[idx]`` (a picklable terminal-constraint expression)."""
    return x[idx]


class PendubotPreset(Preset):
    """OCP (4.1) with the model's limits; N = 10, rho = 40 (L2)."""

    N = N_HORIZON
    rho = RHO
    filter_presets = {"filtered": FILTERED, "filtered-short": FILTERED_SHORT}  # noqa: RUF012

    def ocp(  # type: ignore[override]
        self, model: Pendubot, *, terminal_speed: float | None = None, **kw: Any
    ) -> OCP:
        """OCP (4.1); ``terminal_speed`` (a fraction ``c`` of ``dq_max``, action filter)
        adds the soft terminal set ``|dq_N| <= c dq_max`` (exact L1 with
        :data:`TERMINAL_WEIGHT` times the path penalty: the path limits keep priority)."""
        kw.setdefault("W", list(W_STAGE))
        kw.setdefault("W_e", list(W_TERMINAL))
        if terminal_speed is not None:
            c = float(terminal_speed)
            if not 0.0 < c <= 1.0:
                raise ValueError(f"terminal_speed: expected a fraction in (0, 1], got {c!r}")
            lim = model.state_limits
            idx = list(lim.idx)
            rho = float(kw.get("rho", self.rho))
            n = len(idx)
            z_path = np.full(n, rho) if kw.get("slack", "l2") == "l1" else np.zeros(n)
            Z_path = np.zeros(n) if kw.get("slack", "l2") == "l1" else np.full(n, rho)
            z_term = np.full(n, TERMINAL_WEIGHT * rho)
            kw.update(
                con_h_expr_e=functools.partial(_states_at, idx),
                lh_e=c * np.asarray(lim.lb, dtype=float),
                uh_e=c * np.asarray(lim.ub, dtype=float),
                idxsh_e=list(range(n)),
                Zl_e=np.r_[Z_path, np.zeros(n)], Zu_e=np.r_[Z_path, np.zeros(n)],
                zl_e=np.r_[z_path, z_term], zu_e=np.r_[z_path, z_term],
            )  # fmt: skip
        return super().ocp(model, **kw)

    def filter_settings(self, mode: str, period: float) -> dict[str, Any]:
        """Reference mode: OCP (4.1) as in the thesis. Action mode (any proposal): the same
        weights with a look-ahead of about :data:`ACTION_LOOKAHEAD` on a non-uniform grid —
        the first interval is the loop's period (integrated with the plant's own step),
        the other ``ACTION_N - 1`` the smallest multiple of the period >=
        :data:`ACTION_INTERVAL` (one ERK4 step each) — the exact L1 penalty
        ``rho = 1e4``, the ``"auto"`` warm start and the proposal as the reference of the
        *first* input only (``proposal_reference="first"``): when the proposal held over
        the look-ahead would break a limit, the continuation tracks the filter's own
        shifted plan.

        Why (``nmpc-gym bench filter``, bang-bang 1e3 N m re-drawn every 50 steps, 100
        episodes): with the held proposal as the reference of every input, each new
        proposal pulls the whole continuation towards a held full-torque input, one
        Gauss-Newton step from the previous plan predicts it badly (its rollout on the
        model broke the velocity limit by up to 12 rad/s while the linearised plan kept
        it) and the iterate settled in local minima that accept a violation while a plan
        that keeps every limit existed (IPOPT from other starts found it): 6 episodes
        broke a limit, by up to 4.0 rad/s. With the proposal on the first input only: 0,
        worst excess 0.04 rad/s. The longer look-ahead is needed with it (0.3 s: 11
        episodes); with 10 ms intervals and a first interval of one period, a node sits
        on the next sample the loop measures.
        """
        if mode != "action":
            return {}
        k = max(1, math.ceil(ACTION_INTERVAL / period - 1e-9))
        settings: dict[str, Any] = {
            "N": ACTION_N,
            "slack": "l1",
            "rho": 1e4,
            "warm_start": "auto",
            "proposal_reference": "first",
        }
        if k > 1:
            settings["dt"] = np.r_[period, np.full(ACTION_N - 1, k * period)]
            settings["steps"] = 1
        else:
            settings["dt"] = float(period)
        if period > ACTION_INTERVAL * (1 + 1e-9):
            # a slow loop (the env's default 20 ms): each interval is one held input over
            # many of the arm's time constants and the plain RTI linearisation diverged
            # (NaN linearisations, 265 rad/s); Levenberg-Marquardt damping keeps it (0
            # failures; the limit holds to 0.01 / 1.6 rad/s under bang-bang proposals)
            settings["solver_options"] = {"levenberg_marquardt": 1.0}
        return settings

    def lqr(self, model: Pendubot, dt: float, steps: int = 1) -> LQR:
        """:func:`pendubot_lqr` for ``model`` at period ``dt``."""
        return pendubot_lqr(dt, model=model, steps=steps)

    def switch(self) -> HysteresisSwitch:
        """:func:`pendubot_switch` (the LQR's entry/exit boxes)."""
        return pendubot_switch()

    def upright(self, x: Sequence[float] | np.ndarray, tol: float = 0.1) -> Any:
        """The goal test of the swing-up: :meth:`Pendubot.is_upright` (both wrapped angles
        within ``tol`` rad of up-up; a ``bool``, or a ``bool`` array for rows ``(T, 4)``)."""
        return Pendubot.is_upright(x, tol)

    def goal_error(self, x: Sequence[float] | np.ndarray) -> np.ndarray:
        """The configuration's offset from the swing-up goal: the wrapped angles ``(q1, q2)``
        [rad] (``(0, 0)`` at up-up), what shaping terms such as
        :class:`~nmpc_gym.wrappers.shaping.UprightBonus` measure."""
        from nmpc_gym.models.base import wrap_angle

        return wrap_angle(np.asarray(x, dtype=float)[:2])


register_preset(Pendubot, PendubotPreset())
