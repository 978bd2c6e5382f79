"""Offline position references of thesis ch. 5 (sec. 5.5.5) and 6.4.1, as data.

A :class:`Trajectory` is samples on a time base: positions ``p (T, 3)`` and, when
it was optimised on the model, the full states ``x (T, nx)`` and inputs
``u (T, nu)``. Controllers read it with :meth:`Trajectory.position` /
:meth:`Trajectory.window` (linear interpolation, the last sample held); the
Crazyflie env takes ``traj.p`` with ``reference_dt=traj.dt`` or the callable
``traj.position``. It saves to ``.npz`` (lossless) or ``.csv``.

Builders:

* :func:`step_reference` - piecewise-constant position steps (Fig. 5.5, 5.6);
* :func:`helix` - the helix of sec. 5.5.5 (r = 0.3 m, h0 = 0.38 m, +2 mm per 15 ms,
  15 s);
* :func:`smooth_step` - the dynamically feasible smooth step (0, 0, 0.4) ->
  (1, -1, 1), NLP (5.1) with T = 6 s and N = 400 solved to convergence with IPOPT
  (:func:`optimize_trajectory`, the general form (6.7) reused by ch. 6).
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from nmpc_gym.models.quadrotor import Crazyflie
from nmpc_gym.nmpc.ocp import OCP
from nmpc_gym.presets.crazyflie import crazyflie_weights

__all__ = [
    "Trajectory",
    "TrajoptResult",
    "helix",
    "optimize_trajectory",
    "smooth_step",
    "smooth_step_weights",
    "step_reference",
]


@dataclass
class Trajectory:
    """Position reference sampled on a time base (optionally with states and inputs).

    Attributes:
        t: sample times [s], shape ``(T,)``, strictly increasing.
        p: positions [m], shape ``(T, 3)``.
        x: full model states ``(T, nx)`` or ``None`` (position-only reference).
        u: inputs ``(T, nu)`` or ``None``; the last row repeats the one before for an
            optimised trajectory (an NLP has ``N`` inputs for ``N + 1`` states).
        name: label used in plots and file names.
        meta: free-form metadata (solver status, parameters), saved with the data.
    """

    t: np.ndarray
    p: np.ndarray
    x: np.ndarray | None = None
    u: np.ndarray | None = None
    name: str = "reference"
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.t = np.asarray(self.t, dtype=float).reshape(-1)
        self.p = np.asarray(self.p, dtype=float)
        n = self.t.size
        if n < 1 or not np.all(np.isfinite(self.t)) or np.any(np.diff(self.t) <= 0):
            raise ValueError("Trajectory.t: expected a finite, strictly increasing time base")
        if self.p.shape != (n, 3) or not np.all(np.isfinite(self.p)):
            raise ValueError(f"Trajectory.p: expected finite shape ({n}, 3), got {self.p.shape}")
        for name in ("x", "u"):
            v = getattr(self, name)
            if v is not None:
                v = np.asarray(v, dtype=float)
                if v.ndim != 2 or v.shape[0] != n or not np.all(np.isfinite(v)):
                    raise ValueError(
                        f"Trajectory.{name}: expected finite shape ({n}, n), got {v.shape}"
                    )
                setattr(self, name, v)

    # ------------------------------------------------------------------ access
    @property
    def duration(self) -> float:
        """Time of the last sample minus the first [s]."""
        return float(self.t[-1] - self.t[0])

    @property
    def dt(self) -> float:
        """Sample spacing [s] (the mean spacing for a non-uniform base)."""
        return float(np.mean(np.diff(self.t))) if self.t.size > 1 else 0.0

    def _interp(self, data: np.ndarray, t: Any) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        out = np.stack([np.interp(t, self.t, data[:, j]) for j in range(data.shape[1])], axis=-1)
        return out

    def position(self, t: float | np.ndarray) -> np.ndarray:
        """Reference position at time(s) ``t`` [s]: linear interpolation, ends held."""
        return self._interp(self.p, t)

    def state(self, t: float | np.ndarray) -> np.ndarray | None:
        """Interpolated full state (quaternion renormalised), or ``None`` if position-only."""
        if self.x is None:
            return None
        x = self._interp(self.x, t)
        if x.shape[-1] == 13:  # Crazyflie: keep the quaternion unit
            q = x[..., 3:7]
            x[..., 3:7] = q / np.linalg.norm(q, axis=-1, keepdims=True)
        return x

    def input(self, t: float | np.ndarray) -> np.ndarray | None:
        """Interpolated input, or ``None`` if the trajectory has no inputs."""
        return None if self.u is None else self._interp(self.u, t)

    def __call__(self, t: float) -> np.ndarray:
        """Same as :meth:`position` (so a trajectory is a ``t -> (3,)`` reference)."""
        return self.position(t)

    def resample(self, dt: float, duration: float | None = None) -> Trajectory:
        """The trajectory on a uniform grid of spacing ``dt`` from ``t[0]`` (ends held)."""
        duration = self.duration if duration is None else float(duration)
        n = int(np.floor(duration / dt + 1e-9)) + 1
        t = self.t[0] + dt * np.arange(n)
        return Trajectory(
            t, self.position(t), self.state(t), self.input(t), self.name, dict(self.meta)
        )

    # ------------------------------------------------------------------ io
    def save(self, path: str | Path) -> Path:
        """Write ``.npz`` (all fields) or ``.csv`` (columns ``t, x, y, z`` [+ states, inputs])."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        if path.suffix == ".npz":
            arrays: dict[str, Any] = {"t": self.t, "p": self.p, "name": np.array(self.name)}
            if self.x is not None:
                arrays["x"] = self.x
            if self.u is not None:
                arrays["u"] = self.u
            arrays["meta"] = np.array(repr(self.meta))
            np.savez(path, **arrays)
        elif path.suffix == ".csv":
            header = ["t", "px", "py", "pz"]
            cols = [self.t[:, None], self.p]
            if self.x is not None:
                header += [f"x{i}" for i in range(self.x.shape[1])]
                cols.append(self.x)
            if self.u is not None:
                header += [f"u{i}" for i in range(self.u.shape[1])]
                cols.append(self.u)
            with path.open("w", newline="", encoding="utf-8") as fh:
                w = csv.writer(fh)
                w.writerow(header)
                w.writerows(np.hstack(cols).tolist())
        else:
            raise ValueError(f"Trajectory.save: expected a .npz or .csv path, got {str(path)!r}")
        return path

    @classmethod
    def load(cls, path: str | Path) -> Trajectory:
        """Read a file written by :meth:`save`."""
        path = Path(path)
        if path.suffix == ".npz":
            with np.load(path, allow_pickle=False) as d:
                return cls(
                    d["t"],
                    d["p"],
                    d["x"] if "x" in d else None,
                    d["u"] if "u" in d else None,
                    str(d["name"]) if "name" in d else path.stem,
                )
        if path.suffix == ".csv":
            with path.open(encoding="utf-8") as fh:
                header = next(csv.reader(fh))
            data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
            xi = [i for i, h in enumerate(header) if h.startswith("x")]
            ui = [i for i, h in enumerate(header) if h.startswith("u")]
            return cls(
                data[:, 0],
                data[:, 1:4],
                data[:, xi] if xi else None,
                data[:, ui] if ui else None,
                path.stem,
            )
        raise ValueError(f"Trajectory.load: expected a .npz or .csv path, got {str(path)!r}")


