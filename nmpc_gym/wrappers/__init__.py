"""Gymnasium wrappers: the NMPC safety filter (and, with ch. 5, communication delay)."""

from __future__ import annotations

from nmpc_gym.wrappers.delay import CommunicationDelay
from nmpc_gym.wrappers.safety_filter import (
    PENDUBOT_FILTERED_DEFAULTS,
    NMPCSafetyFilter,
    default_ocp,
    make_filtered_pendubot,
)

__all__ = [
    "PENDUBOT_FILTERED_DEFAULTS",
    "CommunicationDelay",
    "NMPCSafetyFilter",
    "default_ocp",
    "make_filtered_pendubot",
]
