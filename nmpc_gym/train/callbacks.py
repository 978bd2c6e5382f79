"""SB3 callbacks of a training run: swing-up evaluation, checkpoints, progress bar.

:func:`~nmpc_gym.train.train_ddpg` composes them in a
:class:`~stable_baselines3.common.callbacks.CallbackList`:
:class:`StepCheckpointCallback` (SB3's ``CheckpointCallback`` writing ``step_<n>.zip``),
:class:`SwingUpEvalCallback` (an ``EvalCallback`` for the swing-up: seeded episodes, alone
and with the LQR switch, the selection rule of :mod:`nmpc_gym.train.selection`, the
training curve ``evaluations.csv``) and :class:`ProgressBar` (tqdm), whose postfix shows
the last evaluation through ``callback_after_eval`` (:class:`EvalPostfix`).
"""

from __future__ import annotations

import csv
import os
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback, EventCallback

from nmpc_gym.evaluation import SwingUpEvaluation
from nmpc_gym.train.selection import (
    LQR_COLUMNS,
    combine_evaluations,
    combine_progress,
    evaluate_checkpoint_progress,
    selection_key,
)

__all__ = ["EvalPostfix", "ProgressBar", "StepCheckpointCallback", "SwingUpEvalCallback"]


class StepCheckpointCallback(CheckpointCallback):
    """SB3's :class:`~stable_baselines3.common.callbacks.CheckpointCallback` with the files
    named ``<name_prefix>_<num_timesteps>.zip`` (``step_5000.zip``: what ``select`` and the
    recorded ``--init-from`` commands refer to)."""

    def __init__(self, save_freq: int, save_path: str | Path, name_prefix: str = "step") -> None:
        super().__init__(save_freq, str(save_path), name_prefix)

    def _checkpoint_path(self, checkpoint_type: str = "", extension: str = "") -> str:
        name = f"{self.name_prefix}_{checkpoint_type}{self.num_timesteps}.{extension}"
        return os.path.join(self.save_path, name)


