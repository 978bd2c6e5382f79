"""Training-side wrappers: a reward term at the goal and the LQR switch in the loop.

Both read what they need from the robot's preset (:func:`nmpc_gym.presets.preset_for`
of ``env.unwrapped.model``), so they work on any env whose preset provides it and fail
with a ``TypeError`` naming the env otherwise:

* :class:`UprightBonus` needs ``preset.goal_error(x)`` (the Pendubot: the wrapped angles);
* :class:`LQRAssist` needs ``preset.lqr(model, dt)`` and ``preset.switch()``.

Example:
    >>> import gymnasium as gym
    >>> import nmpc_gym
    >>> from nmpc_gym.wrappers.shaping import LQRAssist, UprightBonus
    >>> env = LQRAssist(UprightBonus(gym.make("nmpc_gym/Pendubot-v0"), bonus=1.0))
    >>> _ = env.reset(options={"state": [0.02, -0.01, 0.0, 0.0]})
    >>> *_, info = env.step(env.action_space.sample())
    >>> bool(info["lqr_active"]), round(info["upright_bonus"], 2)
    (True, 0.97)
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np

from nmpc_gym.presets import Preset, preset_for

__all__ = ["LQRAssist", "UprightBonus", "preset_switch"]


def _preset(env: gym.Env, who: str, needs: tuple[str, ...]) -> tuple[Any, Preset]:
    """The model of ``env.unwrapped`` and its preset, checked to provide ``needs``."""
    base = env.unwrapped
    model = getattr(base, "model", None)
    if model is None or not hasattr(base, "state"):
        raise TypeError(
            f"{who} needs an nmpc_gym model env (env.unwrapped.model and .state), "
            f"got {type(base).__name__}"
        )
    preset = preset_for(model)
    missing = [n for n in needs if not callable(getattr(preset, n, None))]
    if missing:
        raise TypeError(
            f"{who}: the preset of {type(base).__name__} ({type(preset).__name__}) has no "
            f"{' / '.join(missing)}"
        )
    return model, preset


def preset_switch(
    preset: Preset, entry: Any = None, exit: Any = None, who: str = "preset_switch"
) -> Any:
    """``preset.switch()`` with its entry box replaced by ``entry`` (half-widths per state
    component) and its exit box by ``exit`` (default: the preset's exit box scaled like the
    entry box, ``exit_0 * entry / entry_0``); the preset's box for ``entry=None``.

    Raises:
        ValueError: for ``exit`` without ``entry``, or boxes the switch rejects (wrong
            length, not ``0 < entry <= exit``), naming ``who``.
    """
    sw = preset.switch()
    if entry is None:
        if exit is not None:
            raise ValueError(f"{who}: a switch exit box needs an entry box")
        return sw
    e = np.asarray(entry, dtype=float).ravel()
    if e.shape != sw.entry.shape:
        raise ValueError(
            f"{who}: switch entry needs {sw.entry.size} half-widths (one per state "
            f"component), got {e.size}"
        )
    x = sw.exit * e / sw.entry if exit is None else np.asarray(exit, dtype=float).ravel()
    try:
        return type(sw)(e, x, sw.x_eq, sw.angle_indices)
    except ValueError as exc:
        raise ValueError(f"{who}: {exc}") from exc


class UprightBonus(gym.RewardWrapper, gym.utils.RecordConstructorArgs):
    """Adds ``bonus * exp(-|e|^2 / (2 width^2))``, ``e = preset.goal_error(state)``, to the reward.

    For the Pendubot ``e`` is the wrapped ``(q1, q2)``, so the term sharpens the reward at
    up-up: the env's ``cos q1 + cos(q1 + q2)`` is flat at the top, and a policy that parks
    at ``q1 = 0.23, q2 = -0.23`` (link 2 vertical) loses only 0.026 per step against
    up-up, too little for the critic to resolve, and misses the 0.1 rad success tolerance
    (observed in training). The term is computed on the state after the step and
    reported as ``info["upright_bonus"]``; the env and its reward stay untouched.

    Args:
        env: an env with ``unwrapped.model`` and ``unwrapped.state`` whose preset has
            ``goal_error(x)``.
        bonus: weight of the term (per step), >= 0.
        width: its width ``w`` [rad], > 0.

    Raises:
        TypeError: if the env or its preset lacks what the term needs.
        ValueError: for ``bonus < 0`` or ``width <= 0``.
    """

    def __init__(self, env: gym.Env, bonus: float = 1.0, width: float = 0.1) -> None:
        if bonus < 0 or width <= 0:
            raise ValueError(f"UprightBonus: need bonus >= 0 and width > 0, got {bonus}, {width}")
        _, self._preset = _preset(env, "UprightBonus", ("goal_error",))
        gym.utils.RecordConstructorArgs.__init__(self, bonus=bonus, width=width)
        gym.RewardWrapper.__init__(self, env)
        self.bonus = float(bonus)
        self.width = float(width)
        self._last = 0.0

    def reward(self, reward: SupportsFloat) -> float:
        e = self._preset.goal_error(self.env.unwrapped.state)
        self._last = self.bonus * float(np.exp(-0.5 * float(e @ e) / self.width**2))
        return float(reward) + self._last

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, r, terminated, truncated, info = super().step(action)
        info["upright_bonus"] = self._last
        return obs, r, terminated, truncated, info


class LQRAssist(gym.ActionWrapper, gym.utils.RecordConstructorArgs):
    """The deployed architecture in training: the preset's LQR near the goal, the agent elsewhere.

    While the state is inside the hysteresis region of ``preset.switch()``, the agent's
    action is replaced by ``preset.lqr(model, env.dt)`` of the state (``info["lqr_active"]``),
    as in the deployed :class:`~nmpc_gym.policies.SwitchingController`; the agent is trained
    for what it does in deployment (for the Pendubot: bringing the links into the
    region around up-up).

    Args:
        env: an env with physical actions (wrap it *before* ``RescaleAction``), an
            ``unwrapped.model``/``.state``/``.dt``, and a preset with ``lqr`` and ``switch``.
        entry, exit: the switch's boxes (default: the preset's, see :func:`preset_switch`).

    The LQR is the preset's for the env's own model (``env.unwrapped.model``: a
    retargeted robot's parameters and torque limit) at the env's period.

    Raises:
        TypeError: if the env or its preset has no LQR / switch.
        ValueError: for switch boxes of the wrong length or not ``0 < entry <= exit``.
    """

    def __init__(self, env: gym.Env, entry: Any = None, exit: Any = None) -> None:
        model, preset = _preset(env, "LQRAssist", ("lqr", "switch"))
        switch = preset_switch(preset, entry, exit, "LQRAssist")
        gym.utils.RecordConstructorArgs.__init__(
            self,
            entry=None if entry is None else [float(v) for v in np.ravel(entry)],
            exit=None if exit is None else [float(v) for v in np.ravel(exit)],
        )
        gym.ActionWrapper.__init__(self, env)
        self.lqr = preset.lqr(model, env.unwrapped.dt)
        self.switch = switch

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        self.switch.reset()
        return self.env.reset(**kwargs)

    def action(self, action: Any) -> Any:
        x = self.env.unwrapped.state
        if self.switch.update(x):
            return self.lqr(x).astype(np.float32)
        return action

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, r, terminated, truncated, info = super().step(action)
        info["lqr_active"] = self.switch.active
        return obs, r, terminated, truncated, info
