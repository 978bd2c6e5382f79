"""Anchored DDPG: SB3's DDPG whose actor can be held near a frozen copy of itself.

Like SB3's ``DDPG(TD3)`` (TD3 with target policy smoothing off and one critic), this is a
:class:`~stable_baselines3.TD3` configured by constructor arguments, with two of its own:

* ``policy_delay``: critic updates per actor and target update (TD3's trick, 1 in DDPG);
* ``bc_weight``: the TD3+BC actor loss (Fujimoto & Gu 2021) with the frozen initial actor
  ``pi_0`` in place of the data's actions,
  ``-Q(s, pi(s)) / mean|Q| + bc_weight * mean((pi(s) - pi_0(s))^2)`` (Q normalised, so the
  weight does not depend on the reward scale), for fine-tuning a policy in a new env
  without forgetting it.

With ``bc_weight=0`` and ``policy_delay=1`` every update is SB3 DDPG's (same maths, same
random numbers). :meth:`train_critic` runs TD updates of the critic alone (re-fitting a
loaded critic to a new env before it steers the actor). The anchor is not saved; a zip
loads with ``AnchoredDDPG.load`` or plain ``DDPG.load``.
"""

from __future__ import annotations

import copy
from typing import Any, TypeVar

import numpy as np
import torch as th
from stable_baselines3 import TD3
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.type_aliases import (
    GymEnv,
    MaybeCallback,
    ReplayBufferSamples,
    Schedule,
)
from stable_baselines3.common.utils import polyak_update
from stable_baselines3.td3.policies import TD3Policy
from torch.nn import functional as F

__all__ = ["AnchoredDDPG"]

SelfAnchoredDDPG = TypeVar("SelfAnchoredDDPG", bound="AnchoredDDPG")


