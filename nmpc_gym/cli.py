"""The ``nmpc-gym`` command: demos, experiments, training and benchmarks.

Each subcommand imports its module lazily, so ``nmpc-gym --help`` is instant.
"""

from __future__ import annotations

import argparse

__all__ = ["main"]


def _demo(args: argparse.Namespace, rest: list[str]) -> int:
    from nmpc_gym.envs.demo import main as demo_main

    demo_main(steps=args.steps)
    return 0


def _train(args: argparse.Namespace, rest: list[str]) -> int:
    from nmpc_gym.train.cli import main as train_main

    return int(train_main(rest, prog="nmpc-gym train") or 0)


def _swingup(args: argparse.Namespace, rest: list[str]) -> int:
    from nmpc_gym.experiments.swingup import main as swingup_main

    return int(swingup_main(rest) or 0)


def _recovery(args: argparse.Namespace, rest: list[str]) -> int:
    from nmpc_gym.experiments.recovery import main as recovery_main

    return int(recovery_main(rest) or 0)


def _bench(args: argparse.Namespace, rest: list[str]) -> int:
    import importlib

    module = importlib.import_module(f"nmpc_gym.benchmarks.{args.name}")
    return int(module.main(rest, prog=f"nmpc-gym bench {args.name}") or 0)


def _sweep(args: argparse.Namespace, rest: list[str]) -> int:
    from nmpc_gym.sweep.command import main as sweep_main

    return int(sweep_main(rest, prog="nmpc-gym sweep") or 0)


def _crazyflie(args: argparse.Namespace, rest: list[str]) -> int:
    from nmpc_gym.experiments.crazyflie import run

    return run(args)


def _obstacles(args: argparse.Namespace, rest: list[str]) -> int:
    from nmpc_gym.experiments.obstacles import run

    return run(args)


def _mixed_initiative(args: argparse.Namespace, rest: list[str]) -> int:
    from nmpc_gym.experiments.mixed_initiative import run

    return run(args)


def _pilot(args: argparse.Namespace, rest: list[str]) -> int:
    from nmpc_gym.experiments.mixed_initiative.live import main as pilot_main

    return pilot_main(args)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``nmpc-gym`` console script."""
    parser = argparse.ArgumentParser(prog="nmpc-gym", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("demo", help="make each environment and print a few steps of its raw state")
    p.add_argument("--steps", type=int, default=5, help="steps per environment (default 5)")
    p.set_defaults(func=_demo)

    p = sub.add_parser(
        "swingup", help="thesis ch. 4: Pendubot swing-up, DDPG + NMPC filter + LQR", add_help=False
    )
    p.set_defaults(func=_swingup, forward=True)

    p = sub.add_parser(
        "recovery",
        help="Pendubot recovery from random resets: uptime vs the time-optimal limit U*",
        add_help=False,
    )
    p.set_defaults(func=_recovery, forward=True)

    p = sub.add_parser(
        "train", help="train a policy (see `nmpc-gym train ddpg --help`)", add_help=False
    )
    p.set_defaults(func=_train, forward=True)

    p = sub.add_parser(
        "sweep",
        help="run a grid experiment x configuration x seed from a TOML/JSON config "
        "(process pool or Ray, resumable)",
        add_help=False,
    )
    p.set_defaults(func=_sweep, forward=True)

    from nmpc_gym.experiments import crazyflie  # import-light: the experiments load on run

    p = sub.add_parser("crazyflie", help=crazyflie.HELP)
    crazyflie.add_arguments(p)
    p.set_defaults(func=_crazyflie)

    from nmpc_gym.experiments import obstacles  # import-light as well

    p = sub.add_parser("obstacles", help=obstacles.HELP)
    obstacles.add_arguments(p)
    p.set_defaults(func=_obstacles)

    from nmpc_gym.experiments import mixed_initiative  # import-light as well

    p = sub.add_parser("mixed-initiative", help=mixed_initiative.HELP)
    mixed_initiative.add_arguments(p)
    p.set_defaults(func=_mixed_initiative)

    from nmpc_gym.experiments.mixed_initiative import live  # pygame loads on run

    p = sub.add_parser("pilot", help="fly the MikroKopter yourself (keyboard/gamepad), MI-assisted")
    live.add_arguments(p)
    p.set_defaults(func=_pilot)

    from nmpc_gym.benchmarks import BENCHMARKS

    p = sub.add_parser(
        "bench",
        help="benchmarks shipped with the package (" + ", ".join(BENCHMARKS) + ")",
        description="Run a benchmark in this process (options: `nmpc-gym bench NAME --help`).",
    )
    bench = p.add_subparsers(dest="name", required=True, metavar="NAME")
    for name, summary in BENCHMARKS.items():  # options parsed by the benchmark's main()
        bench.add_parser(name, help=summary, add_help=False)
    p.set_defaults(func=_bench, forward=True)

    args, rest = parser.parse_known_args(argv)
    if rest and not getattr(args, "forward", False):  # only forwarding commands take extra args
        parser.error(f"unrecognized arguments: {' '.join(rest)}")
    return int(args.func(args, rest) or 0)


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
