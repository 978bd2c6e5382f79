"""Gymnasium wrapper: the pilot's command in, the mixed-initiative NMPC in between (ch. 7).

:class:`MixedInitiativeWrapper` turns a MikroKopter env whose actions are rotor torques
(e.g. :class:`~nmpc_gym.envs.arena.MikroKopterArenaEnv`) into one whose action is the
pilot's command; every step runs :class:`~nmpc_gym.presets.mixed_initiative.MixedInitiative`
(PH index, blended OCP (7.2), one RTI) and applies its torques.

>>> import gymnasium as gym
>>> import nmpc_gym
>>> env = gym.make("nmpc_gym/MikroKopterMixedInitiative-v0", codegen=False, deadline=False)
>>> obs, info = env.reset(seed=0)
>>> hover = env.get_wrapper_attr("mi").hover_command().astype("float32")
>>> obs, r, term, trunc, info = env.step(hover)
>>> info["lambda"], info["mi_status"], bool(info["ball_violation"] == 0.0)
(0.5, 'success', True)
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from nmpc_gym.models.quadrotor import MikroKopter
from nmpc_gym.presets.mixed_initiative import (
    MixedInitiative,
    MixedInitiativeParams,
    pilot_reference,
)

__all__ = ["MixedInitiativeWrapper", "make_mixed_initiative_env"]


class MixedInitiativeWrapper(gym.Wrapper):
    """Mixed-initiative control of a MikroKopter env: action = the pilot's command.

    Args:
        env: an env on :class:`~nmpc_gym.models.MikroKopter` with torque actions and a
            position reference (``unwrapped.reference_at(t)``), e.g. ``MikroKopterArena-v0``.
        params: :class:`~nmpc_gym.presets.mixed_initiative.MixedInitiativeParams` (Table 7.1).
        command: ``"joystick"``: ``(phi_h [rad], theta_h [rad], F_z,h [N])`` mapped by
            Remark 3; ``"rotors"``: ``(phi_h, theta_h, Omega_h,1..4 [kHz])`` as in (7.10).
        max_tilt: the command's roll / pitch range [rad] (the action space).
        **solver_options: for :class:`~nmpc_gym.nmpc.RTISolver` (``codegen``, ...).

    Action space: ``Box`` of the command (thrust ``0 .. 4 C_T omega_max^2``, rotor speeds
    ``0 .. omega_max`` from the model); out-of-range commands are clipped
    (``info["command_clipped"]``). Observation: the env's. The solve time is not in
    ``info`` (a step is then deterministic, as ``check_env`` demands): read it from
    ``wrapper.mi.last.time_us`` (the last :class:`~nmpc_gym.presets.mixed_initiative.MIStep`).
    With the deadline rule (default) a solve that takes longer than the period falls back,
    so episodes are reproducible only as far as the machine's timing is; ``deadline=False``
    makes them bit-reproducible.

    Info (on top of the env's): ``lambda`` (the PH index of the step), ``d_res`` (7.5;
    ``None`` before a previous solution exists),
    ``distance_to_reference`` [m], ``ball_violation`` (``max(d - r, 0)`` [m]),
    ``mi_status``, ``mi_fallback``, ``nu_ref`` (the pilot's ``nu^r``),
    ``nu_cmd`` (the MI NMPC's command, its stage-1 ``nu``), ``pilot_command``.
    """

    def __init__(
        self,
        env: gym.Env,
        params: MixedInitiativeParams | None = None,
        command: str = "joystick",
        max_tilt: float = 0.6,
        **solver_options: Any,
    ) -> None:
        super().__init__(env)
        base = env.unwrapped
        model = getattr(base, "model", None)
        if not isinstance(model, MikroKopter):
            raise TypeError(
                f"MixedInitiativeWrapper: needs a MikroKopter env, got model {type(model).__name__}"
            )
        if not isinstance(env.action_space, spaces.Box) or env.action_space.shape != (4,):
            raise TypeError(
                f"MixedInitiativeWrapper: needs torque actions Box((4,)), got {env.action_space}"
            )
        if command not in ("joystick", "rotors"):
            raise ValueError(
                f"MixedInitiativeWrapper: command must be 'joystick' or 'rotors', got {command!r}"
            )
        if not (isinstance(max_tilt, int | float) and 0 < max_tilt < math.pi / 2):
            raise ValueError(
                f"MixedInitiativeWrapper: max_tilt must be in (0, pi/2), got {max_tilt!r}"
            )
        self.command = command
        p = model.params
        om = float(p.omega_max)
        if command == "joystick":
            lo = np.array([-max_tilt, -max_tilt, 0.0])
            hi = np.array([max_tilt, max_tilt, 4 * p.C_T * om * om])
        else:
            lo = np.array([-max_tilt, -max_tilt, 0.0, 0.0, 0.0, 0.0])
            hi = np.array([max_tilt, max_tilt, om, om, om, om])
        self.action_space = spaces.Box(lo.astype(np.float32), hi.astype(np.float32))
        self._lo, self._hi = (
            self.action_space.low.astype(float),
            self.action_space.high.astype(float),
        )
        self.mi = MixedInitiative(base.reference_at, base.dt, model=model, params=params,
                                  **solver_options)  # fmt: skip
        self.params = self.mi.params
        if hasattr(base, "ball_radius"):
            base.ball_radius = self.params.r

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        self.mi.reset(info["state"])
        info = dict(info)
        info.update(self._mi_info(info, None, None))
        return obs, info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != self._lo.shape or not np.all(np.isfinite(a)):
            raise ValueError(
                f"MixedInitiativeWrapper.step: the command must be {self._lo.size} finite numbers "
                f"({self.command}), got {action!r}"
            )
        cmd = np.clip(a, self._lo, self._hi)
        base = self.env.unwrapped
        nu = pilot_reference(cmd, base.model) if self.command == "joystick" else cmd
        x, t = base.state, base.time
        s = self.mi.step(x, t, nu)
        obs, r, term, trunc, info = self.env.step(s.u)
        info = dict(info)
        info.update(self._mi_info(info, s, cmd))
        info["command_clipped"] = bool(np.any(cmd != a))
        return obs, r, term, trunc, info

    def _mi_info(self, info: dict[str, Any], s: Any, cmd: Any) -> dict[str, Any]:
        x = info["state"]
        ref = np.asarray(info.get("reference", self.env.unwrapped.reference_at(info["time"])))
        d = float(np.linalg.norm(x[0:3] - ref))
        out = {
            "lambda": float(self.mi.lam) if s is None else s.lam,
            "distance_to_reference": d,
            "ball_violation": max(d - self.params.r, 0.0),
            "mi_status": "none" if s is None else s.status,
            "mi_fallback": False if s is None else s.fallback,
        }
        if s is not None:  # step only (reset has no solve and no command)
            out["d_res"] = None if math.isnan(s.d_res) else s.d_res
            out["nu_ref"] = s.nu_ref
            out["nu_cmd"] = s.nu_cmd
            out["pilot_command"] = cmd
        return out


def make_mixed_initiative_env(
    env_id: str = "nmpc_gym/MikroKopterArena-v0",
    env_kwargs: dict[str, Any] | None = None,
    params: MixedInitiativeParams | dict[str, Any] | None = None,
    command: str = "joystick",
    render_mode: str | None = None,
    **solver_options: Any,
) -> MixedInitiativeWrapper:
    """Entry point of ``nmpc_gym/MikroKopterMixedInitiative-v0``: ``env_id`` (without its time
    limit: ``gym.make`` of the wrapped id adds its own) behind :class:`MixedInitiativeWrapper`.
    ``params`` may be a mapping of :class:`MixedInitiativeParams` fields."""
    if isinstance(params, dict):
        params = MixedInitiativeParams(**params)
    kw = dict(env_kwargs or {})
    if render_mode is not None:
        kw["render_mode"] = render_mode
    env = gym.make(env_id, disable_env_checker=True, **kw).unwrapped
    return MixedInitiativeWrapper(env, params=params, command=command, **solver_options)
