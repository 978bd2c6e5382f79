"""Native vector environments: a whole batch of robots stepped in one CasADi ``map`` call.

``gym.make_vec("nmpc_gym/Pendubot-v0", num_envs=64, vectorization_mode="vector_entry_point")``
builds a :class:`PendubotVectorEnv` (likewise :class:`CrazyflieVectorEnv`,
:class:`MikroKopterVectorEnv`). It behaves like ``SyncVectorEnv`` over ``num_envs``
copies of the single env (``gym.make`` of the same id, with its ``TimeLimit``): the
same spaces, observations, rewards, terminations, truncations and ``info`` (a dict of
batched arrays with ``_key`` masks), the same per-env seeding (``reset(seed=s)`` seeds
env ``i`` with ``s + i``), autoreset in Gymnasium's default ``NEXT_STEP`` mode
(``metadata["autoreset_mode"]``). With the same seeds and actions the trajectories are
bit-for-bit those of ``SyncVectorEnv`` (``tests/test_vector.py``).

How it is fast:

* the dynamics are the single env's own simulator ``(x, u, p) -> (x_next,
  state_valid, *extras)`` (the model's parametric ERK4 map,
  :meth:`~nmpc_gym.models.Model.discretize_p`), compiled to C once per robot
  configuration (cached, see :mod:`nmpc_gym._codegen`; with FMA contraction off so
  the compiled code rounds exactly like the CasADi VM of the single env) and mapped
  over the batch with ``Function.map``: one call per step for all envs;
* actions, saturation, rewards, terminations, observations and ``info`` are numpy
  operations on the batch (the same floating-point operations in the same order as
  the single env's scalar code, so the results are identical);
* the ``num_envs`` single envs the vector env holds (:attr:`ModelVectorEnv.envs`) are
  used only to reset: every reset (explicit or automatic) is the single env's own
  ``reset`` (argument validation, seeding, plant randomisation, initial-state
  distribution, reset options), and the batch copies the state it produced.

Configurations the batched code does not know (a subclass of the robot's env, a
reward form it does not implement) are stepped env by env through the single envs'
own ``step`` (:attr:`ModelVectorEnv.batched` is then ``False``): still correct, just
not faster than ``SyncVectorEnv``. Rendering is not supported (use ``SyncVectorEnv``
over ``render_mode="rgb_array"`` envs).
"""

from __future__ import annotations

import os
import tempfile
import warnings
from abc import ABC, abstractmethod
from pathlib import Path
from typing import Any, ClassVar

import casadi as ca
import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from nmpc_gym._casadi import BufferedFunction
from nmpc_gym._codegen import codegen_disabled, compile_shared
from nmpc_gym._validate import as_int
from nmpc_gym.envs.base import ModelEnv
from nmpc_gym.envs.pendubot import PendubotEnv
from nmpc_gym.envs.quadrotor import CrazyflieEnv, MikroKopterEnv, QuadrotorEnv
from nmpc_gym.models.pendubot import Pendubot

__all__ = [
    "CrazyflieVectorEnv",
    "MikroKopterVectorEnv",
    "ModelVectorEnv",
    "PendubotVectorEnv",
    "compiled_step",
]

#: Largest batch accepted.
MAX_ENVS = 1_000_000
#: Prepended to the generated C: no fused multiply-add, so the compiled map rounds like
#: the CasADi VM (``-march=native`` would otherwise contract ``a * b + c``).
_NO_FMA = '#pragma GCC optimize("fp-contract=off")\n'


def compiled_step(fun: ca.Function) -> tuple[ca.Function, bool]:
    """``fun`` compiled to C (cached) with floating-point contraction off, or ``fun``.

    Returns ``(function, compiled)``; ``compiled`` is ``False`` (the CasADi VM, one
    ``RuntimeWarning`` from the compiler helper) when compiling is disabled
    (``NMPC_GYM_NO_CODEGEN=1``) or fails. Either way the results are bit-for-bit those
    of ``fun`` evaluated by the VM.
    """
    if codegen_disabled():
        return fun, False
    name = fun.name()
    with tempfile.TemporaryDirectory(prefix="nmpc_gym_vec_") as tmp:
        gen = ca.CodeGenerator(f"{name}.c", {"with_header": False})
        gen.add(fun)
        gen.generate(tmp + os.sep)
        src = Path(tmp, f"{name}.c")
        src.write_text(_NO_FMA + src.read_text(encoding="utf-8"), encoding="utf-8")
        lib, _ = compile_shared(src, name=f"vec_{name}", stacklevel=3)
    if lib is None:
        return fun, False
    try:
        return ca.external(name, str(lib)), True
    except Exception as exc:  # pragma: no cover - casadi raises RuntimeError
        warnings.warn(f"nmpc_gym: loading {lib} failed ({exc}); using the CasADi VM",
                      RuntimeWarning, stacklevel=2)  # fmt: skip
        return fun, False


