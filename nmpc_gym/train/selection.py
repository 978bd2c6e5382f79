"""Evaluating checkpoints and choosing the best: the rule used during training and after.

* :func:`deterministic_actor` turns an SB3 model into a fast numpy actor;
  :func:`with_lqr_switch` puts the robot's LQR switch (its preset's) around it;
* :func:`evaluate_checkpoint` evaluates a model alone and with the switch on the same seeds;
* :func:`combine_evaluations` and :func:`selection_key` are the selection rule of
  :class:`~nmpc_gym.train.DDPGConfig` (``select_on``, ``select_min_success``);
* :func:`reselect` applies another rule to a finished run's curve and checkpoints:
  ``python -m nmpc_gym.train select RUN --select-on both`` picks the checkpoint from
  ``evaluations.csv`` (which holds, for each checkpoint, the figures alone and with the LQR
  switch), re-evaluates it on fresh seeds, and writes a complete run directory
  (``best_model.zip``, ``policy.json``, ``evaluations.csv``, ``metrics.json``) that ``ship``
  accepts. Nothing is retrained.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from nmpc_gym._json import dumps as json_dumps
from nmpc_gym.evaluation import SwingUpEvaluation, evaluate_swingup
from nmpc_gym.train.config import SELECT_ON
from nmpc_gym.train.env_util import make_train_env
from nmpc_gym.train.plot import read_curve
from nmpc_gym.train.provenance import portable_command, portable_path

__all__ = [
    "LQR_COLUMNS",
    "ProgressMeter",
    "combine_evaluations",
    "combine_progress",
    "deterministic_actor",
    "evaluate_checkpoint",
    "evaluate_checkpoint_progress",
    "reselect",
    "selection_key",
    "with_lqr_switch",
]

#: Figures of the evaluation with the LQR switch kept in the curve (as ``lqr_<name>``).
LQR_COLUMNS = (
    "success_rate",
    "peak_dq1",
    "peak_dq2",
    "max_violation_dq1",
    "max_violation_dq2",
    "median_swingup_time",
)


def deterministic_actor(model: Any) -> Callable[[np.ndarray], np.ndarray]:
    """The deterministic actor of an SB3 TD3/DDPG ``model`` in numpy, else its ``predict``.

    Same actions as ``model.predict(obs, deterministic=True)`` (to float rounding) at a
    fraction of the cost, so evaluations take little of the training time.
    """
    from nmpc_gym.policies.mlp import ReferencePolicy

    try:
        return ReferencePolicy.from_sb3(model)
    except (TypeError, ValueError):
        return lambda obs: model.predict(obs, deterministic=True)[0]


def with_lqr_switch(
    act: Callable[[np.ndarray], Any], env: gym.Env, entry: Any = None, exit: Any = None
) -> Any:
    """``act`` (an observation policy in ``env``'s, possibly normalised, action units)
    switched to the robot's LQR inside its preset's switch region.

    The LQR and switch are ``preset_for(model).lqr(model, dt)`` / ``.switch()`` of
    ``env.unwrapped``, the observation map ``observation_for(env)``; the LQR's physical
    input is mapped linearly onto ``env.action_space`` (the identity without
    ``RescaleAction``). ``entry`` / ``exit``: the switch's boxes (default: the preset's,
    see :func:`~nmpc_gym.wrappers.shaping.preset_switch`).

    Returns:
        A state-feedback :class:`~nmpc_gym.policies.SwitchingController` (raw state ->
        action of ``env``).

    Raises:
        TypeError: if the env's preset has no ``lqr`` / ``switch``.
    """
    from nmpc_gym.policies import SwitchingController, observation_for
    from nmpc_gym.presets import preset_for
    from nmpc_gym.wrappers.shaping import preset_switch

    base = env.unwrapped
    preset = preset_for(base.model)
    if not (callable(getattr(preset, "lqr", None)) and callable(getattr(preset, "switch", None))):
        raise TypeError(
            f"with_lqr_switch: the preset of {type(base).__name__} ({type(preset).__name__}) "
            "has no lqr / switch"
        )
    lqr = preset.lqr(base.model, base.dt)
    lo, hi = base.action_space.low.astype(float), base.action_space.high.astype(float)
    alo, ahi = env.action_space.low.astype(float), env.action_space.high.astype(float)

    def lqr_in_env_units(x: np.ndarray) -> np.ndarray:
        return alo + (ahi - alo) * (lqr(x) - lo) / (hi - lo)

    sw = preset_switch(preset, entry, exit, "with_lqr_switch")
    return SwitchingController(act, lqr_in_env_units, sw, observe=observation_for(env))


#: Width [rad] of the goal closeness ``exp(-|e|^2 / (2 w^2))`` of :class:`ProgressMeter`.
CLOSENESS_WIDTH = 1.0


class ProgressMeter(gym.Wrapper):
    """Measures how close to the goal an evaluation gets, for the tie-break of the selection.

    Over all steps of all episodes run through it: :attr:`upright_fraction`, the fraction of
    steps at which the robot's goal test (``preset.upright(x, TOL)``) holds, and
    :attr:`closeness`, the mean of ``exp(-|e|^2 / (2 w^2))`` with ``e =
    preset.goal_error(x)`` and ``w`` = :data:`CLOSENESS_WIDTH` (Pendubot: 1 upright, 0.007
    hanging; 0 if the preset has no ``goal_error``). Both grow as a policy learns to get up
    before any episode succeeds; a checkpoint that does nothing scores lowest.
    """

    def __init__(self, env: gym.Env) -> None:
        from nmpc_gym.evaluation import TOL
        from nmpc_gym.presets import preset_for

        super().__init__(env)
        preset = preset_for(env.unwrapped.model)
        self._upright = getattr(preset, "upright", None)
        self._error = getattr(preset, "goal_error", None)
        self._tol = TOL
        self.n = 0
        self._up = 0
        self._close = 0.0

    def step(self, action: Any) -> tuple[Any, Any, bool, bool, dict[str, Any]]:
        out = self.env.step(action)
        x = self.env.unwrapped.state
        self.n += 1
        if callable(self._upright) and self._upright(x, self._tol):
            self._up += 1
        if callable(self._error):
            e = np.asarray(self._error(x), dtype=float)
            self._close += float(np.exp(-0.5 * float(e @ e) / CLOSENESS_WIDTH**2))
        return out

    @property
    def upright_fraction(self) -> float:
        return self._up / self.n if self.n else 0.0

    @property
    def closeness(self) -> float:
        return self._close / self.n if self.n else 0.0

    def progress(self) -> tuple[float, float]:
        """``(upright_fraction, closeness)``."""
        return (self.upright_fraction, self.closeness)


def evaluate_checkpoint_progress(
    model: Any,
    env: gym.Env,
    n_episodes: int,
    seed: int,
    with_lqr: bool = True,
    switch_entry: Any = None,
    switch_exit: Any = None,
) -> tuple[
    SwingUpEvaluation, SwingUpEvaluation | None, tuple[float, float], tuple[float, float] | None
]:
    """:func:`evaluate_checkpoint` plus the :class:`ProgressMeter` figures
    ``(upright_fraction, closeness)`` of each evaluation (``None`` without ``with_lqr``)."""
    act = deterministic_actor(model)
    meter = ProgressMeter(env)
    alone = evaluate_swingup(act, meter, n_episodes, seed)
    p_alone = meter.progress()
    lqr = p_lqr = None
    if with_lqr:
        meter = ProgressMeter(env)
        lqr = evaluate_swingup(
            with_lqr_switch(act, env, switch_entry, switch_exit),
            meter,
            n_episodes,
            seed,
            state_feedback=True,
        )
        p_lqr = meter.progress()
    return alone, lqr, p_alone, p_lqr


def evaluate_checkpoint(
    model: Any,
    env: gym.Env,
    n_episodes: int,
    seed: int,
    with_lqr: bool = True,
    switch_entry: Any = None,
    switch_exit: Any = None,
) -> tuple[SwingUpEvaluation, SwingUpEvaluation | None]:
    """Swing-up evaluations of ``model``'s deterministic actor on ``env``, alone and (with
    ``with_lqr``) with the LQR switch (boxes ``switch_entry`` / ``switch_exit``, default the
    preset's), both on the seeds ``seed, seed + 1, ...``."""
    alone, lqr, _, _ = evaluate_checkpoint_progress(
        model, env, n_episodes, seed, with_lqr, switch_entry, switch_exit
    )
    return alone, lqr


def selection_key(
    ev: SwingUpEvaluation,
    min_success: float = 1.0,
    progress: tuple[float, float] | None = None,
) -> tuple[float, ...]:
    """Sort key of the selection rule (larger is better).

    Evaluations with ``success_rate >= min_success`` rank above all others and among
    themselves by the smaller velocity-limit violation (``max_violation_dq1 +
    max_violation_dq2``), then the success rate, then the mean return; below the
    threshold the success rate ranks first, then the smaller violation, then the return.
    When no episode succeeded, the smaller violation would pick the laziest checkpoint
    (one that never moves violates nothing): then ``progress`` ranks first
    (:class:`ProgressMeter`: the upright fraction, then the goal closeness), then the
    return, then the smaller violation.
    """
    viol = ev.max_violation_dq1 + ev.max_violation_dq2
    if ev.success_rate >= min_success - 1e-12:
        return (1.0, -viol, ev.success_rate, ev.mean_return)
    if ev.success_rate <= 0.0:
        up, close = progress if progress is not None else (0.0, 0.0)
        return (0.0, 0.0, up, close, ev.mean_return, -viol)
    return (0.0, ev.success_rate, -viol, ev.mean_return)


def combine_progress(
    alone: tuple[float, float], lqr: tuple[float, float] | None, select_on: str
) -> tuple[float, float]:
    """The progress figures a checkpoint is selected on (like :func:`combine_evaluations`:
    ``alone``, ``lqr`` or the componentwise smaller of ``both``)."""
    if select_on == "alone" or lqr is None:
        return alone
    if select_on == "lqr":
        return lqr
    return (min(alone[0], lqr[0]), min(alone[1], lqr[1]))


def combine_evaluations(
    alone: SwingUpEvaluation, lqr: SwingUpEvaluation | None, select_on: str
) -> SwingUpEvaluation:
    """The evaluation a checkpoint is selected on: ``alone``, ``lqr`` or the worse of ``both``
    (smaller success rate and return, larger violations)."""
    if select_on not in SELECT_ON:
        raise ValueError(f"select_on must be one of {SELECT_ON}, got {select_on!r}")
    if select_on == "alone":
        return alone
    if lqr is None:
        raise ValueError(f"select_on={select_on!r} needs the evaluation with the LQR switch")
    if select_on == "lqr":
        return lqr
    return dataclasses.replace(
        alone,
        success_rate=min(alone.success_rate, lqr.success_rate),
        max_violation_dq1=max(alone.max_violation_dq1, lqr.max_violation_dq1),
        max_violation_dq2=max(alone.max_violation_dq2, lqr.max_violation_dq2),
        mean_return=min(alone.mean_return, lqr.mean_return),
    )


def _row_evaluation(row: dict[str, Any], prefix: str) -> SwingUpEvaluation:
    """The aggregate figures of one curve row (``prefix`` ``""`` or ``"lqr_"``)."""

    def g(k: str) -> float:
        v = row.get(prefix + k)
        return float(v) if v is not None else 0.0

    return SwingUpEvaluation(
        success_rate=g("success_rate"),
        n_episodes=int(row.get("n_episodes") or 0),
        mean_return=float(row.get("mean_return") or 0.0),
        peak_dq1=g("peak_dq1"),
        peak_dq2=g("peak_dq2"),
        median_peak_dq1=0.0,
        median_peak_dq2=0.0,
        max_violation_dq1=g("max_violation_dq1"),
        max_violation_dq2=g("max_violation_dq2"),
        median_swingup_time=row.get(prefix + "median_swingup_time"),
        max_swingup_time=None,
        wall_time=0.0,
    )


def _row_progress(row: dict[str, Any], prefix: str) -> tuple[float, float]:
    """The :class:`ProgressMeter` figures of one curve row (0 in curves written before)."""

    def g(k: str) -> float:
        v = row.get(prefix + k)
        return float(v) if v not in (None, "") else 0.0

    return (g("upright_fraction"), g("closeness"))


def reselect(
    run_dir: str | Path,
    select_on: str = "both",
    min_success: float = 0.95,
    out: str | Path | None = None,
    final_episodes: int = 50,
    final_seed: int = 20_000,
    command: str | None = None,
    step: int | None = None,
    env_kwargs: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Pick a run's checkpoint by ``select_on`` from its curve; re-evaluate; write a run dir.

    Args:
        run_dir: a finished (or interrupted) training run with ``checkpoints/`` and
            ``evaluations.csv`` (and ``policy.json`` or ``run.json``).
        select_on: ``"alone"``, ``"lqr"`` or ``"both"``.
        min_success: success threshold of the selection rule.
        out: output directory (default ``RUN/selected_<select_on>``, or
            ``RUN/selected_step_<step>``).
        final_episodes, final_seed: fresh-seed re-evaluation of the chosen checkpoint.
        command: the command line, recorded in the card (paths made portable).
        step: take this checkpoint instead of the rule's choice (one picked by another
            evaluation, e.g. ``nmpc-gym recovery --rank-checkpoints``); the card records
            ``reselection.step``.
        env_kwargs: merged over the training's ``env_kwargs`` for the re-evaluation and in
            the card's top-level ``env_kwargs`` (what ``load_policy`` and ``train hold``
            build), e.g. ``{"max_episode_steps": 500}`` after training on shorter episodes;
            ``hyperparameters.env_kwargs`` keeps the training's.

    Returns:
        The new card.

    Raises:
        ValueError: for an unknown ``select_on``; FileNotFoundError: for a ``step``
            without a checkpoint in the curve.
    """
    from stable_baselines3 import DDPG

    if select_on not in SELECT_ON:
        raise ValueError(f"reselect: select_on must be one of {SELECT_ON}, got {select_on!r}")
    if env_kwargs is not None and not isinstance(env_kwargs, dict):
        raise TypeError(f"reselect: env_kwargs must be a dict, got {type(env_kwargs).__name__}")
    run = Path(run_dir)
    rows = read_curve(run)
    if select_on != "alone" and (not rows or "lqr_success_rate" not in rows[0]):
        raise ValueError(f"reselect: {run}/evaluations.csv has no lqr_* columns")
    ck = {int(p.stem.split("_")[1]): p for p in (run / "checkpoints").glob("step_*.zip")}
    cands = [r for r in rows if int(r["step"]) in ck]
    if not cands:
        raise FileNotFoundError(f"reselect: no checkpoint of {run} matches its evaluations")

    def key(r: dict[str, Any]) -> tuple[float, ...]:
        lqr = _row_evaluation(r, "lqr_") if select_on != "alone" else None
        prog = combine_progress(_row_progress(r, ""), _row_progress(r, "lqr_"), select_on)
        return selection_key(
            combine_evaluations(_row_evaluation(r, ""), lqr, select_on), min_success, prog
        )

    explicit = step
    if step is None:
        best = max(cands, key=key)
        step = int(best["step"])
    else:
        step = int(step)
        match = [r for r in cands if int(r["step"]) == step]
        if not match:
            raise FileNotFoundError(f"reselect: step {step} has no checkpoint in {run}")
        best = match[0]
    src = run / "policy.json" if (run / "policy.json").exists() else run / "run.json"
    rec = json.loads(src.read_text())
    card = dict(rec) if src.name == "policy.json" else {"command": rec["command"]}
    hp = dict(card.get("hyperparameters") or rec.get("config") or {})
    t0 = time.perf_counter()
    chosen = "selected_" + (select_on if explicit is None else f"step_{step}")
    dst = Path(out) if out is not None else run / chosen
    dst.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(ck[step], dst / "best_model.zip")
    shutil.copyfile(run / "evaluations.csv", dst / "evaluations.csv")
    eval_kwargs = {**(hp.get("env_kwargs") or {}), **(env_kwargs or {})}
    env = make_train_env(
        hp["env_id"], eval_kwargs, hp.get("upright_bonus", 0.0), hp.get("bonus_width", 0.1),
    )  # fmt: skip
    fin, fin_lqr = evaluate_checkpoint(
        DDPG.load(dst / "best_model.zip", device="cpu"), env, final_episodes, final_seed,
        True, hp.get("switch_entry"), hp.get("switch_exit"),
    )  # fmt: skip
    assert fin_lqr is not None
    base = env.unwrapped
    env.close()
    hp["select_on"], hp["select_min_success"] = select_on, min_success
    card.update(
        {
            "env_id": hp["env_id"],
            "env_kwargs": eval_kwargs,
            "action_low": base.action_space.low.astype(float).tolist(),
            "action_high": base.action_space.high.astype(float).tolist(),
            "dt": float(base.dt),
            "best_step": step,
            "hyperparameters": hp,
            "selection_evaluation": best,
            "final_evaluation": fin.summary(),
            "final_evaluation_with_lqr": fin_lqr.summary(),
            "reselection": {
                "command": portable_command(command) if command is not None else None,
                "from_run": portable_path(run),
                "select_on": select_on,
                "min_success": min_success,
                "step": explicit,
                "env_kwargs": env_kwargs,
                "wall_time_s": time.perf_counter() - t0,
            },
        }
    )
    card.setdefault("algorithm", "DDPG (stable-baselines3)")
    (dst / "policy.json").write_text(json_dumps(card) + "\n")
    metrics = {
        **card,
        "curve": rows,
        "final_evaluation_episodes": fin.to_dict()["episodes"],
        "final_evaluation_with_lqr_episodes": fin_lqr.to_dict()["episodes"],
    }
    (dst / "metrics.json").write_text(json_dumps(metrics) + "\n")
    return card
