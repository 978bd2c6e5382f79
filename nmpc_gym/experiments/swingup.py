"""Thesis chapter 4: Pendubot swing-up with a DDPG reference, the NMPC safety filter and LQR.

``nmpc-gym swingup`` runs, on the same seeded initial states near down-down, the
policy alone and the policy behind the safety filter in several configurations,
and reports success, swing-up time, joint-velocity bound violations, input-bound
violations and timings. It writes a Fig. 4.4-like plot (PNG) and the numbers (strict
JSON, CSV) to ``--out``.

Control loop (all variants): the plant, the LQR and the NMPC run at one period
(``--dt``, default the thesis' 2 ms sampling time); near up-up a hysteresis switch hands
over to the balancing LQR (ch. 4 "LQR near upright"). With the filter, the reference of
each RTI is the closed loop of that same switching controller rolled out on the model
(DDPG far from up-up, LQR inside the switch region), so the NMPC also guards the LQR's
inputs. Limits, the LQR and the switch come from the env's model and its preset; the
success test and the metrics from :mod:`nmpc_gym.evaluation.swingup`.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from nmpc_gym.evaluation.swingup import (
    HOLD,
    TOL,
    EpisodeResult,
    SwingUpEvaluation,
    UprightHold,
    swingup_metrics,
)
from nmpc_gym.experiments.common import (
    environment_info,
    new_figure,
    output_dir,
    progress,
    save_figure,
    write_json,
    write_rows,
)
from nmpc_gym.policies.lqr import SwitchingController

__all__ = [
    "DEFAULT_VARIANTS",
    "DT",
    "VARIANTS",
    "LoopStats",
    "VariantRun",
    "format_table",
    "main",
    "make_env",
    "plot_record",
    "run_episode",
    "run_variant",
    "write_video",
]

#: The thesis' sampling time [s]: plant, LQR and NMPC period (the default of ``--dt``).
DT = 0.002
#: Episode length limit [s] (the default of ``--t-max``).
T_MAX = 10.0

#: name -> (description, safety-filter options or None for the policy alone). Without
#: ``dt`` the OCP's shooting interval is the env's period (see NMPCSafetyFilter).
VARIANTS: dict[str, tuple[str, dict[str, Any] | None]] = {
    "policy": ("DDPG + LQR, no filter", None),
    "thesis-l2": (
        "filter, thesis OCP (4.1), L2 slack rho=40",
        {"N": 10, "slack": "l2", "rho": 40.0, "warm_start": "reference"},
    ),
    "thesis-l1": (
        "filter, exact L1 penalty rho=40",
        {"N": 10, "slack": "l1", "rho": 40.0, "warm_start": "reference"},
    ),
    "long-l2": (
        "filter, 100 ms horizon, L2 slack rho=1e4",
        {"N": 10, "dt": 0.01, "slack": "l2", "rho": 1e4, "warm_start": "shift"},
    ),
}
DEFAULT_VARIANTS = ("policy", "thesis-l2", "thesis-l1", "long-l2")
#: The reference policy of the experiment: the *unconstrained* swing-up policy, as in
#: the thesis (its reference is kinodynamically infeasible; the filter, not the policy,
#: guarantees the limits). Measured on 100 seeds it is also the better reference: behind
#: the filter it swings up 100/100 with max violations (0.002, 0.018) rad/s (L2) and
#: exactly 0 (L1), whereas the limit-shaped ``pendubot-ddpg`` stalls mid-swing on about a
#: quarter of the starts and its second swing breaks the dq2 bound by ~0.4 rad/s.
DEFAULT_POLICY = "pendubot-ddpg-unshaped"


def make_env(dt: float = DT, t_max: float = T_MAX, **kwargs: Any) -> gym.Env:
    """The experiment's plant: ``nmpc_gym/Pendubot-v0`` at period ``dt`` [s] with one ERK4
    step per period, limited to ``t_max`` seconds. Every other period of the experiment
    (LQR, filter OCP, swing-up test) is read from this env. ``kwargs`` go to ``gym.make``
    (e.g. ``render_mode`` for the video)."""
    import nmpc_gym  # noqa: F401  (registers the envs)

    n = round(t_max / dt)
    return gym.make("nmpc_gym/Pendubot-v0", dt=dt, substeps=1, max_episode_steps=n + 1, **kwargs)


class _SwingUpController(SwitchingController):
    """The experiment's :class:`SwitchingController` (DDPG far from up-up, LQR inside the
    preset's switch), also a :class:`~nmpc_gym.protocols.StatePolicy` for the filter.

    * Policy alone: ``ctrl(x)`` advances the switch and acts; the DDPG input is held over
      ``hold`` plant periods (its own training period on the faster plant).
    * Filter: the loop advances ``ctrl.switch`` once per real step; :meth:`act_state`
      and :meth:`rollout` never do, so a rollout uses the controller in charge at its
      start (the DDPG's own, compiled rollout outside the switch region; the LQR closed
      loop on the model inside).
    """

    def __init__(self, ddpg: Any, lqr: Any, switch: Any, hold: int = 1) -> None:
        super().__init__(self._held, lqr, switch)
        self.ddpg, self.hold = ddpg, max(1, int(hold))
        self._k, self._u = 0, np.zeros(1)

    def _held(self, x: np.ndarray) -> np.ndarray:
        if self._k % self.hold == 0:
            self._u = self.ddpg.act_state(x)
        self._k += 1
        return self._u

    def reset(self) -> None:
        super().reset()
        self._k = 0

    def act_state(self, x: np.ndarray) -> np.ndarray:
        return np.asarray(self.lqr(x), dtype=float) if self.active else self.ddpg.act_state(x)

    def rollout(
        self,
        x0: np.ndarray,
        n_steps: int,
        dt_policy: float | None = None,
        substeps: int | None = None,
        out: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        if not self.active:
            return self.ddpg.rollout(x0, n_steps, dt_policy, substeps, out=out)
        model = self.lqr.model
        if out is None:
            out = (np.empty((n_steps + 1, model.nx)), np.empty((n_steps, model.nu)))
        X, U = out
        sim = model.simulator(self.lqr.dt if dt_policy is None else dt_policy, substeps or 1)
        X[0] = x0
        for k in range(n_steps):
            U[k] = self.lqr(X[k])
            X[k + 1] = sim(X[k], U[k])[0]
        return X, U


@dataclass
class LoopStats:
    """Timings and filter figures of one episode's control loop.

    Attributes:
        solve_us: RTI solve time per step [us] (filter variants; empty otherwise).
        loop_us: per step [us]: controller (policy alone) or filter + plant step.
        fallbacks: steps on which the filter fell back to its shifted solution.
        modified_fraction: fraction of steps on which the filter changed the reference.
    """

    solve_us: list[float] = field(default_factory=list, repr=False)
    loop_us: list[float] = field(default_factory=list, repr=False)
    fallbacks: int = 0
    modified_fraction: float = 0.0


def run_episode(
    env: gym.Env,
    ctrl: _SwingUpController,
    seed: int,
    t_max: float = T_MAX,
    tol: float = TOL,
    hold: float = HOLD,
    record: bool = False,
) -> tuple[EpisodeResult, LoopStats, dict[str, Any] | None]:
    """Run one episode until the swing-up test succeeds or ``t_max`` [s].

    ``env`` is the plain env (``ctrl`` acts) or an :class:`NMPCSafetyFilter` whose
    reference policy is ``ctrl``. Returns the metrics, the loop statistics and, with
    ``record``, the trajectory: times ``t`` [s] and states ``x`` of the rows ``0..T``,
    inputs ``u`` applied over ``[t_k, t_k+1)`` and ``lqr`` (whether the LQR was in
    charge) for the steps ``0..T-1``, and ``swingup_time``.
    """
    from nmpc_gym.wrappers import NMPCSafetyFilter

    filtered = isinstance(env, NMPCSafetyFilter)
    base = env.unwrapped
    model, dt = base.model, base.dt
    env.reset(seed=seed)
    ctrl.reset()
    detector = UprightHold(model, dt, tol, hold)
    x = base.state
    detector.update(x)
    X, U, P, on = [x], [], [], []
    stats = LoopStats()
    ret = 0.0
    modified = 0
    for _ in range(round(t_max / dt)):
        t0 = time.perf_counter()
        if filtered:
            ctrl.switch.update(x)
            _, r, term, trunc, info = env.step(None)
            sf = info["safety_filter"]
            u = info["applied_action"]  # what the plant received
            P.append(np.asarray(sf["proposed"], dtype=float).ravel())
            stats.solve_us.append(sf["solve_time_us"])
            stats.loop_us.append(sf["loop_time_us"])
            stats.fallbacks += int(sf["fallback"])
            modified += int(sf["modified"])
        else:
            u = ctrl(x)
            stats.loop_us.append((time.perf_counter() - t0) * 1e6)
            _, r, term, trunc, info = env.step(u)
            P.append(np.asarray(u, dtype=float).ravel())
            u = info["applied_action"]
        ret += float(r)
        x = base.state
        X.append(x)
        U.append(np.asarray(u, dtype=float).ravel())
        on.append(ctrl.active)
        if detector.update(x) or term or trunc:
            break
    m = swingup_metrics(np.array(X), dt, model, tol, hold, inputs=np.array(U))
    res = EpisodeResult(seed=seed, episode_return=ret, length=len(U), **m)
    if filtered:
        stats.modified_fraction = modified / len(U)
    rec = None
    if record:
        rec = {
            "t": dt * np.arange(len(X)),
            "x": np.array(X),
            "u": np.array(U),
            "proposed": np.array(P),
            "lqr": np.array(on),
            "swingup_time": res.swingup_time,
        }
    return res, stats, rec


def _stats(values: Sequence[float]) -> dict[str, float | None]:
    """Median, 99th percentile and maximum (``None`` for no values)."""
    a = np.asarray(values, dtype=float)
    if a.size == 0:
        return {"median": None, "p99": None, "max": None}
    return {
        "median": float(np.median(a)),
        "p99": float(np.percentile(a, 99)),
        "max": float(np.max(a)),
    }


@dataclass
class VariantRun:
    """One variant on a list of seeds.

    Attributes:
        name, description: the :data:`VARIANTS` entry.
        config: its safety-filter options (``None``: the policy alone).
        ocp: the filter OCP actually built (``N``, ``dt`` [s], ``steps``), or ``None``.
        evaluation: the swing-up metrics over the episodes.
        loops: per-episode loop statistics, in the order of ``evaluation.episodes``.
        model: the env's model (limits and names for :func:`plot_record`).
        record: the first episode's trajectory if it was recorded.
    """

    name: str
    description: str
    config: dict[str, Any] | None
    ocp: dict[str, Any] | None
    evaluation: SwingUpEvaluation
    loops: list[LoopStats]
    model: Any = field(default=None, repr=False)
    record: dict[str, Any] | None = None

    @property
    def episodes(self) -> list[EpisodeResult]:
        return self.evaluation.episodes

    @property
    def label(self) -> str:
        """The description with the OCP actually built, e.g. ``..., N = 10 x 2 ms``."""
        if self.ocp is None:
            return self.description
        return f"{self.description}, N = {self.ocp['N']} x {1e3 * self.ocp['dt']:g} ms"

    def summary(self) -> dict[str, Any]:
        """The variant's figures (JSON-ready, no NaN)."""
        return {
            "variant": self.name,
            "description": self.label,
            "config": self.config,
            "ocp": self.ocp,
            **self.evaluation.summary(),
            "fallbacks": sum(s.fallbacks for s in self.loops),
            "solve_us": _stats([v for s in self.loops for v in s.solve_us]),
            "loop_us": _stats([v for s in self.loops for v in s.loop_us]),
        }

    def rows(self) -> list[dict[str, Any]]:
        """One CSV row per episode: metrics plus loop figures."""
        out = []
        for e, s in zip(self.episodes, self.loops, strict=True):
            loop = {k: v for k, v in asdict(s).items() if k not in ("solve_us", "loop_us")}
            out.append({"variant": self.name, **e.to_dict(), **loop})
        return out


