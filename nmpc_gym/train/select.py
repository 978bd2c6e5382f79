"""Re-select the best checkpoint of a finished run with another criterion.

A run keeps a checkpoint at every evaluation and its curve (``evaluations.csv``)
holds, for each, the figures of the policy alone and with the LQR switch (on the
same selection seeds). ``python -m nmpc_gym.train select RUN --select-on both``
picks the checkpoint from those figures (same rule as during training, see
:class:`~nmpc_gym.train.DDPGConfig`), re-evaluates it on fresh seeds, and writes a
complete run directory (``best_model.zip``, ``policy.json``, ``evaluations.csv``,
``metrics.json``) that ``ship`` accepts. Nothing is retrained.
"""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path
from typing import Any

from nmpc_gym.train.ddpg import (
    SELECT_ON,
    _fast_actor,
    _selection_key,
    _with_lqr,
    make_train_env,
)
from nmpc_gym.train.evaluation import SwingUpEvaluation, evaluate_swingup
from nmpc_gym.train.plot import read_curve

__all__ = ["reselect"]


def _row_evaluation(row: dict[str, Any], prefix: str) -> SwingUpEvaluation:
    def g(k: str) -> float:
        v = row.get(prefix + k)
        return float(v) if v is not None else 0.0

    return SwingUpEvaluation(
        success_rate=g("success_rate"), n_episodes=int(row.get("n_episodes") or 0),
        mean_return=float(row.get("mean_return") or 0.0), peak_dq1=g("peak_dq1"),
        peak_dq2=g("peak_dq2"), median_peak_dq1=0.0, median_peak_dq2=0.0,
        max_violation_dq1=g("max_violation_dq1"), max_violation_dq2=g("max_violation_dq2"),
        median_swingup_time=row.get(prefix + "median_swingup_time"), max_swingup_time=None,
        wall_time=0.0,
    )  # fmt: skip


def reselect(
    run_dir: str | Path,
    select_on: str = "both",
    min_success: float = 0.95,
    out: str | Path | None = None,
    final_episodes: int = 50,
    final_seed: int = 20_000,
    command: str | None = None,
) -> dict[str, Any]:
    """Pick a run's checkpoint by ``select_on`` from its curve; re-evaluate; write a run dir.

    Args:
        run_dir: a finished (or interrupted) training run with ``checkpoints/`` and
            ``evaluations.csv`` (and ``policy.json`` or ``run.json``).
        select_on: ``"alone"``, ``"lqr"`` or ``"both"``.
        min_success: success threshold of the selection rule.
        out: output directory (default ``RUN/selected_<select_on>``).
        final_episodes, final_seed: fresh-seed re-evaluation of the chosen checkpoint.
        command: the command line, recorded in the card.

    Returns:
        The new card.
    """
    from stable_baselines3 import DDPG

    from nmpc_gym.train.ddpg import combine_evaluations

    if select_on not in SELECT_ON:
        raise ValueError(f"reselect: select_on must be one of {SELECT_ON}, got {select_on!r}")
    run = Path(run_dir)
    rows = read_curve(run)
    if select_on != "alone" and (not rows or "lqr_success_rate" not in rows[0]):
        raise ValueError(f"reselect: {run}/evaluations.csv has no lqr_* columns")
    ck = {int(p.stem.split("_")[1]): p for p in (run / "checkpoints").glob("step_*.zip")}
    cands = [r for r in rows if int(r["step"]) in ck]
    if not cands:
        raise FileNotFoundError(f"reselect: no checkpoint of {run} matches its evaluations")

    def key(r: dict[str, Any]) -> tuple[float, ...]:
        ev = combine_evaluations(_row_evaluation(r, ""), _row_evaluation(r, "lqr_"), select_on) \
            if select_on != "alone" else _row_evaluation(r, "")  # fmt: skip
        return _selection_key(ev, min_success)

    best = max(cands, key=key)
    step = int(best["step"])
    src = run / "policy.json" if (run / "policy.json").exists() else run / "run.json"
    rec = json.loads(src.read_text())
    card = dict(rec) if src.name == "policy.json" else {"command": rec["command"]}
    hp = dict(card.get("hyperparameters") or rec.get("config") or {})
    t0 = time.perf_counter()
    dst = Path(out) if out is not None else run / f"selected_{select_on}"
    dst.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(ck[step], dst / "best_model.zip")
    shutil.copyfile(run / "evaluations.csv", dst / "evaluations.csv")
    env = make_train_env(hp["env_id"], hp.get("env_kwargs") or {}, hp.get("upright_bonus", 0.0),
                         hp.get("bonus_width", 0.1))  # fmt: skip
    act = _fast_actor(DDPG.load(dst / "best_model.zip", device="cpu"))
    fin = evaluate_swingup(act, env, final_episodes, final_seed)
    fin_lqr = evaluate_swingup(_with_lqr(act, env), env, final_episodes, final_seed,
                               state_feedback=True)  # fmt: skip
    base = env.unwrapped
    env.close()
    hp["select_on"], hp["select_min_success"] = select_on, min_success
    card.update({
        "env_id": hp["env_id"],
        "env_kwargs": hp.get("env_kwargs") or {},
        "action_low": base.action_space.low.astype(float).tolist(),
        "action_high": base.action_space.high.astype(float).tolist(),
        "dt": float(base.dt),
        "best_step": step,
        "hyperparameters": hp,
        "selection_evaluation": best,
        "final_evaluation": fin.summary(),
        "final_evaluation_with_lqr": fin_lqr.summary(),
        "reselection": {"command": command, "from_run": str(run), "select_on": select_on,
                        "min_success": min_success, "wall_time_s": time.perf_counter() - t0},
    })  # fmt: skip
    card.setdefault("algorithm", "DDPG (stable-baselines3)")
    (dst / "policy.json").write_text(json.dumps(card, indent=2) + "\n")
    (dst / "metrics.json").write_text(json.dumps({
        **card, "curve": rows,
        "final_evaluation_episodes": fin.to_dict()["episodes"],
        "final_evaluation_with_lqr_episodes": fin_lqr.to_dict()["episodes"],
    }, indent=2) + "\n")  # fmt: skip
    return card
