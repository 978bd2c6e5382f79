"""Closed-loop harness of the chapter-5 experiments: build the env, fly a controller, log.

The control period has one source: :class:`Options` resolves it (``--dt``, default the
env's own ``QuadrotorEnv.DEFAULT_DT``), :func:`make_env` builds ``nmpc_gym/Crazyflie-v0``
with it, and the controllers are built *from the env* (``ControllerFactory``:
``env -> controller``, e.g. :func:`nmpc` and :func:`lqr`), so they read the env's period,
sub-steps, model and limits instead of restating them.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import nmpc_gym  # noqa: F401 - registers the envs
from nmpc_gym.control import DelayCompensated, RTTEstimator, StatePredictor
from nmpc_gym.envs.quadrotor import QuadrotorEnv
from nmpc_gym.experiments.common import progress
from nmpc_gym.models.quadrotor import CrazyflieParams
from nmpc_gym.presets.crazyflie import PositionLQR, PositionNMPC
from nmpc_gym.references import position_reference
from nmpc_gym.wrappers.delay import CommunicationDelay

__all__ = [
    "ENV_ID",
    "LQR_CLAMP",
    "MODERATE_TARGET",
    "NMPC_CLAMP",
    "QUICK_TARGET",
    "START",
    "TARGET",
    "ControllerFactory",
    "Options",
    "Run",
    "lqr",
    "make_env",
    "nmpc",
    "simulate",
]

ENV_ID = "nmpc_gym/Crazyflie-v0"
#: Hover position every run starts from [m].
START = (0.0, 0.0, 0.4)
#: The thesis' steep step target (Fig. 5.3, 5.5, 5.6) [m].
TARGET = (1.0, -1.0, 1.0)
#: A moderate step on which the uncompensated degradation shows before it crashes [m].
MODERATE_TARGET = (0.3, -0.3, 0.58)
#: The step of the ``--quick`` runs [m].
QUICK_TARGET = (0.3, -0.3, 0.7)
#: Position-error clamp [m] of the ``lqr-clamped`` variant in ``lqr-vs-nmpc``.
LQR_CLAMP = 0.05
#: Clamp radius [m] of the NMPC's position reference (``PositionNMPC.max_position_error``)
#: in the ``clamped`` runs: the plain RTI flips on the 1.4 m step for N <= 40 (its
#: Gauss-Newton QP at hover barely penalises rotation); 0.3 m keeps N = 10..50 in the
#: RTI's region of attraction and removes the overshoot. The plain runs are kept.
NMPC_CLAMP = 0.3

#: Builds the controller of an env: ``factory(env.unwrapped) -> controller(x, t) -> u``.
ControllerFactory = Callable[[QuadrotorEnv], Callable[..., Any]]


@dataclass
class Run:
    """Log of one closed-loop run (arrays over the control periods actually flown).

    Satisfies :class:`nmpc_gym.evaluation.tracking.TrackedRun`.
    """

    label: str
    dt: float  # control period of the env [s]
    t: np.ndarray  # time after each step [s]
    p: np.ndarray  # true position after each step (T, 3)
    ref: np.ndarray  # reference at the same time (T, 3)
    u: np.ndarray  # input sent at each step (T, 4)
    solve_us: np.ndarray  # controller time per step [us] (RTI time_total for the NMPC)
    crashed: bool
    crash: str
    #: per step, max(u - u_max, u_min - u, 0) of the commanded (pre-saturation) input,
    #: with the model's bounds [krpm]
    bound_violation: np.ndarray
    fallbacks: int = 0
    meta: dict[str, Any] = field(default_factory=dict)
    qp_us: np.ndarray = field(default_factory=lambda: np.zeros(0))  # NMPC: QP solve [us]
    prep_us: np.ndarray = field(default_factory=lambda: np.zeros(0))  # NMPC: preparation [us]
    qp_iter: np.ndarray = field(default_factory=lambda: np.zeros(0))  # NMPC: QP iterations
    controller: Any = field(default=None, repr=False)  # the controller that flew

    @property
    def rtt_s(self) -> float:
        """The nominal round-trip time [s]."""
        return float(self.meta.get("rtt_s", 0.0))

    @property
    def end(self) -> str:
        """``"crashed (flipped) at 0.27 s"`` or ``""`` (for plot labels)."""
        if not self.crashed:
            return ""
        t_end = float(self.t[-1]) if self.t.size else 0.0
        return f"crashed ({self.crash}) at {t_end:.2f} s"


def make_env(
    reference: Any,
    duration: float,
    *,
    dt: float | None = None,
    start: Sequence[float] = START,
    rtt_periods: float = 0.0,
    jitter: float = 0.0,
    seed: int = 0,
    plant_mass_factor: float = 1.0,
    **env_kwargs: Any,
) -> CommunicationDelay:
    """``nmpc_gym/Crazyflie-v0`` behind a communication delay, for ``duration`` seconds.

    Args:
        reference: position reference of the env (point, callable, Trajectory).
        duration: seconds the episode may last.
        dt: control period [s] (``None``: the env's default).
        start: hover position at ``t = 0``, no initial noise.
        rtt_periods: round-trip time in control periods (any number >= 0), split by
            :meth:`CommunicationDelay.from_rtt`.
        jitter: measurement-delay jitter [s] (uniform, seeded).
        seed: jitter seed.
        plant_mass_factor: the simulated plant's mass relative to the model's
            (model-plant mismatch; ``env.unwrapped.model`` stays nominal).
        env_kwargs: further ``gym.make`` arguments (e.g. ``render_mode`` for a video).
    """
    kw: dict[str, Any] = {} if dt is None else {"dt": float(dt)}
    if plant_mass_factor != 1.0:
        nominal = CrazyflieParams()  # the env's model: default parameters
        kw["plant_params"] = replace(nominal, m=nominal.m * float(plant_mass_factor))
    made = gym.make(
        ENV_ID, reference=reference, start=tuple(start), init_noise=0.0, **kw, **env_kwargs
    )
    steps = round(duration / made.unwrapped.dt) + 1  # the episode lasts `duration`
    env = gym.wrappers.TimeLimit(made.env, max_episode_steps=steps)  # replaces the registered one
    return CommunicationDelay.from_rtt(env, rtt_periods, unit="periods", jitter=jitter, seed=seed)


def nmpc(reference: Any, N: int, **kwargs: Any) -> ControllerFactory:
    """A factory of :class:`PositionNMPC` (``PositionNMPC.for_env``: the env's period and model)."""

    def build(env: QuadrotorEnv) -> PositionNMPC:
        return PositionNMPC.for_env(env, reference, N=N, **kwargs)

    return build


def lqr(reference: Any, **kwargs: Any) -> ControllerFactory:
    """A factory of :class:`PositionLQR` (``PositionLQR.for_env``: the gain at the env's
    period, sub-steps and model)."""

    def build(env: QuadrotorEnv) -> PositionLQR:
        return PositionLQR.for_env(env, reference, **kwargs)

    return build


def simulate(
    controller: ControllerFactory,
    reference: Any,
    duration: float,
    *,
    dt: float | None = None,
    rtt_periods: float = 0.0,
    compensate: bool = False,
    online_rtt: bool = False,
    jitter: float = 0.0,
    start: Sequence[float] = START,
    seed: int = 0,
    label: str = "",
    show_progress: bool = False,
    plant_mass_factor: float = 1.0,
) -> Run:
    """Fly a controller on ``nmpc_gym/Crazyflie-v0`` behind a communication delay.

    Args:
        controller: builds the controller ``(x, t) -> u`` from the env (:func:`nmpc`,
            :func:`lqr`).
        reference: the position reference (the env's, and what the metrics compare with;
            the controller holds its own copy).
        duration: seconds to fly.
        dt: control period [s] (``None``: the env's default).
        rtt_periods, jitter, seed, start, plant_mass_factor: see :func:`make_env`.
        compensate: put a :class:`StatePredictor` (nominal model, the env's period and
            sub-steps) in front of the controller.
        online_rtt: the predictor compensates a median estimate of the measured RTT
            (:class:`RTTEstimator`) instead of the nominal one.
        label: name of the run.
        show_progress: tqdm bar over the steps.
    """
    env = make_env(
        reference,
        duration,
        dt=dt,
        start=start,
        rtt_periods=rtt_periods,
        jitter=jitter,
        seed=seed,
        plant_mass_factor=plant_mass_factor,
    )
    base = env.unwrapped
    period, model = float(base.dt), base.model
    u_lo, u_hi = model.u_min, model.u_max
    n_steps = round(duration / period)
    ref_fn = position_reference(reference, period)
    inner = controller(base)
    ctrl: Callable[..., Any] = inner
    if compensate:
        pred = StatePredictor(
            model,
            period,
            rtt=env.rtt,
            substeps=base.substeps,
            max_rtt=env.rtt + jitter + 10 * period,
        )
        est = RTTEstimator(initial=env.rtt) if online_rtt else None
        ctrl = DelayCompensated(inner, pred, est)
    _, info = env.reset(seed=seed)
    T, P, R, U, S, V = [], [], [], [], [], []
    QP, PR, QI = [], [], []
    crashed, crash, fallbacks = False, "", 0
    nmpc_ = inner if isinstance(inner, PositionNMPC) else None
    lqr_ = inner if isinstance(inner, PositionLQR) else None
    steps: Any = range(n_steps)
    if show_progress:
        steps = progress(steps, label or "run")
    for k in steps:
        x_meas = info["state"]
        t0 = time.perf_counter()
        if compensate:
            d = info["delay"]
            u = ctrl(x_meas, d["measurement_time"], rtt=d["rtt"] if online_rtt else None)
        else:
            u = ctrl(x_meas, k * period)
        elapsed = (time.perf_counter() - t0) * 1e6
        if nmpc_ is not None and nmpc_.last is not None:
            S.append(nmpc_.last.time_total)
            QP.append(nmpc_.last.time_qp)
            PR.append(nmpc_.last.time_prep)
            QI.append(nmpc_.last.qp_iter)
            fallbacks += bool(nmpc_.last.fallback)
        else:
            S.append(elapsed)
        uu = lqr_.last_unsaturated if lqr_ is not None else np.asarray(u, dtype=float)
        V.append(float(np.max(np.maximum(np.maximum(uu - u_hi, u_lo - uu), 0.0))))
        _, _, terminated, _, info = env.step(u)
        T.append((k + 1) * period)
        P.append(info["true_state"][0:3].copy())
        R.append(np.asarray(ref_fn((k + 1) * period), dtype=float))
        U.append(np.asarray(u, dtype=float))
        if terminated:
            crashed, crash = True, str(info.get("crash", "terminated"))
            break
    env.close()
    return Run(
        label=label,
        dt=period,
        t=np.array(T),
        p=np.array(P).reshape(-1, 3),
        ref=np.array(R).reshape(-1, 3),
        u=np.array(U).reshape(-1, model.nu),
        solve_us=np.array(S),
        crashed=crashed,
        crash=crash,
        bound_violation=np.array(V),
        fallbacks=fallbacks,
        meta={
            "dt_s": period,
            "rtt_s": rtt_periods * period,
            "rtt_periods": rtt_periods,
            "compensated": compensate,
            "online_rtt": online_rtt,
            "jitter_s": jitter,
            "duration_s": duration,
            "plant_mass_factor": plant_mass_factor,
        },
        qp_us=np.array(QP),
        prep_us=np.array(PR),
        qp_iter=np.array(QI),
        controller=inner,
    )


@dataclass
class Options:
    """What every experiment shares: output folder, run length, code generation, period.

    Attributes:
        out: output folder.
        quick: the seconds-long version (short horizons, runs and steps; the tests).
        codegen: compile the NMPC's CasADi functions to C (``False``: CasADi VM).
        show_progress: tqdm bars over the experiments' loops.
        dt: control period [s] of the env; ``None``: the env's default
            (``QuadrotorEnv.DEFAULT_DT``).
    """

    out: Path
    quick: bool = False
    codegen: bool = True
    show_progress: bool = True
    dt: float | None = None

    @property
    def period(self) -> float:
        """The control period every env of the experiment gets [s]."""
        return QuadrotorEnv.DEFAULT_DT if self.dt is None else float(self.dt)

    def nmpc(self, reference: Any, N: int, **kwargs: Any) -> ControllerFactory:
        """:func:`nmpc` with this run's code generation setting."""
        return nmpc(reference, N, codegen=self.codegen, **kwargs)

    def simulate(self, controller: ControllerFactory, reference: Any, duration: float,
                 **kwargs: Any) -> Run:  # fmt: skip
        """:func:`simulate` at this run's period."""
        return simulate(controller, reference, duration, dt=self.period, **kwargs)

    def bar(self, it: Any, desc: str, total: int | None = None) -> Any:
        """A progress bar over ``it`` (hidden with ``show_progress=False``)."""
        return progress(it, desc, total=total, disable=not self.show_progress)