def run_variant(
    name: str,
    seeds: Sequence[int],
    policy: Any = DEFAULT_POLICY,
    t_max: float = T_MAX,
    dt: float = DT,
    codegen: bool = True,
    record_first: bool = False,
    progress: Any = None,
    overrides: dict[str, Any] | None = None,
) -> VariantRun:
    """Run variant ``name`` (a key of :data:`VARIANTS`) on ``seeds``.

    Args:
        name: the variant.
        seeds: reset seeds, one episode each.
        policy: the DDPG reference (registry name, SB3 zip, policy object).
        t_max: episode length limit [s].
        dt: period of plant, LQR and filter [s] (:func:`make_env`).
        codegen: compile the RTI's CasADi functions.
        record_first: keep the first episode's trajectory.
        progress: a progress bar to ``update(1)`` per episode.
        overrides: filter options replacing the variant's.
    """
    from nmpc_gym.policies import ReferencePolicy, as_policy
    from nmpc_gym.presets import preset_for
    from nmpc_gym.wrappers import NMPCSafetyFilter

    if name not in VARIANTS:
        raise ValueError(f"swingup: unknown variant {name!r}; choose from {list(VARIANTS)}")
    desc, cfg = VARIANTS[name]
    cfg = None if cfg is None else {**cfg, **(overrides or {})}
    env = make_env(dt, t_max)
    base = env.unwrapped
    preset = preset_for(base.model)
    ddpg = as_policy(policy, env, codegen=codegen)
    ctrl = _SwingUpController(
        ddpg,
        preset.lqr(base.model, base.dt, steps=base.substeps),
        preset.switch(),
        hold=round(ddpg.dt / base.dt) if ddpg.dt else 1,
    )
    ocp_info = None
    if cfg is not None:
        env = NMPCSafetyFilter(env, policy=ctrl, codegen=codegen, **cfg)
        ocp = env.ocp
        ocp_info = {"N": ocp.N, "dt": float(ocp.dt[0]), "steps": ocp.steps}
        # Build (and on first use compile, waiting for it) the policy's rollout for this
        # horizon before the clock runs: one-off compile times stay out of the loop times.
        if isinstance(ddpg, ReferencePolicy):  # numpy MLP: compiled rollout when it pays
            ddpg.prepare(ocp.N, float(ocp.dt[0]), ocp.steps, wait=True)
    episodes: list[EpisodeResult] = []
    loops: list[LoopStats] = []
    record = None
    t0 = time.perf_counter()
    try:
        for i, seed in enumerate(seeds):
            res, stats, rec = run_episode(
                env, ctrl, int(seed), t_max=t_max, record=record_first and i == 0
            )
            record = rec if rec is not None else record
            episodes.append(res)
            loops.append(stats)
            if progress is not None:
                progress.update(1)
    finally:
        env.close()
    evaluation = SwingUpEvaluation.from_episodes(episodes, time.perf_counter() - t0)
    return VariantRun(name, desc, cfg, ocp_info, evaluation, loops, base.model, record)


