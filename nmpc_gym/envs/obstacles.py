"""Crazyflie among obstacles (thesis ch. 6): balls thrown at it, static clutter.

Two scenarios of sec. 6.4.3 on :class:`~nmpc_gym.envs.quadrotor.CrazyflieEnv`: fly
from hover at ``(0, 0, 0.4)`` to a goal (the thesis' ``p_1^d = (1, -1, 1)``) while

* :class:`CrazyflieBallsEnv` (``nmpc_gym/CrazyflieBalls-v0``) — balls are thrown at the
  vehicle: seeded throw times, launch points and velocities, ballistic flight under
  the model's gravity (:func:`nmpc_gym.obstacles.ballistic`); a ball is present from
  its throw until it reaches the ground;
* :class:`CrazyflieClutterEnv` (``nmpc_gym/CrazyflieClutter-v0``) — static spheres
  are scattered along the way.

The env only simulates (raw dynamics, no avoidance): the obstacles are in ``info``
and ``env.unwrapped.obstacles``, a controller predicts them with
:mod:`nmpc_gym.obstacles` and avoids them (see
:func:`nmpc_gym.presets.crazyflie.obstacle_filter`).

>>> import gymnasium as gym
>>> import nmpc_gym
>>> env = gym.make("nmpc_gym/CrazyflieClutter-v0")
>>> obs, info = env.reset(seed=0)
>>> info["obstacles"]["centre"].shape, info["collision"]
((6, 3), False)
"""

from __future__ import annotations

import math
from abc import abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from nmpc_gym.envs.quadrotor import CrazyflieEnv
from nmpc_gym.obstacles import ObstacleSet, ballistic

__all__ = ["BallThrow", "CrazyflieBallsEnv", "CrazyflieClutterEnv", "CrazyflieObstacleEnv"]


@dataclass(frozen=True)
class BallThrow:
    """One throw: the ball leaves ``origin`` [m] at ``t_throw`` [s] with ``velocity`` [m/s]."""

    t_throw: float
    origin: tuple[float, float, float]
    velocity: tuple[float, float, float]

    def as_dict(self) -> dict[str, Any]:
        return {
            "t_throw": self.t_throw,
            "origin": list(self.origin),
            "velocity": list(self.velocity),
        }


