"""Policies: LQR at equilibria, LQR switching, and reference policies (any SB3/torch MLP) in numpy.

>>> from nmpc_gym.policies import available_policies, load_policy
>>> "pendubot-ddpg" in available_policies()
True
"""

from __future__ import annotations

from nmpc_gym.policies.adapters import (
    CallablePolicy,
    PolicyMismatch,
    as_policy,
    check_policy,
    observation_for,
)
from nmpc_gym.policies.lqr import (
    LQR,
    HysteresisSwitch,
    SwitchingController,
    wrap_angles,
)
from nmpc_gym.policies.mlp import ReferencePolicy
from nmpc_gym.policies.registry import available_policies, load_policy, policy_card, policy_path

__all__ = [
    "LQR",
    "CallablePolicy",
    "HysteresisSwitch",
    "PolicyMismatch",
    "ReferencePolicy",
    "SwitchingController",
    "as_policy",
    "available_policies",
    "check_policy",
    "load_policy",
    "observation_for",
    "policy_card",
    "policy_path",
    "wrap_angles",
]