def plot_record(rec: dict[str, Any], path: str | Path, title: str, model: Any) -> Path:
    """Fig. 4.4-like plot: angles, velocities with the model's limits, torque with its bounds.

    Args:
        rec: a trajectory of :func:`run_episode` (``record=True``).
        path: PNG path.
        title: figure title.
        model: the env's model (limits, state and input names with units).
    """
    t, x, u = rec["t"], rec["x"], rec["u"]
    names = [n.split(" ")[0] for n in model.state_names]
    units = [n.split(" ", 1)[1] if " " in n else "" for n in model.state_names]
    lim = model.state_limits
    fig, ax = new_figure(3, 1, figsize=(8, 7), sharex=True)
    angles = [i for i in range(model.nx) if i not in lim.idx]
    for i in angles:
        ax[0].plot(t, x[:, i], label=names[i])
    ax[0].set_ylabel(f"angle {units[angles[0]]}")
    for i, lo, hi in zip(lim.idx, lim.lb, lim.ub, strict=True):
        line = ax[1].plot(t, x[:, i], label=names[i])[0]
        ax[1].axhline(hi, color=line.get_color(), ls="--", lw=0.8, label=f"{names[i]} limit")
        ax[1].axhline(lo, color=line.get_color(), ls="--", lw=0.8)
    ax[1].set_ylabel(f"velocity {units[lim.idx[0]]}")
    uname, uunit = model.input_names[0].split(" ", 1)
    ax[2].step(t[:-1], u[:, 0], where="post", label=uname)
    ax[2].axhline(float(model.u_max[0]), color="r", ls="--", lw=0.8, label=f"{uname} limit")
    ax[2].axhline(float(model.u_min[0]), color="r", ls="--", lw=0.8)
    ax[2].set_ylabel(f"torque {uunit}")
    ax[2].set_xlabel("time [s]")
    t_up = rec.get("swingup_time")
    if t_up is not None:
        ax[0].axvspan(t_up, t[-1], color="C2", alpha=0.12, lw=0, label="upright hold (success)")
    lqr = np.asarray(rec["lqr"], dtype=bool)
    for a in ax:
        if lqr.any():
            label = "LQR takes over" if a is ax[0] else None
            a.axvline(t[np.argmax(lqr)], color="k", ls=":", lw=0.8, label=label)
        a.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small")
        a.grid(alpha=0.3)
    fig.suptitle(title, fontsize="medium")
    return save_figure(fig, path)


