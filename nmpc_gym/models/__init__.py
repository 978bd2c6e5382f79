"""Robot models of thesis chapter 3, each written once in CasADi.

>>> from nmpc_gym.models import Pendubot, Crazyflie, MikroKopter
>>> [m().nx for m in (Pendubot, Crazyflie, MikroKopter)]
[4, 13, 16]
"""

from __future__ import annotations

from nmpc_gym.models.base import Model, erk4
from nmpc_gym.models.pendubot import Pendubot, PendubotParams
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
    "PendubotParams",
    "erk4",
    "euler_to_quat",
    "quat_to_euler",
]
