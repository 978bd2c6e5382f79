"""Thesis chapter 5 as commands: Crazyflie position control under communication delay.

``nmpc-gym crazyflie <name> --out DIR [--quick]`` runs one experiment (or ``all``) on
``nmpc_gym/Crazyflie-v0`` and writes ``DIR/<name>.png`` (the figure), ``DIR/<name>.json``
(the numbers, strict JSON) and ``DIR/<name>.csv`` (the printed table's rows, by column
name). The experiments are listed in :data:`EXPERIMENTS`; each is a module with a
``run(opts)``:

* :mod:`~.harness` - the env, the closed loop (``simulate``) and its log (``Run``);
* :mod:`~.report` - tables, files and plot helpers;
* :mod:`~.horizons`, :mod:`~.solvers`, :mod:`~.lqr_vs_nmpc`, :mod:`~.delay`,
  :mod:`~.delay_degradation`, :mod:`~.tracking` (helix), :mod:`~.smooth_step` - the
  experiments;
* the metrics are :mod:`nmpc_gym.evaluation.tracking`.

``--quick`` runs a seconds-long version (short horizons and runs, small steps) used by
the tests. Times are wall-clock on the machine at hand (shared CPUs inflate the tails):
they are measurements, not assertions. This module is import-light (the experiments are
imported when run), so ``nmpc-gym --help`` stays instant.
"""

from __future__ import annotations

import argparse
import importlib
import time
from pathlib import Path
from typing import Any, NamedTuple

__all__ = ["DESCRIPTION", "EXPERIMENTS", "HELP", "add_arguments", "run", "run_experiment"]


class Experiment(NamedTuple):
    """An experiment: the module whose ``run(opts)`` it is, and one line of help."""

    module: str
    help: str


#: ``name -> Experiment``, in the order ``all`` runs them.
EXPERIMENTS: dict[str, Experiment] = {
    "horizons": Experiment(
        "horizons",
        "Fig. 5.3: closed loop for N = 10..50, the steep step (0, 0, 0.4) -> (1, -1, 1) "
        "(plain and with the clamped reference) and the helix; RMSE per axis",
    ),
    "solvers": Experiment(
        "solvers",
        "Fig. 5.4: time per RTI vs N for each QP backend (median, p99) and where "
        "condensing stops paying",
    ),
    "lqr-vs-nmpc": Experiment(
        "lqr_vs_nmpc",
        "Fig. 5.5: steps of growing size, NMPC vs the saturated LQR baseline: overshoot, "
        "settling, RMSE, input-bound violations",
    ),
    "delay": Experiment(
        "delay",
        "Fig. 5.6: steps under RTT = 0..4 periods without / with the state predictor, the "
        "RTT at which each becomes unstable, fractional / jittery / online-estimated RTT, "
        "model-plant mismatch",
    ),
    "delay-degradation": Experiment(
        "delay_degradation",
        "Fig. 5.6 as curves: overshoot / oscillation / status vs RTT without compensation, "
        "for the thesis weights and larger input weights (the delay margin is the weights')",
    ),
    "helix": Experiment(
        "tracking",
        "sec. 5.5.5: the helix at RTT = 60 ms without / with the predictor, solve times "
        "over time (Fig. 5.10)",
    ),
    "smooth-step": Experiment(
        "smooth_step",
        "sec. 5.5.5: the IPOPT smooth step (T = 6 s, N = 400) at RTT = 60 ms without / "
        "with the predictor",
    ),
}

HELP = "thesis ch. 5 experiments: Crazyflie under delay (writes PNG + JSON + CSV to --out)"
DESCRIPTION = (
    "Thesis chapter 5: Crazyflie position control (RTI NMPC, LQR baseline) under "
    "communication delay. Each experiment writes OUT/<name>.png, OUT/<name>.json and "
    "OUT/<name>.csv and prints its table."
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``nmpc-gym crazyflie`` (the experiments are listed in the epilog)."""
    from nmpc_gym.experiments.common import add_experiment_arguments

    add_experiment_arguments(
        p, EXPERIMENTS, DESCRIPTION, "results/crazyflie",
        "seconds-long version: short horizons, runs and steps (used by the tests)",
    )  # fmt: skip
    p.add_argument(
        "--dt",
        type=float,
        default=None,
        help="control period of the env [s] (default: the env's QuadrotorEnv.DEFAULT_DT, the "
        "thesis' 15 ms); controllers, predictor and references follow it",
    )
    p.add_argument(
        "--video", nargs="?", const="mp4", choices=("mp4", "gif"), default=None,
        help="also write OUT/crazyflie_{nmpc-clamped,lqr}.mp4 (or .gif): the full step flown by "
        "the NMPC and the saturated LQR, rotor speeds against their bounds (flown again after "
        "the experiment; no number changes)",
    )  # fmt: skip


def run_experiment(
    name: str,
    out: str | Path,
    quick: bool = False,
    codegen: bool = True,
    show_progress: bool = True,
    dt: float | None = None,
) -> dict[str, Any]:
    """Run one experiment (or ``"all"``) and return its numbers (also written to ``out``).

    Raises:
        ValueError: for an unknown experiment name or a period that is not positive.
    """
    from nmpc_gym.experiments.common import output_dir, selected_experiments

    names = selected_experiments("crazyflie", name, EXPERIMENTS)
    if dt is not None and not dt > 0:
        raise ValueError(f"crazyflie: dt must be a positive period [s], got {dt}")
    from nmpc_gym.experiments.crazyflie.harness import Options

    opts = Options(output_dir(out), quick, codegen, show_progress, dt)
    data = {}
    for n in names:
        module = importlib.import_module(f"{__name__}.{EXPERIMENTS[n].module}")
        t0 = time.perf_counter()
        data[n] = module.run(opts)
        print(f"({n}: {time.perf_counter() - t0:.1f} s)")
    return data[name] if name != "all" else data


def run(args: argparse.Namespace) -> int:
    """Run the experiment selected by the parsed :func:`add_arguments` options."""
    run_experiment(
        args.name,
        args.out,
        quick=args.quick,
        codegen=not args.no_codegen,
        show_progress=not args.no_progress,
        dt=args.dt,
    )
    if getattr(args, "video", None):
        from nmpc_gym.experiments.common import output_dir
        from nmpc_gym.experiments.crazyflie.harness import Options
        from nmpc_gym.experiments.crazyflie.video import run_videos

        opts = Options(output_dir(args.out), args.quick, not args.no_codegen,
                       not args.no_progress, args.dt)  # fmt: skip
        run_videos(opts, args.video)
    return 0
