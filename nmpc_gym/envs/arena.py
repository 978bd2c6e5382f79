"""The MikroKopter in an arena with obstacles along a helical reference (thesis ch. 7).

Sec. 7.5.1: "An offline planner provides a Cartesian helical trajectory that avoids
collisions with existing obstacles". The thesis gives no numbers for the arena, the
obstacles or the helix; ours are in ``nmpc_gym/envs/data/mikrokopter_arena.json``
(made by :func:`build_arena_scene`, checked by a test):

* arena ``|x|, |y| <= 2.5 m``, ``0 <= z <= 3 m``;
* helix about the vertical axis through ``(0, 0)``: radius 1.2 m, from 0.6 m to 1.8 m
  in 1.25 turns, 16 s per turn (0.47 m/s along the curve); it starts and ends at rest: the
  angular rate ramps up and down with smoothsteps over 2 s; 22 s in all, sampled every
  15 ms (the env's period). (A 10 s turn, 0.75 m/s, made the MI NMPC lag ~8 cm behind: the
  extra outputs (7.11) pull ``v_b`` to the zero reference (7.12), "no aerobatics");
* eight static spheres of radius 0.25 m hugging the helix, four inside it and four
  outside, at the helix' height: each one's surface is 0.6 m from the reference, so the
  vehicle sphere (0.35 m: the 0.23 m arm plus a 10-inch propeller's radius) collides
  only if it leaves the reference by more than 0.25 m, i.e. beyond the safe ball of
  Table 7.1 (``r = 0.175 m``) plus 7.5 cm.

:class:`MikroKopterArenaEnv` (``nmpc_gym/MikroKopterArena-v0``) is the raw MikroKopter
env (:class:`~nmpc_gym.envs.quadrotor.MikroKopterEnv`, torques as actions) with that
reference and the spheres; the pilot-command env with the mixed-initiative controller
is :func:`nmpc_gym.wrappers.mixed_initiative.make_mixed_initiative_env`
(``nmpc_gym/MikroKopterMixedInitiative-v0``).

>>> import gymnasium as gym
>>> import nmpc_gym
>>> env = gym.make("nmpc_gym/MikroKopterArena-v0")
>>> obs, info = env.reset(seed=0)
>>> info["obstacles"]["centre"].shape, info["collision"], round(info["min_clearance"], 2)
((8, 3), False, 0.31)
"""

from __future__ import annotations

import json
import math
from importlib import resources
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from nmpc_gym.envs.quadrotor import MikroKopterEnv
from nmpc_gym.obstacles import ObstacleSet

__all__ = ["ARENA_FILE", "MikroKopterArenaEnv", "build_arena_scene", "load_arena_scene"]

#: The packaged scene.
ARENA_FILE = "mikrokopter_arena.json"