class ModelVectorEnv(VectorEnv, ABC):
    """``num_envs`` copies of a :class:`~nmpc_gym.envs.base.ModelEnv` stepped as one batch.

    Args:
        num_envs: batch size (``1 .. 1e6``).
        max_episode_steps: the ``TimeLimit`` of each sub-env (``gym.make_vec`` passes the
            registered one); ``None``: no time limit.
        autoreset_mode: only ``AutoresetMode.NEXT_STEP`` (Gymnasium's default) is
            implemented.
        compile: compile the batched step to C (default); ``False``: the CasADi VM.
        **env_kwargs: arguments of the single env (validated by it, identical meaning).

    Attributes:
        envs: the single envs (used to reset; their state is not updated by ``step``).
        batched: ``True`` if steps run through the batched code, ``False`` if env by env.
        compiled: whether the batched step is compiled C.
    """

    #: the single env's class (a subclass may set another, e.g. a variant of the robot)
    env_class: ClassVar[type[ModelEnv]]
    #: the class whose step the batched code implements (other classes: env by env)
    batched_class: ClassVar[type[ModelEnv]]
    metadata: ClassVar[dict[str, Any]] = {  # type: ignore[misc]
        "autoreset_mode": AutoresetMode.NEXT_STEP,
        "render_modes": [],
    }

    def __init__(
        self,
        num_envs: int = 1,
        *,
        max_episode_steps: int | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        compile: bool = True,
        **env_kwargs: Any,
    ) -> None:
        where = type(self).__name__
        num_envs = as_int("num_envs", num_envs, 1, MAX_ENVS, where=where)
        if max_episode_steps is not None:
            max_episode_steps = as_int("max_episode_steps", max_episode_steps, 1, 2**62,
                                       where=where)  # fmt: skip
        try:
            mode = AutoresetMode(autoreset_mode)
        except ValueError as exc:
            raise ValueError(
                f"{where}: autoreset_mode must be one of {[m.value for m in AutoresetMode]}, "
                f"got {autoreset_mode!r}"
            ) from exc
        if mode != AutoresetMode.NEXT_STEP:
            raise ValueError(
                f"{where}: only autoreset_mode=AutoresetMode.NEXT_STEP ('NextStep') is "
                f"implemented, got {mode.value!r} "
                "(use gymnasium.vector.SyncVectorEnv for the others)"
            )
        if env_kwargs.get("render_mode") is not None:
            raise ValueError(
                f"{where}: render_mode must be None (rendering is not batched; use "
                "SyncVectorEnv over render_mode='rgb_array' envs), got "
                f"{env_kwargs['render_mode']!r}"
            )
        if not isinstance(compile, bool):
            raise TypeError(f"{where}: compile must be True or False, got {compile!r}")
        self.envs: list[ModelEnv] = [self.env_class(**env_kwargs) for _ in range(num_envs)]
        e0 = self.envs[0]
        self.num_envs = num_envs
        self.max_episode_steps = max_episode_steps
        self.metadata = {**type(self).metadata, "render_fps": e0.metadata.get("render_fps")}
        self.render_mode = None
        self.single_observation_space = e0.observation_space
        self.single_action_space = e0.action_space
        self.observation_space = batch_space(e0.observation_space, num_envs)
        self.action_space = batch_space(e0.action_space, num_envs)
        self.model = e0.model
        self.dt = e0.dt
        self.batched = type(e0) is self.batched_class and self._supports(e0)
        self.compiled = False
        n, nx, nu = num_envs, e0.model.nx, e0.model.nu
        self._nx, self._nu = nx, nu
        self._x = np.zeros((n, nx))
        self._t = np.zeros(n)
        self._elapsed = np.zeros(n, dtype=np.int64)
        self._nonfinite = np.zeros(n, dtype=bool)
        self._out_of_range = np.zeros(n, dtype=bool)
        self._autoreset = np.zeros(n, dtype=bool)
        self._obs = np.zeros((n, *e0.observation_space.shape), dtype=np.float32)
        self._normalize = bool(getattr(e0, "normalize_actions", False))
        self._lo, self._hi = e0._u_lo.copy(), e0._u_hi.copy()
        self._mid, self._half = (self._lo + self._hi) / 2.0, (self._hi - self._lo) / 2.0
        self._noise = e0._obs_noise.copy() if e0._noisy else None
        self._needs_reset = True
        self._all = np.arange(n)
        if self.batched:
            fun = e0._sim.fun
            # map first, then compile: one C loop over the batch (a map over a compiled
            # function would cross CasADi's call machinery once per env)
            step, self.compiled = compiled_step(fun.map(n)) if compile else (fun.map(n), False)
            self._sim = BufferedFunction(step)
            self._zeros = list(getattr(e0, "_sim_zeros", []))
            # (rows, n) views of the buffers (a batch of 1 has 1-D buffers)
            self._sim_x, self._sim_u, self._sim_p = (
                a.reshape(-1, n, order="F") for a in self._sim.args
            )
            self._sim_res = [r.reshape(-1, n, order="F") for r in self._sim.res]
            # the batch state lives in the simulator's input buffer: (n, nx) C-order view
            self._x = self._sim_x.T
            self._sim_p[:] = e0.plant_p[:, None]

    # ------------------------------------------------------------------ hooks
    def _supports(self, env: ModelEnv) -> bool:
        """Whether the batched step implements ``env``'s configuration."""
        return env.model.has_parametric_form

    def _load(self, i: int, env: ModelEnv) -> None:
        """Copy the per-episode scenario state of sub-env ``i`` after its reset."""

    def _pre_step(self, idx: np.ndarray) -> None:
        """Evaluate (and validate) what the step of the envs ``idx`` needs at ``t + dt``."""

    @abstractmethod
    def _reward_done(
        self, x: np.ndarray, u: np.ndarray, extras: list[np.ndarray], invalid: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(reward, terminated)`` of the batch's transitions to ``x`` (the single env's
        ``reward_and_done``, in the same operation order)."""

    @abstractmethod
    def _observe(self, x: np.ndarray) -> np.ndarray:
        """The batch's observations of the (measured) states ``x``."""

    def _extra_info(self, info: dict[str, Any]) -> None:
        """Add the robot's ``info`` keys (batched) to ``info``."""

    # ------------------------------------------------------------------ API
    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset every sub-env (or those of ``options["reset_mask"]``) with its own ``reset``.

        ``seed``: ``None``, an int ``s`` (env ``i`` gets ``s + i``) or one seed per env,
        as :class:`gymnasium.vector.SyncVectorEnv`; ``options``: passed to every reset.
        """
        where = f"{type(self).__name__}.reset"
        n = self.num_envs
        if seed is None:
            seeds: list[int | None] = [None] * n
        elif isinstance(seed, int | np.integer) and not isinstance(seed, bool):
            seeds = [int(seed) + i for i in range(n)]
        elif isinstance(seed, list | tuple):
            seeds = list(seed)
            if len(seeds) != n:
                raise ValueError(
                    f"{where}: seed as a list must have num_envs={n} entries, got {len(seeds)}"
                )
        else:
            raise TypeError(f"{where}: seed must be None, an int or a list of {n}, got {seed!r}")
        options = dict(options) if options is not None else {}
        mask = options.pop("reset_mask", None)
        if mask is None:
            mask = np.ones(n, dtype=bool)
        elif not (isinstance(mask, np.ndarray) and mask.dtype == np.bool_ and mask.shape == (n,)):
            raise TypeError(f"{where}: options['reset_mask'] must be a bool array of shape ({n},)")
        elif not mask.any():
            raise ValueError(f"{where}: options['reset_mask'] must select at least one env")
        infos: dict[str, Any] = {}
        for i in np.flatnonzero(mask).tolist():
            obs, info = self.envs[i].reset(seed=seeds[i], options=options or None)
            self._obs[i] = obs
            self._loaded(i)
            infos = self._add_info(infos, info, i)
        self._needs_reset = False
        return self._obs.copy(), infos

    def _loaded(self, i: int) -> None:
        """Take sub-env ``i``'s freshly reset state into the batch."""
        env = self.envs[i]
        self._autoreset[i] = False
        self._elapsed[i] = 0
        if not self.batched:
            return
        self._x[i] = env._x
        self._t[i] = 0.0
        self._nonfinite[i] = self._out_of_range[i] = False
        if list(getattr(env, "_sim_zeros", [])) != self._zeros:  # pragma: no cover
            raise RuntimeError(
                f"{type(self).__name__}: sub-env {i}'s plant needs another simulator "
                "structure than the batch's (a parameter built as 0 became nonzero)"
            )
        self._sim_p[:, i] = env._sim_p
        self._load(i, env)

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step every sub-env; those that ended on the previous step are reset instead
        (``NEXT_STEP`` autoreset: their action is ignored, reward 0, not done)."""
        if self._needs_reset:
            raise gym.error.ResetNeeded(f"{type(self).__name__}: call reset() before step()")
        u = self._check_actions(actions)
        if not self.batched:
            return self._step_each(u)
        n = self.num_envs
        resetting = self._autoreset.copy()
        any_reset = bool(resetting.any())
        active = np.flatnonzero(~resetting) if any_reset else self._all
        self._pre_step(active)  # may raise: nothing has changed yet
        if self._normalize:  # [-1, 1] -> physical, +-1 exactly onto the bounds
            u = np.where(
                u == 1.0, self._hi, np.where(u == -1.0, self._lo, self._mid + u * self._half)
            )
        applied = np.minimum(np.maximum(u, self._lo), self._hi)
        saturated = (applied != u).any(axis=1)
        self._sim_u[:] = applied.T
        self._sim.eval()
        res = self._sim_res
        invalid = res[1][0] != 1.0
        invalid &= ~resetting
        x_new = res[0].T
        if invalid.any():
            for i in np.flatnonzero(invalid).tolist():
                nonfinite = not bool(np.all(np.isfinite(x_new[i])))
                self._nonfinite[i], self._out_of_range[i] = nonfinite, not nonfinite
                what = "a non-finite state" if nonfinite else "a state outside model.state_range"
                gym.logger.warn(
                    f"{type(self.envs[i]).__name__}.step: the integration produced {what} at "
                    f"t = {self._t[i] + self.dt:.6g} s; the episode is terminated and the last "
                    "valid state kept (info['nonfinite_state'] / info['state_out_of_range'])"
                )
            np.copyto(self._sim_x, res[0], where=~invalid[None, :])
        else:
            self._sim_x[:] = res[0]
        self._t += self.dt
        extras = [r[0] for r in res[2:]]
        reward, terminated = self._reward_done(self._x, applied, extras, invalid)
        terminated |= self._nonfinite | self._out_of_range
        self._elapsed += 1
        if self.max_episode_steps is not None:
            truncated = self._elapsed >= self.max_episode_steps
        else:
            truncated = np.zeros(n, dtype=bool)
        xm = self._x
        if self._noise is not None:
            xm = self._x.copy()
            for i in active.tolist():
                xm[i] += self._noise * self.envs[i].np_random.standard_normal(self._nx)
        obs = self._observe(xm)
        info = self._base_info(applied, saturated)
        self._extra_info(info)
        self._masked(info, n)
        if any_reset:
            for i in np.flatnonzero(resetting).tolist():
                obs_i, info_i = self.envs[i].reset()
                obs[i] = obs_i
                self._loaded(i)
                self._add_info(info, info_i, i)
            reward[resetting] = 0.0
            terminated[resetting] = False
            truncated[resetting] = False
        self._obs = obs
        self._autoreset = terminated | truncated
        return obs.copy(), reward, terminated, truncated, info

    def _step_each(
        self, u: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """The unbatched fallback: each sub-env's own ``step`` (and time limit)."""
        n = self.num_envs
        reward = np.zeros(n)
        terminated = np.zeros(n, dtype=bool)
        truncated = np.zeros(n, dtype=bool)
        infos: dict[str, Any] = {}
        for i, env in enumerate(self.envs):
            if self._autoreset[i]:
                self._obs[i], info = env.reset()
                self._loaded(i)
            else:
                self._obs[i], r, term, _, info = env.step(u[i])
                self._elapsed[i] += 1
                reward[i], terminated[i] = r, term
                truncated[i] = (
                    self.max_episode_steps is not None
                    and self._elapsed[i] >= self.max_episode_steps
                )
            infos = self._add_info(infos, info, i)
        self._autoreset = terminated | truncated
        return self._obs.copy(), reward, terminated, truncated, infos

    def _check_actions(self, actions: Any) -> np.ndarray:
        where = f"{type(self).__name__}.step"
        shape = (self.num_envs, self._nu)
        if type(actions) is np.ndarray and actions.shape == shape and actions.dtype.kind == "f":
            u = actions.astype(np.float64)
        else:
            if actions is None or isinstance(actions, str | bytes | dict):
                raise TypeError(f"{where}: actions must be a numeric array of shape {shape}, "
                                f"got {actions!r}")  # fmt: skip
            try:
                u = np.asarray(actions, dtype=np.float64)
            except (TypeError, ValueError) as exc:
                raise TypeError(
                    f"{where}: actions must be a numeric array of shape {shape}, got {actions!r}"
                ) from exc
            if u.shape != shape:
                raise ValueError(f"{where}: actions must have shape {shape}, got {u.shape}")
        if not np.isfinite(u).all():
            bad = np.flatnonzero(~np.isfinite(u).all(axis=1)).tolist()
            raise ValueError(f"{where}: actions must be finite; non-finite rows {bad[:10]}")
        return u

    def _base_info(self, applied: np.ndarray, saturated: np.ndarray) -> dict[str, Any]:
        n = self.num_envs
        info: dict[str, Any] = {
            "state": self._x.copy(),
            "time": self._t.copy(),
            "applied_action": applied,
            "action_saturated": saturated,
            "nonfinite_state": self._nonfinite.copy(),
            "state_out_of_range": self._out_of_range.copy(),
        }
        if self._normalize:
            info["action_low"] = _rows(self._lo, n)
            info["action_high"] = _rows(self._hi, n)
        return info

    @staticmethod
    def _masked(info: dict[str, Any], n: int) -> dict[str, Any]:
        """Add the ``_key`` masks (every env has every key) of the vector ``info``."""
        mask = np.ones(n, dtype=bool)
        for key in list(info):
            info[f"_{key}"] = mask.copy()
        return info

    def render(self) -> None:
        """Not supported (``render_mode`` is ``None``)."""
        return None

    def close_extras(self, **kwargs: Any) -> None:
        for env in self.envs:
            env.close()


