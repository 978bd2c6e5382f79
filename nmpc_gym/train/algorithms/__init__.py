"""Algorithms of :mod:`nmpc_gym.train`, laid out like stable-baselines3 (one per module)."""

from __future__ import annotations

from nmpc_gym.train.algorithms.anchored_ddpg import AnchoredDDPG

__all__ = ["AnchoredDDPG"]