class AnchoredDDPG(TD3):
    """DDPG with delayed policy updates and an actor anchored to its initial weights.

    :param policy: the policy model (``"MlpPolicy"``, ...).
    :param env: the environment to learn from.
    :param learning_rate: Adam learning rate of actor and critic (or a schedule).
    :param buffer_size: replay buffer size.
    :param learning_starts: random-action steps before learning starts.
    :param batch_size: minibatch size.
    :param tau: soft target-update coefficient.
    :param gamma: discount factor.
    :param train_freq: env steps between updates (or ``(n, "step" | "episode")``).
    :param gradient_steps: gradient steps per update.
    :param action_noise: exploration noise.
    :param replay_buffer_class: replay buffer class (default: SB3's choice).
    :param replay_buffer_kwargs: its keyword arguments.
    :param optimize_memory_usage: SB3's memory-efficient replay buffer.
    :param bc_weight: weight of ``mean((pi(s) - pi_0(s))^2)`` in the actor loss, ``pi_0``
        the actor as it is at the first actor update (or set by :meth:`set_anchor`); with
        ``bc_weight > 0`` the Q term is normalised by ``mean|Q|`` (TD3+BC). 0: SB3 DDPG's
        actor loss ``-mean Q``.
    :param policy_delay: critic updates per actor (and target) update.
    :param tensorboard_log: tensorboard log directory.
    :param policy_kwargs: keyword arguments of the policy (one critic unless ``n_critics``).
    :param verbose: verbosity.
    :param seed: seed of the pseudo-random generators.
    :param device: torch device.
    :param _init_setup_model: whether to build the networks now.
    """

    def __init__(
        self,
        policy: str | type[TD3Policy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 1e-3,
        buffer_size: int = 1_000_000,
        learning_starts: int = 100,
        batch_size: int = 256,
        tau: float = 0.005,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 1,
        action_noise: ActionNoise | None = None,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        bc_weight: float = 0.0,
        policy_delay: int = 1,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        if not bc_weight >= 0:
            raise ValueError(f"AnchoredDDPG: bc_weight must be >= 0, got {bc_weight}")
        if int(policy_delay) < 1:
            raise ValueError(f"AnchoredDDPG: policy_delay must be >= 1, got {policy_delay}")
        super().__init__(
            policy=policy,
            env=env,
            learning_rate=learning_rate,
            buffer_size=buffer_size,
            learning_starts=learning_starts,
            batch_size=batch_size,
            tau=tau,
            gamma=gamma,
            train_freq=train_freq,
            gradient_steps=gradient_steps,
            action_noise=action_noise,
            replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=optimize_memory_usage,
            policy_kwargs=policy_kwargs,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            seed=seed,
            # DDPG: no target policy smoothing (the noise is drawn, as in SB3, and clipped to 0)
            policy_delay=int(policy_delay),
            target_noise_clip=0.0,
            target_policy_noise=0.1,
            _init_setup_model=False,
        )
        self.bc_weight = float(bc_weight)
        self.anchor: th.nn.Module | None = None
        # DDPG: one critic
        if "n_critics" not in self.policy_kwargs:
            self.policy_kwargs["n_critics"] = 1
        if _init_setup_model:
            self._setup_model()

    # -------------------------------------------------------------------- anchor
    def set_anchor(self, actor: th.nn.Module | None = None) -> None:
        """Freeze a copy of ``actor`` (default: the current actor) as the anchor ``pi_0``.

        Without a call, the actor as it is at the first actor update (after
        ``set_parameters`` of a fine-tuning run) becomes the anchor when ``bc_weight > 0``.
        """
        anchor = copy.deepcopy(self.actor if actor is None else actor).eval()
        for p in anchor.parameters():
            p.requires_grad_(False)
        self.anchor = anchor

    def reset_optimizers(self) -> None:
        """New optimizers for actor and critic (the policy's class and keywords, learning
        rate ``lr_schedule(1)``), e.g. after :meth:`set_parameters` of a fine-tuning run:
        the loaded Adam moments belong to the old run's gradients."""
        for part in (self.actor, self.critic):
            part.optimizer = self.policy.optimizer_class(
                part.parameters(), lr=self.lr_schedule(1.0), **self.policy.optimizer_kwargs
            )

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "anchor"]

    # -------------------------------------------------------------------- updates
    def td_target(self, data: ReplayBufferSamples) -> th.Tensor:
        """The critic's TD target ``r + (1 - done) * discount * min_i Q'_i(s', pi'(s') + eps)``
        (the target networks; ``eps`` TD3's clipped noise, zero here as in DDPG)."""
        discounts = getattr(data, "discounts", None)
        discounts = self.gamma if discounts is None else discounts
        with th.no_grad():
            noise = data.actions.clone().data.normal_(0, self.target_policy_noise)
            noise = noise.clamp(-self.target_noise_clip, self.target_noise_clip)
            next_actions = (self.actor_target(data.next_observations) + noise).clamp(-1, 1)
            next_q = th.cat(self.critic_target(data.next_observations, next_actions), dim=1)
            next_q, _ = th.min(next_q, dim=1, keepdim=True)
            return data.rewards + (1 - data.dones) * discounts * next_q

    def _critic_step(self, data: ReplayBufferSamples) -> float:
        """One Adam step of the critic(s) on the TD error; returns the loss."""
        target = self.td_target(data)
        current = self.critic(data.observations, data.actions)
        loss = sum(F.mse_loss(q, target) for q in current)
        assert isinstance(loss, th.Tensor)
        self.critic.optimizer.zero_grad()
        loss.backward()
        self.critic.optimizer.step()
        return loss.item()

    def actor_loss(self, observations: th.Tensor) -> th.Tensor:
        """``-mean Q1(s, pi(s))`` (DDPG), or with ``bc_weight > 0`` the anchored TD3+BC loss
        ``-mean Q1 / mean|Q1| + bc_weight * mean((pi(s) - pi_0(s))^2)``."""
        pi = self.actor(observations)
        q = self.critic.q1_forward(observations, pi)
        if self.bc_weight == 0:
            return -q.mean()
        if self.anchor is None:
            self.set_anchor()
        assert self.anchor is not None
        with th.no_grad():
            pi0 = self.anchor(observations)
            scale = q.abs().mean().clamp_min(1e-6)
        return -q.mean() / scale + self.bc_weight * F.mse_loss(pi, pi0)

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        """SB3 TD3's ``train`` with :meth:`td_target` and :meth:`actor_loss`."""
        self.policy.set_training_mode(True)
        self._update_learning_rate([self.actor.optimizer, self.critic.optimizer])
        actor_losses, critic_losses = [], []
        for _ in range(gradient_steps):
            self._n_updates += 1
            data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
            critic_losses.append(self._critic_step(data))
            if self._n_updates % self.policy_delay == 0:
                loss = self.actor_loss(data.observations)
                actor_losses.append(loss.item())
                self.actor.optimizer.zero_grad()
                loss.backward()
                self.actor.optimizer.step()
                polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
                polyak_update(self.actor.parameters(), self.actor_target.parameters(), self.tau)
                # running statistics (batch norm) copied, as SB3 does
                polyak_update(
                    self.critic_batch_norm_stats, self.critic_batch_norm_stats_target, 1.0
                )
                polyak_update(self.actor_batch_norm_stats, self.actor_batch_norm_stats_target, 1.0)
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        if actor_losses:
            self.logger.record("train/actor_loss", np.mean(actor_losses))
        self.logger.record("train/critic_loss", np.mean(critic_losses))

    def train_critic(self, gradient_steps: int, batch_size: int | None = None) -> None:
        """``gradient_steps`` TD updates of the critic alone (actor and actor target frozen),
        the critic target soft-updated after each; the learning rate is left as it is.

        For fine-tuning: after :meth:`set_parameters` and a replay buffer filled in the new
        env, this re-fits the loaded critic before it steers the actor.
        """
        batch_size = self.batch_size if batch_size is None else int(batch_size)
        self.policy.set_training_mode(True)
        for _ in range(int(gradient_steps)):
            data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
            self._critic_step(data)
            polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
        self.policy.set_training_mode(False)

    def learn(
        self: SelfAnchoredDDPG,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "AnchoredDDPG",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfAnchoredDDPG:
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )
