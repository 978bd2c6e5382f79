"""Thesis chapter 7 as a command: mixed-initiative human-quadrotor control on the MikroKopter.

``nmpc-gym mixed-initiative {novice,experienced,nb-sweep,all} --out DIR [--quick] [--runs R]``
flies simulated pilots (7.9)-(7.10) through ``nmpc_gym/MikroKopterMixedInitiative-v0``
(the PH index (7.5)-(7.8), Problem 1 (7.2), the arena of
:mod:`nmpc_gym.envs.arena`) and writes

* ``novice`` / ``experienced``: seeded runs of one pilot; ``DIR/<pilot>.json`` (the table
  row and every run's metrics), ``DIR/<pilot>.csv`` (one row per run), Figs. 7.6 (pilot
  inputs vs MI commands) and 7.8 (propeller speeds) for that pilot;
* ``all``: both pilots, then Figs. 7.5 (3-D trajectories among the obstacles) and 7.7
  (distance to the reference vs ``r``; PH index profiles) and ``DIR/table.json`` /
  ``DIR/table.md``, then ``nb-sweep``;
* ``nb-sweep``: Fig. 7.9, violin plots of the solve time per SQP iteration (= per RTI)
  for several virtual horizons ``N_b``, both pilots.

``replay FILE``: plot a session recorded by ``nmpc-gym pilot`` (:mod:`~.live`, a human
flying it with keyboard or gamepad) into ``DIR``. Times are wall-clock on the machine at
hand (shared CPUs inflate the tails); the CPU time of the solving thread is reported next
to it.
"""

from __future__ import annotations

import argparse
import importlib
import time
from pathlib import Path
from typing import Any, NamedTuple

__all__ = ["DESCRIPTION", "EXPERIMENTS", "HELP", "add_arguments", "run", "run_experiment"]


class Experiment(NamedTuple):
    """An experiment: the module whose ``run_<name>(opts)`` it is, and its help."""

    module: str
    help: str


#: ``name -> Experiment``, in the order ``all`` runs them.
EXPERIMENTS: dict[str, Experiment] = {
    "novice": Experiment(
        "pilots", "seeded runs of the novice pilot through the MI NMPC; Figs. 7.6, 7.8"
    ),
    "experienced": Experiment(
        "pilots", "seeded runs of the experienced pilot; Figs. 7.6, 7.8; with both: 7.5, 7.7"
    ),
    "nb-sweep": Experiment(
        "pilots", "Fig. 7.9: solve time per SQP iteration for several virtual horizons N_b"
    ),
}

HELP = "thesis ch. 7 experiments: mixed-initiative MikroKopter control (PNG + JSON + CSV)"
DESCRIPTION = (
    "Thesis chapter 7: mixed-initiative control of the MikroKopter by a simulated pilot and "
    "the RTI NMPC blended by the predicted-healthiness index. Each experiment writes "
    "OUT/<name>*.png, OUT/<name>.json and OUT/<name>.csv and prints its table."
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``nmpc-gym mixed-initiative``."""
    from nmpc_gym.experiments.common import add_experiment_arguments

    add_experiment_arguments(
        p, EXPERIMENTS, DESCRIPTION, "results/mixed_initiative",
        "short version (2 runs of 3 s per pilot, 1 run per N_b) used by the tests",
    )  # fmt: skip
    for action in p._actions:  # "replay FILE" next to the experiments
        if action.dest == "name":
            action.choices = [*action.choices, "replay"]  # type: ignore[misc]
    p.add_argument("file", nargs="?", help="replay: the session file of `nmpc-gym pilot`")
    p.add_argument(
        "--runs", type=int, default=None,
        help="seeded runs per pilot (default: 20, --quick: 2; nb-sweep: 3 per N_b)",
    )  # fmt: skip
    p.add_argument(
        "--no-deadline", action="store_true",
        help="never apply the deadline fallback of sec. 7.5.4 (late solves still counted)",
    )  # fmt: skip


def run_experiment(
    name: str,
    out: str | Path,
    quick: bool = False,
    codegen: bool = True,
    show_progress: bool = True,
    runs: int | None = None,
    deadline: bool = True,
) -> dict[str, Any]:
    """Run one experiment (or ``"all"``) and return its numbers (also written to ``out``).

    Raises:
        ValueError: for an unknown experiment or ``runs < 1``.
    """
    from nmpc_gym.experiments.common import output_dir, selected_experiments

    names = selected_experiments("mixed-initiative", name, EXPERIMENTS)
    if runs is not None and runs < 1:
        raise ValueError(f"mixed-initiative: runs must be >= 1, got {runs}")
    from nmpc_gym.experiments.mixed_initiative.harness import Options

    opts = Options(output_dir(out), quick, codegen, show_progress, runs, deadline)
    module = importlib.import_module(f"{__name__}.pilots")
    data: dict[str, Any] = {}
    for n in names:
        t0 = time.perf_counter()
        data[n] = module.run_named(n, opts)
        print(f"({n}: {time.perf_counter() - t0:.1f} s)")
    if name == "all":
        data["table"] = module.run_comparison(opts)
    return data[name] if name != "all" else data


def run(args: argparse.Namespace) -> int:
    """Run the experiment selected by the parsed :func:`add_arguments` options."""
    if args.name == "replay":
        if not args.file:
            raise SystemExit("nmpc-gym mixed-initiative replay: give the session FILE")
        from nmpc_gym.experiments.mixed_initiative.live import replay

        replay(args.file, args.out)
        return 0
    if args.file:
        raise SystemExit(f"nmpc-gym mixed-initiative {args.name}: unexpected argument {args.file}")
    run_experiment(
        args.name, args.out, quick=args.quick, codegen=not args.no_codegen,
        show_progress=not args.no_progress, runs=args.runs, deadline=not args.no_deadline,
    )  # fmt: skip
    return 0
