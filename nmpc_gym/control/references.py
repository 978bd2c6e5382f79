"""Offline position references of thesis ch. 5 (sec. 5.5.5) and 6.4.1, as data.

A :class:`Trajectory` is samples on a time base: positions ``p (T, 3)`` and, when
it was optimised on the model, the full states ``x (T, nx)`` and inputs
``u (T, nu)``. Controllers read it with :meth:`Trajectory.position` /
:meth:`Trajectory.state` (linear interpolation, the last sample held); a
trajectory is itself a callable ``t -> (3,)``, so the quadrotor envs and the position
controllers take it as a reference. It saves to ``.npz`` (lossless) or ``.csv``.

Builders (each samples on the period ``dt`` its caller gives, e.g. ``env.unwrapped.dt``):

* :func:`step_reference` - piecewise-constant position steps (Fig. 5.5, 5.6);
* :func:`helix` - the helix of sec. 5.5.5 (:class:`nmpc_gym.references.Helix`: r = 0.3 m,
  h0 = 0.38 m, +2 mm per 15 ms), sampled;
* :func:`optimize_trajectory` - the optimum of an OCP's multiple-shooting NLP ((5.1),
  the general form (6.7) reused by ch. 6) solved to convergence with IPOPT, as a
  trajectory; the Crazyflie's smooth step of sec. 5.5.5 built on it is a robot preset,
  :func:`nmpc_gym.presets.crazyflie.smooth_step`.
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from nmpc_gym.nmpc.ocp import OCP
from nmpc_gym.references import Helix

__all__ = [
    "Trajectory",
    "TrajoptResult",
    "helix",
    "optimize_trajectory",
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
        q_index: index of ``q_w`` of a unit quaternion ``(q_w, q_x, q_y, q_z)`` in ``x``,
            renormalised after interpolation by :meth:`state` (``None``: no quaternion).
    """

    t: np.ndarray
    p: np.ndarray
    x: np.ndarray | None = None
    u: np.ndarray | None = None
    name: str = "reference"
    meta: dict[str, Any] = field(default_factory=dict)
    q_index: int | None = None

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
        if self.q_index is not None:
            self.q_index = int(self.q_index)
            if self.x is None or not 0 <= self.q_index <= self.x.shape[1] - 4:
                raise ValueError(
                    f"Trajectory.q_index: expected a quaternion inside the states, got "
                    f"{self.q_index} for states {None if self.x is None else self.x.shape}"
                )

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
        """Interpolated full state (the ``q_index`` quaternion renormalised), or ``None``
        if position-only."""
        if self.x is None:
            return None
        x = self._interp(self.x, t)
        if self.q_index is not None:
            sl = slice(self.q_index, self.q_index + 4)
            x[..., sl] = x[..., sl] / np.linalg.norm(x[..., sl], axis=-1, keepdims=True)
        return x

    def input(self, t: float | np.ndarray) -> np.ndarray | None:
        """Interpolated input, or ``None`` if the trajectory has no inputs."""
        return None if self.u is None else self._interp(self.u, t)

    def __call__(self, t: float) -> np.ndarray:
        """Same as :meth:`position` (so a trajectory is a ``t -> (3,)`` reference)."""
        return self.position(t)

    # ------------------------------------------------------------------ io
    def save(self, path: str | Path) -> Path:
        """Write ``.npz`` (all fields) or ``.csv`` (columns ``t, x, y, z`` [+ states, inputs];
        without ``meta`` and ``q_index``)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        if path.suffix == ".npz":
            arrays: dict[str, Any] = {"t": self.t, "p": self.p, "name": np.array(self.name)}
            if self.x is not None:
                arrays["x"] = self.x
            if self.u is not None:
                arrays["u"] = self.u
            if self.q_index is not None:
                arrays["q_index"] = np.array(self.q_index)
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
                    q_index=int(d["q_index"]) if "q_index" in d else None,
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
    *,
    dt: float,
    name: str = "steps",
) -> Trajectory:
    """Piecewise-constant position steps: ``points[i]`` held for ``hold[i]`` seconds.

    Args:
        points: positions ``(k, 3)`` [m], in order (the first is the start).
        hold: seconds each point is held (one value for all).
        dt: sample spacing [s] (the control period of the loop that flies it).
        name: label.
    """
    if not np.isfinite(dt) or dt <= 0:
        raise ValueError(f"step_reference: dt must be positive, got {dt}")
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
    duration: float = 15.0,
    *,
    dt: float,
    curve: Helix | None = None,
    name: str = "helix",
) -> Trajectory:
    """The helix of sec. 5.5.5 (:class:`~nmpc_gym.references.Helix`) sampled every ``dt``.

    Args:
        duration: [s] (the thesis: 15 s).
        dt: sample spacing [s] (the control period of the loop that flies it).
        curve: the helix (default: the thesis' :class:`~nmpc_gym.references.Helix`).
        name: label.
    """
    if not np.isfinite(dt) or dt <= 0 or not np.isfinite(duration) or duration <= 0:
        raise ValueError(f"helix: need dt > 0 and duration > 0, got {dt}, {duration}")
    curve = Helix() if curve is None else curve
    t = dt * np.arange(round(duration / dt) + 1)
    return Trajectory(
        t, curve(t), name=name, meta={**curve.as_dict(), "dt": dt, "duration": duration}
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
    q_index: int | None = None,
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
        q_index: index of a unit quaternion in the state (:attr:`Trajectory.q_index`).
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
            "solve_time_s": res.time_solve,
        },
        q_index=q_index,
    )
    return TrajoptResult(
        traj,
        x,
        u,
        res.cost,
        res.status,
        res.success,
        res.iterations,
        res.time_build,
        res.time_solve,
    )