def write_video(run: VariantRun, seed: int, path: str | Path, dt: float, t_max: float) -> Path:
    """The video of ``run``'s recorded episode (seed ``seed``): the Pendubot's frames next to
    the joint velocities against the model's limits and the torque the plant received
    against the policy's proposal (the filter's modification) and the input bounds."""
    from nmpc_gym.experiments.video import Line, Panel, episode_video, replay

    rec, model = run.record, run.model
    env = make_env(dt, t_max, render_mode="rgb_array")
    frames, _ = replay(env, seed, rec["u"], rec["x"])
    env.close()
    t, x = rec["t"], rec["x"]
    u = np.vstack([rec["u"], rec["u"][-1:]])[:, 0]  # held over [t_k, t_k+1): pad the end
    proposed = np.vstack([rec["proposed"], rec["proposed"][-1:]])[:, 0]
    names = [n.split(" ")[0] for n in model.state_names]
    lim = model.state_limits
    vel = Panel(
        f"joint velocity {model.state_names[lim.idx[0]].split(' ', 1)[1]}",
        [Line(names[i], x[:, i], f"C{j}") for j, i in enumerate(lim.idx)],
        [
            (v, f"{names[i]} limit")
            for i, lo, hi in zip(lim.idx, lim.lb, lim.ub, strict=True)
            for v in (lo, hi)
        ],
    )
    uname, uunit = model.input_names[0].split(" ", 1)
    torque = Panel(
        f"torque {uunit}",
        [Line(f"{uname} applied", u, "C3", width=2.0)]
        + ([Line(f"{uname} proposed (policy)", proposed, "0.3", ":")] if run.ocp else []),
        [(float(model.u_max[0]), "input bound"), (float(model.u_min[0]), "")],
    )
    title = f"Pendubot swing-up, seed {seed}: {run.label}"
    return episode_video(frames, t, [vel, torque], path, dt, title=title)


