"""DDPG training of reference policies with stable-baselines3: :func:`train_ddpg`.

The recipe (defaults of :class:`~nmpc_gym.train.DDPGConfig`) and why:

* **Actions normalised** to ``[-1, 1]`` with :class:`gymnasium.wrappers.RescaleAction`
  (the env itself speaks N m); SB3's deterministic actor ends in ``tanh``, so its
  output maps linearly onto the physical torque range.
* **Network [64, 64]** for actor and critic, **one gradient step per env step**
  (``train_freq=1``, ``gradient_steps=1``), batch 256. SB3's default [400, 300] net
  trains at 70-100 steps/s on one core here; with [64, 64] the same update rule runs
  at ~300 steps/s, so 100k-300k steps (enough for a swing-up) take 6-20 minutes
  instead of 20-60, and the six-dimensional observation does not need a wider
  net. Keeping one gradient step per env step keeps the update-to-data ratio of
  the measured feasibility run (fewer gradient steps learnt the swing-up later).
* **Gaussian exploration noise** ``sigma = 0.3`` in normalised units.
* **Periodic evaluation and best checkpoint**: DDPG is unstable (a run at 20/20
  successes at 100k steps fell to 0/20 at 125k), so every ``eval_every`` steps the
  deterministic policy is evaluated on ``eval_episodes`` seeded starts and the best
  checkpoint (by success rate, then smallest velocity-limit violation, then return)
  is kept. The chosen checkpoint is then re-evaluated on *fresh* seeds
  (``final_episodes``) so the reported figures carry no selection bias.

The algorithm is :class:`~nmpc_gym.train.algorithms.AnchoredDDPG` (SB3's DDPG update
unless ``policy_delay`` / ``bc_weight`` say otherwise), the evaluation, checkpoints and
progress bar are SB3 callbacks (:mod:`nmpc_gym.train.callbacks`).

Outputs in ``out``: ``best_model.zip`` (no replay buffer), ``final_model.zip``,
``checkpoints/step_*.zip``, ``evaluations.csv`` (the training curve), ``metrics.json``
and the ``policy.json`` card (command, seed, steps, hyper-parameters, evaluation
figures, wall time; paths relative, see :mod:`nmpc_gym.train.provenance`).
"""

from __future__ import annotations

import platform
import shlex
import time
from dataclasses import asdict, fields
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3 import DDPG
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.noise import NormalActionNoise

from nmpc_gym._json import dumps as json_dumps
from nmpc_gym.evaluation import SwingUpEvaluation
from nmpc_gym.train.algorithms import AnchoredDDPG
from nmpc_gym.train.callbacks import (
    EvalPostfix,
    ProgressBar,
    StepCheckpointCallback,
    SwingUpEvalCallback,
)
from nmpc_gym.train.cli import config_to_argv
from nmpc_gym.train.config import DDPGConfig
from nmpc_gym.train.env_util import make_train_env
from nmpc_gym.train.provenance import (
    git_commit,
    parent_record,
    portable_command,
    portable_path,
    versions,
)
from nmpc_gym.train.selection import evaluate_checkpoint

__all__ = ["DDPGConfig", "make_train_env", "prefill_replay_buffer", "run_record", "train_ddpg"]

#: Config fields that are not hyper-parameters (left out of the card's ``hyperparameters``).
_NOT_HYPERPARAMETERS = ("out", "command", "progress", "verbose", "tensorboard")


def prefill_replay_buffer(model: BaseAlgorithm, n_steps: int, noise: float, seed: int = 0) -> None:
    """Add ``n_steps`` transitions of ``model``'s deterministic actor plus Gaussian noise
    (``noise``, normalised units; numpy generator seeded with ``seed``) on ``model.env``
    to its replay buffer.

    Terminal observations and time-limit truncations are stored the way SB3 stores them.
    """
    env = model.env
    assert env is not None
    rng = np.random.default_rng(seed)
    obs = env.reset()
    for _ in range(int(n_steps)):
        act, _ = model.predict(obs, deterministic=True)
        act = np.clip(act + noise * rng.standard_normal(act.shape), -1.0, 1.0).astype(np.float32)
        new_obs, rew, dones, infos = env.step(act)
        next_obs = np.array(new_obs, copy=True)
        for i, done in enumerate(dones):
            if done and infos[i].get("terminal_observation") is not None:
                next_obs[i] = infos[i]["terminal_observation"]
        model.replay_buffer.add(obs, next_obs, act, rew, dones, infos)  # type: ignore[attr-defined]
        obs = new_obs


def run_record(config: DDPGConfig) -> dict[str, Any]:
    """``asdict(config)`` with its path fields (``out``, ``init_from``, ...) portable and the
    command recorded (``config.command`` with portable paths, or the equivalent
    ``nmpc-gym train ddpg`` command of a config built in Python)."""
    rec = asdict(config)
    for f in fields(config):
        if f.metadata.get("path") and rec[f.name] is not None:
            rec[f.name] = portable_path(rec[f.name])
    if config.command is not None:
        rec["command"] = portable_command(config.command)
    else:
        rec["command"] = shlex.join(["nmpc-gym", "train", "ddpg", *config_to_argv(config)])
    return rec


def _make_model(config: DDPGConfig, env: gym.Env) -> AnchoredDDPG:
    n_act = int(np.prod(env.action_space.shape))
    model = AnchoredDDPG(
        "MlpPolicy",
        env,
        learning_rate=config.learning_rate,
        buffer_size=config.buffer_size,
        learning_starts=config.learning_starts,
        batch_size=config.batch_size,
        tau=config.tau,
        gamma=config.gamma,
        train_freq=config.train_freq,
        gradient_steps=config.gradient_steps,
        action_noise=NormalActionNoise(np.zeros(n_act), config.noise * np.ones(n_act)),
        bc_weight=config.bc_weight,
        policy_delay=config.policy_delay,
        policy_kwargs={"net_arch": list(config.net)},
        tensorboard_log=config.tensorboard,
        seed=config.seed,
        device="cpu",
        verbose=config.verbose,
    )
    if config.init_from is not None:
        model.set_parameters(config.init_from, exact_match=False, device="cpu")
    if config.fresh_optimizers:
        model.reset_optimizers()
    return model


