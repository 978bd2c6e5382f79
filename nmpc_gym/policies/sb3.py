"""Reading SB3 actors and torch MLPs into plain numpy layers.

Used by :meth:`nmpc_gym.policies.ReferencePolicy.from_sb3` / ``from_zip`` /
``from_torch`` and :func:`nmpc_gym.policies.as_policy`. What SB3's
``predict(observation, deterministic=True)`` computes, per algorithm (SB3 2.x, Box
observation and action spaces, the default ``FlattenExtractor``):

* TD3, DDPG: ``actor.mu(obs)``, ``mu = [Linear, act, ..., Linear, Tanh]``, then
  ``unscale_action`` (``squash_output=True``);
* SAC: ``tanh(actor.mu(actor.latent_pi(obs)))`` (the squashed Gaussian's mode), then
  ``unscale_action``; with gSDE ``mu = [Linear, Hardtanh(-clip_mean, clip_mean)]``;
* PPO, A2C: ``action_net(mlp_extractor.policy_net(obs))`` (the Gaussian's mean; the
  policy net ends in its activation), then ``np.clip`` to the action space
  (``squash_output=False``); with gSDE and ``squash_output=True``: ``tanh`` of it and
  ``unscale_action``.

Observations enter as ``float32`` (``preprocess_obs`` of a Box is ``obs.float()``;
``normalize_images`` only acts on image spaces). ``VecNormalize`` statistics live in
the vec-env wrapper, not in the model, and are not read here.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = [
    "MLPSpec",
    "NotAnMLP",
    "activation_name",
    "hidden_activation",
    "layers_from_state",
    "mlp_from_modules",
    "sb3_spec",
]


class NotAnMLP(ValueError):
    """The network is not a plain MLP (Linear + one of ReLU/Tanh/Identity)."""


@dataclass
class MLPSpec:
    """A plain MLP read from torch: what :class:`~nmpc_gym.policies.ReferencePolicy` takes.

    ``convention`` says how SB3 maps the output to the model's action space:
    ``"squash"`` (``tanh`` in ``[-1, 1]`` rescaled onto the space), ``"clip"`` (the
    raw output clipped to the space), ``"raw"`` (a plain torch module: its output).
    """

    weights: list[tuple[np.ndarray, np.ndarray]]
    activation: str
    output: str  # "tanh" | "identity"
    pre_clip: float | None = None
    convention: str = "raw"
    algorithm: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def obs_dim(self) -> int:
        return int(self.weights[0][0].shape[1])

    @property
    def action_dim(self) -> int:
        return int(self.weights[-1][0].shape[0])


def activation_name(fn: Any) -> str:
    name = getattr(fn, "__name__", type(fn).__name__).lower()
    if name in ("relu", "tanh", "identity"):
        return name
    raise NotAnMLP(
        f"ReferencePolicy: unsupported activation {fn!r}; supported: ReLU, Tanh, Identity"
    )


def _flat_modules(mods: Any) -> list[Any]:
    out = []
    for m in mods:
        name = type(m).__name__
        if name == "Sequential":
            out.extend(_flat_modules(list(m)))
        elif name in ("Flatten", "Identity"):  # no-ops on (batch, features)
            dims = (getattr(m, "start_dim", 1), getattr(m, "end_dim", -1))
            if name == "Flatten" and dims != (1, -1):
                raise NotAnMLP(f"unsupported {m!r}")
            continue
        else:
            out.append(m)
    return out


def mlp_from_modules(mods: Any) -> MLPSpec:
    """Read ``[Linear, act, Linear, act, ..., Linear, (Hardtanh), (Tanh)]`` (nested
    ``Sequential`` s flattened; ``Flatten``/``Identity``/``Dropout`` skipped).

    Raises:
        NotAnMLP: for anything else (mixed or unsupported activations, a final ReLU, ...).
    """
    mods = _flat_modules(mods)
    weights: list[tuple[np.ndarray, np.ndarray]] = []
    acts: list[str] = []
    i = 0
    while i < len(mods):
        m = mods[i]
        if type(m).__name__ != "Linear":
            raise NotAnMLP(f"expected a Linear layer, got {type(m).__name__}")
        W = m.weight.detach().cpu().double().numpy()
        b = np.zeros(W.shape[0]) if m.bias is None else m.bias.detach().cpu().double().numpy()
        weights.append((W, b))
        i += 1
        nxt = type(mods[i]).__name__ if i < len(mods) else None
        if nxt in ("ReLU", "Tanh") and i + 1 < len(mods) and type(mods[i + 1]).__name__ == "Linear":
            acts.append(nxt.lower())
            i += 1
        elif nxt == "Linear":
            acts.append("identity")
        else:
            break
    tail = mods[i:]
    pre_clip = None
    if tail and type(tail[0]).__name__ == "Hardtanh":
        lo, hi = float(tail[0].min_val), float(tail[0].max_val)
        if lo != -hi:
            raise NotAnMLP(f"asymmetric {tail[0]!r}")
        pre_clip = hi
        tail = tail[1:]
    names = [type(m).__name__ for m in tail]
    if names == ["Tanh"]:
        output = "tanh"
    elif names == []:
        output = "identity"
    else:
        raise NotAnMLP(f"unsupported layers after the last Linear: {names}")
    if not weights:
        raise NotAnMLP("no Linear layer")
    if len(set(acts)) > 1:
        raise NotAnMLP(f"mixed hidden activations {acts}")
    return MLPSpec(weights, acts[0] if acts else "identity", output, pre_clip)


def hidden_activation(mu: Any) -> str:
    """Name of the activation between the Linear layers of an SB3 ``mu`` Sequential."""
    spec = mlp_from_modules(list(mu))
    if spec.output != "tanh":
        raise ValueError("ReferencePolicy: the actor must end in tanh (SB3 TD3/DDPG squashing)")
    return spec.activation


def _is_flatten(extractor: Any) -> bool:
    return type(extractor).__name__ == "FlattenExtractor"


def sb3_spec(sb3_model: Any) -> MLPSpec:
    """The deterministic actor of an SB3 model (TD3, DDPG, SAC, PPO, A2C) as an MLP.

    Raises:
        TypeError: for a non-Box action space (the filter needs continuous actions).
        NotAnMLP: when the actor is not a plain MLP on flattened Box observations
            (custom or image feature extractors, unsupported layers): use ``predict``.
    """
    import gymnasium as gym

    policy = getattr(sb3_model, "policy", sb3_model)
    algo = type(sb3_model).__name__
    a_space = getattr(policy, "action_space", None)
    if not isinstance(a_space, gym.spaces.Box):
        raise TypeError(
            f"as_policy: {algo} acts in {a_space}; the safety filter needs a continuous "
            "(Box) action space"
        )
    o_space = getattr(policy, "observation_space", None)
    if not isinstance(o_space, gym.spaces.Box) or len(o_space.shape) != 1:
        raise NotAnMLP(f"observation space {o_space} is not a flat Box")
    actor = getattr(policy, "actor", None)
    if actor is not None and hasattr(actor, "latent_pi"):  # SAC
        if not _is_flatten(actor.features_extractor):
            raise NotAnMLP(f"{algo}: feature extractor {type(actor.features_extractor).__name__}")
        mu = actor.mu
        mu_mods = list(mu) if type(mu).__name__ == "Sequential" else [mu]
        spec = mlp_from_modules([*list(actor.latent_pi), *mu_mods])
        if spec.output != "identity":
            raise NotAnMLP(f"{algo}: unexpected actor head {mu!r}")
        spec.output, spec.convention = "tanh", "squash"
    elif actor is not None and hasattr(actor, "mu"):  # TD3, DDPG
        if not _is_flatten(actor.features_extractor):
            raise NotAnMLP(f"{algo}: feature extractor {type(actor.features_extractor).__name__}")
        spec = mlp_from_modules(list(actor.mu))
        if spec.output != "tanh" or spec.pre_clip is not None:
            raise NotAnMLP(f"{algo}: the actor does not end in tanh")
        spec.convention = "squash"
    elif hasattr(policy, "mlp_extractor") and hasattr(policy, "action_net"):  # PPO, A2C
        fe = getattr(policy, "pi_features_extractor", policy.features_extractor)
        if not _is_flatten(fe):
            raise NotAnMLP(f"{algo}: feature extractor {type(fe).__name__}")
        dist = type(policy.action_dist).__name__
        if dist not in ("DiagGaussianDistribution", "StateDependentNoiseDistribution"):
            raise NotAnMLP(f"{algo}: action distribution {dist}")
        spec = mlp_from_modules([*list(policy.mlp_extractor.policy_net), policy.action_net])
        if spec.output != "identity":
            raise NotAnMLP(f"{algo}: unexpected action net {policy.action_net!r}")
        squash = bool(getattr(policy, "squash_output", False))
        if squash != (getattr(policy.action_dist, "bijector", None) is not None):
            raise NotAnMLP(f"{algo}: squash_output and the distribution disagree")
        spec.output, spec.convention = ("tanh", "squash") if squash else ("identity", "clip")
    else:
        raise NotAnMLP(f"{algo}: no TD3/DDPG/SAC actor or PPO/A2C action net found")
    if spec.obs_dim != int(np.prod(o_space.shape)) or spec.action_dim != int(
        np.prod(a_space.shape)
    ):
        raise NotAnMLP(f"{algo}: network dimensions do not match its spaces")
    spec.algorithm = algo
    return spec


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
