"""Gymnasium environments simulating the thesis' robots with their raw dynamics."""

from __future__ import annotations

from nmpc_gym.envs.base import ModelEnv
from nmpc_gym.envs.pendubot import PendubotEnv
from nmpc_gym.envs.quadrotor import CrazyflieEnv, MikroKopterEnv, QuadrotorEnv, helix_reference

__all__ = [
    "CrazyflieEnv",
    "MikroKopterEnv",
    "ModelEnv",
    "PendubotEnv",
    "QuadrotorEnv",
    "helix_reference",
]