class CrazyflieObstacleEnv(CrazyflieEnv):
    """Common base of the obstacle envs: obstacle bookkeeping, collision, info, rendering.

    Subclasses create the scene (:meth:`_generate_scene`, from ``np_random``; or
    ``reset(options={"scene": ...})``) and move the obstacles (:meth:`_obstacles_at`).
    """

    #: Radius of the sphere enclosing the vehicle with its propellers [m] (the
    #: Crazyflie 2.1: 92 mm motor to motor, 45 mm propellers).
    DEFAULT_VEHICLE_RADIUS: ClassVar[float] = 0.06

    def __init__(
        self,
        *,
        start: Sequence[float] = (0.0, 0.0, 0.4),
        reference: Any = (1.0, -1.0, 1.0),
        arena: Sequence[Sequence[float]] = ((-2.5, 2.5), (-2.5, 2.5), (0.0, 2.5)),
        vehicle_radius: float | None = None,
        collision_penalty: float | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(start=start, reference=reference, arena=arena, **kwargs)
        name = type(self).__name__
        vr = self.DEFAULT_VEHICLE_RADIUS if vehicle_radius is None else vehicle_radius
        if not (np.isfinite(vr) and vr >= 0):
            raise ValueError(f"{name}: vehicle_radius must be finite and >= 0, got {vr!r}")
        self.vehicle_radius = float(vr)
        cp = self.crash_penalty if collision_penalty is None else collision_penalty
        if not (np.isfinite(cp) and cp >= 0):
            raise ValueError(f"{name}: collision_penalty must be finite and >= 0, got {cp!r}")
        self.collision_penalty = float(cp)
        self.g = float(self.model.params.g)
        self._obs_set = ObstacleSet(np.zeros((0, 3)))
        self._dist = np.zeros(0)
        self._step_min = np.zeros(0)
        self._scene: dict[str, Any] = {}
        self._ball_trails: list[list[np.ndarray]] = []

    # ---------------------------------------------------------------- scene hooks
    @abstractmethod
    def _generate_scene(self) -> dict[str, Any]:
        """A new seeded scene from ``np_random`` (the subclass' obstacle layout)."""

    @abstractmethod
    def _check_scene(self, scene: dict[str, Any]) -> dict[str, Any]:
        """Validate a scene given as ``reset(options={"scene": ...})``; return it."""

    @abstractmethod
    def _obstacles_at(self, t: float) -> ObstacleSet:
        """The obstacles at time ``t`` [s] of the episode."""

    # ---------------------------------------------------------------- API
    @property
    def obstacles(self) -> ObstacleSet:
        """The obstacles now (a copy): centres, velocities, radii, which are present."""
        o = self._obs_set
        return ObstacleSet(
            o.centre.copy(), o.velocity.copy(), o.radius.copy(), o.active.copy(),
            o.ballistic.copy(),
        )  # fmt: skip

    @property
    def scene(self) -> dict[str, Any]:
        """The episode's scene as JSON-ready data (replay it with ``options={"scene": ...}``)."""
        return dict(self._scene)

    def obstacles_at(self, t: float) -> ObstacleSet:
        """The obstacles at time ``t`` [s] since reset (ground truth, for analysis)."""
        return self._obstacles_at(float(t))

    # ---------------------------------------------------------------- hooks
    def on_reset(self, options: dict[str, Any]) -> None:
        scene = options.pop("scene", None)
        self._obs_set = ObstacleSet(np.zeros((0, 3)))
        self._dist = self._step_min = np.zeros(0)
        super().on_reset(options)  # the reference first: the balls aim at it
        self._scene = self._generate_scene() if scene is None else self._check_scene(scene)
        self._obs_set = self._obstacles_at(0.0)
        self._dist = self._distances(self._x[0:3], self._obs_set)
        self._step_min = self._dist.copy()
        self._ball_trails = [[] for _ in range(len(self._obs_set))]
        if self._crash == "":
            self._crash = self._collision_reason(self._dist)

    def reward_and_done(
        self, x_prev: np.ndarray, u: np.ndarray, x: np.ndarray
    ) -> tuple[float, bool]:
        prev = self._obs_set
        self._obs_set = cur = self._obstacles_at(self._t)
        self._dist = self._distances(x[0:3], cur)
        # closest approach during the period: relative motion linear between samples
        rel0 = x_prev[0:3] - prev.centre
        rel1 = x[0:3] - cur.centre
        d = rel1 - rel0
        dd = np.einsum("ij,ij->i", d, d)
        s = np.clip(-np.einsum("ij,ij->i", rel0, d) / np.where(dd > 0, dd, 1.0), 0.0, 1.0)
        closest = np.linalg.norm(rel0 + s[:, None] * d, axis=1)
        both = cur.active & prev.active
        self._step_min = np.where(both, np.minimum(closest, self._dist), self._dist)
        if self.render_mode is not None:
            for j in np.nonzero(cur.active)[0]:
                self._ball_trails[j].append(cur.centre[j].copy())
        r, done = super().reward_and_done(x_prev, u, x)
        if self._crash == "collision":
            r -= self.collision_penalty - self.crash_penalty
        return r, done

    def _extra_crash_reason(self, x: np.ndarray) -> str:
        return self._collision_reason(self._step_min if len(self._step_min) else self._dist)

    def _collision_reason(self, dist: np.ndarray) -> str:
        gap = dist - self._obs_set.radius - self.vehicle_radius
        return "collision" if np.any(gap < 0.0) else ""

    @staticmethod
    def _distances(p: np.ndarray, obs: ObstacleSet) -> np.ndarray:
        d = np.linalg.norm(obs.centre - p, axis=1)
        return np.where(obs.active, d, np.inf)

    def extra_info(self) -> dict[str, Any]:
        info = super().extra_info()
        dist = self._dist
        gap = dist - self._obs_set.radius - self.vehicle_radius
        o = self._obs_set
        info["obstacles"] = {
            "centre": o.centre.copy(),
            "velocity": o.velocity.copy(),
            "radius": o.radius.copy(),
            "active": o.active.copy(),
            "ballistic": o.ballistic.copy(),
        }
        info["obstacle_distance"] = dist.copy()
        info["clearance"] = gap
        info["min_obstacle_distance"] = float(dist.min(initial=np.inf))
        info["min_clearance"] = float(gap.min(initial=np.inf))
        info["step_min_obstacle_distance"] = float(self._step_min.min(initial=np.inf))
        info["collision"] = self._crash == "collision"
        return info

    # ---------------------------------------------------------------- rendering
    def render_frame(self) -> np.ndarray:
        from nmpc_gym.envs.rendering import Canvas

        img = super().render_frame()
        cv = Canvas(img.shape[1], img.shape[0])
        cv.image = img
        obs = self._obs_set
        for (ia, ib, _), view in zip(self.RENDER_VIEWS, self.render_viewports()):  # noqa: B905
            for j in range(len(obs)):
                trail = self._ball_trails[j] if j < len(self._ball_trails) else []
                if len(trail) > 1:
                    cv.polyline([view(p[ia], p[ib]) for p in trail], (240, 160, 150), width=1.0)
                if not obs.active[j]:
                    continue
                c = view(obs.centre[j, ia], obs.centre[j, ib])
                rpx = max(obs.radius[j] * view.scale, 2.0)
                cv.circle(c, rpx, (220, 40, 40))
                cv.circle(c, (obs.radius[j] + self.vehicle_radius) * view.scale, (220, 40, 40), 1.0)
        return cv.image


# ============================================================================= balls
class CrazyflieBallsEnv(CrazyflieObstacleEnv):
    """Fly the Crazyflie to a goal while balls are thrown at it (thesis Fig. 6.4, 6.6).

    ## Description
    :class:`~nmpc_gym.envs.quadrotor.CrazyflieEnv` (raw dynamics (3.33), 15 ms
    period) from hover at ``start = (0, 0, 0.4)`` towards ``reference`` (default the
    thesis' ``p_1^d = (1, -1, 1)``; any reference of ``CrazyflieEnv``, e.g. the
    IPOPT trajectory of NLP (6.7)), while ``n_balls`` balls (default 2, as in the
    thesis) are thrown at it. Each throw is drawn from ``np_random`` at reset: an
    intercept time ``t_hit ~ U(hit_window)`` and flight time ``T_f ~ U(flight_time)``
    (``t_throw = t_hit - T_f``), an aim point = the reference at ``t_hit`` plus
    ``N(0, aim_noise^2)`` per axis, a launch point ``launch_distance`` away
    horizontally at a uniform azimuth and a height ``U(launch_height)``, and the
    velocity that reaches the aim point after ``T_f`` in free flight under the model's
    gravity. A ball is present (``active``) from its throw until its centre falls
    below ``radius`` (it lands).

    ## Action Space, Observation Space, Rewards, Starting State
    As :class:`~nmpc_gym.envs.quadrotor.CrazyflieEnv` (the observation does not
    contain the obstacles; they are in ``info``); a collision costs
    ``collision_penalty`` (default ``crash_penalty``).

    ## Episode End
    As ``CrazyflieEnv``, plus ``info["crash"] == "collision"``: the vehicle sphere
    (``vehicle_radius``, 0.06 m) touches a ball (``radius``, 0.05 m), tested on the
    closest approach within each period (relative motion linear between samples), not
    only at the samples. Truncated after 400 steps (6 s) at registration.

    ## Arguments
    ``n_balls`` (2), ``radius`` (0.05 m), ``hit_window`` ((0.5, 2.0) s),
    ``flight_time`` ((0.4, 0.8) s), ``launch_distance`` ((1.5, 2.5) m),
    ``launch_height`` ((0.2, 1.4) m), ``aim_noise`` (0.03 m), ``vehicle_radius``,
    ``collision_penalty``, and those of ``CrazyflieEnv``.
    ``reset(options={"scene": env.unwrapped.scene})`` replays a scene (validated).

    ## Info
    Those of ``CrazyflieEnv`` and: ``obstacles`` (a dict of arrays, the fields of
    :class:`~nmpc_gym.obstacles.ObstacleSet`, which ``env.unwrapped.obstacles`` returns:
    ``centre (M, 3)`` m, ``velocity (M, 3)`` m/s, ``radius (M,)`` m, ``active (M,)``,
    ``ballistic (M,)``: in free flight, True for the balls),
    ``obstacle_distance`` (``(M,)`` centre-to-centre distance [m], ``inf`` for an
    absent ball; compare with a controller's ``d_C``), ``clearance`` (``(M,)`` surface
    gap ``distance - radius - vehicle_radius`` [m], negative = collision),
    ``min_obstacle_distance``, ``min_clearance``, ``step_min_obstacle_distance`` (the
    closest centre distance *within* the last period, relative motion linear between
    the samples: what a check at the samples alone misses, sec. 6.3.2), ``collision``
    (bool).

    ## Version History
    * v0: initial version.
    """

    def __init__(
        self,
        *,
        n_balls: int = 2,
        radius: float = 0.05,
        hit_window: tuple[float, float] = (0.5, 2.0),
        flight_time: tuple[float, float] = (0.4, 0.8),
        launch_distance: tuple[float, float] = (1.5, 2.5),
        launch_height: tuple[float, float] = (0.2, 1.4),
        aim_noise: float = 0.03,
        **kwargs: Any,
    ) -> None:
        super().__init__(**kwargs)
        name = type(self).__name__
        if not isinstance(n_balls, (int, np.integer)) or n_balls < 0:
            raise ValueError(f"{name}: n_balls must be an integer >= 0, got {n_balls!r}")
        self.n_balls = int(n_balls)
        if not (np.isfinite(radius) and radius > 0):
            raise ValueError(f"{name}: radius must be finite and > 0, got {radius!r}")
        self.radius = float(radius)
        ranges = {
            "hit_window": hit_window,
            "flight_time": flight_time,
            "launch_distance": launch_distance,
            "launch_height": launch_height,
        }
        for arg, rng in ranges.items():
            a = np.asarray(rng, dtype=float)
            if a.shape != (2,) or not np.all(np.isfinite(a)) or a[0] > a[1] or a[0] < 0:
                raise ValueError(
                    f"{name}: {arg} must be (low, high) with 0 <= low <= high, got {rng!r}"
                )
        if flight_time[0] <= 0:
            raise ValueError(f"{name}: flight_time must be > 0, got {flight_time!r}")
        if not (np.isfinite(aim_noise) and aim_noise >= 0):
            raise ValueError(f"{name}: aim_noise must be finite and >= 0, got {aim_noise!r}")
        self.hit_window = tuple(map(float, hit_window))
        self.flight_time = tuple(map(float, flight_time))
        self.launch_distance = tuple(map(float, launch_distance))
        self.launch_height = tuple(map(float, launch_height))
        self.aim_noise = float(aim_noise)
        self._throws: list[BallThrow] = []

    def _generate_scene(self) -> dict[str, Any]:
        rng = self.np_random
        throws = []
        for _ in range(self.n_balls):
            t_hit = float(rng.uniform(*self.hit_window))
            T = float(rng.uniform(self.flight_time[0], min(self.flight_time[1], t_hit)))
            aim = self._reference_at(t_hit) + self.aim_noise * rng.standard_normal(3)
            az = float(rng.uniform(0.0, 2 * math.pi))
            dist = float(rng.uniform(*self.launch_distance))
            origin = np.array(
                [aim[0] + dist * math.cos(az), aim[1] + dist * math.sin(az),
                 rng.uniform(*self.launch_height)]
            )  # fmt: skip
            vel = (aim - origin) / T
            vel[2] += 0.5 * self.g * T
            throws.append(BallThrow(t_hit - T, tuple(origin.tolist()), tuple(vel.tolist())))
        throws.sort(key=lambda b: b.t_throw)
        return {"radius": self.radius, "throws": [b.as_dict() for b in throws]}

    def _check_scene(self, scene: dict[str, Any]) -> dict[str, Any]:
        name = type(self).__name__
        try:
            radius = float(scene.get("radius", self.radius))
            throws = [
                BallThrow(
                    float(b["t_throw"]),
                    tuple(map(float, b["origin"])),
                    tuple(map(float, b["velocity"])),
                )
                for b in scene["throws"]
            ]
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(
                f"{name}.reset: a scene is {{'radius': r, 'throws': [{{'t_throw', 'origin', "
                f"'velocity'}}, ...]}}, got {scene!r}"
            ) from exc
        vals = [radius] + [v for b in throws for v in (b.t_throw, *b.origin, *b.velocity)]
        if (
            not np.all(np.isfinite(vals))
            or radius <= 0
            or any(len(b.origin) != 3 or len(b.velocity) != 3 for b in throws)
        ):
            raise ValueError(
                f"{name}.reset: scene values must be finite (radius > 0), got {scene!r}"
            )
        return {"radius": radius, "throws": [b.as_dict() for b in throws]}

    def _obstacles_at(self, t: float) -> ObstacleSet:
        throws = self._scene.get("throws", [])
        M = len(throws)
        centre = np.zeros((M, 3))
        vel = np.zeros((M, 3))
        active = np.zeros(M, bool)
        r = float(self._scene.get("radius", self.radius))
        for j, b in enumerate(throws):
            tau = t - b["t_throw"]
            o, v = np.asarray(b["origin"]), np.asarray(b["velocity"])
            if tau < 0:
                centre[j], vel[j] = o, v
                continue
            centre[j] = ballistic(o, v, tau, self.g)
            vel[j] = v - np.array([0.0, 0.0, self.g * tau])
            active[j] = centre[j, 2] >= r
        return ObstacleSet(centre, vel, np.full(M, r), active, np.ones(M, bool))


# ============================================================================= clutter
class CrazyflieClutterEnv(CrazyflieObstacleEnv):
    """Fly the Crazyflie to a goal through static spheres (thesis Fig. 6.5).

    ## Description
    :class:`~nmpc_gym.envs.quadrotor.CrazyflieEnv` from hover at ``(0, 0, 0.4)`` to
    ``reference`` (default ``p_1^d = (1, -1, 1)``) among ``n_spheres`` static spheres
    (default 6) of radius ``radius`` drawn at reset from ``np_random``: along the
    straight segment from ``start`` to the reference's final point at fractions
    ``U(0.15, 0.85)`` (sorted), displaced by ``N(0, spread^2)`` per axis; a sphere
    closer than ``keep_out`` to the start or the goal is redrawn (up to 100 times).

    ## Action Space, Observation Space, Rewards, Starting State
    As :class:`~nmpc_gym.envs.quadrotor.CrazyflieEnv` (obstacles in ``info``).

    ## Episode End
    As :class:`CrazyflieBallsEnv` (``"collision"`` with a sphere). Truncated after 400
    steps (6 s) at registration.

    ## Arguments
    ``n_spheres`` (6), ``radius`` (0.08 m), ``spread`` (0.12 m), ``keep_out``
    (0.35 m), ``vehicle_radius``, ``collision_penalty`` and those of ``CrazyflieEnv``.
    ``reset(options={"scene": {"centres": [[x, y, z], ...], "radii": [...]}})`` sets
    the spheres (validated; spheres that already touch the vehicle are allowed and
    reported as a collision at reset).

    ## Info
    As :class:`CrazyflieBallsEnv`.

    ## Version History
    * v0: initial version.
    """

    def __init__(
        self,
        *,
        n_spheres: int = 6,
        radius: float = 0.08,
        spread: float = 0.12,
        keep_out: float = 0.35,
        **kwargs: Any,
    ) -> None:
        super().__init__(**kwargs)
        name = type(self).__name__
        if not isinstance(n_spheres, (int, np.integer)) or n_spheres < 0:
            raise ValueError(f"{name}: n_spheres must be an integer >= 0, got {n_spheres!r}")
        for arg, v in (("radius", radius), ("spread", spread), ("keep_out", keep_out)):
            if not (np.isfinite(v) and v >= 0) or (arg == "radius" and v == 0):
                raise ValueError(f"{name}: {arg} must be finite and > 0, got {v!r}")
        self.n_spheres = int(n_spheres)
        self.radius = float(radius)
        self.spread = float(spread)
        self.keep_out = float(keep_out)

    def _goal(self) -> np.ndarray:
        ref = self._ref_of
        if ref.point is not None:
            return np.asarray(ref.point, float)
        if ref.samples is not None:
            return np.asarray(ref.samples[-1], float)
        return self._reference_at(60.0)

    def _generate_scene(self) -> dict[str, Any]:
        rng = self.np_random
        a, b = self.start, self._goal()
        fr = np.sort(rng.uniform(0.15, 0.85, self.n_spheres))
        centres = []
        for s in fr:
            for _ in range(100):
                c = a + s * (b - a) + self.spread * rng.standard_normal(3)
                if min(np.linalg.norm(c - a), np.linalg.norm(c - b)) >= self.keep_out:
                    break
            centres.append(c.tolist())
        return {"centres": centres, "radii": [self.radius] * self.n_spheres}

    def _check_scene(self, scene: dict[str, Any]) -> dict[str, Any]:
        name = type(self).__name__
        try:
            c = np.asarray(scene["centres"], dtype=float).reshape(-1, 3)
            r = np.broadcast_to(np.asarray(scene.get("radii", self.radius), float), (len(c),))
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(
                f"{name}.reset: a scene is {{'centres': (M, 3), 'radii': (M,)}}, got {scene!r}"
            ) from exc
        if not (np.all(np.isfinite(c)) and np.all(np.isfinite(r)) and np.all(r > 0)):
            raise ValueError(f"{name}.reset: sphere centres/radii must be finite (radii > 0)")
        return {"centres": c.tolist(), "radii": r.tolist()}

    def _obstacles_at(self, t: float) -> ObstacleSet:
        c = np.asarray(self._scene.get("centres", np.zeros((0, 3))), float).reshape(-1, 3)
        return ObstacleSet(c, np.zeros_like(c), np.asarray(self._scene.get("radii", []), float))