# ---------------------------------------------------------------------------- builders
def step_reference(
    points: Sequence[Sequence[float]],
    hold: float | Sequence[float] = 3.0,
    dt: float = 0.015,
    name: str = "steps",
) -> Trajectory:
    """Piecewise-constant position steps: ``points[i]`` held for ``hold[i]`` seconds.

    Args:
        points: positions ``(k, 3)`` [m], in order (the first is the start).
        hold: seconds each point is held (one value for all).
        dt: sample spacing [s].
        name: label.
    """
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3 or not np.all(np.isfinite(pts)):
        raise ValueError(f"step_reference: points must be finite (k, 3), got shape {pts.shape}")
    holds = np.broadcast_to(np.asarray(hold, dtype=float), (pts.shape[0],))
    if np.any(holds <= 0):
        raise ValueError("step_reference: hold times must be positive")
    n = [max(round(h / dt), 1) for h in holds]
    p = np.repeat(pts, n, axis=0)
    t = dt * np.arange(p.shape[0])
    return Trajectory(t, p, name=name, meta={"points": pts.tolist(), "hold": holds.tolist()})


def helix(
    radius: float = 0.3,
    z0: float = 0.38,
    dz: float = 0.002,
    dt: float = 0.015,
    duration: float = 15.0,
    turns: float | None = None,
    center: Sequence[float] = (0.0, 0.0),
    start_angle: float = -np.pi / 2,
    name: str = "helix",
) -> Trajectory:
    """The helix of sec. 5.5.5: ``r = 0.3 m``, ``h0 = 0.38 m``, ``+dz`` per ``dt``, 15 s.

    The thesis does not give the angular rate; ``turns`` (default: one turn per 5 s,
    i.e. 3 turns in 15 s, 0.38 m/s tangential speed) sets it. The helix starts at
    ``center + r (cos a, sin a)`` with ``a = start_angle``; by default ``(0, -0.3)``,
    so a vehicle hovering at ``(0, 0, 0.4)`` needs a 0.3 m entry: the
    infeasible-at-the-start reference of the thesis' second experiment.

    Args:
        radius: [m]. z0: initial height [m]. dz: climb per sample [m].
        dt: sample spacing [s]. duration: [s]. turns: number of turns.
        center: horizontal centre [m]. start_angle: [rad]. name: label.
    """
    if radius < 0 or dt <= 0 or duration <= 0:
        raise ValueError("helix: need radius >= 0, dt > 0, duration > 0")
    turns = duration / 5.0 if turns is None else float(turns)
    n = round(duration / dt) + 1
    t = dt * np.arange(n)
    a = start_angle + 2 * np.pi * turns * t / duration
    p = np.stack(
        [center[0] + radius * np.cos(a), center[1] + radius * np.sin(a), z0 + dz * np.arange(n)],
        axis=1,
    )
    return Trajectory(
        t,
        p,
        name=name,
        meta={"radius": radius, "z0": z0, "dz": dz, "dt": dt, "duration": duration, "turns": turns},
    )


