"""Command line of :mod:`nmpc_gym.train`: ``nmpc-gym train`` or ``python -m nmpc_gym.train``.

The ``ddpg`` options are generated from the fields of :class:`~nmpc_gym.train.DDPGConfig`
(flag ``--field-name``, type and default from the annotation and the default, help from
the field's docstring entry, aliases and choices from its metadata), so every field is an
option and no option restates one. Example::

    nmpc-gym train ddpg --env nmpc_gym/Pendubot-v0 --steps 100000 --seed 0 \\
        --out runs/ddpg --net 64 64 --noise 0.3 --limit-penalty 1.0 \\
        --env-kwargs '{"dt": 0.02, "params": {"m1": 0.3, "u_max": 6.0}}'
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import typing
from collections.abc import Sequence
from dataclasses import MISSING, Field, fields
from pathlib import Path
from typing import Any

from nmpc_gym._json import dumps as json_dumps
from nmpc_gym.train.config import SELECT_ON, DDPGConfig, field_help
from nmpc_gym.train.provenance import portable_path

__all__ = [
    "ENV_SHORTHANDS",
    "add_ddpg_arguments",
    "build_parser",
    "config_from_args",
    "config_to_argv",
    "main",
]

#: Shorthand options for env keyword arguments (merged into ``--env-kwargs``): the
#: Pendubot's reward weights, as the recorded commands of the shipped policies use them.
ENV_SHORTHANDS = {
    "limit_penalty": "env reward weight on exceeding the velocity limits (Pendubot)",
    "velocity_penalty": "env reward weight on |dq|^2 (Pendubot)",
}


def _json_object(text: str) -> dict[str, Any]:
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise argparse.ArgumentTypeError(f"not valid JSON ({exc}): {text!r}") from exc
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"must be a JSON object, got {text!r}")
    return value


def _cli_fields() -> list[Field[Any]]:
    return [f for f in fields(DDPGConfig) if f.metadata.get("cli", True)]


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _default(f: Field[Any]) -> Any:
    return f.default_factory() if f.default is MISSING else f.default  # type: ignore[misc]


def _argument(annotation: Any, default: Any) -> dict[str, Any]:
    """argparse keywords of a field of type ``annotation``."""
    args = typing.get_args(annotation)
    if type(None) in args:  # X | None
        (annotation,) = (a for a in args if a is not type(None))
    origin = typing.get_origin(annotation)
    if annotation is bool:
        return {"action": argparse.BooleanOptionalAction, "default": default}
    if origin is list:
        (item,) = typing.get_args(annotation)
        dflt = None if default is None else list(default)
        return {"type": item, "nargs": "+", "default": dflt, "metavar": "N"}
    if origin is dict or annotation is dict:
        return {"type": _json_object, "default": dict(default), "metavar": "JSON"}
    if annotation in (int, float, str):
        return {"type": annotation, "default": default}
    raise TypeError(f"add_ddpg_arguments: no CLI type for {annotation!r}")


def add_ddpg_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add one option per :class:`DDPGConfig` field (and :data:`ENV_SHORTHANDS`) to ``p``."""
    hints = typing.get_type_hints(DDPGConfig)
    helps = field_help()
    for f in _cli_fields():
        kw = _argument(hints[f.name], _default(f))
        text = helps[f.name].rstrip(".").replace("%", "%%")
        if kw.get("action") is not argparse.BooleanOptionalAction:
            text += " (default: %(default)s)"
        if "choices" in f.metadata:
            kw["choices"] = f.metadata["choices"]
        p.add_argument(_flag(f.name), *f.metadata.get("aliases", ()), dest=f.name, help=text, **kw)
    for name, text in ENV_SHORTHANDS.items():
        p.add_argument(
            _flag(name), type=float, default=None, help=f"{text}; shorthand of --env-kwargs"
        )
    return p


def config_from_args(args: argparse.Namespace, command: str | None = None) -> DDPGConfig:
    """The :class:`DDPGConfig` of parsed ``ddpg`` arguments (:data:`ENV_SHORTHANDS` merged
    into ``env_kwargs``)."""
    kw = {f.name: getattr(args, f.name) for f in _cli_fields()}
    env_kwargs = dict(kw["env_kwargs"])
    for name in ENV_SHORTHANDS:
        if getattr(args, name, None) is not None:
            env_kwargs[name] = getattr(args, name)
    kw["env_kwargs"] = env_kwargs
    kw["net"] = list(kw["net"])
    try:
        return DDPGConfig(**kw, command=command)
    except (TypeError, ValueError) as exc:  # a bad --params file / JSON: the message, no trace
        raise SystemExit(f"nmpc-gym train ddpg: {exc}") from exc


def config_to_argv(config: DDPGConfig) -> list[str]:
    """The ``ddpg`` arguments that give ``config`` (fields that differ from their default;
    path fields relative, see :func:`~nmpc_gym.train.provenance.portable_path`)."""
    argv: list[str] = []
    for f in _cli_fields():
        value, default = getattr(config, f.name), _default(f)
        if value == default:
            continue
        flag = _flag(f.name)
        if isinstance(value, bool):
            argv.append(flag if value else "--no-" + flag[2:])
        elif isinstance(value, list):
            argv += [flag, *(str(v) for v in value)]
        elif isinstance(value, dict):
            argv += [flag, json.dumps(value)]
        elif value is None:
            raise ValueError(f"config_to_argv: {f.name}=None has no option (default {default!r})")
        else:
            argv += [flag, portable_path(value) if f.metadata.get("path") else str(value)]
    return argv


def build_parser(prog: str = "python -m nmpc_gym.train") -> argparse.ArgumentParser:
    """The training parser (``ddpg`` and the ``ship``, ``select``, ``plot`` tools)."""
    parser = argparse.ArgumentParser(
        prog=prog,
        description="Train reference policies (ddpg) and manage runs (select, ship, plot).",
    )
    sub = parser.add_subparsers(dest="algo", required=True)
    add_ddpg_arguments(
        sub.add_parser(
            "ddpg",
            help="stable-baselines3 DDPG with periodic swing-up evaluation",
            description="Train a DDPG reference policy (nmpc_gym.train.train_ddpg).",
        )
    )
    sp = sub.add_parser("ship", help="copy a run's best model and card into nmpc_gym/policies/data")
    sp.add_argument("run", help="run directory")
    sp.add_argument("name", help="registry name, e.g. pendubot-ddpg")
    sp.add_argument("--data-dir", default=None, help="destination (default: the package data)")
    rp = sub.add_parser("select", help="re-select a run's best checkpoint with another criterion")
    rp.add_argument("run", help="run directory")
    rp.add_argument(
        "--select-on", choices=SELECT_ON, default="both",
        help="evaluation that picks the checkpoint: the policy alone, with the LQR switch, "
        "or both (the worse of the two; default)",
    )  # fmt: skip
    rp.add_argument(
        "--select-min-success", type=float, default=0.95,
        help="among checkpoints with at least this success rate the smallest velocity-limit "
        "violation wins (default %(default)s)",
    )  # fmt: skip
    rp.add_argument("--out", default=None, help="output directory (default: RUN/selected_<rule>)")
    rp.add_argument(
        "--final-episodes", type=int, default=50,
        help="episodes of the final re-evaluation of the chosen checkpoint (default %(default)s)",
    )  # fmt: skip
    rp.add_argument(
        "--final-seed", type=int, default=20_000,
        help="first seed of the final re-evaluation (disjoint from the selection seeds)",
    )  # fmt: skip
    rp.add_argument(
        "--step", type=int, default=None,
        help="take this checkpoint instead of the rule's choice (e.g. the best of "
        "nmpc-gym recovery --rank-checkpoints)",
    )  # fmt: skip
    rp.add_argument(
        "--env-kwargs", type=_json_object, default=None,
        help="merged over the training's env_kwargs for the re-evaluation and in the card "
        '(JSON, e.g. {"max_episode_steps": 500} after training on shorter episodes)',
    )  # fmt: skip
    hp = sub.add_parser(
        "hold",
        help="up-and-held figures of a run or shipped policy from its seeded starts",
        description="nmpc_gym.train.hold.hold_report: success, up at t_up and held, "
        "up at the end, uptime; alone and with the LQR switch.",
    )
    hp.add_argument("source", help="run directory or shipped policy name")
    hp.add_argument(
        "--episodes", type=int, default=100, help="seeded episodes (default %(default)s)"
    )
    hp.add_argument(
        "--seed", type=int, default=30_000,
        help="reset seed of the first episode (default %(default)s; the training's selection "
        "and final seeds are 10000 and 20000)",
    )  # fmt: skip
    hp.add_argument("--t-up", type=float, default=5.0, help="start [s] of the 2 s hold window")
    hp.add_argument(
        "--env-kwargs", type=_json_object, default={}, help="merged over the card's (JSON)"
    )
    hp.add_argument("--card", action="store_true", help="record in the run's policy.json")
    hp.add_argument("--json", default=None, help="also write the figures to this file")
    pp = sub.add_parser("plot", help="plot a run's evaluations.csv (needs matplotlib)")
    pp.add_argument("run", help="run directory or evaluations.csv")
    pp.add_argument("--out", default=None, help="PNG path (default: RUN/curve.png)")
    return parser


def _print_ddpg(m: dict[str, Any], config: DDPGConfig) -> None:
    sel, fin = m["selection_evaluation"], m["final_evaluation"]
    print(
        f"wall time {m['wall_time_s']:.0f} s, {m['steps_per_s']:.0f} steps/s; "
        f"best at step {m['best_step']}"
    )
    if sel:
        print(
            f"selection ({config.eval_episodes} eps): success {sel['success_rate']:.2f}, "
            f"peak |dq| {sel['peak_dq1']:.2f}/{sel['peak_dq2']:.2f} rad/s"
        )
    if fin:
        print(
            f"final ({config.final_episodes} fresh eps): success {fin['success_rate']:.2f}, "
            f"peak |dq| {fin['peak_dq1']:.2f}/{fin['peak_dq2']:.2f} rad/s, "
            f"median swing-up {fin['median_swingup_time']} s"
        )
    fl = m.get("final_evaluation_with_lqr")
    if fl:
        print(
            f"final with LQR switch: success {fl['success_rate']:.2f}, "
            f"peak |dq| {fl['peak_dq1']:.2f}/{fl['peak_dq2']:.2f} rad/s"
        )
    print(f"written to {config.out}")


def main(argv: Sequence[str] | None = None, prog: str = "python -m nmpc_gym.train") -> int:
    """Entry point; returns the process exit code.

    Args:
        argv: the arguments (default: ``sys.argv[1:]``).
        prog: the program name shown in the usage and recorded in the card's command
            (``nmpc-gym train`` when called through the ``nmpc-gym`` command).
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser(prog).parse_args(argv)
    command = f"{prog} {shlex.join(argv)}"
    if args.algo == "select":
        import torch

        from nmpc_gym.train.selection import reselect

        torch.set_num_threads(1)
        card = reselect(
            args.run,
            args.select_on,
            args.select_min_success,
            args.out,
            args.final_episodes,
            args.final_seed,
            command,
            args.step,
            args.env_kwargs,
        )
        fa, fl = card["final_evaluation"], card["final_evaluation_with_lqr"]
        print(
            f"selected step {card['best_step']}; fresh seeds: alone success "
            f"{fa['success_rate']:.2f} peak |dq| {fa['peak_dq1']:.2f}/{fa['peak_dq2']:.2f}; "
            f"with LQR {fl['success_rate']:.2f} peak |dq| {fl['peak_dq1']:.2f}/{fl['peak_dq2']:.2f}"
        )
        return 0
    if args.algo == "ship":
        from nmpc_gym.train.ship import ship_policy

        print(f"shipped {ship_policy(args.run, args.name, args.data_dir)}")
        return 0
    if args.algo == "hold":
        import torch

        from nmpc_gym.train.hold import hold_report

        torch.set_num_threads(1)
        res = hold_report(
            args.source, args.episodes, args.seed, args.t_up, args.env_kwargs, args.card
        )
        for mode in ("alone", "with_lqr"):
            f = res[mode]
            print(
                f"{mode:>8}: success {f['success_rate']:.2f}, up at {res['t_up']:g} s and held "
                f"{res['hold']:g} s {f['up_at']:.2f}, up at the end {f['up_at_end']:.2f}, "
                f"uptime {f['uptime']:.2f} ({f['n_episodes']} episodes)"
            )
        if args.json:
            Path(args.json).write_text(json_dumps(res) + "\n")
        return 0
    if args.algo == "plot":
        from nmpc_gym.train.plot import plot_curve

        print(f"written {plot_curve(args.run, args.out)}")
        return 0
    from nmpc_gym.train.ddpg import train_ddpg

    config = config_from_args(args, command)
    _print_ddpg(train_ddpg(config), config)
    return 0