def _rows(v: np.ndarray, n: int) -> np.ndarray:
    """``n`` copies of ``v`` as rows (a fresh array)."""
    out = np.empty((n, v.size))
    out[:] = v
    return out


def _positive(e: np.ndarray) -> np.ndarray:
    """``e if e > 0 else 0.0`` elementwise (the single envs' expression)."""
    return np.where(e > 0, e, 0.0)


# ============================================================================= Pendubot
class PendubotVectorEnv(ModelVectorEnv):
    """A batch of :class:`~nmpc_gym.envs.pendubot.PendubotEnv` (see :class:`ModelVectorEnv`).

    >>> import gymnasium as gym
    >>> import nmpc_gym
    >>> envs = gym.make_vec("nmpc_gym/Pendubot-v0", num_envs=4,
    ...                     vectorization_mode="vector_entry_point")
    >>> obs, info = envs.reset(seed=0)
    >>> obs.shape
    (4, 6)
    """

    env_class = batched_class = PendubotEnv
    #: reward forms the batched step implements (``PendubotEnv.reward_form``)
    REWARD_FORMS: ClassVar[tuple[str, ...]] = ("default", "normalized")

    def _supports(self, env: ModelEnv) -> bool:
        return (
            super()._supports(env) and getattr(env, "reward_form", "default") in self.REWARD_FORMS
        )

    def __init__(self, num_envs: int = 1, **kwargs: Any) -> None:
        super().__init__(num_envs, **kwargs)
        e = self.envs[0]
        self._form = getattr(e, "reward_form", "default")
        self._vel_max = e.observation_map.vel_max
        self._dq_max = np.array([e._dq_max_1, e._dq_max_2])

    def _reward_done(self, x, u, extras, invalid):  # type: ignore[no-untyped-def]
        e = self.envs[0]
        q1, q2, dq1, dq2 = x[:, 0], x[:, 1], x[:, 2], x[:, 3]
        r = np.cos(q1) + np.cos(q1 + q2)
        if self._form == "normalized":
            r -= e._w_v1 * dq1 * dq1 + e._w_v2 * dq2 * dq2
        else:
            r -= e.velocity_penalty * (dq1 * dq1 + dq2 * dq2)
        un = u[:, 0] / e._u_max
        r -= e.torque_penalty * un * un
        if e.limit_penalty > 0:
            e1 = np.abs(dq1) - e._dq_max_1
            e2 = np.abs(dq2) - e._dq_max_2
            r -= e.limit_penalty * (_positive(e1) + _positive(e2))
        return r, np.zeros(self.num_envs, dtype=bool)

    def _observe(self, x: np.ndarray) -> np.ndarray:
        out = np.empty((self.num_envs, 6))
        vm = self._vel_max
        q = x[:, 0:2]
        out[:, 0:4:2] = np.cos(q)
        out[:, 1:4:2] = np.sin(q)
        v = x[:, 2:4]
        out[:, 4:6] = np.where((-vm <= v) & (v <= vm), v, np.copysign(vm, v))
        return out.astype(np.float32)

    def _extra_info(self, info: dict[str, Any]) -> None:
        n = self.num_envs
        viol = _positive(np.abs(self._x[:, 2:4]) - self._dq_max)
        info["dq_max"] = _rows(self._dq_max, n)
        info["velocity_violation"] = viol
        info["velocity_limit_exceeded"] = (viol[:, 0] > 0) | (viol[:, 1] > 0)
        info["upright"] = np.asarray(Pendubot.is_upright(self._x), dtype=bool)