@dataclass
class TrajoptResult:
    """Result of :func:`optimize_trajectory`: the trajectory and IPOPT's report."""

    trajectory: Trajectory
    x: np.ndarray
    u: np.ndarray
    cost: float
    status: str
    success: bool
    iterations: int
    time_build: float
    time_solve: float


def optimize_trajectory(
    ocp: OCP,
    x0: Any,
    X0: Any = None,
    U0: Any = None,
    tol: float = 1e-8,
    max_iter: int = 1000,
    ipopt_options: dict[str, Any] | None = None,
    name: str = "trajopt",
) -> TrajoptResult:
    """Solve the multiple-shooting NLP (5.1)/(6.7) of ``ocp`` to convergence with IPOPT.

    A thin wrapper of :func:`nmpc_gym.nmpc.solve_ocp_ipopt` (the same NLP, same ERK4 map,
    built with ``map`` over the shooting nodes: N = 400 builds in well under a second)
    that returns the optimum as a :class:`Trajectory` with a time base, ready to save
    or to hand to an env or controller as a reference.

    Args:
        ocp: the problem (references ``ocp.yref``, ``ocp.yref_e``, parameters ``ocp.p``).
        x0: initial state.
        X0, U0: initial guess (default: ``x0`` held and the input reference).
        tol, max_iter: IPOPT tolerance and iteration limit.
        ipopt_options: further IPOPT options (without the ``ipopt.`` prefix).
        name: label of the returned :class:`Trajectory`.
    """
    from nmpc_gym.nmpc.trajopt import solve_ocp_ipopt

    try:
        res = solve_ocp_ipopt(
            ocp, x0, X0, U0, tol=tol, max_iter=max_iter, ipopt_options=ipopt_options
        )
    except ValueError as exc:
        raise ValueError(f"optimize_trajectory: {exc}") from exc
    x, u = res.x, res.u
    N, nx = ocp.N, ocp.nx
    t = np.concatenate([[0.0], np.cumsum(ocp.dt)])
    traj = Trajectory(
        t,
        x[:, :3] if nx >= 3 else np.zeros((N + 1, 3)),
        x,
        np.vstack([u, u[-1:]]),
        name,
        meta={
            "status": res.status,
            "cost": res.cost,
            "iterations": res.iterations,
            "solve_time_s": res.time,
        },
    )
    return TrajoptResult(
        traj, x, u, res.cost, res.status, res.success, res.iterations, res.build_time, res.time
    )