def train_ddpg(config: DDPGConfig) -> dict[str, Any]:
    """Train a DDPG policy, evaluate it periodically and keep the best checkpoint.

    Args:
        config: the run configuration.

    Returns:
        The content of ``metrics.json``: configuration, wall time, steps/s, the
        evaluation curve, the best checkpoint's step and its selection and final
        (fresh-seed) evaluations, and the paths written.
    """
    import torch

    torch.set_num_threads(1)
    if config.tensorboard is not None:
        try:
            import tensorboard  # noqa: F401
        except ImportError as exc:
            raise ImportError(
                "--tensorboard needs the tensorboard package: pip install tensorboard"
            ) from exc
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    record = run_record(config)
    # written first, so even an interrupted run leaves its provenance behind
    (out / "run.json").write_text(
        json_dumps({"command": record["command"], "config": record}) + "\n"
    )
    t0 = time.perf_counter()
    shaping = (config.env_id, config.env_kwargs, config.upright_bonus, config.bonus_width)
    switch = (config.switch_entry, config.switch_exit)
    env = Monitor(make_train_env(*shaping, config.lqr_assist, *switch))
    env.reset(seed=config.seed)
    env.action_space.seed(config.seed)
    model = _make_model(config, env)
    if config.prefill_steps > 0:
        prefill_replay_buffer(model, config.prefill_steps, config.noise, config.seed)
    if config.critic_warmup > 0:
        model.train_critic(config.critic_warmup, config.batch_size)

    eval_env = make_train_env(*shaping)
    bar = ProgressBar("ddpg") if config.progress else None
    evaluation = SwingUpEvalCallback(
        eval_env,
        config.eval_every,
        config.eval_episodes,
        config.eval_seed,
        with_lqr=config.eval_lqr,
        select_on=config.select_on,
        min_success=config.select_min_success,
        best_model_save_path=out,
        log_path=out,
        t_start=t0,
        callback_after_eval=EvalPostfix(bar) if bar is not None else None,
        switch_entry=config.switch_entry,
        switch_exit=config.switch_exit,
    )
    ck_every = config.eval_every if config.checkpoint_every is None else config.checkpoint_every
    callbacks: list[BaseCallback] = []
    if ck_every:
        callbacks.append(StepCheckpointCallback(ck_every, out / "checkpoints"))
    callbacks.append(evaluation)
    if bar is not None:
        callbacks.append(bar)
    try:
        model.learn(total_timesteps=config.steps, callback=CallbackList(callbacks))
    finally:
        eval_env.close()
    train_time = time.perf_counter() - t0
    model.save(out / "final_model.zip")
    env.close()

    best_path = out / "best_model.zip"
    final_eval: SwingUpEvaluation | None = None
    final_lqr: SwingUpEvaluation | None = None
    if config.final_episodes > 0:
        fenv = make_train_env(*shaping)
        final_eval, final_lqr = evaluate_checkpoint(
            DDPG.load(best_path, device="cpu"),
            fenv,
            config.final_episodes,
            config.final_seed,
            config.eval_lqr,
            *switch,
        )
        fenv.close()
    wall = time.perf_counter() - t0
    base_env = gym.make(config.env_id, **config.env_kwargs)
    card = {
        "name": None,
        "algorithm": "DDPG (stable-baselines3)",
        "env_id": config.env_id,
        "env_kwargs": config.env_kwargs,
        "action_low": np.asarray(base_env.action_space.low, dtype=float).tolist(),
        "action_high": np.asarray(base_env.action_space.high, dtype=float).tolist(),
        "action_normalisation": (
            "RescaleAction to [-1, 1]; physical = low + (a + 1) / 2 * (high - low)"
        ),
        "dt": float(base_env.unwrapped.dt),
        "command": record["command"],
        "seed": config.seed,
        "steps": config.steps,
        "best_step": evaluation.best_step,
        "hyperparameters": {k: v for k, v in record.items() if k not in _NOT_HYPERPARAMETERS},
        "init_from": record["init_from"],
        "init_from_run": parent_record(config.init_from),
        "note": config.note,
        "selection_evaluation": evaluation.best.summary() if evaluation.best else None,
        "final_evaluation": final_eval.summary() if final_eval is not None else None,
        "final_evaluation_with_lqr": final_lqr.summary() if final_lqr is not None else None,
        "success_criterion": "both wrapped angles within 0.1 rad of up-up held 2 s continuously",
        "train_wall_time_s": train_time,
        "wall_time_s": wall,
        "steps_per_s": config.steps / train_time,
        "versions": versions(),
        "git": git_commit(),
        "machine": platform.processor() or platform.machine(),
    }
    base_env.close()
    (out / "policy.json").write_text(json_dumps(card) + "\n")
    metrics = {
        **card,
        "curve": evaluation.rows,
        "final_evaluation_episodes": final_eval.to_dict()["episodes"] if final_eval else None,
        "files": {
            "best_model": portable_path(best_path),
            "final_model": portable_path(out / "final_model.zip"),
            "evaluations": portable_path(out / "evaluations.csv"),
            "card": portable_path(out / "policy.json"),
        },
    }
    (out / "metrics.json").write_text(json_dumps(metrics) + "\n")
    return metrics
