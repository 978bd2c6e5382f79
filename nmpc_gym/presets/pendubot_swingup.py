"""Pendubot swing-up without learning (issue 11): trajectory optimisation and a swing-up library.

Three parts a user composes (every limit is read from the model's parameters, so a
retargeted Pendubot gets its own):

* :func:`min_time_swingup` -- the fastest swing-up from a state to up-up at rest under
  ``|u| <= u_max`` (and optionally ``|dq| <= dq_max``): a free-final-time multiple-shooting
  NLP solved with IPOPT (the physical limit of any controller; ``nmpc-gym recovery``
  uses it for ``U*``).
* :func:`swingup_trajectory` -- a smooth swing-up of given duration with
  :func:`~nmpc_gym.nmpc.solve_ocp_ipopt`: the torque is a state and its rate the input
  (torque-as-state augmentation), so the stage cost penalises the torque rate; the
  terminal condition ``x_N = up-up`` is a hard equality; the torque bound is a hard
  state bound, the velocity limits (optional) hard state bounds.
* :class:`SwingUpLibrary` -- swing-ups precomputed over a grid of starts at rest
  (:meth:`SwingUpLibrary.build`; saved as ``.npz`` with a JSON provenance record) and the
  nearest *sample* of any entry to a state (:meth:`SwingUpLibrary.nearest`), from which
  :class:`~nmpc_gym.control.tracking.TrajectoryTracker` tracks when a disturbance hits.
  :func:`library_tracker` assembles the tracker with the LQR hand-over.

The dynamics are odd (``f(-x, -u) = -f(x, u)``, eqs. (3.3)-(3.5), friction included):
the library computes one of each mirror pair of starts and mirrors the other.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from nmpc_gym.models.base import erk4, wrap_angle
from nmpc_gym.models.pendubot import Pendubot
from nmpc_gym.nmpc.ocp import OCP
from nmpc_gym.nmpc.trajopt import solve_ocp_ipopt

__all__ = [
    "UP_FRACTION",
    "SwingUp",
    "SwingUpLibrary",
    "fastest_swingup",
    "library_tracker",
    "min_time_swingup",
    "shipped_library",
    "swingup_trajectory",
    "tip_height",
    "up_mask",
]

#: "Up": the end effector above this fraction of its full height ``l1 + l2`` (issue 11).
UP_FRACTION = 0.9


def tip_height(params: Any, x: np.ndarray) -> np.ndarray:
    """Height of the end effector above the shoulder [m] for states ``(..., 4)``."""
    x = np.asarray(x, dtype=float)
    q1, q2 = x[..., 0], x[..., 1]
    return params.l1 * np.cos(q1) + params.l2 * np.cos(q1 + q2)


def up_mask(params: Any, x: np.ndarray, fraction: float = UP_FRACTION) -> np.ndarray:
    """Whether the end effector is above ``fraction`` of its full height ``l1 + l2``."""
    return tip_height(params, x) > fraction * (params.l1 + params.l2)


@dataclass
class SwingUp:
    """One swing-up trajectory to up-up.

    Attributes:
        t: node times ``(K+1,)`` [s] from 0 to ``T``.
        x: states at the nodes ``(K+1, 4)``.
        u: torque at the nodes ``(K+1,)`` [N m]: piecewise linear in time for
            :func:`swingup_trajectory`; for :func:`min_time_swingup` the piecewise-constant
            input of interval ``k`` is ``u[k]`` (``u[K]`` repeats ``u[K-1]``).
        T: duration [s]. success: whether IPOPT converged. status: its status.
        t_up: the time from which the end effector stays "up" (:func:`up_mask`), found
            on a re-simulation at a fine step; ``None`` if it never does.
        solve_time: wall time of the solve(s) [s].
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    T: float
    success: bool
    status: str
    t_up: float | None = None
    solve_time: float = 0.0
    info: dict[str, Any] = field(default_factory=dict)

    def sample(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """States and torques linearly interpolated at times ``t`` (clamped to ``[0, T]``)."""
        tt = np.clip(np.atleast_1d(np.asarray(t, dtype=float)), 0.0, self.T)
        X = np.stack([np.interp(tt, self.t, self.x[:, i]) for i in range(4)], axis=-1)
        return X, np.interp(tt, self.t, self.u)


def _limits(model: Pendubot, velocity_limits: bool) -> tuple[float, np.ndarray | None]:
    p = model.params
    return float(p.u_max), (np.asarray(p.dq_max, dtype=float) if velocity_limits else None)


def _target(x0: np.ndarray) -> np.ndarray:
    """Up-up on the angle branch nearest ``x0`` (``q_i`` of ``x0`` minus its wrap)."""
    q = np.asarray(x0[:2], dtype=float)
    return np.array([q[0] - wrap_angle(q[0]), q[1] - wrap_angle(q[1]), 0.0, 0.0])


def _time_up(
    model: Pendubot, t: np.ndarray, x: np.ndarray, u: np.ndarray, linear: bool
) -> float | None:
    """The time from which the tip stays up: each interval re-simulated at ~2 ms steps
    *from its own node* (a chained open-loop re-simulation would drift off the unstable
    goal by the solver's integration error)."""
    p = model.params
    X = [np.asarray(x[0], dtype=float)]
    T = [0.0]
    for k in range(len(t) - 1):
        h = t[k + 1] - t[k]
        n = max(1, math.ceil(h / 0.002 - 1e-9))
        sim = model.simulator(h / n, 1)
        xk = np.asarray(x[k], dtype=float)
        for j in range(n - 1):
            uk = u[k] + (u[k + 1] - u[k]) * (j + 0.5) / n if linear else u[k]
            xk = np.array(sim(xk, [uk])[0], dtype=float)
            X.append(xk)
            T.append(t[k] + (j + 1) * h / n)
        X.append(np.asarray(x[k + 1], dtype=float))
        T.append(t[k + 1])
    up = up_mask(p, np.array(X))
    if not up[-1]:
        return None
    down = np.nonzero(~up)[0]
    return 0.0 if down.size == 0 else float(T[down[-1] + 1])


def min_time_swingup(
    model: Pendubot | None,
    x0: Sequence[float] | np.ndarray,
    *,
    velocity_limits: bool = False,
    N: int = 80,
    steps: int = 2,
    guess: SwingUp | None = None,
    T_guess: float = 2.0,
    T_max: float = 8.0,
    u_reg: float = 1e-3,
    tol: float = 1e-7,
    max_iter: int = 1500,
    target: Sequence[float] | None = None,
) -> SwingUp:
    """Minimum-time swing-up from ``x0`` to up-up at rest (one solve; see
    :func:`fastest_swingup` for the search over guesses and angle branches).

    Free final time ``T``, ``N`` equal intervals ``h = T / N`` of ERK4 (``steps``
    sub-steps), piecewise-constant torque ``|u| <= u_max``, with ``velocity_limits``
    also ``|dq_i| <= dq_max_i`` on every node (hard; the model's parameters), terminal
    equality ``x_N = up-up``. Objective ``T (1 + u_reg mean((u / u_max)^2))``: the tiny
    torque term makes the bang-bang solution unique on singular arcs. Solved with IPOPT.

    Args:
        model: the Pendubot (default: Table 3.1).
        x0: start state.
        velocity_limits: also enforce the velocity limits.
        N, steps: intervals and ERK4 sub-steps.
        guess: an initial guess (e.g. a library entry, time-scaled); default: a
            swing-up of duration ``T_guess`` from :func:`swingup_trajectory`-like
            straight-line guess.
        T_guess, T_max: initial and largest duration [s].
        u_reg, tol, max_iter: objective regularisation, IPOPT ``tol`` / ``max_iter``.
        target: the up-up state to reach, ``(2 pi k1, 2 pi k2, 0, 0)`` (default: the
            branch nearest ``x0``).
    """
    model = Pendubot() if model is None else model
    x0 = model.check_state(x0, "min_time_swingup x0")
    u_max, dq_max = _limits(model, velocity_limits)
    target = _target(x0) if target is None else np.asarray(target, dtype=float)
    X = ca.SX.sym("x", 4)
    U = ca.SX.sym("u", 1)
    H = ca.SX.sym("h")
    F = ca.Function("F", [X, U, H], [erk4(model.f, X, U, H, steps)])
    Xs = ca.MX.sym("X", 4, N + 1)
    Us = ca.MX.sym("U", 1, N)
    Tm = ca.MX.sym("T")
    h = Tm / N
    Xn = F.map(N)(Xs[:, :N], Us, ca.repmat(h, 1, N))
    g = ca.vertcat(Xs[:, 0] - x0, ca.vec(Xs[:, 1:] - Xn), Xs[:, N] - target)
    J = Tm * (1.0 + u_reg * ca.sumsqr(Us) / (N * u_max**2))
    w = ca.vertcat(ca.vec(Xs), ca.vec(Us), Tm)
    lbx = np.full((4, N + 1), -np.inf)
    ubx = np.full((4, N + 1), np.inf)
    if dq_max is not None:
        lbx[2:, 1:] = -dq_max[:, None]
        ubx[2:, 1:] = dq_max[:, None]
    lbw = np.concatenate([lbx.ravel(order="F"), np.full(N, -u_max), [0.05]])
    ubw = np.concatenate([ubx.ravel(order="F"), np.full(N, u_max), [T_max]])
    if guess is not None:
        T0 = float(guess.T)
        tt = np.linspace(0.0, T0, N + 1)
        Xg, ug = guess.sample(tt)
        Xg[:, :2] += (target - guess.x[-1])[:2]  # same branch
        Xg[0] = x0
        Ug = np.clip(ug[:N], -u_max, u_max)
    else:
        T0 = float(T_guess)
        s = np.linspace(0.0, 1.0, N + 1)[:, None]
        Xg = x0 + s * (target - x0)
        Xg[:, 2:] = (target - x0)[None, :2] / T0
        Ug = np.zeros(N)
    if dq_max is not None:
        Xg[1:, 2:] = np.clip(Xg[1:, 2:], -0.95 * dq_max, 0.95 * dq_max)
    w0 = np.concatenate([Xg.T.ravel(order="F"), Ug, [T0]])
    opts = {
        "ipopt.tol": tol,
        "ipopt.max_iter": max_iter,
        "ipopt.print_level": 0,
        "ipopt.sb": "yes",
        "print_time": False,
        "show_eval_warnings": False,  # ERK4 of a far-off guess may overflow; IPOPT backtracks
    }
    solver = ca.nlpsol("min_time_swingup", "ipopt", {"x": w, "f": J, "g": g}, opts)
    t0 = time.perf_counter()
    sol = solver(x0=w0, lbx=lbw, ubx=ubw, lbg=0.0, ubg=0.0)
    elapsed = time.perf_counter() - t0
    stats = solver.stats()
    wo = np.asarray(sol["x"]).ravel()
    xo = wo[: 4 * (N + 1)].reshape(N + 1, 4)
    uo = wo[4 * (N + 1) : 4 * (N + 1) + N]
    T = float(wo[-1])
    t = np.linspace(0.0, T, N + 1)
    u_nodes = np.concatenate([uo, uo[-1:]])
    ok = bool(stats.get("success"))
    res = SwingUp(t, xo, u_nodes, T, ok, str(stats.get("return_status")), solve_time=elapsed)
    res.t_up = _time_up(model, t, xo, u_nodes, linear=False) if ok else None
    res.info = {
        "N": N,
        "steps": steps,
        "velocity_limits": velocity_limits,
        "iterations": int(stats.get("iter_count", -1)),
        "target": target.tolist(),
    }
    return res


def _branches(x0: np.ndarray) -> list[np.ndarray]:
    """Up-up on the nearest and the second-nearest branch of each angle (4 targets)."""
    base = _target(x0)
    out = []
    for d1 in (0.0, -math.copysign(2 * math.pi, wrap_angle(float(x0[0])) or 1.0)):
        for d2 in (0.0, -math.copysign(2 * math.pi, wrap_angle(float(x0[1])) or 1.0)):
            out.append(base + np.array([-d1, -d2, 0.0, 0.0]))
    return out


def fastest_swingup(
    model: Pendubot | None,
    x0: Sequence[float] | np.ndarray,
    *,
    velocity_limits: bool = False,
    branches: str = "all",
    guesses: Sequence[SwingUp] = (),
    T_guesses: Sequence[float] = (2.0, 1.0, 3.0),
    targets: Sequence[Sequence[float]] | None = None,
    **options: Any,
) -> SwingUp:
    """The fastest of :func:`min_time_swingup` over angle branches and initial guesses.

    A min-time NLP is non-convex: from a poor guess IPOPT may report it infeasible or
    stop in a slower local solution. This tries, for each target branch (``"all"``: the
    nearest and the second-nearest of each angle, 4 targets; ``"nearest"``: one), the
    given ``guesses`` and then straight-line guesses of the durations ``T_guesses`` until
    one converges, and returns the fastest converged swing-up (by :attr:`SwingUp.t_up`,
    then ``T``); if none converges, the last attempt (``success=False``). ``targets``
    replaces the branches by explicit up-up states ``(2 pi k1, 2 pi k2, 0, 0)``.
    """
    model = Pendubot() if model is None else model
    x0 = model.check_state(x0, "fastest_swingup x0")
    if branches not in ("all", "nearest"):
        raise ValueError(f"fastest_swingup: branches must be 'all' or 'nearest', got {branches!r}")
    if targets is None:
        targets = _branches(x0) if branches == "all" else [_target(x0)]
    best: SwingUp | None = None
    last: SwingUp | None = None
    spent = 0.0
    for tgt in targets:
        tries: list[dict[str, Any]] = [{"guess": g} for g in guesses]
        tries += [{"T_guess": T} for T in T_guesses]
        for kw in tries:
            r = min_time_swingup(
                model, x0, velocity_limits=velocity_limits, target=tgt, **kw, **options
            )
            spent += r.solve_time
            last = r
            if r.success and r.t_up is not None:
                key = (r.t_up, r.T)
                if best is None or key < (best.t_up, best.T):
                    best = r
                break
    out = best if best is not None else last
    assert out is not None
    out.solve_time = spent
    return out


def _augmented(model: Pendubot) -> ca.Function:
    """``(x, tau) -> (f(x, tau), rate)``: the torque as a state, its rate as the input."""
    xa = ca.SX.sym("xa", 5)
    v = ca.SX.sym("v", 1)
    return ca.Function("pendubot_tau", [xa, v], [ca.vertcat(model.f(xa[:4], xa[4]), v)])


def swingup_trajectory(
    model: Pendubot | None,
    x0: Sequence[float] | np.ndarray,
    T: float,
    *,
    N: int = 100,
    steps: int = 2,
    velocity_limits: bool = False,
    rate_weight: float = 1e-3,
    state_weight: float = 1.0,
    guess: SwingUp | None = None,
    u0: float = 0.0,
    tol: float = 1e-8,
    max_iter: int = 1500,
    target: Sequence[float] | None = None,
) -> SwingUp:
    """A smooth swing-up of duration ``T`` from ``x0`` to up-up at rest (IPOPT).

    The NLP (2.17) of the augmented model ``(q, dq, tau)`` with input ``v = dtau/dt``
    solved by :func:`~nmpc_gym.nmpc.solve_ocp_ipopt`: stage cost
    ``0.5 (state_weight |q|^2 + 0.1 state_weight |dq|^2 + (tau / u_max)^2 +
    rate_weight (v / u_max)^2 [s^2])``, hard bounds ``|tau| <= u_max`` (and
    ``|dq| <= dq_max`` with ``velocity_limits``), ``|v| <= 50 u_max`` per second, and the
    terminal equality ``x_N = up-up`` (the branch nearest ``x0``). ``u0`` is the torque
    at the start (the torque is continuous).

    Args:
        model: the Pendubot. x0: start state. T: duration [s].
        N, steps: intervals and ERK4 sub-steps. velocity_limits: as above.
        rate_weight: weight of the torque rate [s^2] (relative to the torque's).
        state_weight: weight of the angles (pulls the swing-up towards up-up early).
        guess: initial guess (e.g. :func:`min_time_swingup`, time-scaled to ``T``).
        u0: initial torque [N m]. tol, max_iter: IPOPT settings.
        target: the up-up state to reach (default: the branch nearest ``x0``).
    """
    model = Pendubot() if model is None else model
    x0 = model.check_state(x0, "swingup_trajectory x0")
    u_max, dq_max = _limits(model, velocity_limits)
    target = _target(x0) if target is None else np.asarray(target, dtype=float)
    idx = [4] + ([2, 3] if dq_max is not None else [])
    lim = [u_max] + (list(dq_max) if dq_max is not None else [])
    xs = ca.SX.sym("x", 5)
    sw = float(state_weight)
    ocp = OCP(
        _augmented(model),
        N=int(N),
        dt=float(T) / int(N),
        steps=int(steps),
        W=[sw, sw, 0.1 * sw, 0.1 * sw, 1.0 / u_max**2, rate_weight / u_max**2],
        yref=np.concatenate([target, [0.0, 0.0]]),
        lbu=[-50.0 * u_max],
        ubu=[50.0 * u_max],
        idxbx=idx,
        lbx=[-v for v in lim],
        ubx=lim,
        con_h_expr_e=lambda x, p: x[:4] - target,
        lh_e=np.zeros(4),
        uh_e=np.zeros(4),
        W_e=np.zeros(5),
        name="pendubot_swingup",
    )
    del xs
    xa0 = np.concatenate([x0, [float(np.clip(u0, -u_max, u_max))]])
    X0 = U0 = None
    if guess is not None:
        tt = np.linspace(0.0, float(T), N + 1)
        Xg, ug = guess.sample(tt * guess.T / float(T))
        Xg[:, :2] += (target - guess.x[-1])[:2]
        Xg[:, 2:] *= guess.T / float(T)
        Xg[0] = x0
        ug = np.clip(ug, -u_max, u_max)
        X0 = np.column_stack([Xg, ug])
        X0[0, 4] = xa0[4]
        U0 = np.clip(np.diff(X0[:, 4]) / (float(T) / N), -50 * u_max, 50 * u_max)[:, None]
    res = solve_ocp_ipopt(ocp, xa0, X0=X0, U0=U0, tol=tol, max_iter=max_iter)
    t = np.linspace(0.0, float(T), N + 1)
    out = SwingUp(
        t,
        res.x[:, :4],
        res.x[:, 4],
        float(T),
        res.success,
        res.status,
        solve_time=res.time_solve + res.time_build,
    )
    out.t_up = _time_up(model, t, out.x, out.u, linear=True) if res.success else None
    out.info = {
        "N": N,
        "steps": steps,
        "velocity_limits": velocity_limits,
        "rate_weight": rate_weight,
        "iterations": res.iterations,
    }
    return out


# ----------------------------------------------------------------------------- library
#: Minimum-time solves of :meth:`SwingUpLibrary.build` in this process, by robot and start
#: (two libraries -- with and without velocity limits -- share them).
_FAST_CACHE: dict[tuple[str, tuple[float, ...]], SwingUp] = {}

#: Where the package ships its libraries for the thesis robot (:func:`shipped_library`).
DATA_DIR = Path(__file__).with_name("data")


def shipped_library(velocity_limits: bool) -> SwingUpLibrary:
    """The library shipped for the Table 3.1 robot (``pendubot_swingups_limited`` with the
    chapter-4 velocity limits, ``pendubot_swingups_free`` without); see its ``.json``."""
    name = "pendubot_swingups_" + ("limited" if velocity_limits else "free")
    return SwingUpLibrary.load(DATA_DIR / name)


def _grid_starts(n1: int, n2: int) -> np.ndarray:
    """Starts at rest on an ``n1 x n2`` grid of ``[-pi, pi)^2``."""
    a1 = -math.pi + 2 * math.pi * np.arange(n1) / n1
    a2 = -math.pi + 2 * math.pi * np.arange(n2) / n2
    g = np.array([[q1, q2, 0.0, 0.0] for q1 in a1 for q2 in a2])
    return g


def _mirror(s: SwingUp) -> SwingUp:
    """The mirror swing-up ``(x, u) -> (-x, -u)`` (the dynamics are odd)."""
    return SwingUp(
        s.t.copy(), -s.x, -s.u, s.T, s.success, s.status, s.t_up, 0.0, {**s.info, "mirrored": True}
    )


def _params_dict(model: Pendubot) -> dict[str, Any]:
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(model.params).items()}


