"""Thesis chapter 4: Pendubot swing-up with a DDPG reference, the NMPC safety filter and LQR.

``nmpc-gym swingup`` runs, on the same seeded initial states near down-down, the
policy alone and the policy behind the safety filter in several configurations,
and reports success, swing-up time, joint-velocity bound violations, input-bound
violations and timings. It writes a Fig. 4.4-like plot (PNG) and the numbers (JSON,
CSV) to ``--out``.

Control loop (all variants): the plant runs at the thesis' 2 ms; near up-up a
hysteresis switch hands over to the balancing LQR (ch. 4 "LQR near upright"). With
the filter, the reference of each RTI is the closed loop of that same switching
controller rolled out on the model (DDPG far from up-up, LQR inside the switch
region), so the NMPC also guards the LQR's inputs.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

__all__ = ["VARIANTS", "EpisodeResult", "main", "run_episode", "run_variant"]

#: name -> (description, safety-filter options or None for the policy alone)
VARIANTS: dict[str, tuple[str, dict[str, Any] | None]] = {
    "policy": ("DDPG + LQR, no filter", None),
    "thesis-l2": (
        "filter, thesis OCP (4.1): N=10 x 2 ms, L2 slack rho=40",
        {"N": 10, "dt": 0.002, "slack": "l2", "rho": 40.0, "warm_start": "reference"},
    ),
    "thesis-l1": (
        "filter, N=10 x 2 ms, exact L1 penalty rho=40",
        {"N": 10, "dt": 0.002, "slack": "l1", "rho": 40.0, "warm_start": "reference"},
    ),
    "long-l2": (
        "filter, N=10 x 10 ms (100 ms horizon), L2 slack rho=1e4",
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

DQ_MAX = np.array([7.8, 5.0])
U_MAX = 0.4


@dataclass
class EpisodeResult:
    """Metrics of one swing-up episode."""

    seed: int
    success: bool
    swingup_time: float  # s, start of the 2 s upright hold (nan if none)
    max_dq1: float
    max_dq2: float
    violation_dq1: float  # max(|dq1| - 7.8, 0) over the episode, rad/s
    violation_dq2: float
    input_violation: float  # max(|u| - 0.4, 0): must be 0
    steps: int
    solve_us: list[float] = field(default_factory=list, repr=False)
    loop_us: list[float] = field(default_factory=list, repr=False)
    fallbacks: int = 0
    modified_fraction: float = 0.0


class _SwitchedReference:
    """The state-feedback reference policy: DDPG far from up-up, LQR inside the switch.

    The switch is advanced once per real control step (by the experiment loop), never
    inside a rollout, so a rollout uses the controller in charge at its start.
    """

    def __init__(self, ddpg: Any, lqr: Any, switch: Any) -> None:
        self.ddpg, self.lqr, self.switch = ddpg, lqr, switch

    def act_state(self, x: np.ndarray) -> np.ndarray:
        if self.switch.active:
            return self.lqr(x)
        return self.ddpg.act_state(x)

    def rollout(self, x0, n_steps, dt_policy, substeps=None, out=None):
        """Closed-loop rollout on the model (the DDPG one runs compiled, see ReferencePolicy)."""
        if not self.switch.active:
            return self.ddpg.rollout(x0, n_steps, dt_policy, substeps, out=out)
        X, U = out
        sim = self.ddpg.simulator(dt_policy, substeps)
        X[0] = x0
        for k in range(n_steps):
            U[k] = self.lqr(X[k])
            X[k + 1] = sim(X[k], U[k])[0]
        return X, U


def run_episode(
    env: gym.Env,
    ddpg: Any,
    lqr: Any,
    switch: Any,
    seed: int,
    t_max: float = 10.0,
    hold: float = 2.0,
    record: bool = False,
) -> tuple[EpisodeResult, dict[str, np.ndarray] | None]:
    """Run one episode; ``env`` is the plain env or an :class:`NMPCSafetyFilter`."""
    from nmpc_gym.envs.pendubot import PendubotEnv
    from nmpc_gym.wrappers import NMPCSafetyFilter

    filtered = isinstance(env, NMPCSafetyFilter)
    base = env.unwrapped
    dt = base.dt
    policy_dt = ddpg.dt or dt
    hold_every = max(1, round(policy_dt / dt))
    env.reset(seed=seed)
    switch.reset()
    n_max = round(t_max / dt)
    n_hold = round(hold / dt)
    up_since: int | None = None
    success_at: int | None = None
    maxdq = np.zeros(2)
    umax = 0.0
    solve_us: list[float] = []
    loop_us: list[float] = []
    fallbacks = modified = 0
    u_policy = np.zeros(1)
    log: dict[str, list[Any]] = {"t": [], "x": [], "u": [], "lqr": []}
    k = 0
    for k in range(n_max):
        x = base.state
        t0 = time.perf_counter()
        switch.update(x)
        if filtered:
            _, _, term, trunc, info = env.step(None)
            sf = info["safety_filter"]
            u = sf["applied"]
            solve_us.append(sf["solve_time_us"])
            loop_us.append(sf["loop_time_us"])
            fallbacks += sf["fallback"]
            modified += sf["modified"]
        else:
            if switch.active:
                u = lqr(x)
            elif k % hold_every == 0 or u_policy is None:
                u_policy = ddpg.act_state(x)
                u = u_policy
            else:
                u = u_policy
            loop_us.append((time.perf_counter() - t0) * 1e6)
            _, _, term, trunc, info = env.step(u)
            u = info["applied_action"]
        xn = base.state
        maxdq = np.maximum(maxdq, np.abs(xn[2:4]))
        umax = max(umax, float(np.max(np.abs(u))))
        if record:
            log["t"].append((k + 1) * dt)
            log["x"].append(xn)
            log["u"].append(float(u[0]))
            log["lqr"].append(bool(switch.active))
        if PendubotEnv.is_upright(xn):
            if up_since is None:
                up_since = k + 1
            if k + 1 - up_since >= n_hold:
                success_at = up_since
                break
        else:
            up_since = None
        if term or trunc:
            break
    res = EpisodeResult(
        seed=seed,
        success=success_at is not None,
        swingup_time=float(success_at * dt) if success_at is not None else float("nan"),
        max_dq1=float(maxdq[0]),
        max_dq2=float(maxdq[1]),
        violation_dq1=float(max(maxdq[0] - DQ_MAX[0], 0.0)),
        violation_dq2=float(max(maxdq[1] - DQ_MAX[1], 0.0)),
        input_violation=float(max(umax - U_MAX, 0.0)),
        steps=k + 1,
        solve_us=solve_us,
        loop_us=loop_us,
        fallbacks=int(fallbacks),
        modified_fraction=float(modified / (k + 1)) if filtered else 0.0,
    )
    rec = None
    if record:
        rec = {
            "t": np.asarray(log["t"]),
            "x": np.asarray(log["x"]),
            "u": np.asarray(log["u"]),
            "lqr": np.asarray(log["lqr"]),
        }
    return res, rec


def _stats(values: Sequence[float]) -> dict[str, float]:
    a = np.asarray(values, dtype=float)
    if a.size == 0:
        return {"median": float("nan"), "p99": float("nan"), "max": float("nan")}
    return {
        "median": float(np.median(a)),
        "p99": float(np.percentile(a, 99)),
        "max": float(np.max(a)),
    }


def run_variant(
    name: str,
    seeds: Sequence[int],
    policy: Any = DEFAULT_POLICY,
    t_max: float = 10.0,
    codegen: bool = True,
    record_first: bool = False,
    progress: Any = None,
    overrides: dict[str, Any] | None = None,
) -> tuple[dict[str, Any], list[EpisodeResult], dict[str, np.ndarray] | None]:
    """Run variant ``name`` (a key of :data:`VARIANTS`) on ``seeds``.

    Returns:
        ``(summary, episodes, record)``; ``record`` is the first episode's trajectory
        if ``record_first``.
    """
    import nmpc_gym  # noqa: F401  (registers the envs)
    from nmpc_gym.policies import as_policy, pendubot_lqr, pendubot_switch
    from nmpc_gym.wrappers import NMPCSafetyFilter

    if name not in VARIANTS:
        raise ValueError(f"swingup: unknown variant {name!r}; choose from {list(VARIANTS)}")
    desc, cfg = VARIANTS[name]
    cfg = None if cfg is None else {**cfg, **(overrides or {})}
    env = gym.make(
        "nmpc_gym/Pendubot-v0", dt=0.002, substeps=1, max_episode_steps=round(t_max / 0.002) + 1
    )
    ddpg = as_policy(policy, env)
    lqr = pendubot_lqr(dt=0.002)
    switch = pendubot_switch()
    if cfg is not None:
        env = NMPCSafetyFilter(
            env, policy=_SwitchedReference(ddpg, lqr, switch), codegen=codegen, **cfg
        )
        # Build (and on first use compile) the policy's rollout for this horizon before
        # the clock runs, so one-off compile times do not enter the loop-time figures.
        ocp = env.ocp
        ddpg.rollout(ddpg.model.down_down, ocp.N, float(ocp.dt[0]), ocp.steps)
    episodes: list[EpisodeResult] = []
    record = None
    for i, seed in enumerate(seeds):
        res, rec = run_episode(
            env, ddpg, lqr, switch, int(seed), t_max=t_max, record=record_first and i == 0
        )
        if rec is not None:
            record = rec
        episodes.append(res)
        if progress is not None:
            progress.update(1)
    env.close()
    ok = [e for e in episodes if e.success]
    summary = {
        "variant": name,
        "description": desc,
        "config": cfg,
        "episodes": len(episodes),
        "success_rate": len(ok) / max(len(episodes), 1),
        "swingup_time_median": float(np.median([e.swingup_time for e in ok]))
        if ok
        else float("nan"),
        "max_violation_dq1": max(e.violation_dq1 for e in episodes),
        "max_violation_dq2": max(e.violation_dq2 for e in episodes),
        "mean_violation_dq1": float(np.mean([e.violation_dq1 for e in episodes])),
        "mean_violation_dq2": float(np.mean([e.violation_dq2 for e in episodes])),
        "max_input_violation": max(e.input_violation for e in episodes),
        "fallbacks": int(sum(e.fallbacks for e in episodes)),
        "solve_us": _stats([v for e in episodes for v in e.solve_us]),
        "loop_us": _stats([v for e in episodes for v in e.loop_us]),
    }
    return summary, episodes, record


def plot_record(rec: dict[str, np.ndarray], path: Path, title: str) -> None:
    """Fig. 4.4-like plot: angles, velocities with their bounds, torque with its bounds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t, x, u = rec["t"], rec["x"], rec["u"]
    fig, ax = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    ax[0].plot(t, x[:, 0], label="q1")
    ax[0].plot(t, x[:, 1], label="q2")
    ax[0].set_ylabel("angle [rad]")
    for i, (name, b) in enumerate(zip(("dq1", "dq2"), DQ_MAX, strict=True)):
        line = ax[1].plot(t, x[:, 2 + i], label=name)[0]
        for s in (-1, 1):
            ax[1].axhline(s * b, color=line.get_color(), ls="--", lw=0.8)
    ax[1].set_ylabel("velocity [rad/s]")
    ax[2].plot(t, u, label="u")
    for s in (-1, 1):
        ax[2].axhline(s * U_MAX, color="r", ls="--", lw=0.8)
    lqr = rec["lqr"]
    if lqr.any():
        t_on = t[np.argmax(lqr)]
        for a in ax:
            a.axvline(t_on, color="k", ls=":", lw=0.8)
    ax[2].set_ylabel("torque [N m]")
    ax[2].set_xlabel("time [s]  (dotted: LQR takes over)")
    for a in ax:
        a.legend(loc="upper right")
        a.grid(alpha=0.3)
    ax[0].set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _fmt(v: float, nd: int = 3) -> str:
    return "nan" if not np.isfinite(v) else f"{v:.{nd}f}"


