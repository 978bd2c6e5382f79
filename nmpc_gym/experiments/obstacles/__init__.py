"""Thesis chapter 6 as commands: the Crazyflie among moving and static obstacles.

``nmpc-gym obstacles <name> --out DIR [--quick] [--scenes S]`` runs one experiment
(or ``all``) and writes ``DIR/<name>*.png`` (figures), ``DIR/<name>.json`` (the
numbers, strict JSON) and ``DIR/<name>.csv`` (one row per run, by column name):

* :mod:`~.harness` - the RTI planner of NLP (6.3), the closed loop, its metrics;
* :mod:`~.proposition` - Fig. 6.3 and Proposition 1 checked on samples;
* :mod:`~.scenarios` - ``balls`` (Figs. 6.4, 6.6) and ``clutter`` (Fig. 6.5): LCL vs
  squared over seeded scenes, the table of sec. 6.4.3, the scenes as data;
* :mod:`~.scaling` - solve time vs the number of obstacles at N = 50;
* :mod:`~.filtering` - the safety filter over obstacle-unaware policies.

``--quick`` is a seconds-to-a-minute version for the tests. Times are wall-clock on the
machine at hand (shared CPUs inflate the tails): measurements, not assertions. This
module is import-light (the experiments load when run).
"""

from __future__ import annotations

import argparse
import importlib
import time
from pathlib import Path
from typing import Any, NamedTuple

__all__ = ["DESCRIPTION", "EXPERIMENTS", "HELP", "add_arguments", "run", "run_experiment"]


class Experiment(NamedTuple):
    """An experiment: the module whose ``run(opts)`` (or ``run_<name>``) it is, and its help."""

    module: str
    help: str


#: ``name -> Experiment``, in the order ``all`` runs them.
EXPERIMENTS: dict[str, Experiment] = {
    "proposition": Experiment(
        "proposition",
        "Fig. 6.3: linearised feasible sets of (6.1) and (6.2) at three points; "
        "Proposition 1 (H2 in H1 in S) checked on sampled points",
    ),
    "balls": Experiment(
        "scenarios",
        "Figs. 6.4, 6.6: balls thrown at the Crazyflie flying to p1 and p2, LCL vs squared "
        "over seeded scenes; clearance, violation, path, time to goal, solve times",
    ),
    "clutter": Experiment(
        "scenarios",
        "Fig. 6.5: static spheres on the way to p1, LCL vs squared over seeded scenes",
    ),
    "scaling": Experiment(
        "scaling", "solve time per RTI vs the number of obstacles (1..20) at N = 50"
    ),
    "filter": Experiment(
        "filtering",
        "beyond the thesis: NMPCSafetyFilter with the obstacle OCP over a straight-line "
        "policy that flies through the obstacles and a random policy; collisions over "
        "seeded episodes, raw vs filtered (LCL, squared)",
    ),
}

HELP = "thesis ch. 6 experiments: Crazyflie among obstacles (writes PNG + JSON + CSV to --out)"
DESCRIPTION = (
    "Thesis chapter 6: real-time NMPC for quadrotor motion generation among moving and "
    "static obstacles with the least-conservative linearised (LCL) constraint (6.1) vs the "
    "squared form (6.2). Each experiment writes OUT/<name>*.png, OUT/<name>.json and "
    "OUT/<name>.csv and prints its table."
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``nmpc-gym obstacles``."""
    from nmpc_gym.experiments.common import add_experiment_arguments

    add_experiment_arguments(
        p, EXPERIMENTS, DESCRIPTION, "results/obstacles",
        "short version (3 scenes, few obstacle counts) used by the tests",
    )  # fmt: skip
    p.add_argument(
        "--scenes",
        type=int,
        default=None,
        help="seeded scenes per scenario (default: 50, --quick: 3)",
    )
    p.add_argument(
        "--filters",
        nargs="+",
        choices=("lcl", "squared"),
        default=None,
        help="formulations of the filter experiment (default: lcl squared)",
    )


def run_experiment(
    name: str,
    out: str | Path,
    quick: bool = False,
    codegen: bool = True,
    show_progress: bool = True,
    scenes: int | None = None,
    filters: Any = None,
) -> dict[str, Any]:
    """Run one experiment (or ``"all"``) and return its numbers (also written to ``out``).

    Raises:
        ValueError: for an unknown experiment, a number of scenes < 1 or an unknown
            filter formulation.
    """
    from nmpc_gym.experiments.common import output_dir, selected_experiments

    names = selected_experiments("obstacles", name, EXPERIMENTS)
    if scenes is not None and scenes < 1:
        raise ValueError(f"obstacles: scenes must be >= 1, got {scenes}")
    from nmpc_gym.experiments.obstacles.harness import Options

    forms = ("lcl", "squared") if filters is None else tuple(filters)
    if not forms or any(f not in ("lcl", "squared") for f in forms):
        raise ValueError(f"obstacles: filters must be among ('lcl', 'squared'), got {filters!r}")
    opts = Options(output_dir(out), quick, codegen, show_progress, scenes, forms)
    data = {}
    for n in names:
        module = importlib.import_module(f"{__name__}.{EXPERIMENTS[n].module}")
        fn = getattr(module, f"run_{n}", None) or module.run
        t0 = time.perf_counter()
        data[n] = fn(opts)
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
        scenes=args.scenes,
        filters=args.filters,
    )
    return 0