def plot_overlay(runs: Sequence[Any], path: str | Path, seed: int) -> Path:
    """The safety-filter picture: every variant on one seed, velocities against the model's
    limits and the torque the plant received, with the filter's proposal (the policy's
    reference input) dotted, so what the filter changed is visible.

    Args:
        runs: :class:`VariantRun` s with a recorded first episode.
        path: PNG path.
        seed: the recorded seed (title).
    """
    runs = [r for r in runs if r.record is not None]
    model = runs[0].model
    lim = model.state_limits
    names = [n.split(" ")[0] for n in model.state_names]
    unit = model.state_names[lim.idx[0]].split(" ", 1)[1]
    uname, uunit = model.input_names[0].split(" ", 1)
    fig, ax = new_figure(len(lim) + 1, 1, figsize=(9, 2.4 * (len(lim) + 1)), sharex=True)
    for k, r in enumerate(runs):
        rec, color = r.record, f"C{k}"
        for a, i in zip(ax[:-1], lim.idx, strict=True):
            a.plot(rec["t"], rec["x"][:, i], color=color, lw=1.2, label=r.label)
        ax[-1].step(rec["t"][:-1], rec["u"][:, 0], where="post", color=color, lw=1.2,
                    label=f"{r.name}: applied")  # fmt: skip
        if r.config is not None:
            ax[-1].step(rec["t"][:-1], rec["proposed"][:, 0], where="post", color=color,
                        lw=1.0, ls=":", zorder=3, label=f"{r.name}: proposed")  # fmt: skip
    for a, i, lo, hi in zip(ax[:-1], lim.idx, lim.lb, lim.ub, strict=True):
        a.axhline(hi, color="k", ls="--", lw=0.8, label=f"{names[i]} limit")
        a.axhline(lo, color="k", ls="--", lw=0.8)
        a.set_ylabel(f"{names[i]} {unit}")
    ax[-1].axhline(float(model.u_max[0]), color="r", ls="--", lw=0.8, label=f"{uname} limit")
    ax[-1].axhline(float(model.u_min[0]), color="r", ls="--", lw=0.8)
    ax[-1].set_ylabel(f"{uname} {uunit}")
    ax[-1].set_xlabel("time [s]")
    for a in ax:
        a.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small")
        a.grid(alpha=0.3)
    fig.suptitle(f"Pendubot swing-up, seed {seed}: policy alone vs the safety filters",
                 fontsize="medium")  # fmt: skip
    return save_figure(fig, path)


