"""Gymnasium wrappers: the NMPC safety filter and communication delay."""

from __future__ import annotations

from nmpc_gym.wrappers.delay import CommunicationDelay
from nmpc_gym.wrappers.safety_filter import NMPCSafetyFilter, make_filtered_env

__all__ = ["CommunicationDelay", "NMPCSafetyFilter", "make_filtered_env"]
