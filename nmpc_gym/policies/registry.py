"""Shipped reference policies: ``load_policy(name)``.

Every policy is a stable-baselines3 zip in ``nmpc_gym/policies/data/`` with a
``<name>.json`` card next to it, written by ``python -m nmpc_gym.train`` (command,
seed, steps, hyper-parameters, evaluation figures, wall time). The registry is the
set of names with both files present, so it never lists what is not shipped.
"""

from __future__ import annotations

import difflib
import json
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any

import gymnasium as gym

from nmpc_gym.models.base import Model
from nmpc_gym.policies.adapters import PolicyMismatch, _base_env_id, observation_for
from nmpc_gym.policies.mlp import ReferencePolicy

__all__ = [
    "DATA_DIR",
    "available_policies",
    "card_model_class",
    "load_policy",
    "policy_card",
    "policy_path",
]

#: Directory of the shipped zips and cards.
DATA_DIR = Path(str(resources.files("nmpc_gym.policies") / "data"))

#: One-line descriptions of the names the package ships (shown by ``available_policies``).
DESCRIPTIONS = {
    "pendubot-ddpg": (
        "Pendubot swing-up and balance, trained with the velocity-limit penalty (ch. 4 reference)"
    ),
    "pendubot-ddpg-unshaped": (
        "Pendubot swing-up without the velocity-limit penalty (fast, violates the |dq| limits)"
    ),
    "pendubot-ddpg-global": (
        "Pendubot swing-up and hold from any state (starts uniform over the angles and "
        "|dq| <= dq_max); fast, violates the |dq| limits"
    ),
    "pendubot-ddpg-filtered": (
        "Pendubot swing-up fine-tuned *through* the NMPC safety filter "
        "(nmpc_gym/PendubotFilteredShort-v0); acts as the filter's proposal"
    ),
}


def available_policies() -> dict[str, str]:
    """``name -> description`` of every shipped policy (zip and card present)."""
    out = {}
    for zp in sorted(DATA_DIR.glob("*.zip")):
        if zp.with_suffix(".json").exists():
            out[zp.stem] = DESCRIPTIONS.get(zp.stem, "")
    return out


def _check_name(name: str) -> None:
    names = list(available_policies())
    if name not in names:
        close = difflib.get_close_matches(name, names, n=1)
        hint = f" Did you mean {close[0]!r}?" if close else ""
        raise ValueError(
            f"unknown policy {name!r}; available: {', '.join(names) or '(none shipped)'}.{hint}"
        )


def policy_path(name: str) -> Path:
    """Path of the shipped zip of ``name``."""
    _check_name(name)
    return DATA_DIR / f"{name}.zip"


def policy_card(name: str) -> dict[str, Any]:
    """The training card of ``name`` (command, seed, steps, evaluation figures...)."""
    _check_name(name)
    return json.loads((DATA_DIR / f"{name}.json").read_text())


@lru_cache(maxsize=8)
def _default_model(env_id: str, env_kwargs_json: str) -> Model:
    import nmpc_gym

    gym.register_envs(nmpc_gym)
    # a filtered id: its base env (no safety filter built, nothing compiled)
    env = gym.make(_base_env_id(env_id), **json.loads(env_kwargs_json))
    try:
        return env.unwrapped.model
    finally:
        env.close()


def card_model_class(card: dict[str, Any]) -> type[Model] | None:
    """The model class of the env a card's policy was trained on (``None`` if unknown)."""
    env_id = card.get("env_id")
    if not env_id:
        return None
    try:
        return type(_default_model(env_id, "{}"))
    except gym.error.Error:
        return None


def load_policy(name: str, model: Model | None = None, codegen: bool = True) -> ReferencePolicy:
    """Load a shipped reference policy as a numpy :class:`ReferencePolicy`.

    Args:
        name: registry name, e.g. ``"pendubot-ddpg"`` (see :func:`available_policies`),
            or a training run directory (``policy.json`` + ``best_model.zip``, written by
            ``nmpc-gym train ddpg``; e.g. a policy retrained with ``--params`` for another
            robot: its card's ``env_kwargs`` rebuild that robot and its torque range).
        model: dynamics for rollouts (default: the nominal model of the env the
            policy was trained on); must be of that env's model class.
        codegen: allow compiling the rollout to C (see :class:`ReferencePolicy`).

    Returns:
        The policy: ``pi(obs)`` gives the physical action (N m for the Pendubot),
        ``pi.observe(x)`` maps a raw state to the env observation, ``pi.rollout``
        rolls it out on the model, ``pi.card`` holds the training record.

    Raises:
        ValueError: for an unknown name (the message lists the available ones).
        PolicyMismatch: (a ``ValueError``) for a ``model`` of another robot.
    """
    run = Path(name)
    if (run / "policy.json").is_file() and (run / "best_model.zip").is_file():
        # a training run directory (e.g. a retargeted robot's, not shipped)
        card = json.loads((run / "policy.json").read_text())
        zip_path = run / "best_model.zip"
    else:
        card = policy_card(name)
        zip_path = DATA_DIR / f"{name}.zip"
    env_id = card["env_id"]
    if model is not None:
        trained = card_model_class(card)
        if trained is not None and type(model) is not trained:
            raise PolicyMismatch(
                f"load_policy: policy {name!r} was trained on {env_id} (model "
                f"{trained.__name__}); the model given is {type(model).__name__}"
            )
    model = (
        model
        if model is not None
        else _default_model(env_id, json.dumps(card.get("env_kwargs", {}), sort_keys=True))
    )
    return ReferencePolicy.from_zip(
        str(zip_path),
        action_low=card["action_low"],
        action_high=card["action_high"],
        observe=observation_for(env_id),
        model=model,
        dt=card.get("dt"),
        name=name,
        card=card,
        codegen=codegen,
    )
