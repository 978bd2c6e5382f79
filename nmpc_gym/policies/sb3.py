"""Reading SB3 TD3/DDPG actors into plain numpy layers (no SB3 model built).

Used by :meth:`nmpc_gym.policies.ReferencePolicy.from_sb3` / ``from_zip``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["activation_name", "hidden_activation", "layers_from_state"]


def activation_name(fn: Any) -> str:
    name = getattr(fn, "__name__", type(fn).__name__).lower()
    if name in ("relu", "tanh", "identity"):
        return name
    raise ValueError(
        f"ReferencePolicy: unsupported activation {fn!r}; supported: ReLU, Tanh, Identity"
    )


def hidden_activation(mu: Any) -> str:
    """Name of the activation between the Linear layers of an SB3 ``mu`` Sequential."""
    mods = list(mu)
    if type(mods[-1]).__name__ != "Tanh":
        raise ValueError("ReferencePolicy: the actor must end in tanh (SB3 TD3/DDPG squashing)")
    hidden = [type(m) for m in mods[:-1] if type(m).__name__ != "Linear"]
    if not hidden:
        return "identity"
    if len(set(hidden)) != 1:
        raise ValueError(f"ReferencePolicy: mixed hidden activations {hidden}")
    return activation_name(hidden[0])


def layers_from_state(
    state: dict[str, np.ndarray], prefix: str
) -> list[tuple[np.ndarray, np.ndarray]]:
    idx = sorted(
        {
            int(k[len(prefix) :].split(".")[0])
            for k in state
            if k.startswith(prefix) and k.endswith(".weight")
        }
    )
    if not idx:
        raise ValueError("ReferencePolicy: no Linear layers found in the actor state")
    return [(state[f"{prefix}{i}.weight"], state[f"{prefix}{i}.bias"]) for i in idx]