class SwingUpEvalCallback(EventCallback):
    """Periodic swing-up evaluation of the deterministic policy; keeps the best model.

    SB3's ``EvalCallback`` for the swing-up: every ``eval_freq`` steps (and at the end of
    training, if the last step was not evaluated) the policy is evaluated with
    :func:`~nmpc_gym.train.selection.evaluate_checkpoint` on ``n_eval_episodes`` seeded
    starts, alone and (``with_lqr``) with the LQR switch; the figures are appended to
    :attr:`rows` and to ``log_path/evaluations.csv``; a checkpoint better by
    :func:`~nmpc_gym.train.selection.selection_key` (on the evaluation chosen by
    ``select_on``) is saved as ``best_model_save_path/best_model.zip``.

    Args:
        eval_env: the evaluation env (the training env's wrappers, without ``LQRAssist``).
        eval_freq: env steps between evaluations (0: only at the end).
        n_eval_episodes: seeded episodes per evaluation.
        eval_seed: reset seed of the first episode.
        with_lqr: also evaluate with the LQR switch (``lqr_*`` columns).
        select_on: ``"alone"``, ``"lqr"`` or ``"both"``.
        min_success: success threshold of the selection rule.
        best_model_save_path: directory of ``best_model.zip`` (``None``: not saved).
        log_path: directory of ``evaluations.csv`` (``None``: not written).
        t_start: ``time.perf_counter()`` at the start of the run (``wall_time`` column: the
            time since then; ``eval_wall_time``: the evaluation's duration).
        callback_on_new_best: called when a new best checkpoint is found.
        callback_after_eval: called after every evaluation.
        verbose: verbosity.
        switch_entry, switch_exit: the LQR switch's boxes of the ``lqr`` evaluation
            (default: the preset's).

    Attributes:
        rows: the training curve (one dict per evaluation).
        best, best_step: the best selection evaluation so far and its step.
        last: the last selection evaluation.
    """

    def __init__(
        self,
        eval_env: gym.Env,
        eval_freq: int,
        n_eval_episodes: int = 20,
        eval_seed: int = 10_000,
        with_lqr: bool = True,
        select_on: str = "alone",
        min_success: float = 1.0,
        best_model_save_path: str | Path | None = None,
        log_path: str | Path | None = None,
        t_start: float | None = None,
        callback_on_new_best: BaseCallback | None = None,
        callback_after_eval: BaseCallback | None = None,
        verbose: int = 0,
        switch_entry: Any = None,
        switch_exit: Any = None,
    ) -> None:
        super().__init__(callback_after_eval, verbose=verbose)
        self.callback_on_new_best = callback_on_new_best
        if callback_on_new_best is not None:
            callback_on_new_best.parent = self
        self.eval_env = eval_env
        self.eval_freq = int(eval_freq)
        self.n_eval_episodes = int(n_eval_episodes)
        self.eval_seed = int(eval_seed)
        self.with_lqr = bool(with_lqr)
        self.select_on = select_on
        self.min_success = float(min_success)
        self.best_model_save_path = (
            None if best_model_save_path is None else Path(best_model_save_path)
        )
        self.log_path = None if log_path is None else Path(log_path)
        self.t_start = time.perf_counter() if t_start is None else t_start
        self.switch_entry = switch_entry
        self.switch_exit = switch_exit
        self.rows: list[dict[str, Any]] = []
        self._best_key: tuple[float, ...] | None = None
        self.best: SwingUpEvaluation | None = None
        self.best_step: int | None = None
        self.last: SwingUpEvaluation | None = None

    def _init_callback(self) -> None:
        for d in (self.best_model_save_path, self.log_path):
            if d is not None:
                d.mkdir(parents=True, exist_ok=True)
        if self.callback_on_new_best is not None:
            self.callback_on_new_best.init_callback(self.model)

    def _on_step(self) -> bool:
        if self.eval_freq > 0 and self.num_timesteps % self.eval_freq == 0:
            return self.evaluate()
        return True

    def _on_training_end(self) -> None:
        if not self.rows or self.rows[-1]["step"] != self.num_timesteps:
            self.evaluate()

    def evaluate(self) -> bool:
        """Evaluate the current policy, record the row, save it if it is the best so far;
        returns whether training continues (the child callbacks' answer)."""
        n = self.num_timesteps
        alone, lqr, p_alone, p_lqr = evaluate_checkpoint_progress(
            self.model,
            self.eval_env,
            self.n_eval_episodes,
            self.eval_seed,
            self.with_lqr,
            self.switch_entry,
            self.switch_exit,
        )
        elapsed = time.perf_counter() - self.t_start
        summary = alone.summary()
        # ``wall_time``: since the start of the run (the summary's own ``wall_time``, the
        # evaluation's duration, overwrote it before), ``eval_wall_time``: the evaluation's
        row = {"step": n, "wall_time": elapsed, **summary}
        row["wall_time"], row["eval_wall_time"] = elapsed, summary["wall_time"]
        row["upright_fraction"], row["closeness"] = p_alone
        if lqr is not None:
            row.update({f"lqr_{k}": v for k, v in lqr.summary().items() if k in LQR_COLUMNS})
            assert p_lqr is not None
            row["lqr_upright_fraction"], row["lqr_closeness"] = p_lqr
        ev = combine_evaluations(alone, lqr, self.select_on)
        self.rows.append(row)
        self.last = ev
        go_on = True
        key = selection_key(ev, self.min_success, combine_progress(p_alone, p_lqr, self.select_on))
        if self._best_key is None or key > self._best_key:
            self._best_key = key
            self.best, self.best_step = ev, n
            if self.best_model_save_path is not None:
                self.model.save(self.best_model_save_path / "best_model.zip")
            if self.callback_on_new_best is not None:
                go_on = self.callback_on_new_best.on_step()
        if self.log_path is not None:
            with open(self.log_path / "evaluations.csv", "w", newline="") as f:
                w = csv.DictWriter(f, fieldnames=list(self.rows[0]))
                w.writeheader()
                w.writerows(self.rows)
        return self._on_event() and go_on


class ProgressBar(BaseCallback):
    """A tqdm progress bar over the training steps (SB3's ``ProgressBarCallback`` needs
    ``rich``; this one only tqdm, a dependency of the package).

    Args:
        desc: the bar's label.
    """

    def __init__(self, desc: str = "train") -> None:
        super().__init__()
        self.desc = desc
        self.pbar: Any = None

    def _on_training_start(self) -> None:
        from tqdm.auto import tqdm

        self.pbar = tqdm(
            total=self.locals["total_timesteps"] - self.model.num_timesteps,
            desc=self.desc,
            unit="step",
            smoothing=0.05,
            mininterval=1.0,
            dynamic_ncols=True,
        )

    def _on_step(self) -> bool:
        self.pbar.update(self.training_env.num_envs)
        return True

    def _on_training_end(self) -> None:
        self.pbar.close()


class EvalPostfix(BaseCallback):
    """``callback_after_eval`` of :class:`SwingUpEvalCallback`: shows the last and the best
    evaluation in a :class:`ProgressBar`'s postfix."""

    def __init__(self, bar: ProgressBar) -> None:
        super().__init__()
        self.bar = bar

    def _on_step(self) -> bool:
        ev: SwingUpEvalCallback = self.parent  # type: ignore[assignment]
        if self.bar.pbar is not None and ev.last is not None and ev.best is not None:
            self.bar.pbar.set_postfix(
                success=f"{ev.last.success_rate:.2f}",
                dq=f"{ev.last.peak_dq1:.1f}/{ev.last.peak_dq2:.1f}",
                best=f"{ev.best.success_rate:.2f}@{ev.best_step}",
            )
        return True
