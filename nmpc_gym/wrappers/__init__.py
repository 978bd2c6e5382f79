"""Gymnasium wrappers: the NMPC safety filter (and, with ch. 5, communication delay)."""

from __future__ import annotations

from nmpc_gym.wrappers.safety_filter import NMPCSafetyFilter, default_ocp

__all__ = ["NMPCSafetyFilter", "default_ocp"]
