"""Gymnasium environments simulating the thesis' robots with their raw dynamics."""

from __future__ import annotations

from nmpc_gym.envs.base import ModelEnv
from nmpc_gym.envs.pendubot import PendubotEnv
from nmpc_gym.envs.quadrotor import CrazyflieEnv, MikroKopterEnv, QuadrotorEnv, helix_reference
from nmpc_gym.envs.registration import ENV_IDS, register_envs

__all__ = [
    "ENV_IDS",
    "CrazyflieEnv",
    "MikroKopterEnv",
    "ModelEnv",
    "PendubotEnv",
    "QuadrotorEnv",
    "helix_reference",
    "register_envs",
]