# ============================================================================= quadrotors
class _QuadrotorVectorEnv(ModelVectorEnv):
    """Shared batched step of the quadrotor envs (reference, crash, reward)."""

    def __init__(self, num_envs: int = 1, **kwargs: Any) -> None:
        super().__init__(num_envs, **kwargs)
        e: QuadrotorEnv = self.envs[0]  # type: ignore[assignment]
        n = self.num_envs
        self._ref = np.zeros((n, 3))
        self._ref_next = np.zeros((n, 3))
        self._crash = np.full(n, "", dtype=object)
        self._moving: list[int] = []  # envs whose reference is not a fixed point
        self._arena = e.arena
        self._u_hover = e.u_hover
        self._inv_range2 = np.array(e._inv_range2)
        self._obs_lo, self._obs_hi = e._obs_lo, e._obs_hi

    def _load(self, i: int, env: ModelEnv) -> None:
        self._ref[i] = self._ref_next[i] = env._ref
        self._crash[i] = env._crash
        moving = not env._ref_of.is_constant
        if moving and i not in self._moving:
            self._moving.append(i)
        elif not moving and i in self._moving:
            self._moving.remove(i)

    def _pre_step(self, idx: np.ndarray) -> None:
        if not self._moving:
            return
        active = set(idx.tolist())
        new = {
            i: self.envs[i]._reference_at(float(self._t[i]) + self.dt)
            for i in self._moving
            if i in active
        }
        for i, r in new.items():
            self._ref_next[i] = r

    def _reward_done(self, x, u, extras, invalid):  # type: ignore[no-untyped-def]
        e: QuadrotorEnv = self.envs[0]  # type: ignore[assignment]
        self._ref[:] = self._ref_next
        (xmin, xmax), (ymin, ymax), (zmin, zmax) = self._arena.tolist()
        px, py, pz = x[:, 0], x[:, 1], x[:, 2]
        crash = np.full(self.num_envs, "", dtype=object)
        self._extra_crash(x, crash)
        crash[extras[0] < e._cos_max_tilt] = "flipped"
        inside = (xmin <= px) & (px <= xmax) & (ymin <= py) & (py <= ymax) & (pz <= zmax)
        crash[~inside] = "arena"
        crash[pz < zmin] = "ground"
        crash[self._out_of_range] = "out-of-range"
        crash[self._nonfinite] = "non-finite"
        self._crash = crash
        ex, ey, ez = (x[:, 0:3] - self._ref).T
        du = np.zeros(self.num_envs)
        for j in range(self._nu):
            d = u[:, j] - self._u_hover[j]
            du += d * d * self._inv_range2[j]
        r = e.alive_bonus - np.sqrt(ex * ex + ey * ey + ez * ez) - e.input_penalty * du
        crashed = crash != ""
        if crashed.any():
            r[crashed] -= e.crash_penalty
            bad = crashed & ~np.isfinite(r)
            r[bad] = -e.crash_penalty - e.OBS_MAX
        return r, crashed

    def _extra_crash(self, x: np.ndarray, crash: np.ndarray) -> None:
        """Model-specific crash reasons (lowest priority), written into ``crash``."""

    def _observe(self, x: np.ndarray) -> np.ndarray:
        obs = self._observe_raw(x, x[:, 0:3] - self._ref).astype(np.float32)
        nonfinite = self._crash == "non-finite"
        if nonfinite.any():
            e = self.envs[0]
            obs[nonfinite] = np.nan_to_num(obs[nonfinite], nan=0.0, posinf=e.OBS_MAX,
                                           neginf=-e.OBS_MAX)  # fmt: skip
        return obs.clip(self._obs_lo, self._obs_hi, out=obs)

    @abstractmethod
    def _observe_raw(self, x: np.ndarray, pos_err: np.ndarray) -> np.ndarray:
        """The robot's observation rows before clipping (the single env's ``get_obs``)."""

    def _extra_info(self, info: dict[str, Any]) -> None:
        ex, ey, ez = (self._x[:, 0:3] - self._ref).T
        info["reference"] = self._ref.copy()
        info["position_error"] = np.sqrt(ex * ex + ey * ey + ez * ez)
        info["crash"] = self._crash.copy()
        self._extra_quad_info(info)

    def _extra_quad_info(self, info: dict[str, Any]) -> None:
        pass


