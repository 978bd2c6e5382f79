"""Cart-pole preset: the one module that tells the generic layers how to control it.

:class:`nmpc_gym.presets.Preset` already builds an OCP from the model alone (input
bounds hard, ``state_limits`` soft); a robot's preset only chooses the weights, the
horizon and the slack penalty. Registering it makes :func:`nmpc_gym.presets.preset_for`
(and so ``NMPCSafetyFilter``, ``nmpc_gym.safety.filter_ocp``) use it for every
``CartPole``.
"""

from __future__ import annotations

from typing import Any

from model import CartPole  # examples/cartpole/ is the script's folder (on sys.path)

from nmpc_gym.nmpc import OCP
from nmpc_gym.presets import Preset, register_preset

__all__ = ["CartPolePreset"]


class CartPolePreset(Preset):
    """N = 25 intervals (0.5 s at the env's 20 ms: the cart brakes from ``v_max`` well
    within the horizon); a stiff L2 penalty (``rho = 1e5``) on the track and speed limits."""

    N = 25
    rho = 1e5
    #: stage weights on ``(p, phi, dp, dphi, u)``: the input term dominates, so the
    #: filter changes the proposal as little as the limits allow (an action filter:
    #: the state reference is the held proposal's rollout, far off the track)
    W_STAGE = (1e-2, 1e-2, 1e-2, 1e-2, 10.0)
    W_TERMINAL = (1e-2, 1e-2, 1e-2, 1e-2)

    def ocp(self, model: CartPole, **kw: Any) -> OCP:  # type: ignore[override]
        kw.setdefault("W", list(self.W_STAGE))
        kw.setdefault("W_e", list(self.W_TERMINAL))
        return super().ocp(model, **kw)


register_preset(CartPole, CartPolePreset())