def _smoothstep(x: np.ndarray) -> np.ndarray:
    """``3x^2 - 2x^3`` on ``[0, 1]`` (0 below, 1 above)."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def build_arena_scene(
    dt: float | None = None,
    radius: float = 1.2,
    z0: float = 0.6,
    z1: float = 1.8,
    turns: float = 1.25,
    period: float = 16.0,
    t_ramp: float = 2.0,
    start_angle: float = -math.pi / 2,
    sphere_radius: float = 0.25,
    surface_gap: float = 0.6,
    vehicle_radius: float = 0.35,
) -> dict[str, Any]:
    """The scene of the packaged file (see the module docstring), as JSON-ready data.

    The helix angle is ``start_angle`` plus the integral of an angular rate ``2 pi / period``
    shaped by smoothstep ramps up (from rest at ``t = 0``) and down (to rest at the end),
    the height linear in the angle; the sampled reference ends after ``turns`` turns,
    sampled every ``dt`` (default: the MikroKopter env's period).
    """
    dt = MikroKopterEnv.DEFAULT_DT if dt is None else dt
    w = 2 * math.pi / period
    total_angle = 2 * math.pi * turns
    t_end = t_ramp + total_angle / w  # each smoothstep ramp loses t_ramp / 2
    n = math.ceil(t_end / dt) + 1
    t = dt * np.arange(n)
    # angular rate: smoothstep up over t_ramp, constant, smoothstep down to rest at t_end
    rate = w * _smoothstep(t / t_ramp) * _smoothstep((t_end - t) / t_ramp)
    s = np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * dt)])
    s *= total_angle / s[-1]  # exactly `turns` turns
    a = start_angle + s
    z = z0 + (z1 - z0) * s / total_angle
    p = np.stack([radius * np.cos(a), radius * np.sin(a), z], axis=1)
    # spheres: alternately inside / outside the helix at evenly spread angles
    centres = []
    for j in range(8):
        frac = (j + 0.5) / 8
        aj = start_angle + total_angle * frac
        zj = z0 + (z1 - z0) * frac
        off = sphere_radius + surface_gap
        rj = radius - off if j % 2 == 0 else radius + off
        centres.append([rj * math.cos(aj), rj * math.sin(aj), zj])
    return {
        "description": (
            "MikroKopter mixed-initiative arena (nmpc_gym, thesis ch. 7): helical reference "
            "among static spheres; made by nmpc_gym.envs.arena.build_arena_scene"
        ),
        "arena": [[-2.5, 2.5], [-2.5, 2.5], [0.0, 3.0]],
        "vehicle_radius": vehicle_radius,
        "helix": {
            "radius": radius,
            "z0": z0,
            "z1": z1,
            "turns": turns,
            "period": period,
            "t_ramp": t_ramp,
            "start_angle": start_angle,
            "center": [0.0, 0.0],
        },
        "spheres": {"centres": centres, "radii": [sphere_radius] * len(centres)},
        "reference": {"dt": dt, "p": np.round(p, 9).tolist()},
    }


def load_arena_scene(path: str | Path | None = None) -> dict[str, Any]:
    """The scene in ``path`` (default: the packaged :data:`ARENA_FILE`), validated.

    Raises:
        ValueError: a missing key or a malformed entry (naming it).
    """
    if path is None:
        text = resources.files("nmpc_gym.envs").joinpath("data", ARENA_FILE).read_text()
    else:
        text = Path(path).read_text()
    scene = json.loads(text)
    try:
        ref = np.asarray(scene["reference"]["p"], dtype=float)
        dt = float(scene["reference"]["dt"])
        centres = np.asarray(scene["spheres"]["centres"], dtype=float).reshape(-1, 3)
        radii = np.broadcast_to(np.asarray(scene["spheres"]["radii"], float), (len(centres),))
        arena = np.asarray(scene["arena"], dtype=float)
        vr = float(scene["vehicle_radius"])
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(
            f"arena scene {path or ARENA_FILE}: expected keys arena, vehicle_radius, "
            f"spheres {{centres, radii}}, reference {{dt, p}}: {exc}"
        ) from exc
    if ref.ndim != 2 or ref.shape[1] != 3 or len(ref) < 2 or not np.all(np.isfinite(ref)):
        raise ValueError(f"arena scene: reference.p must be finite (T, 3), got {ref.shape}")
    if not (dt > 0 and vr >= 0 and np.all(radii > 0) and arena.shape == (3, 2)):
        raise ValueError("arena scene: need dt > 0, vehicle_radius >= 0, radii > 0, arena (3, 2)")
    scene["_arrays"] = (ref, dt, centres, radii.copy(), arena, vr)
    return scene


class MikroKopterArenaEnv(MikroKopterEnv):
    """Fly the MikroKopter along the helical reference of the ch.-7 arena, among spheres.

    ## Description
    :class:`~nmpc_gym.envs.quadrotor.MikroKopterEnv` (raw dynamics (3.35), torques as
    actions, 15 ms period) with the scene of :func:`load_arena_scene` (module docstring):
    the reference is the sampled helix, the start its first sample, the arena and the
    static spheres those of the file. The env only simulates; avoidance is the
    controller's job (:mod:`nmpc_gym.wrappers.mixed_initiative`).

    ## Action Space, Observation Space, Rewards, Starting State
    As ``MikroKopterEnv`` (the observation holds the position error to the reference;
    the obstacles are in ``info``). A collision costs ``collision_penalty``.

    ## Episode End
    As ``MikroKopterEnv``, plus ``info["crash"] == "collision"``: the vehicle sphere
    (``vehicle_radius``, 0.35 m) touches a sphere, tested on the closest approach of the
    straight segment between two samples (not only at the samples). Truncated at the
    reference's end (``max_episode_steps`` at registration: 1467 steps, 22 s).

    ## Arguments
    ``scene`` (a path to a scene file, default the packaged one), ``vehicle_radius``
    (default the file's), ``collision_penalty`` (default ``crash_penalty``), and those of
    ``MikroKopterEnv`` except ``reference``, ``start``, ``arena`` (from the scene).

    ## Info
    Those of ``MikroKopterEnv`` and, as the Crazyflie obstacle envs: ``obstacles`` (dict of
    the :class:`~nmpc_gym.obstacles.ObstacleSet` fields), ``obstacle_distance`` (``(M,)``
    centre distances [m]), ``clearance`` (surface gaps, negative = collision),
    ``min_obstacle_distance``, ``min_clearance``, ``step_min_clearance`` (closest within
    the last period), ``collision`` (bool).

    ## Version History
    * v0: initial version.
    """

    #: Radius [m] of the safe ball drawn around the reference by ``render()`` (``None``:
    #: none); the mixed-initiative wrapper sets it to its ``r``.
    ball_radius: float | None = None
    #: PH index drawn as a bar by ``render()`` (``None``: none) and a status line.
    hud_lambda: float | None = None
    hud_text: str = ""
    RENDER_PANEL: ClassVar[int] = 400

    def __init__(
        self,
        *,
        scene: str | Path | None = None,
        vehicle_radius: float | None = None,
        collision_penalty: float | None = None,
        **kwargs: Any,
    ) -> None:
        name = type(self).__name__
        for key in ("reference", "start", "arena", "reference_dt"):
            if key in kwargs:
                raise ValueError(f"{name}: {key!r} comes from the scene file, not an argument")
        self.scene_data = load_arena_scene(scene)
        ref, dt_ref, centres, radii, arena, vr = self.scene_data.pop("_arrays")
        kwargs.setdefault("init_noise", 0.0)
        super().__init__(
            reference=ref, reference_dt=dt_ref, start=tuple(ref[0]), arena=arena, **kwargs
        )
        vr = vr if vehicle_radius is None else float(vehicle_radius)
        if not (math.isfinite(vr) and vr >= 0):
            raise ValueError(f"{name}: vehicle_radius must be finite and >= 0, got {vr!r}")
        self.vehicle_radius = vr
        cp = self.crash_penalty if collision_penalty is None else float(collision_penalty)
        if not (math.isfinite(cp) and cp >= 0):
            raise ValueError(f"{name}: collision_penalty must be finite and >= 0, got {cp!r}")
        self.collision_penalty = cp
        self.reference_samples = ref
        self.duration = dt_ref * (len(ref) - 1)
        self._obs_set = ObstacleSet(centres, np.zeros_like(centres), radii)
        self._dist = np.full(len(centres), np.inf)
        self._step_min = self._dist.copy()

    @property
    def obstacles(self) -> ObstacleSet:
        """The spheres (a copy)."""
        o = self._obs_set
        return ObstacleSet(o.centre.copy(), o.velocity.copy(), o.radius.copy())

    # ---------------------------------------------------------------- hooks
    def on_reset(self, options: dict[str, Any]) -> None:
        # distances first: the base class' crash test at reset reads them
        self._dist = np.linalg.norm(self._obs_set.centre - self._x[0:3], axis=1)
        self._step_min = self._dist.copy()
        super().on_reset(options)

    def reward_and_done(
        self, x_prev: np.ndarray, u: np.ndarray, x: np.ndarray
    ) -> tuple[float, bool]:
        c = self._obs_set.centre
        self._dist = np.linalg.norm(c - x[0:3], axis=1)
        a, b = x_prev[0:3], x[0:3]
        d = b - a
        dd = float(d @ d)
        s = np.clip((c - a) @ d / dd, 0.0, 1.0) if dd > 0 else np.zeros(len(c))
        self._step_min = np.linalg.norm(a + s[:, None] * d - c, axis=1)
        r, done = super().reward_and_done(x_prev, u, x)
        if self._crash == "collision":
            r -= self.collision_penalty - self.crash_penalty
        return r, done

    def _extra_crash_reason(self, x: np.ndarray) -> str:
        reason = super()._extra_crash_reason(x)
        return reason or self._collision_reason(np.minimum(self._step_min, self._dist))

    def _collision_reason(self, dist: np.ndarray) -> str:
        gap = dist - self._obs_set.radius - self.vehicle_radius
        return "collision" if np.any(gap < 0.0) else ""

    def extra_info(self) -> dict[str, Any]:
        info = super().extra_info()
        o = self._obs_set
        gap = self._dist - o.radius - self.vehicle_radius
        info["obstacles"] = {
            "centre": o.centre.copy(), "velocity": o.velocity.copy(), "radius": o.radius.copy(),
            "active": o.active.copy(), "ballistic": o.ballistic.copy(),
        }  # fmt: skip
        info["obstacle_distance"] = self._dist.copy()
        info["clearance"] = gap
        info["min_obstacle_distance"] = float(self._dist.min(initial=np.inf))
        info["min_clearance"] = float(gap.min(initial=np.inf))
        step_gap = self._step_min - o.radius - self.vehicle_radius
        info["step_min_clearance"] = float(step_gap.min(initial=np.inf))
        info["collision"] = self._crash == "collision"
        return info

    # ---------------------------------------------------------------- rendering
    def render_frame(self) -> np.ndarray:
        from nmpc_gym.envs.rendering import Canvas, Viewport

        img = super().render_frame()
        cv = Canvas(img.shape[1], img.shape[0])
        cv.image = img
        n = self.RENDER_PANEL
        (xmin, xmax), (ymin, ymax), (zmin, zmax) = self.arena.tolist()
        o = self._obs_set
        ref = np.asarray(self._ref)
        for k, (ia, ib, ur, vr) in enumerate(
            ((0, 1, (xmin, xmax), (ymin, ymax)), (0, 2, (xmin, xmax), (zmin, zmax)))
        ):
            view = Viewport(ur, vr, (k * n, 0, n, n), margin=0.06)
            for j in range(len(o)):
                c = view(o.centre[j, ia], o.centre[j, ib])
                cv.circle(c, max(o.radius[j] * view.scale, 2.0), (150, 70, 170))
                cv.circle(c, (o.radius[j] + self.vehicle_radius) * view.scale, (150, 70, 170), 1.0)
            if self.ball_radius is not None:
                cv.circle(view(ref[ia], ref[ib]), self.ball_radius * view.scale, (40, 160, 60), 1.5)
        x0, y0 = n + 12, 40  # head-up display: above the side view
        if self.hud_lambda is not None:  # PH index bar
            lam = min(max(float(self.hud_lambda), 0.0), 1.0)
            cv.rect(x0, y0, x0 + 150, y0 + 12, (225, 225, 225))
            cv.rect(x0, y0, x0 + 150 * lam, y0 + 12, (40, 160, 60) if lam > 0.5 else (220, 120, 40))
            cv.rect(x0, y0, x0 + 150, y0 + 12, (90, 90, 90), width=1.0)
        if self.hud_text:
            cv.text((x0 + 160, y0 - 1), self.hud_text, scale=2, background=(250, 250, 250))
        return cv.image