def smooth_step_weights(position_weight: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """``(W, W_N)`` of the smooth-step NLP: sec. 5.4.3 with the stage position weight replaced.

    With the NMPC weights of 5.4.3 on every stage (position 120/100/100) the optimum
    of a 6 s problem is the same fast, slightly overshooting manoeuvre the NMPC
    itself flies (it arrives within 0.8 s and idles for 5 s); the thesis' smooth step
    is a reference spread over the horizon. Setting the *stage* position weight to
    ``position_weight`` (default 0) and keeping ``W_N = 50 W`` on the terminal state
    makes the optimum a minimum-effort transfer (velocities, rates and
    ``u - u_hover`` penalised as in 5.4.3) that arrives at rest at ``T``.
    """
    W, W_N = crazyflie_weights()
    W = W.copy()
    W[0, 0] = W[1, 1] = W[2, 2] = float(position_weight)
    return W, W_N


def smooth_step(
    start: Sequence[float] = (0.0, 0.0, 0.4),
    target: Sequence[float] = (1.0, -1.0, 1.0),
    T: float = 6.0,
    N: int = 400,
    hold: float = 0.0,
    weights: tuple[Any, Any] | None = None,
    model: Crazyflie | None = None,
    tol: float = 1e-8,
) -> TrajoptResult:
    """The dynamically feasible smooth step of sec. 5.5.5 (IPOPT, T = 6 s, N = 400).

    NLP (5.1) from hover at ``start`` with the hover at ``target`` as reference
    (quaternion ``(1, 0, 0, 0)``, hover input), bounds 0..22 krpm, ERK4 with
    ``T / N`` = 15 ms intervals, weights :func:`smooth_step_weights` unless
    ``weights=(W, W_N)`` is given. ``hold`` seconds of hover at ``target`` are
    appended to the returned trajectory (the thesis holds the last point).
    """
    from nmpc_gym.presets.crazyflie import crazyflie_ocp

    model = Crazyflie() if model is None else model
    W, W_N = smooth_step_weights() if weights is None else weights
    ocp = crazyflie_ocp(
        N=N, dt=T / N, model=model, position=tuple(target), W=W, W_e=W_N, name="smooth_step"
    )
    x0, _ = model.hover(tuple(start))
    # initial guess: straight-line interpolation of the position at hover
    s = np.linspace(0.0, 1.0, N + 1)[:, None]
    X0 = np.tile(x0, (N + 1, 1))
    X0[:, 0:3] = (1 - s) * np.asarray(start, float) + s * np.asarray(target, float)
    res = optimize_trajectory(ocp, x0, X0=X0, tol=tol, name="smooth-step")
    tr = res.trajectory
    if hold > 0:
        dt = T / N
        n = round(hold / dt)
        xe, ue = model.hover(tuple(target))
        t = np.concatenate([tr.t, tr.t[-1] + dt * np.arange(1, n + 1)])
        assert tr.x is not None and tr.u is not None
        x = np.vstack([tr.x, np.tile(xe, (n, 1))])
        u = np.vstack([tr.u[:-1], np.tile(ue, (n + 1, 1))])
        res.trajectory = Trajectory(t, x[:, :3], x, u, tr.name, tr.meta)
    res.trajectory.meta.update({"start": list(start), "target": list(target), "T": T, "N": N})
    return res
