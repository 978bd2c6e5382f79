"""Gymnasium wrappers: the NMPC safety filter, communication delay, training-side shaping."""

from __future__ import annotations

from nmpc_gym.wrappers.delay import CommunicationDelay
from nmpc_gym.wrappers.safety_filter import NMPCSafetyFilter, make_filtered_env
from nmpc_gym.wrappers.shaping import LQRAssist, UprightBonus

__all__ = [
    "CommunicationDelay",
    "LQRAssist",
    "NMPCSafetyFilter",
    "UprightBonus",
    "make_filtered_env",
]
