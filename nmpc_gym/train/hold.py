"""Does a swing-up policy get up from anywhere *and stay up*? :func:`evaluate_hold`.

The swing-up success of :mod:`nmpc_gym.evaluation` (the goal held 2 s at some point of
the episode) does not tell a policy that holds from one that swings through the top
every few seconds and happens to linger once. From seeded starts (the env's reset
distribution, e.g. ``reset_distribution="uniform"`` of the Pendubot) this runs the policy
alone and with the robot's LQR switch over full episodes and reports, besides that
success rate,

* ``up_at``: the fraction of episodes upright (the robot's goal test, ``tol`` = 0.1 rad)
  at every step of ``[t_up, t_up + hold]`` (default 5-7 s): up after 5 s and held 2 s;
* ``up_at_end``: the fraction upright over the last ``hold`` seconds of the episode;
* ``uptime``: the mean fraction of the episode spent upright.

``python -m nmpc_gym.train hold RUN_OR_ZIP_OR_NAME --episodes 100`` prints them and, with
``--card``, records them in the run's ``policy.json`` (as ``hold_evaluation``).
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from nmpc_gym._json import dumps as json_dumps
from nmpc_gym.evaluation import HOLD, TOL, upright_test

__all__ = ["evaluate_hold", "hold_report"]


def _rollouts(
    policy: Any, env: gym.Env, n: int, seed: int, state_feedback: bool
) -> list[np.ndarray]:
    base = env.unwrapped
    reset = getattr(policy, "reset", None)
    out = []
    for i in range(n):
        obs, _ = env.reset(seed=seed + i)
        if reset is not None:
            reset()
        xs = [base.state]
        while True:
            a = policy(base.state) if state_feedback else policy(obs)
            obs, _, terminated, truncated, _ = env.step(a)
            xs.append(base.state)
            if terminated or truncated:
                break
        out.append(np.array(xs))
    return out


def _figures(
    trajs: list[np.ndarray], model: Any, dt: float, t_up: float, hold: float, tol: float
) -> dict[str, Any]:
    from nmpc_gym.evaluation import swingup_metrics

    k0 = round(t_up / dt)
    k1 = k0 + math.ceil(hold / dt - 1e-9)
    m_hold = math.ceil(hold / dt - 1e-9)
    up_at, up_end, uptime, success, times = [], [], [], [], []
    peaks = []
    upright = upright_test(model)
    for X in trajs:
        up = np.asarray(upright(X, tol), dtype=bool)
        up_at.append(bool(len(up) > k1 and up[k0 : k1 + 1].all()))
        up_end.append(bool(len(up) > m_hold and up[-(m_hold + 1) :].all()))
        uptime.append(float(up.mean()))
        m = swingup_metrics(X, dt, model, tol, hold)
        success.append(m["success"])
        if m["swingup_time"] is not None:
            times.append(m["swingup_time"])
        peaks.append((m["peak_dq1"], m["peak_dq2"]))
    return {
        "n_episodes": len(trajs),
        "success_rate": float(np.mean(success)) if success else None,
        "up_at": float(np.mean(up_at)),
        "up_at_end": float(np.mean(up_end)),
        "uptime": float(np.mean(uptime)),
        "median_swingup_time": float(np.median(times)) if times else None,
        "max_swingup_time": float(max(times)) if times else None,
        "peak_dq1": float(max(p[0] for p in peaks)) if peaks else None,
        "peak_dq2": float(max(p[1] for p in peaks)) if peaks else None,
    }


def _check_window(env: gym.Env, t_up: float, hold: float) -> None:
    dt = float(env.unwrapped.dt)
    limit = env.spec.max_episode_steps if env.spec is not None else None
    if limit is not None and (t_up + hold) / dt > limit + 1e-9:
        raise ValueError(
            f"evaluate_hold: t_up + hold = {t_up + hold} s is beyond the episode "
            f"({limit} steps of {dt} s)"
        )


def evaluate_hold(
    model: Any,
    env: gym.Env,
    n_episodes: int = 100,
    seed: int = 30_000,
    with_lqr: bool = True,
    t_up: float = 5.0,
    hold: float = HOLD,
    tol: float = TOL,
    switch_entry: Any = None,
    switch_exit: Any = None,
) -> dict[str, Any]:
    """Hold figures of an SB3 ``model``'s deterministic actor (or an actor ``obs -> action``
    in ``env``'s action units) on ``env`` (a training env,
    :func:`~nmpc_gym.train.make_train_env`), alone and with the LQR switch, on the seeds
    ``seed, seed + 1, ...`` (see the module docstring for the figures).

    Raises:
        ValueError: for ``n_episodes < 1``, or ``t_up + hold`` beyond the episode length.
    """
    from nmpc_gym.train.selection import deterministic_actor, with_lqr_switch

    if n_episodes < 1:
        raise ValueError(f"evaluate_hold: n_episodes must be >= 1, got {n_episodes}")
    base = env.unwrapped
    dt = float(base.dt)
    _check_window(env, t_up, hold)
    upright_test(base.model)  # fail early for a robot without a goal test
    act = model if callable(model) and not hasattr(model, "predict") else deterministic_actor(model)
    t0 = time.perf_counter()
    out: dict[str, Any] = {
        "seed": int(seed),
        "t_up": float(t_up),
        "hold": float(hold),
        "tol": float(tol),
        "reset": {
            k: getattr(base, k) for k in ("reset_distribution", "init_velocity") if hasattr(base, k)
        },
        "alone": _figures(
            _rollouts(act, env, n_episodes, seed, False), base.model, dt, t_up, hold, tol
        ),
    }
    if with_lqr:
        sw = with_lqr_switch(act, env, switch_entry, switch_exit)
        trajs = _rollouts(sw, env, n_episodes, seed, True)
        out["with_lqr"] = _figures(trajs, base.model, dt, t_up, hold, tol)
    out["wall_time_s"] = time.perf_counter() - t0
    return out


def hold_report(
    source: str,
    n_episodes: int = 100,
    seed: int = 30_000,
    t_up: float = 5.0,
    env_kwargs: dict[str, Any] | None = None,
    card: bool = False,
) -> dict[str, Any]:
    """:func:`evaluate_hold` of a run directory (its ``best_model.zip`` and card), or of a
    shipped policy name; ``env_kwargs`` are merged over the card's (e.g. another reset
    distribution). With ``card`` (run directories only) the result is written into the
    run's ``policy.json`` as ``hold_evaluation``."""
    from nmpc_gym.policies import ReferencePolicy, observation_for
    from nmpc_gym.train.env_util import make_train_env

    path = Path(source)
    if path.is_dir():
        card_path = path / "policy.json"
        rec = json.loads(card_path.read_text())
        zip_path = path / "best_model.zip"
    else:
        from nmpc_gym.policies.registry import policy_card, policy_path

        rec, zip_path, card_path = policy_card(source), policy_path(source), None
    if card and card_path is None:
        raise ValueError("hold_report: card=True needs a run directory, not a shipped name")
    hp = rec.get("hyperparameters") or {}
    kw = {**(rec.get("env_kwargs") or {}), **(env_kwargs or {})}
    env = make_train_env(
        rec["env_id"], kw, hp.get("upright_bonus", 0.0), hp.get("bonus_width", 0.1)
    )
    try:
        _check_window(env, t_up, HOLD)
        res = evaluate_hold(
            ReferencePolicy.from_zip(str(zip_path), observe=observation_for(env)),
            env,
            n_episodes,
            seed,
            True,
            t_up,
            switch_entry=hp.get("switch_entry"),
            switch_exit=hp.get("switch_exit"),
        )
    finally:
        env.close()
    res["env_kwargs"] = kw
    if card and card_path is not None:
        rec["hold_evaluation"] = res
        card_path.write_text(json_dumps(rec) + "\n")
    return res
