"""Command line of :mod:`nmpc_gym.train`: ``python -m nmpc_gym.train ddpg ...``.

Example::

    python -m nmpc_gym.train ddpg --env nmpc_gym/Pendubot-v0 --steps 100000 \\
        --seed 0 --out runs/ddpg --net 64 64 --noise 0.3 --limit-penalty 1.0
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from collections.abc import Sequence
from typing import Any

from nmpc_gym.train.ddpg import DDPGConfig, train_ddpg

__all__ = ["add_ddpg_arguments", "build_parser", "config_from_args", "main"]


def add_ddpg_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the DDPG options to ``p`` (reused by the ``nmpc-gym train`` subcommand)."""
    d = DDPGConfig()
    p.add_argument("--env", default=d.env_id, help="Gymnasium env id (default: %(default)s)")
    p.add_argument(
        "--steps", type=int, default=d.steps, help="total env steps (default: %(default)s)"
    )
    p.add_argument("--seed", type=int, default=d.seed, help="seed (default: %(default)s)")
    p.add_argument("--out", default=d.out, help="output directory (default: %(default)s)")
    p.add_argument(
        "--net", type=int, nargs="+", default=d.net, help="hidden layers (default: 64 64)"
    )
    p.add_argument(
        "--noise",
        type=float,
        default=d.noise,
        help="Gaussian action-noise std, normalised action (default: %(default)s)",
    )
    p.add_argument(
        "--lr", type=float, default=d.learning_rate, help="learning rate (default: %(default)s)"
    )
    p.add_argument(
        "--buffer-size",
        type=int,
        default=d.buffer_size,
        help="replay buffer (default: %(default)s)",
    )
    p.add_argument(
        "--batch-size", type=int, default=d.batch_size, help="minibatch (default: %(default)s)"
    )
    p.add_argument("--gamma", type=float, default=d.gamma, help="discount (default: %(default)s)")
    p.add_argument("--tau", type=float, default=d.tau, help="target update (default: %(default)s)")
    p.add_argument(
        "--train-freq",
        type=int,
        default=d.train_freq,
        help="steps per update (default: %(default)s)",
    )
    p.add_argument(
        "--gradient-steps",
        type=int,
        default=d.gradient_steps,
        help="gradient steps per update (default: %(default)s)",
    )
    p.add_argument(
        "--learning-starts",
        type=int,
        default=d.learning_starts,
        help="random steps before learning (default: %(default)s)",
    )
    p.add_argument(
        "--limit-penalty",
        type=float,
        default=None,
        help="env reward weight on exceeding the velocity limits (Pendubot)",
    )
    p.add_argument(
        "--velocity-penalty",
        type=float,
        default=None,
        help="env reward weight on |dq|^2 (Pendubot)",
    )
    p.add_argument(
        "--env-kwargs",
        type=json.loads,
        default={},
        help="JSON dict of extra gym.make keyword arguments",
    )
    p.add_argument(
        "--eval-every",
        type=int,
        default=d.eval_every,
        help="steps between evaluations, 0: only at the end (default: %(default)s)",
    )
    p.add_argument(
        "--eval-episodes",
        type=int,
        default=d.eval_episodes,
        help="seeded episodes per evaluation (default: %(default)s)",
    )
    p.add_argument(
        "--eval-seed",
        type=int,
        default=d.eval_seed,
        help="first evaluation seed (default: %(default)s)",
    )
    p.add_argument(
        "--final-episodes",
        type=int,
        default=d.final_episodes,
        help="fresh-seed episodes to re-evaluate the best checkpoint (default: %(default)s)",
    )
    p.add_argument(
        "--final-seed",
        type=int,
        default=d.final_seed,
        help="first final seed (default: %(default)s)",
    )
    p.add_argument(
        "--checkpoint-every",
        type=int,
        default=None,
        help="steps between checkpoints, 0: none (default: = --eval-every)",
    )
    p.add_argument("--init-from", default=None, help="start from the weights of this SB3 DDPG zip")
    p.add_argument(
        "--select-min-success",
        type=float,
        default=d.select_min_success,
        help="best checkpoint: smallest velocity violation among evaluations with at least "
        "this success rate (default: %(default)s)",
    )
    p.add_argument(
        "--upright-bonus",
        type=float,
        default=d.upright_bonus,
        help="training reward term B exp(-(q1^2+q2^2)/(2 w^2)) at up-up (default: %(default)s)",
    )
    p.add_argument(
        "--bonus-width",
        type=float,
        default=d.bonus_width,
        help="its width w [rad] (default: %(default)s)",
    )
    p.add_argument(
        "--no-eval-lqr",
        action="store_true",
        help="skip the evaluations with the LQR switch near up-up",
    )
    p.add_argument(
        "--select-on",
        choices=("alone", "lqr", "both"),
        default=d.select_on,
        help="evaluation that picks the best checkpoint (default: %(default)s)",
    )
    p.add_argument(
        "--lqr-assist",
        action="store_true",
        help="train with the LQR switch near up-up in the loop (use --select-on lqr)",
    )
    p.add_argument(
        "--prefill-steps",
        type=int,
        default=d.prefill_steps,
        help="fill the replay buffer with this many steps of the initial actor plus noise "
        "before learning (fine-tuning; use with --learning-starts 0) (default: %(default)s)",
    )
    p.add_argument(
        "--critic-warmup",
        type=int,
        default=d.critic_warmup,
        help="critic-only gradient steps before learning (default: %(default)s)",
    )
    p.add_argument(
        "--policy-delay",
        type=int,
        default=d.policy_delay,
        help="critic updates per actor update (default: %(default)s)",
    )
    p.add_argument(
        "--bc-weight",
        type=float,
        default=d.bc_weight,
        help="anchor the actor to the initial (--init-from) actor: weight of "
        "mean((pi - pi_0)^2) in the actor loss, Q normalised as in TD3+BC (default: %(default)s)",
    )
    p.add_argument(
        "--fresh-optimizers",
        action="store_true",
        help="with --init-from: new Adam optimizers instead of the zip's moment estimates",
    )
    p.add_argument("--note", default=None, help="free text recorded in the policy card")
    p.add_argument("--tensorboard", default=None, help="tensorboard log directory")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.add_argument("--verbose", type=int, default=0, help="SB3 verbosity")
    return p