class CrazyflieVectorEnv(_QuadrotorVectorEnv):
    """A batch of :class:`~nmpc_gym.envs.quadrotor.CrazyflieEnv` (see :class:`ModelVectorEnv`)."""

    env_class = batched_class = CrazyflieEnv

    def _observe_raw(self, x: np.ndarray, pos_err: np.ndarray) -> np.ndarray:
        obs = np.empty((self.num_envs, 13))
        obs[:, 0:3] = pos_err
        obs[:, 3:10] = x[:, 3:10]
        obs[:, 10:13] = x[:, 10:13] * (1.0 / self.envs[0].RATE_SCALE)
        return obs


class MikroKopterVectorEnv(_QuadrotorVectorEnv):
    """A batch of :class:`~nmpc_gym.envs.quadrotor.MikroKopterEnv` (see :class:`ModelVectorEnv`)."""

    env_class = batched_class = MikroKopterEnv

    def _extra_crash(self, x: np.ndarray, crash: np.ndarray) -> None:
        crash[x[:, 12:16].min(axis=1) < 0.0] = "rotor-stall"

    def _observe_raw(self, x: np.ndarray, pos_err: np.ndarray) -> np.ndarray:
        e: MikroKopterEnv = self.envs[0]  # type: ignore[assignment]
        obs = np.empty((self.num_envs, 19))
        obs[:, 0:3] = pos_err
        g = x[:, 3:6]
        obs[:, 3:6] = np.sin(g)
        obs[:, 6:9] = np.cos(g)
        obs[:, 9:12] = x[:, 6:9]
        obs[:, 12:15] = x[:, 9:12] * (1.0 / e.RATE_SCALE)
        obs[:, 15:19] = (x[:, 12:16] - e._omega_hover) * e._rotor_scale
        return obs

    def _extra_quad_info(self, info: dict[str, Any]) -> None:
        e: MikroKopterEnv = self.envs[0]  # type: ignore[assignment]
        om = self._x[:, 12:16]
        viol = np.maximum(np.maximum(om - e._omega_max, -om), 0.0)
        info["omega_max"] = np.full(self.num_envs, e._omega_max)
        info["rotor_speed_violation"] = viol
        info["rotor_limit_exceeded"] = viol.any(axis=1)
