"""DDPG training of reference policies with stable-baselines3.

The recipe (defaults of :class:`DDPGConfig`) and why:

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

Outputs in ``out``: ``best_model.zip`` (no replay buffer), ``final_model.zip``,
``checkpoints/step_*.zip``, ``evaluations.csv`` (the training curve), ``metrics.json``
and the ``policy.json`` card (command, seed, steps, hyper-parameters, evaluation
figures, wall time).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import platform
import shlex
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import nmpc_gym
from nmpc_gym.train.evaluation import SwingUpEvaluation, evaluate_swingup

#: Which evaluation selects the best checkpoint.
SELECT_ON = ("alone", "lqr", "both")

__all__ = [
    "DDPGConfig",
    "LQRAssist",
    "SwingUpEvalCallback",
    "UprightBonus",
    "anchored_ddpg_class",
    "make_train_env",
    "prefill_replay_buffer",
    "train_ddpg",
    "warm_up_critic",
]


@dataclass
class DDPGConfig:
    """Configuration of :func:`train_ddpg` (every field is a CLI option).

    Attributes:
        env_id: Gymnasium id of the env.
        steps: total environment steps.
        seed: seed of SB3, torch, the env and the exploration noise.
        out: output directory.
        net: hidden layer sizes of actor and critic.
        noise: standard deviation of the Gaussian exploration noise (normalised action).
        learning_rate: Adam learning rate of actor and critic.
        buffer_size: replay-buffer capacity (never saved).
        batch_size: minibatch size.
        gamma: discount factor.
        tau: soft target-update coefficient.
        train_freq: env steps between updates.
        gradient_steps: gradient steps per update.
        learning_starts: random-action steps before learning starts.
        env_kwargs: keyword arguments of ``gym.make`` (e.g. reward weights).
        eval_every: env steps between evaluations (0: only at the end).
        eval_episodes: seeded episodes per evaluation.
        eval_seed: reset seed of the first evaluation episode.
        final_episodes: episodes of the final re-evaluation of the best checkpoint,
            on seeds ``final_seed, final_seed + 1, ...`` disjoint from the selection seeds.
        final_seed: first seed of the final re-evaluation.
        checkpoint_every: env steps between checkpoints (0: none; default: ``eval_every``).
        tensorboard: tensorboard log directory (needs the ``tensorboard`` package).
        progress: show a progress bar.
        verbose: SB3 verbosity.
        command: the command line that started the run (recorded in the card).
        init_from: an SB3 DDPG zip whose actor/critic (and target) weights start the
            run (fine-tuning, e.g. an unshaped swing-up policy under a new reward).
        select_min_success: checkpoint selection: among evaluations with a success
            rate >= this, the smallest velocity-limit violation wins; if none reaches
            it, the highest success rate wins (ties: smaller violation, then return).
        upright_bonus: weight ``B`` of the training-side reward term
            ``B exp(-(q1^2 + q2^2) / (2 w^2))`` (angles wrapped), see :class:`UprightBonus`.
        bonus_width: its width ``w`` [rad].
        note: free text recorded in the card (e.g. the provenance of ``init_from``).
        eval_lqr: also evaluate the policy with the chapter-4 LQR switch near up-up
            (:class:`~nmpc_gym.policies.SwitchingController`, Pendubot only); its
            figures are the ``lqr_*`` columns of the curve.
        select_on: which evaluation picks the best checkpoint: ``"alone"`` (the
            policy by itself), ``"lqr"`` (with the LQR switch) or ``"both"`` (the
            smaller success rate and the larger violation of the two).
        lqr_assist: train with the chapter-4 LQR switch in the loop
            (:class:`LQRAssist`): the agent only has to bring the links into the LQR's
            entry region; use with ``select_on="lqr"``.
        prefill_steps: before learning, fill the replay buffer with this many steps of
            the (initial, e.g. ``init_from``) deterministic actor plus the exploration
            noise, instead of starting from an empty buffer. For fine-tuning in a new
            env: with SB3's random warm-up (``learning_starts``) and an empty buffer the
            first updates fit the loaded critic to random-action data and the loaded
            swing-up collapses (measured through the filter: 0/20 after 2.5k steps).
            Use with ``learning_starts=0``. Default 0 (off).
        critic_warmup: gradient steps on the critic alone (actor frozen, critic target
            soft-updated) after the prefill and before learning, so the loaded critic
            is re-fitted to the new env before it steers the actor. Default 0 (off).
        policy_delay: critic updates per actor (and target) update (TD3-style delayed
            policy updates; SB3's DDPG uses 1). Default 1.
        bc_weight: anchor the actor to the initial actor (``init_from``) when
            fine-tuning: the actor loss becomes ``-Q / mean|Q| + bc_weight *
            mean((pi(s) - pi_0(s))^2)`` (the TD3+BC form, Fujimoto & Gu 2021, with
            the frozen initial actor ``pi_0`` in place of the data's actions), see
            :func:`anchored_ddpg_class`. 0 (default): SB3's plain DDPG update.
        fresh_optimizers: with ``init_from``, start new Adam optimizers instead of the
            moment estimates stored in the zip (they belong to the old run's gradients).
            Default False.
    """

    env_id: str = "nmpc_gym/Pendubot-v0"
    steps: int = 100_000
    seed: int = 0
    out: str = "runs/ddpg"
    net: list[int] = field(default_factory=lambda: [64, 64])
    noise: float = 0.3
    learning_rate: float = 1e-3
    buffer_size: int = 200_000
    batch_size: int = 256
    gamma: float = 0.99
    tau: float = 0.005
    train_freq: int = 1
    gradient_steps: int = 1
    learning_starts: int = 1_000
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    eval_every: int = 5_000
    eval_episodes: int = 20
    eval_seed: int = 10_000
    final_episodes: int = 50
    final_seed: int = 20_000
    checkpoint_every: int | None = None
    tensorboard: str | None = None
    progress: bool = True
    verbose: int = 0
    command: str | None = None
    init_from: str | None = None
    select_min_success: float = 1.0
    upright_bonus: float = 0.0
    bonus_width: float = 0.1
    note: str | None = None
    eval_lqr: bool = True
    select_on: str = "alone"
    lqr_assist: bool = False
    prefill_steps: int = 0
    critic_warmup: int = 0
    policy_delay: int = 1
    bc_weight: float = 0.0
    fresh_optimizers: bool = False

    def __post_init__(self) -> None:
        if self.steps < 1:
            raise ValueError(f"DDPGConfig.steps must be >= 1, got {self.steps}")
        if not self.net or any(int(n) < 1 for n in self.net):
            raise ValueError(f"DDPGConfig.net must be positive layer sizes, got {self.net}")
        if self.noise < 0:
            raise ValueError(f"DDPGConfig.noise must be >= 0, got {self.noise}")
        for name in (
            "eval_every",
            "eval_episodes",
            "final_episodes",
            "learning_starts",
            "prefill_steps",
            "critic_warmup",
        ):
            if getattr(self, name) < 0:
                raise ValueError(f"DDPGConfig.{name} must be >= 0, got {getattr(self, name)}")
        if self.select_on not in SELECT_ON:
            raise ValueError(
                f"DDPGConfig.select_on must be one of {SELECT_ON}, got {self.select_on!r}"
            )
        if self.select_on != "alone" and not self.eval_lqr:
            raise ValueError(f"DDPGConfig: select_on={self.select_on!r} needs eval_lqr=True")
        if self.train_freq < 1 or self.gradient_steps < 1:
            raise ValueError("DDPGConfig.train_freq and gradient_steps must be >= 1")
        if self.bc_weight < 0:
            raise ValueError(f"DDPGConfig.bc_weight must be >= 0, got {self.bc_weight}")
        if self.policy_delay < 1:
            raise ValueError(f"DDPGConfig.policy_delay must be >= 1, got {self.policy_delay}")
        self.net = [int(n) for n in self.net]


class UprightBonus(gym.Wrapper):
    """Training-side reward term sharpening the Pendubot reward at up-up.

    The env's reward ``cos q1 + cos(q1 + q2)`` is flat at the top: a policy that
    parks at ``q1 = 0.23, q2 = -0.23`` (link 2 vertical) loses only 0.026 per step
    against up-up, too little for the critic to resolve, and misses the 0.1 rad
    success tolerance (observed in training). This wrapper adds
    ``bonus * exp(-(q1^2 + q2^2) / (2 width^2))`` (wrapped angles), reported as
    ``info["upright_bonus"]``; the env and its reward stay untouched.

    Args:
        env: a Pendubot env (``env.unwrapped.state`` is ``(q1, q2, dq1, dq2)``).
        bonus: weight of the term (per step).
        width: its width [rad].
    """

    def __init__(self, env: gym.Env, bonus: float = 1.0, width: float = 0.1) -> None:
        super().__init__(env)
        base = env.unwrapped
        if getattr(getattr(base, "model", None), "name", None) != "pendubot":
            raise TypeError(f"UprightBonus needs a Pendubot env, got {type(base).__name__}")
        if bonus < 0 or width <= 0:
            raise ValueError(f"UprightBonus: need bonus >= 0 and width > 0, got {bonus}, {width}")
        self.bonus = float(bonus)
        self.width = float(width)

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, r, terminated, truncated, info = self.env.step(action)
        x = self.env.unwrapped.state
        e = (x[:2] + np.pi) % (2 * np.pi) - np.pi
        b = self.bonus * float(np.exp(-0.5 * float(e @ e) / self.width**2))
        info["upright_bonus"] = b
        return obs, float(r) + b, terminated, truncated, info


class LQRAssist(gym.Wrapper):
    """The chapter-4 architecture during training: LQR near up-up, the agent elsewhere.

    Inside the hysteresis region of :func:`~nmpc_gym.policies.pendubot_switch` the
    agent's action is replaced by the LQR's (``info["lqr_active"]``), as in the
    deployed controller (:class:`~nmpc_gym.policies.SwitchingController`); the agent
    is trained for what it does in deployment, bringing the links into the region.

    Args:
        env: a Pendubot env with physical actions (wrap it *before* ``RescaleAction``).
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        from nmpc_gym.policies.lqr import pendubot_lqr, pendubot_switch

        base = env.unwrapped
        if getattr(getattr(base, "model", None), "name", None) != "pendubot":
            raise TypeError(f"LQRAssist needs a Pendubot env, got {type(base).__name__}")
        self.lqr = pendubot_lqr(dt=base.dt, model=base.model)
        self.switch = pendubot_switch()

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        self.switch.reset()
        return self.env.reset(**kwargs)

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        x = self.env.unwrapped.state
        active = self.switch.update(x)
        if active:
            action = self.lqr(x).astype(np.float32)
        obs, r, terminated, truncated, info = self.env.step(action)
        info["lqr_active"] = active
        return obs, r, terminated, truncated, info


def make_train_env(
    env_id: str,
    env_kwargs: dict[str, Any] | None = None,
    upright_bonus: float = 0.0,
    bonus_width: float = 0.1,
    lqr_assist: bool = False,
) -> gym.Env:
    """``gym.make(env_id, **env_kwargs)`` with the action rescaled to ``[-1, 1]``.

    The env must have a ``Box`` action space (physical units); SB3 then sees the
    normalised action its ``tanh`` actor produces. ``upright_bonus > 0`` adds the
    :class:`UprightBonus` reward term, ``lqr_assist`` the :class:`LQRAssist` switch
    (Pendubot only).
    """
    gym.register_envs(nmpc_gym)
    env = gym.make(env_id, **dict(env_kwargs or {}))
    if upright_bonus > 0:
        env = UprightBonus(env, upright_bonus, bonus_width)
    if lqr_assist:
        env = LQRAssist(env)
    if not isinstance(env.action_space, gym.spaces.Box):
        raise TypeError(f"make_train_env: need a Box action space, got {env.action_space}")
    box = env.action_space
    lo = np.full(box.shape, -1.0, dtype=box.dtype)
    return gym.wrappers.RescaleAction(env, lo, -lo)


def _selection_key(ev: SwingUpEvaluation, min_success: float = 1.0) -> tuple[float, ...]:
    viol = ev.max_violation_dq1 + ev.max_violation_dq2
    if ev.success_rate >= min_success - 1e-12:
        return (1.0, -viol, ev.success_rate, ev.mean_return)
    return (0.0, ev.success_rate, -viol, ev.mean_return)


def _sb3_callback_base() -> type:
    from stable_baselines3.common.callbacks import BaseCallback

    return BaseCallback


class SwingUpEvalCallback(_sb3_callback_base()):  # type: ignore[misc]
    """SB3 callback: periodic swing-up evaluation, checkpoints, best model, progress bar.

    Args:
        config: the run configuration (``eval_every``, ``eval_episodes``, ...).
        out: output directory.
        t_start: wall-clock start of the run (``time.perf_counter()``).
    """

    def __init__(self, config: DDPGConfig, out: Path, t_start: float) -> None:
        super().__init__(verbose=0)
        self.config = config
        self.out = out
        self.t_start = t_start
        self.rows: list[dict[str, Any]] = []
        self.best: SwingUpEvaluation | None = None
        self.best_step: int | None = None
        self._eval_env = make_train_env(
            config.env_id, config.env_kwargs, config.upright_bonus, config.bonus_width
        )
        ck = config.eval_every if config.checkpoint_every is None else config.checkpoint_every
        self._ck_every = int(ck)
        self._bar: Any = None

    def _on_training_start(self) -> None:
        if self.config.progress:
            from tqdm.auto import tqdm

            self._bar = tqdm(
                total=self.config.steps,
                desc="ddpg",
                unit="step",
                smoothing=0.05,
                mininterval=1.0,
                dynamic_ncols=True,
            )

    def _on_step(self) -> bool:
        n = self.num_timesteps
        if self._bar is not None:
            self._bar.update(1)
        if self._ck_every and n % self._ck_every == 0:
            (self.out / "checkpoints").mkdir(exist_ok=True)
            self.model.save(self.out / "checkpoints" / f"step_{n}.zip")
        if self.config.eval_every and n % self.config.eval_every == 0:
            self.evaluate()
        return True

    def _on_training_end(self) -> None:
        if not self.rows or self.rows[-1]["step"] != self.num_timesteps:
            self.evaluate()
        if self._bar is not None:
            self._bar.close()
        self._eval_env.close()

    def evaluate(self) -> SwingUpEvaluation:
        """Evaluate the current deterministic policy; save it if it is the best so far."""
        model = self.model
        act = _fast_actor(model)
        ev = evaluate_swingup(act, self._eval_env, self.config.eval_episodes, self.config.eval_seed)
        n = self.num_timesteps
        row = {"step": n, "wall_time": time.perf_counter() - self.t_start, **ev.summary()}
        if self.config.eval_lqr:
            ev_lqr = evaluate_swingup(
                _with_lqr(act, self._eval_env),
                self._eval_env,
                self.config.eval_episodes,
                self.config.eval_seed,
                state_feedback=True,
            )
            row.update({f"lqr_{k}": v for k, v in ev_lqr.summary().items() if k in _LQR_COLUMNS})
            ev = combine_evaluations(ev, ev_lqr, self.config.select_on)
        self.rows.append(row)
        thr = self.config.select_min_success
        if self.best is None or _selection_key(ev, thr) > _selection_key(self.best, thr):
            self.best, self.best_step = ev, n
            model.save(self.out / "best_model.zip")
        if self._bar is not None:
            self._bar.set_postfix(
                success=f"{ev.success_rate:.2f}",
                dq=f"{ev.peak_dq1:.1f}/{ev.peak_dq2:.1f}",
                best=f"{self.best.success_rate:.2f}@{self.best_step}",
            )
        self._write_csv()
        return ev

    def _write_csv(self) -> None:
        keys = list(self.rows[0])
        with open(self.out / "evaluations.csv", "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=keys)
            w.writeheader()
            w.writerows(self.rows)


def combine_evaluations(
    alone: SwingUpEvaluation, lqr: SwingUpEvaluation, select_on: str
) -> SwingUpEvaluation:
    """The evaluation a checkpoint is selected on: ``alone``, ``lqr`` or the worse of ``both``."""
    if select_on == "alone":
        return alone
    if select_on == "lqr":
        return lqr
    if select_on != "both":
        raise ValueError(f"select_on must be one of {SELECT_ON}, got {select_on!r}")
    return dataclasses.replace(
        alone,
        success_rate=min(alone.success_rate, lqr.success_rate),
        max_violation_dq1=max(alone.max_violation_dq1, lqr.max_violation_dq1),
        max_violation_dq2=max(alone.max_violation_dq2, lqr.max_violation_dq2),
        mean_return=min(alone.mean_return, lqr.mean_return),
    )


_LQR_COLUMNS = (
    "success_rate",
    "peak_dq1",
    "peak_dq2",
    "max_violation_dq1",
    "max_violation_dq2",
    "median_swingup_time",
)


def _with_lqr(act: Any, env: gym.Env) -> Any:
    """``act`` (normalised actions on ``env``) switched to the Pendubot LQR near up-up.

    Returns a state-feedback controller in ``env``'s (normalised) action units.
    """
    from nmpc_gym.policies.lqr import SwitchingController, pendubot_lqr
    from nmpc_gym.policies.mlp import PendubotObservation

    base = env.unwrapped
    lo, hi = base.action_space.low.astype(float), base.action_space.high.astype(float)
    lqr = pendubot_lqr(dt=base.dt, model=base.model)

    def lqr_normalised(x: np.ndarray) -> np.ndarray:
        return 2 * (lqr(x) - lo) / (hi - lo) - 1

    obs = PendubotObservation(getattr(base, "VEL_OBS_MAX", 100.0))
    return SwitchingController(act, lqr_normalised, observe=obs)


def _fast_actor(model: Any) -> Any:
    """The deterministic actor of ``model`` as numpy (TD3/DDPG), else ``predict``.

    Same actions as ``predict(obs, deterministic=True)`` (to float rounding) at a
    fraction of the cost, so evaluations take little of the training time.
    """
    from nmpc_gym.policies.mlp import ReferencePolicy

    try:
        return ReferencePolicy.from_sb3(model)
    except (TypeError, ValueError):
        return lambda obs: model.predict(obs, deterministic=True)[0]


def _parent_record(init_from: str | None) -> dict[str, Any] | None:
    """The card (or ``run.json``) of the run that wrote ``init_from``, if it can be found."""
    if init_from is None:
        return None
    p = Path(init_from).resolve()
    for d in (p.parent, p.parent.parent):
        for name in ("policy.json", "run.json"):
            f = d / name
            if f.exists():
                rec = json.loads(f.read_text())
                rec.pop("curve", None)
                return {"file": str(f), **rec}
    return None


def prefill_replay_buffer(model: Any, n_steps: int, noise: float, seed: int = 0) -> None:
    """Add ``n_steps`` transitions of ``model``'s deterministic actor plus Gaussian noise
    (``noise``, normalised units) on ``model.env`` to its replay buffer.

    Terminal observations and time-limit truncations are stored the way SB3 stores them.
    """
    env = model.env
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
        model.replay_buffer.add(obs, next_obs, act, rew, dones, infos)
        obs = new_obs


def anchored_ddpg_class() -> type:
    """SB3 ``DDPG`` whose actor update is anchored to a frozen copy of the initial actor.

    ``model.set_anchor(w)`` freezes the current actor as ``pi_0``; from then on the actor
    loss is ``-Q(s, pi(s)) / mean|Q| + w * mean((pi(s) - pi_0(s))^2)`` (normalising Q as
    TD3+BC does, so ``w`` does not depend on the reward scale). The critic update is
    SB3's. The anchor is not saved; the zip loads with plain ``DDPG.load``.
    """
    import copy

    import torch as th
    import torch.nn.functional as F
    from stable_baselines3 import DDPG
    from stable_baselines3.common.utils import polyak_update

    class AnchoredDDPG(DDPG):
        bc_weight: float = 0.0
        _anchor: Any = None

        def set_anchor(self, weight: float) -> None:
            self.bc_weight = float(weight)
            self._anchor = copy.deepcopy(self.actor).eval()
            for q in self._anchor.parameters():
                q.requires_grad_(False)

        def _excluded_save_params(self) -> list[str]:
            return [*super()._excluded_save_params(), "_anchor"]

        def train(self, gradient_steps: int, batch_size: int = 100) -> None:
            if self._anchor is None:
                return super().train(gradient_steps, batch_size)
            self.policy.set_training_mode(True)
            self._update_learning_rate([self.actor.optimizer, self.critic.optimizer])
            actor_losses, critic_losses = [], []
            for _ in range(gradient_steps):
                self._n_updates += 1
                d = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)
                discounts = d.discounts if d.discounts is not None else self.gamma
                with th.no_grad():
                    noise = d.actions.clone().data.normal_(0, self.target_policy_noise)
                    noise = noise.clamp(-self.target_noise_clip, self.target_noise_clip)
                    na = (self.actor_target(d.next_observations) + noise).clamp(-1, 1)
                    nq = th.cat(self.critic_target(d.next_observations, na), dim=1)
                    nq, _ = th.min(nq, dim=1, keepdim=True)
                    target = d.rewards + (1 - d.dones) * discounts * nq
                qs = self.critic(d.observations, d.actions)
                critic_loss = sum(F.mse_loss(q, target) for q in qs)
                critic_losses.append(float(critic_loss.item()))
                self.critic.optimizer.zero_grad()
                critic_loss.backward()
                self.critic.optimizer.step()
                if self._n_updates % self.policy_delay == 0:
                    pi = self.actor(d.observations)
                    q = self.critic.q1_forward(d.observations, pi)
                    with th.no_grad():
                        pi0 = self._anchor(d.observations)
                        scale = q.abs().mean().clamp_min(1e-6)
                    actor_loss = -q.mean() / scale + self.bc_weight * F.mse_loss(pi, pi0)
                    actor_losses.append(float(actor_loss.item()))
                    self.actor.optimizer.zero_grad()
                    actor_loss.backward()
                    self.actor.optimizer.step()
                    polyak_update(
                        self.critic.parameters(), self.critic_target.parameters(), self.tau
                    )
                    polyak_update(self.actor.parameters(), self.actor_target.parameters(), self.tau)
                    polyak_update(
                        self.critic_batch_norm_stats, self.critic_batch_norm_stats_target, 1.0
                    )
                    polyak_update(
                        self.actor_batch_norm_stats, self.actor_batch_norm_stats_target, 1.0
                    )
            self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
            if actor_losses:
                self.logger.record("train/actor_loss", np.mean(actor_losses))
            self.logger.record("train/critic_loss", np.mean(critic_losses))
            return None

    return AnchoredDDPG


def warm_up_critic(model: Any, n_steps: int, batch_size: int) -> None:
    """``n_steps`` TD updates of ``model``'s critic alone (actor frozen), as SB3's TD3/DDPG
    ``train`` does them, with the critic target soft-updated every step."""
    import torch as th
    import torch.nn.functional as F
    from stable_baselines3.common.utils import polyak_update

    model.policy.set_training_mode(True)
    for _ in range(int(n_steps)):
        d = model.replay_buffer.sample(batch_size, env=model._vec_normalize_env)
        with th.no_grad():
            na = model.actor_target(d.next_observations).clamp(-1, 1)
            nq = th.cat(model.critic_target(d.next_observations, na), dim=1)
            nq, _ = th.min(nq, dim=1, keepdim=True)
            target = d.rewards + (1 - d.dones) * model.gamma * nq
        loss = sum(F.mse_loss(q, target) for q in model.critic(d.observations, d.actions))
        model.critic.optimizer.zero_grad()
        loss.backward()
        model.critic.optimizer.step()
        polyak_update(model.critic.parameters(), model.critic_target.parameters(), model.tau)
    model.policy.set_training_mode(False)


def _versions() -> dict[str, str]:
    import stable_baselines3
    import torch

    return {
        "python": platform.python_version(),
        "nmpc_gym": nmpc_gym.__version__,
        "stable_baselines3": stable_baselines3.__version__,
        "torch": torch.__version__,
        "gymnasium": gym.__version__,
        "numpy": np.__version__,
    }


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
    from stable_baselines3 import DDPG
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.noise import NormalActionNoise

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
    # written first, so even an interrupted run leaves its provenance behind
    (out / "run.json").write_text(
        json.dumps({"command": config.command, "config": asdict(config)}, indent=2) + "\n"
    )
    t0 = time.perf_counter()
    env = Monitor(
        make_train_env(
            config.env_id,
            config.env_kwargs,
            config.upright_bonus,
            config.bonus_width,
            config.lqr_assist,
        )
    )
    env.reset(seed=config.seed)
    env.action_space.seed(config.seed)
    n_act = int(np.prod(env.action_space.shape))
    algo = anchored_ddpg_class() if config.bc_weight > 0 else DDPG
    model = algo(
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
        policy_kwargs={"net_arch": list(config.net)},
        tensorboard_log=config.tensorboard,
        seed=config.seed,
        device="cpu",
        verbose=config.verbose,
    )
    if config.init_from is not None:
        model.set_parameters(config.init_from, exact_match=False, device="cpu")
    if config.fresh_optimizers:
        for part in (model.actor, model.critic):
            part.optimizer = model.policy.optimizer_class(
                part.parameters(), lr=model.lr_schedule(1.0), **model.policy.optimizer_kwargs
            )
    model.policy_delay = int(config.policy_delay)
    if config.bc_weight > 0:
        model.set_anchor(config.bc_weight)
    if config.prefill_steps > 0:
        prefill_replay_buffer(model, config.prefill_steps, config.noise, config.seed)
    if config.critic_warmup > 0:
        warm_up_critic(model, config.critic_warmup, config.batch_size)
    cb = SwingUpEvalCallback(config, out, t0)
    model.learn(total_timesteps=config.steps, callback=cb, progress_bar=False)
    train_time = time.perf_counter() - t0
    model.save(out / "final_model.zip")
    env.close()

    best_path = out / "best_model.zip"
    final_eval: SwingUpEvaluation | None = None
    final_lqr: SwingUpEvaluation | None = None
    if config.final_episodes > 0:
        act = _fast_actor(DDPG.load(best_path, device="cpu"))
        fenv = make_train_env(
            config.env_id, config.env_kwargs, config.upright_bonus, config.bonus_width
        )
        final_eval = evaluate_swingup(act, fenv, config.final_episodes, config.final_seed)
        if config.eval_lqr:
            final_lqr = evaluate_swingup(
                _with_lqr(act, fenv),
                fenv,
                config.final_episodes,
                config.final_seed,
                state_feedback=True,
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
        "command": config.command,
        "seed": config.seed,
        "steps": config.steps,
        "best_step": cb.best_step,
        "hyperparameters": {
            k: v
            for k, v in asdict(config).items()
            if k not in ("out", "command", "progress", "verbose", "tensorboard")
        },
        "init_from": config.init_from,
        "init_from_run": _parent_record(config.init_from),
        "note": config.note,
        "selection_evaluation": cb.best.summary() if cb.best is not None else None,
        "final_evaluation": final_eval.summary() if final_eval is not None else None,
        "final_evaluation_with_lqr": final_lqr.summary() if final_lqr is not None else None,
        "success_criterion": "both wrapped angles within 0.1 rad of up-up held 2 s continuously",
        "train_wall_time_s": train_time,
        "wall_time_s": wall,
        "steps_per_s": config.steps / train_time,
        "versions": _versions(),
        "machine": platform.processor() or platform.machine(),
    }
    base_env.close()
    (out / "policy.json").write_text(json.dumps(card, indent=2) + "\n")
    metrics = {
        **card,
        "curve": cb.rows,
        "final_evaluation_episodes": final_eval.to_dict()["episodes"] if final_eval else None,
        "files": {
            "best_model": str(best_path),
            "final_model": str(out / "final_model.zip"),
            "evaluations": str(out / "evaluations.csv"),
            "card": str(out / "policy.json"),
        },
    }
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    return metrics


def command_line(argv: Sequence[str] | None = None) -> str:
    """The command that started this process (for the policy card)."""
    args = list(sys.argv if argv is None else argv)
    return " ".join(shlex.quote(a) for a in args)