def format_table(summaries: Sequence[dict[str, Any]]) -> str:
    """The side-by-side comparison printed by the command."""
    head = (
        f"{'variant':<11}{'success':>9}{'t_up[s]':>9}{'viol dq1':>10}{'viol dq2':>10}"
        f"{'mean v2':>9}{'u viol':>8}{'solve med/p99/max [us]':>25}{'loop med [us]':>15}{'fb':>5}"
    )
    lines = [head, "-" * len(head)]
    for s in summaries:
        sv = s["solve_us"]
        solve = (
            "-"
            if not np.isfinite(sv["median"])
            else f"{sv['median']:.0f}/{sv['p99']:.0f}/{sv['max']:.0f}"
        )
        lines.append(
            f"{s['variant']:<11}{100 * s['success_rate']:>8.0f}%"
            f"{_fmt(s['swingup_time_median'], 2):>9}"
            f"{_fmt(s['max_violation_dq1']):>10}{_fmt(s['max_violation_dq2']):>10}"
            f"{_fmt(s['mean_violation_dq2']):>9}{s['max_input_violation']:>8.1g}{solve:>25}"
            f"{s['loop_us']['median']:>15.0f}{s['fallbacks']:>5d}"
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """``nmpc-gym swingup``: the chapter-4 experiment."""
    p = argparse.ArgumentParser(prog="nmpc-gym swingup", description=__doc__.split("\n\n")[0])
    p.add_argument("--episodes", type=int, default=1, help="seeded initial states near down-down")
    p.add_argument("--seed", type=int, default=0, help="first seed (episode i uses seed + i)")
    p.add_argument("--variants", nargs="+", default=list(DEFAULT_VARIANTS), choices=list(VARIANTS))
    p.add_argument(
        "--policy",
        default=DEFAULT_POLICY,
        help="reference policy: registry name or SB3 zip path (default: %(default)s)",
    )
    p.add_argument("--t-max", type=float, default=10.0, help="episode length limit [s]")
    p.add_argument(
        "--out", default="out/swingup", help="folder for plot.png, metrics.json, episodes.csv"
    )
    p.add_argument(
        "--no-codegen", action="store_true", help="use the CasADi VM instead of compiled C"
    )
    p.add_argument(
        "--plot-variant",
        default="thesis-l1",
        help="variant plotted as swingup.png (default: the best measured, thesis-l1)",
    )
    args = p.parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", "1")

    from tqdm import tqdm

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    seeds = [args.seed + i for i in range(args.episodes)]
    plot_variant = args.plot_variant if args.plot_variant in args.variants else args.variants[-1]
    summaries, rows, records = [], [], {}
    with tqdm(total=len(seeds) * len(args.variants), desc="swing-up episodes", unit="ep") as bar:
        for name in args.variants:
            bar.set_postfix_str(name)
            s, eps, rec = run_variant(
                name,
                seeds,
                policy=args.policy,
                t_max=args.t_max,
                codegen=not args.no_codegen,
                record_first=True,
                progress=bar,
            )
            summaries.append(s)
            if rec is not None:
                records[name] = rec
            for e in eps:
                d = asdict(e)
                d.pop("solve_us")
                d.pop("loop_us")
                rows.append({"variant": name, **d})
    table = format_table(summaries)
    print(table)
    (out / "metrics.json").write_text(
        json.dumps({"seeds": seeds, "policy": str(args.policy), "variants": summaries}, indent=2)
    )
    with open(out / "episodes.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    (out / "table.txt").write_text(table + "\n")
    pngs = []
    for name, rec in records.items():
        path = out / f"swingup_{name}.png"
        plot_record(rec, path, f"Pendubot swing-up, seed {seeds[0]}: {VARIANTS[name][0]}")
        pngs.append(path)
    if plot_variant in records:
        plot_record(records[plot_variant], out / "swingup.png",
                    f"Pendubot swing-up, seed {seeds[0]}: {VARIANTS[plot_variant][0]}")  # fmt: skip
        pngs.insert(0, out / "swingup.png")
    print(f"wrote {out / 'metrics.json'}, {out / 'episodes.csv'}, " + ", ".join(map(str, pngs)))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
