"""Robot models of thesis chapter 3, each written once in CasADi.

>>> from nmpc_gym.models import Pendubot, Crazyflie, MikroKopter
>>> [m().nx for m in (Pendubot, Crazyflie, MikroKopter)]
[4, 13, 16]
"""

from __future__ import annotations

from nmpc_gym.models.base import Model, StateLimits, erk4, wrap_angle
from nmpc_gym.models.pendubot import Pendubot, PendubotObservation, PendubotParams
from nmpc_gym.models.quadrotor import (
    Crazyflie,
    CrazyflieParams,
    MikroKopter,
    MikroKopterParams,
    euler_to_quat,
    quat_to_euler,
)

__all__ = [
    "Crazyflie",
    "CrazyflieParams",
    "MikroKopter",
    "MikroKopterParams",
    "Model",
    "Pendubot",
    "PendubotObservation",
    "PendubotParams",
    "StateLimits",
    "erk4",
    "euler_to_quat",
    "quat_to_euler",
    "wrap_angle",
]