def _fill_gaps(
    plan_model: Pendubot,
    starts: np.ndarray,
    done: dict[int, SwingUp],
    key: dict[tuple[float, ...], int],
    N: int,
) -> None:
    """Retry the failed starts (velocity limits) from the nearest successful neighbour."""
    for i, s in enumerate(starts):
        if i in done and done[i].success:
            continue
        ok = [j for j in done if done[j].success and j != i]
        if not ok:
            return
        d = [float(np.sum(wrap_angle(starts[j][:2] - s[:2]) ** 2)) for j in ok]
        nb = done[ok[int(np.argmin(d))]]
        T = 1.2 * nb.T + 0.2
        # the neighbour's target branch, moved by the start's offset from it
        tgt = nb.x[-1].copy()
        tgt[:2] += np.round((s[:2] - nb.x[0, :2]) / (2 * math.pi)) * 2 * math.pi
        sm = swingup_trajectory(
            plan_model, s, T, N=N, velocity_limits=True, guess=nb, tol=1e-6, target=tgt
        )
        sm.info["T_min"] = nb.info.get("T_min")
        sm.info["filled_from"] = nb.x[0].tolist()
        done[i] = sm
        if sm.success:
            j = key.get(tuple(np.round(wrap_angle(-s[:2]), 9)))
            if j is not None and not (j in done and done[j].success):
                done[j] = _mirror(sm)


