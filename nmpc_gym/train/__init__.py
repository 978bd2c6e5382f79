"""Training entry points: stable-baselines3 DDPG reference policies.

>>> from nmpc_gym.train import DDPGConfig
>>> DDPGConfig().net
[64, 64]

Run from the shell with ``nmpc-gym train ddpg --help`` (or ``python -m nmpc_gym.train``).
Subcommands: ``ddpg`` (train), ``select`` (re-pick a run's checkpoint by another
criterion, no retraining), ``ship`` (copy a run into ``nmpc_gym/policies/data``), ``plot``.

Laid out like stable-baselines3: :mod:`~nmpc_gym.train.config` (:class:`DDPGConfig`, from
which :mod:`~nmpc_gym.train.cli` is generated), :mod:`~nmpc_gym.train.algorithms`
(:class:`~nmpc_gym.train.algorithms.AnchoredDDPG`, a ``TD3`` subclass),
:mod:`~nmpc_gym.train.callbacks` (evaluation, checkpoints, progress),
:mod:`~nmpc_gym.train.selection` (the checkpoint rule and ``select``),
:mod:`~nmpc_gym.train.ddpg` (:func:`train_ddpg` and the card), the shaping wrappers in
:mod:`nmpc_gym.wrappers.shaping`.

How the shipped Pendubot policies were made (the exact commands, seeds and
figures are in their cards, ``nmpc_gym.policies.policy_card(name)``):

1. from scratch, no shaping: swings up within ~70k steps but parks near
   ``q1 = 0.23, q2 = -0.23`` -- the env reward is flat at the top;
2. fine-tune with :class:`UprightBonus`: ``pendubot-ddpg-unshaped`` (fast swing-up,
   ~0.9 s, far beyond the chapter-4 velocity limits);
3. fine-tune with ``limit_penalty`` and the LQR switch in the loop
   (:class:`LQRAssist`), then ``select --select-on both``: ``pendubot-ddpg``;
4. fine-tune ``pendubot-ddpg-unshaped`` from starts over the whole state space
   (``reset_distribution="uniform"``, ``reward="normalized"``): ``pendubot-ddpg-global``
   (``nmpc-gym train hold`` measures that it stays up).

Another Pendubot: ``--params FILE|JSON`` (merged into ``env_kwargs["params"]``); the
README's retargeting table gives the commands and figures.

From scratch with ``limit_penalty`` DDPG settles in the up-down posture (link 1 up,
link 2 hanging); a large penalty (3) on a swing-up policy does the same.
"""

from __future__ import annotations

from nmpc_gym.evaluation import (
    EpisodeResult,
    SwingUpEvaluation,
    evaluate_swingup,
    swingup_metrics,
)
from nmpc_gym.train.algorithms import AnchoredDDPG
from nmpc_gym.train.callbacks import SwingUpEvalCallback
from nmpc_gym.train.config import DDPGConfig
from nmpc_gym.train.ddpg import train_ddpg
from nmpc_gym.train.env_util import make_train_env
from nmpc_gym.train.selection import combine_evaluations, reselect, selection_key
from nmpc_gym.wrappers.shaping import LQRAssist, UprightBonus

__all__ = [
    "AnchoredDDPG",
    "DDPGConfig",
    "EpisodeResult",
    "LQRAssist",
    "SwingUpEvalCallback",
    "SwingUpEvaluation",
    "UprightBonus",
    "combine_evaluations",
    "evaluate_swingup",
    "make_train_env",
    "reselect",
    "selection_key",
    "swingup_metrics",
    "train_ddpg",
]