def build_parser() -> argparse.ArgumentParser:
    """The ``python -m nmpc_gym.train`` parser (one subcommand per algorithm)."""
    parser = argparse.ArgumentParser(
        prog="python -m nmpc_gym.train", description=__doc__.splitlines()[0]
    )
    sub = parser.add_subparsers(dest="algo", required=True)
    add_ddpg_arguments(
        sub.add_parser("ddpg", help="stable-baselines3 DDPG with periodic swing-up evaluation")
    )
    sp = sub.add_parser("ship", help="copy a run's best model and card into nmpc_gym/policies/data")
    sp.add_argument("run", help="run directory")
    sp.add_argument("name", help="registry name, e.g. pendubot-ddpg")
    sp.add_argument("--data-dir", default=None, help="destination (default: the package data)")
    rp = sub.add_parser("select", help="re-select a run's best checkpoint with another criterion")
    rp.add_argument("run", help="run directory")
    rp.add_argument("--select-on", choices=("alone", "lqr", "both"), default="both")
    rp.add_argument("--select-min-success", type=float, default=0.95)
    rp.add_argument("--out", default=None, help="output directory (default: RUN/selected_<rule>)")
    rp.add_argument("--final-episodes", type=int, default=50)
    rp.add_argument("--final-seed", type=int, default=20_000)
    pp = sub.add_parser("plot", help="plot a run's evaluations.csv (needs matplotlib)")
    pp.add_argument("run", help="run directory or evaluations.csv")
    pp.add_argument("--out", default=None, help="PNG path (default: RUN/curve.png)")
    return parser


def config_from_args(args: argparse.Namespace, command: str | None = None) -> DDPGConfig:
    """Turn parsed arguments into a :class:`DDPGConfig`."""
    env_kwargs: dict[str, Any] = dict(args.env_kwargs)
    if not isinstance(args.env_kwargs, dict):
        raise ValueError(f"--env-kwargs must be a JSON object, got {args.env_kwargs!r}")
    if args.limit_penalty is not None:
        env_kwargs["limit_penalty"] = args.limit_penalty
    if args.velocity_penalty is not None:
        env_kwargs["velocity_penalty"] = args.velocity_penalty
    return DDPGConfig(
        env_id=args.env,
        steps=args.steps,
        seed=args.seed,
        out=args.out,
        net=list(args.net),
        noise=args.noise,
        learning_rate=args.lr,
        buffer_size=args.buffer_size,
        batch_size=args.batch_size,
        gamma=args.gamma,
        tau=args.tau,
        train_freq=args.train_freq,
        gradient_steps=args.gradient_steps,
        learning_starts=args.learning_starts,
        env_kwargs=env_kwargs,
        eval_every=args.eval_every,
        eval_episodes=args.eval_episodes,
        eval_seed=args.eval_seed,
        final_episodes=args.final_episodes,
        final_seed=args.final_seed,
        checkpoint_every=args.checkpoint_every,
        tensorboard=args.tensorboard,
        progress=not args.no_progress,
        verbose=args.verbose,
        command=command,
        init_from=args.init_from,
        upright_bonus=args.upright_bonus,
        bonus_width=args.bonus_width,
        note=args.note,
        eval_lqr=not args.no_eval_lqr,
        select_on=args.select_on,
        lqr_assist=args.lqr_assist,
        select_min_success=args.select_min_success,
        prefill_steps=args.prefill_steps,
        critic_warmup=args.critic_warmup,
        policy_delay=args.policy_delay,
        bc_weight=args.bc_weight,
        fresh_optimizers=args.fresh_optimizers,
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the process exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    command = "python -m nmpc_gym.train " + " ".join(shlex.quote(a) for a in argv)
    if args.algo == "select":
        import torch

        from nmpc_gym.train.select import reselect

        torch.set_num_threads(1)
        card = reselect(
            args.run,
            args.select_on,
            args.select_min_success,
            args.out,
            args.final_episodes,
            args.final_seed,
            command,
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
    if args.algo == "plot":
        from nmpc_gym.train.plot import plot_curve

        print(f"written {plot_curve(args.run, args.out)}")
        return 0
    config = config_from_args(args, command)
    m = train_ddpg(config)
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
    return 0