@dataclass
class SwingUpLibrary:
    """Precomputed swing-ups from a grid of starts at rest (issue 11, item 3c).

    Attributes:
        entries: the swing-ups (:class:`SwingUp`), one per start (failed ones dropped).
        provenance: how they were computed (parameters of the robot, grid, limits,
            durations, solver settings, package version, date, wall time).
    """

    entries: list[SwingUp]
    provenance: dict[str, Any]

    @classmethod
    def build(
        cls,
        model: Pendubot | None = None,
        grid: tuple[int, int] = (8, 8),
        *,
        velocity_limits: bool = True,
        velocity_margin: float = 0.9,
        slack_time: tuple[float, float] = (1.2, 0.15),
        N: int = 60,
        progress: Callable[[int, int], None] | None = None,
        base: SwingUpLibrary | None = None,
    ) -> SwingUpLibrary:
        """Compute the library offline: for each start of the grid, :func:`fastest_swingup`
        (without velocity limits: its duration ``T*``) then :func:`swingup_trajectory` of
        duration ``a T* + b`` (``slack_time = (a, b)``) -- a margin the tracker needs for
        feedback -- with the velocity limits scaled by ``velocity_margin`` when
        ``velocity_limits`` (so a tracker behind the safety filter has room).

        Args:
            model: the robot (its ``u_max`` and ``dq_max``).
            grid: starts per angle (``q1``, ``q2`` in ``[-pi, pi)``).
            velocity_limits, velocity_margin, slack_time, N: as above.
            progress: ``progress(done, total)`` after each start.
            base: a library of the same robot and grid without velocity limits: its
                entries (and their ``T_min``) stand in for the minimum-time solves.

        With velocity limits a swing-up needs longer than ``a T* + b``; the duration is
        then raised (x 1.5, x 2.2) until IPOPT converges.
        """
        model = Pendubot() if model is None else model
        t_wall = time.perf_counter()
        starts = _grid_starts(*grid)
        if velocity_limits:
            dq = tuple(velocity_margin * v for v in model.params.dq_max)
            plan_model = Pendubot(model.params, dq_max=dq)
        else:
            plan_model = model
        done: dict[int, SwingUp] = {}
        key = {tuple(np.round(s[:2], 9)): i for i, s in enumerate(starts)}
        for i, s in enumerate(starts):
            if i in done:
                continue
            ck = (json.dumps(_params_dict(model), sort_keys=True), tuple(s.tolist()))
            fast = _FAST_CACHE.get(ck)
            if fast is None and base is not None:
                for e in base.entries:
                    if np.allclose(e.x[0], s, atol=1e-9):
                        fast = SwingUp(
                            e.t,
                            e.x,
                            e.u,
                            float(e.info.get("T_min", e.T)),
                            True,
                            e.status,
                            e.t_up,
                            0.0,
                            {"target": e.x[-1].tolist()},
                        )
                        fast.info["guess_T"] = e.T
                        break
            if fast is None:
                fast = fastest_swingup(
                    model, s, N=50, steps=3, max_iter=400, tol=1e-6, T_guesses=(1.5, 3.0)
                )
                _FAST_CACHE[ck] = fast
            if fast.success:
                T = slack_time[0] * fast.T + slack_time[1]
                tgt = np.asarray(fast.info["target"])
                if "guess_T" in fast.info:  # a base entry: its own duration
                    fast = SwingUp(
                        fast.t,
                        fast.x,
                        fast.u,
                        fast.info["guess_T"],
                        True,
                        fast.status,
                        fast.t_up,
                        0.0,
                        {**fast.info, "T_min": fast.T},
                    )
                sm = swingup_trajectory(
                    plan_model,
                    s,
                    T,
                    N=N,
                    velocity_limits=velocity_limits,
                    guess=fast,
                    tol=1e-6,
                    target=tgt,
                )
                for scale in (1.5, 2.2):
                    if sm.success:
                        break
                    sm = swingup_trajectory(
                        plan_model,
                        s,
                        scale * T,
                        N=N,
                        tol=1e-6,
                        target=tgt,
                        velocity_limits=velocity_limits,
                        guess=fast,
                    )
                sm.info["T_min"] = fast.info.get("T_min", fast.T)
                sm.solve_time += fast.solve_time
                done[i] = sm
                m_key = tuple(np.round(wrap_angle(-s[:2]), 9))
                j = key.get(m_key)
                if j is not None and j not in done:
                    done[j] = _mirror(sm)
            if progress is not None:
                progress(len(done), len(starts))
        if velocity_limits:  # second pass: a neighbour's swing-up inside the limits as guess
            _fill_gaps(plan_model, starts, done, key, N)
        entries = [done[i] for i in sorted(done) if done[i].success]
        prov = {
            "what": "Pendubot swing-ups to up-up from a grid of starts at rest",
            "function": "nmpc_gym.presets.pendubot_swingup.SwingUpLibrary.build",
            "grid": list(grid),
            "velocity_limits": velocity_limits,
            "velocity_margin": velocity_margin,
            "slack_time": list(slack_time),
            "N": N,
            "params": _params_dict(model),
            "n_starts": len(starts),
            "n_entries": len(entries),
            "failed_starts": [
                starts[i].tolist()
                for i in range(len(starts))
                if i not in done or not done[i].success
            ],
            "wall_time_s": time.perf_counter() - t_wall,
            "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        }
        return cls(entries, prov)

    def fill_gaps(self, model: Pendubot, N: int = 60) -> SwingUpLibrary:
        """A copy with the failed starts of :attr:`provenance` retried under the velocity
        limits, each from the swing-up of its nearest successful neighbour (see
        :meth:`build`; the second pass of a build with ``velocity_limits``)."""
        starts = np.array([e.x[0] for e in self.entries] + self.provenance["failed_starts"])
        done = dict(enumerate(self.entries))
        key = {tuple(np.round(s[:2], 9)): i for i, s in enumerate(starts)}
        dq = tuple(self.provenance["velocity_margin"] * v for v in model.params.dq_max)
        _fill_gaps(Pendubot(model.params, dq_max=dq), starts, done, key, N)
        entries = [done[i] for i in sorted(done) if done[i].success]
        failed = [
            starts[i].tolist() for i in range(len(starts)) if not done.get(i) or not done[i].success
        ]
        prov = {
            **self.provenance,
            "n_entries": len(entries),
            "failed_starts": failed,
            "filled": "fill_gaps: nearest successful neighbour as guess, T x 2.2",
        }
        return SwingUpLibrary(entries, prov)

    # -- persistence ---------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        """Write ``path`` (``.npz``: the trajectories) and ``path.json`` (provenance)."""
        path = Path(path).with_suffix(".npz")
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays: dict[str, np.ndarray] = {}
        meta = []
        for k, e in enumerate(self.entries):
            arrays[f"t{k}"], arrays[f"x{k}"], arrays[f"u{k}"] = e.t, e.x, e.u
            meta.append({"T": e.T, "t_up": e.t_up, "status": e.status, "info": e.info})
        np.savez_compressed(path, **arrays)
        digest = hashlib.sha256(path.read_bytes()).hexdigest()
        rec = {**self.provenance, "entries": meta, "sha256_npz": digest}
        path.with_suffix(".json").write_text(json.dumps(rec, indent=1, allow_nan=False) + "\n")
        return path

    @classmethod
    def load(cls, path: str | Path) -> SwingUpLibrary:
        """Read a library written by :meth:`save`."""
        path = Path(path).with_suffix(".npz")
        rec = json.loads(path.with_suffix(".json").read_text())
        data = np.load(path)
        entries = []
        for k, m in enumerate(rec.pop("entries")):
            entries.append(
                SwingUp(
                    data[f"t{k}"],
                    data[f"x{k}"],
                    data[f"u{k}"],
                    float(m["T"]),
                    True,
                    m["status"],
                    m["t_up"],
                    0.0,
                    m["info"],
                )
            )
        return cls(entries, rec)

    def matches(self, model: Pendubot) -> bool:
        """Whether the library was computed for ``model``'s parameters."""
        return self.provenance.get("params") == _params_dict(model)

    # -- lookup ----------------------------------------------------------------------
    def stacked(self, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """All entries sampled every ``dt``: states ``(M, 4)``, entry index and time."""
        X, E, T = [], [], []
        for k, e in enumerate(self.entries):
            tt = np.arange(0.0, e.T + 1e-12, dt)
            X.append(e.sample(tt)[0])
            E.append(np.full(tt.size, k))
            T.append(tt)
        return np.concatenate(X), np.concatenate(E), np.concatenate(T)

    def nearest(
        self, x: np.ndarray, dt: float = 0.01, weights: Sequence[float] = (1.0, 1.0, 0.05, 0.05)
    ) -> tuple[int, float, float]:
        """The entry and time whose state is nearest ``x`` (wrapped angles, weighted):
        ``(entry index, time [s], distance)``."""
        key = ("_cache", dt)
        cache = getattr(self, "_lookup", None)
        if cache is None or cache[0] != key:
            cache = (key, *self.stacked(dt))
            self._lookup = cache
        _, X, E, T = cache
        d = np.asarray(x, dtype=float)[None, :] - X
        d[:, :2] = wrap_angle(d[:, :2])
        dist = (d**2) @ np.asarray(weights, dtype=float)
        i = int(np.argmin(dist))
        return int(E[i]), float(T[i]), float(math.sqrt(dist[i]))


# ----------------------------------------------------------------------------- controller
#: Tracker defaults of :func:`library_tracker`: 10 intervals of 10 ms (a 100 ms look-ahead
#: beyond which the TVLQR cost-to-go stands in for the rest of the swing-up), ERK4 at the
#: loop's period, weights on ``(q1, q2, dq1, dq2)`` and the torque.
TRACKER = {"N": 10, "dt": 0.01, "Q": (10.0, 10.0, 1.0, 1.0), "R": 10.0}


class LibraryTracker:
    """Swing-up from any state: track the nearest library swing-up, LQR near up-up.

    Per call: inside the hysteresis ``switch`` the ``lqr`` acts (thesis ch. 4); otherwise
    the :class:`~nmpc_gym.control.tracking.TrajectoryTracker` follows its trajectory,
    and whenever the state is farther than ``retarget`` (weighted, wrapped distance)
    from the tracker's reference -- a disturbance, a reset -- it restarts from the
    nearest sample of any library entry (:meth:`SwingUpLibrary.nearest`). After the
    trajectory's end the tracker regulates at up-up with the Riccati terminal cost until
    the switch hands over to the LQR.

    Attributes:
        active: whether the LQR acted last (for :class:`SwitchingController`-like loops).
        retargets: number of library look-ups so far.
    """

    def __init__(
        self,
        library: SwingUpLibrary,
        tracker: Any,
        lqr: Any,
        switch: Any,
        retarget: float = 0.5,
        weights: Sequence[float] = (1.0, 1.0, 0.05, 0.05),
    ) -> None:
        if not library.entries:
            raise ValueError("LibraryTracker: the library has no entries")
        self.library, self.tracker, self.lqr, self.switch = library, tracker, lqr, switch
        self.retarget = float(retarget)
        self.weights = np.asarray(weights, dtype=float)
        self.prepared = [tracker.prepare(e.t, e.x, e.u) for e in library.entries]
        self.retargets = 0
        self.entry: int | None = None

    @property
    def active(self) -> bool:
        return bool(self.switch.active)

    def reset(self) -> None:
        self.switch.reset()
        self.tracker.start(None)
        self.entry = None

    def _distance(self, x: np.ndarray) -> float:
        ref, _ = self.tracker.reference()
        d = self.tracker.to_branch(x, ref) - ref
        return float(math.sqrt(float((d**2) @ self.weights)))

    def __call__(self, x: Any) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if self.switch.update(x):
            self.tracker.start(None)
            self.entry = None
            return np.asarray(self.lqr(x), dtype=float)
        if self.entry is None or self._distance(x) > self.retarget:
            k, tk, _ = self.library.nearest(x, self.tracker.dt, self.weights)
            self.tracker.start(self.prepared[k], tk)
            self.entry = k
            self.retargets += 1
        return self.tracker(x)


def library_tracker(
    library: SwingUpLibrary,
    model: Pendubot | None = None,
    period: float = 0.002,
    *,
    velocity_limits: bool = False,
    codegen: bool = True,
    **tracker_options: Any,
) -> LibraryTracker:
    """The swing-up-from-anywhere controller for ``model`` at ``period`` [s]: the tracker of
    :data:`TRACKER` (``tracker_options`` override), its terminal Riccati matrix at up-up
    from the preset's weights, soft L1 velocity limits ``|dq| <= dq_max`` with
    ``velocity_limits``, and the preset's LQR and switch (:mod:`nmpc_gym.presets.pendubot`)."""
    from nmpc_gym.control.tracking import TrajectoryTracker
    from nmpc_gym.presets.pendubot import pendubot_lqr, pendubot_switch

    model = Pendubot() if model is None else model
    opts = {**TRACKER, **tracker_options}
    if velocity_limits:
        dq = model.params.dq_max
        opts.update(idxbx=[2, 3], lbx=[-dq[0], -dq[1]], ubx=list(dq), rho=1e3, slack="l1")
    x_eq, u_eq = model.equilibrium("up-up")
    tr = TrajectoryTracker(
        model, period, x_goal=x_eq, u_goal=u_eq, angle_indices=(0, 1), codegen=codegen, **opts
    )
    return LibraryTracker(library, tr, pendubot_lqr(period, model=model), pendubot_switch())