def _fmt(v: float | None, nd: int = 3) -> str:
    return "-" if v is None or not np.isfinite(v) else f"{v:.{nd}f}"


def format_table(summaries: Sequence[dict[str, Any]]) -> str:
    """The side-by-side comparison printed by the command (``-``: no value)."""
    head = (
        f"{'variant':<11}{'success':>9}{'t_up[s]':>9}{'viol dq1':>10}{'viol dq2':>10}"
        f"{'mean v2':>9}{'u viol':>8}{'solve med/p99/max [us]':>25}{'loop med [us]':>15}{'fb':>5}"
    )
    lines = [head, "-" * len(head)]
    for s in summaries:
        sv = s["solve_us"]
        solve = (
            "-" if sv["median"] is None else f"{sv['median']:.0f}/{sv['p99']:.0f}/{sv['max']:.0f}"
        )
        u_viol = s["max_input_violation"]
        lines.append(
            f"{s['variant']:<11}{100 * s['success_rate']:>8.0f}%"
            f"{_fmt(s['median_swingup_time'], 2):>9}"
            f"{_fmt(s['max_violation_dq1']):>10}{_fmt(s['max_violation_dq2']):>10}"
            f"{_fmt(s['mean_violation_dq2']):>9}"
            f"{'-' if u_viol is None else f'{u_viol:.1g}':>8}{solve:>25}"
            f"{_fmt(s['loop_us']['median'], 0):>15}{s['fallbacks']:>5d}"
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """``nmpc-gym swingup``: the chapter-4 experiment."""
    p = argparse.ArgumentParser(prog="nmpc-gym swingup", description=__doc__.split("\n\n")[0])
    p.add_argument("--episodes", type=int, default=1, help="seeded initial states near down-down")
    p.add_argument("--seed", type=int, default=0, help="first seed (episode i uses seed + i)")
    p.add_argument(
        "--variants", nargs="+", default=list(DEFAULT_VARIANTS), choices=list(VARIANTS),
        help="configurations to compare: "
        + "; ".join(f"{k}: {d}" for k, (d, _) in VARIANTS.items()),
    )  # fmt: skip
    p.add_argument(
        "--policy",
        default=DEFAULT_POLICY,
        help="reference policy: registry name or SB3 zip path (default: %(default)s)",
    )
    p.add_argument("--t-max", type=float, default=T_MAX, help="episode length limit [s]")
    p.add_argument(
        "--dt",
        type=float,
        default=DT,
        help="period of plant, LQR and NMPC [s] (default: the thesis' %(default)s)",
    )
    p.add_argument(
        "--out",
        default="out/swingup",
        help="folder for table.txt, metrics.json, episodes.csv and swingup*.png",
    )
    p.add_argument(
        "--no-codegen", action="store_true", help="use the CasADi VM instead of compiled C"
    )
    p.add_argument(
        "--video", nargs="?", const="mp4", choices=("mp4", "gif"), default=None,
        help="also write OUT/swingup_<variant>.mp4 (or .gif) of one episode per variant: the "
        "Pendubot, the velocities against the limits and applied vs proposed torque "
        "(the episode is re-run after the experiment; no number changes)",
    )  # fmt: skip
    p.add_argument(
        "--video-seed", type=int, default=None, help="the episode of --video (default: --seed)"
    )
    args = p.parse_args(argv)

    out = output_dir(args.out)
    seeds = [args.seed + i for i in range(args.episodes)]
    runs: list[VariantRun] = []
    bar = progress(None, "swing-up episodes", total=len(seeds) * len(args.variants))
    with bar:
        for name in args.variants:
            bar.set_postfix_str(name)
            runs.append(
                run_variant(
                    name,
                    seeds,
                    policy=args.policy,
                    t_max=args.t_max,
                    dt=args.dt,
                    codegen=not args.no_codegen,
                    record_first=True,
                    progress=bar,
                )
            )
    summaries = [r.summary() for r in runs]
    table = format_table(summaries)
    print(table)
    meta = {"seeds": seeds, "policy": str(args.policy), "dt": args.dt, "t_max": args.t_max}
    write_json(
        out / "metrics.json",
        {**meta, "environment": environment_info(), "variants": summaries},
    )
    write_rows(out / "episodes.csv", [row for r in runs for row in r.rows()])
    (out / "table.txt").write_text(table + "\n")
    pngs = [plot_overlay(runs, out / "swingup.png", seeds[0])]
    for r in runs:
        if r.record is None:
            continue
        title = f"Pendubot swing-up, seed {seeds[0]}: {r.label}"
        pngs.append(plot_record(r.record, out / f"swingup_{r.name}.png", title, r.model))
    print(f"wrote {out / 'metrics.json'}, {out / 'episodes.csv'}, " + ", ".join(map(str, pngs)))
    if args.video:
        seed = args.seed if args.video_seed is None else args.video_seed
        videos = []
        for name in progress(args.variants, "videos"):
            run = run_variant(name, [seed], policy=args.policy, t_max=args.t_max, dt=args.dt,
                              codegen=not args.no_codegen, record_first=True)  # fmt: skip
            path = out / f"swingup_{name}.{args.video}"
            videos.append(write_video(run, seed, path, args.dt, args.t_max))
        print("wrote " + ", ".join(map(str, videos)))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
