"""Adapters: any policy object as a reference policy, and the env's observation map.

:func:`as_policy` turns an SB3 model (TD3, DDPG, SAC, PPO, A2C: their MLP actors
extracted into numpy; anything else around ``predict(deterministic=True)``), a torch
module (an ``nn.Sequential`` MLP extracted, anything else called batched), a registry
name, a zip, a state-feedback object or a plain callable into a
:class:`~nmpc_gym.protocols.StatePolicy` the safety filter can roll out, and checks
that it was built for the env it is given (:func:`check_policy`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from nmpc_gym.models.base import Model
from nmpc_gym.policies.mlp import PolicyMismatch, ReferencePolicy, default_substeps
from nmpc_gym.policies.sb3 import NotAnMLP
from nmpc_gym.protocols import ObservationMap, StatePolicy, as_observation_map

__all__ = ["CallablePolicy", "PolicyMismatch", "as_policy", "check_policy", "observation_for"]


def _base_env_id(env_id: str) -> str:
    import gymnasium as gym

    import nmpc_gym

    gym.register_envs(nmpc_gym)
    spec = gym.spec(env_id)
    base_id = (spec.kwargs or {}).get("env_id")
    return env_id if base_id is None else _base_env_id(base_id)


def observation_for(env_or_id: Any) -> ObservationMap:
    """The raw-state -> observation map of an env (an instance, wrapped or not, or an id).

    The map is the env's own ``unwrapped.observation_map`` (see
    :class:`nmpc_gym.protocols.ObservationMap`); for an id, the env is made once to read
    it (a filtered id made by :func:`nmpc_gym.wrappers.make_filtered_env` names its base
    env in its spec, which is made instead, without a filter).

    Raises:
        ValueError: if the env has no observation map (pass ``observe=`` explicitly then).
    """
    if isinstance(env_or_id, str):
        import gymnasium as gym

        env = gym.make(_base_env_id(env_or_id))
        try:
            return observation_for(env)
        finally:
            env.close()
    base = getattr(env_or_id, "unwrapped", env_or_id)
    obs_map = getattr(base, "observation_map", None)
    if obs_map is None:
        raise ValueError(
            f"observation_for: {type(base).__name__} has no raw-state observation map "
            "(an `observation_map` attribute); pass observe=... explicitly"
        )
    return obs_map


class CallablePolicy:
    """Adapter of any ``obs -> action`` callable to the reference-policy interface.

    Slower than :class:`ReferencePolicy` (one Python call per step) but works with
    anything: a torch module, an SB3 model without an extractable actor, a function.

    Args:
        fn: ``obs -> physical action``.
        observe: raw state -> observation (``None``: the policy takes raw states).
        model: dynamics for :meth:`rollout`.
        dt: default rollout interval [s].
        action_low, action_high: if given, actions are clipped to them.
        batched: ``fn`` also takes a batch ``(n, obs_dim)`` (one call per batch in
            :meth:`__call__`); else a batch is evaluated row by row.
        action_dim: the number of actions ``fn`` must return (default: from the
            bounds, else the model's inputs); a call returning another number raises
            ``ValueError`` (instead of a silent broadcast into the model's inputs).
        obs_dim: the observation size ``fn`` expects, if known (checked by
            :func:`check_policy`).
        label: how errors name the policy.
    """

    def __init__(
        self,
        fn: Callable[[np.ndarray], Any],
        observe: Callable[..., np.ndarray] | None = None,
        model: Model | None = None,
        dt: float | None = None,
        action_low: Sequence[float] | np.ndarray | None = None,
        action_high: Sequence[float] | np.ndarray | None = None,
        *,
        batched: bool = False,
        action_dim: int | None = None,
        obs_dim: int | None = None,
        label: str | None = None,
    ) -> None:
        if not callable(fn):
            raise TypeError(f"CallablePolicy: {fn!r} is not callable")
        self.fn = fn
        self.observe_fn = as_observation_map(observe)
        self.model = model
        self.dt = None if dt is None else float(dt)
        self.action_low = None if action_low is None else np.asarray(action_low, float).ravel()
        self.action_high = None if action_high is None else np.asarray(action_high, float).ravel()
        if action_dim is None:
            if self.action_low is not None:
                action_dim = self.action_low.size
            elif model is not None:
                action_dim = model.nu
        self.action_dim = None if action_dim is None else int(action_dim)
        self.obs_dim = None if obs_dim is None else int(obs_dim)
        self.batched = bool(batched)
        self.label = label or getattr(fn, "__name__", type(fn).__name__)

    def _finish(self, u: Any, shape: tuple[int, ...]) -> np.ndarray:
        u = np.asarray(u, dtype=np.float64).reshape(shape)
        if self.action_dim is not None and u.shape[-1] != self.action_dim:
            raise ValueError(
                f"CallablePolicy ({self.label}): the policy returned {u.shape[-1]} "
                f"action(s), the model takes {self.action_dim}"
            )
        if self.action_low is not None and self.action_high is not None:
            u = np.clip(u, self.action_low, self.action_high)
        return u

    def __call__(self, obs: Any) -> np.ndarray:
        """Physical action for one observation, or a batch ``(n, obs_dim)``."""
        o = np.asarray(obs)
        if o.ndim == 2:
            if self.batched:
                u = np.asarray(self.fn(o), dtype=np.float64)
                return self._finish(u, (o.shape[0], -1))
            return np.stack([self(row) for row in o])
        return self._finish(self.fn(obs), (-1,))

    def observe(self, x: Sequence[float] | np.ndarray, dtype: Any = np.float32) -> np.ndarray:
        """Raw state -> observation (identity without an observation map)."""
        if self.observe_fn is None:
            return np.asarray(x, dtype=dtype)
        return self.observe_fn(x, dtype=dtype)

    def act_state(self, x: Sequence[float] | np.ndarray) -> np.ndarray:
        """Physical action for a raw state."""
        return self(self.observe(x))

    def rollout(
        self,
        x0: Sequence[float] | np.ndarray,
        n_steps: int,
        dt_policy: float | None = None,
        substeps: int | None = None,
        out: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Same contract as :meth:`ReferencePolicy.rollout`."""
        if self.model is None:
            raise ValueError("CallablePolicy: no dynamics model for rollouts (pass model=...)")
        dt = self.dt if dt_policy is None else float(dt_policy)
        if dt is None:
            raise ValueError("CallablePolicy.rollout: give dt_policy")
        sim = self.model.simulator(dt, default_substeps(dt) if substeps is None else int(substeps))
        X = np.empty((n_steps + 1, self.model.nx)) if out is None else out[0]
        U = np.empty((n_steps, self.model.nu)) if out is None else out[1]
        X[0] = np.asarray(x0, dtype=float).ravel()
        for k in range(n_steps):
            U[k] = self.act_state(X[k])
            X[k + 1] = sim(X[k], U[k])[0]
        return X, U

    def __repr__(self) -> str:
        return f"CallablePolicy({self.label})"


class _TorchCallable:
    """A torch module as a batched numpy ``obs -> action`` function (no autograd)."""

    def __init__(self, module: Any) -> None:
        import torch

        self.module = module
        p = next(iter(module.parameters()), None)
        self.dtype = torch.float32 if p is None else p.dtype
        self.device = None if p is None else p.device
        self.np_dtype = np.float64 if self.dtype == torch.float64 else np.float32

    def __call__(self, obs: Any) -> np.ndarray:
        import torch

        o = np.ascontiguousarray(obs, dtype=self.np_dtype)
        with torch.inference_mode():
            t = torch.from_numpy(o if o.ndim == 2 else o[None])
            if self.device is not None and self.device.type != "cpu":
                t = t.to(self.device)
            a = self.module(t).detach().cpu().numpy().astype(np.float64)
        return a if o.ndim == 2 else a[0]

    @property
    def __name__(self) -> str:
        return type(self.module).__name__


def _is_torch_module(obj: Any) -> bool:
    mro = type(obj).__mro__
    return any(c.__name__ == "Module" and c.__module__.startswith("torch") for c in mro)


def _first_linear_in(module: Any) -> int | None:
    for m in module.modules():
        if type(m).__name__ == "Linear":
            return int(m.in_features)
    return None


def as_policy(
    obj: Any,
    env: Any = None,
    *,
    observe: Callable[..., np.ndarray] | None = None,
    model: Model | None = None,
    dt: float | None = None,
    action_low: Sequence[float] | np.ndarray | None = None,
    action_high: Sequence[float] | np.ndarray | None = None,
    normalized: bool | None = None,
    codegen: bool = True,
    check: bool = True,
) -> ReferencePolicy | CallablePolicy:
    """Adapt any policy object to ``obs -> physical action`` with ``observe``/``rollout``.

    Args:
        obj: a :class:`ReferencePolicy` / :class:`CallablePolicy` / any
            :class:`~nmpc_gym.protocols.StatePolicy` (returned as is), an object with
            ``act_state(x)`` only (raw states, rolled out here), a registry name
            (:func:`~nmpc_gym.policies.load_policy`), a path to an SB3 TD3/DDPG zip, an
            SB3 model (TD3, DDPG, SAC, PPO, A2C with MLP actors: extracted into numpy,
            the same actions as ``predict(obs, deterministic=True)``; other networks:
            wrapped around ``predict``), a torch module (an ``nn.Sequential`` of
            ``Linear`` and ``ReLU``/``Tanh``/``Identity`` extracted; others called
            batched under ``torch.inference_mode``; its output is the physical
            action), or any callable ``obs -> action``. Only continuous (Box) action
            spaces. ``VecNormalize`` statistics are not part of an SB3 model: pass
            ``observe=lambda x: vecnorm.normalize_obs(obs_map(x))`` yourself.
        env: optional env supplying the defaults: physical bounds
            (``env.unwrapped.action_space``), observation map, model and ``dt``.
        observe, model, dt: override the env's defaults.
        action_low, action_high: physical action bounds.
        normalized: for SB3 models and zips: whether the model acts in ``[-1, 1]``
            (trained through ``RescaleAction``). Default: ``True`` if its action space
            is ``[-1, 1]`` and physical bounds are known, else ``False``.
        codegen: allow compiling the policy's rollout to C (``False`` also switches it
            off on a :class:`ReferencePolicy` passed in); the rollout never compiles
            inside a ``step()`` anyway (see :mod:`nmpc_gym.policies.mlp`).
        check: with an env or model, reject a policy built for another robot,
            observation or action range (:func:`check_policy`).

    Returns:
        The adapted policy.

    Raises:
        PolicyMismatch: (a ``ValueError``) naming the mismatch, see :func:`check_policy`.
        TypeError: for objects that are no policy, or a non-Box SB3 action space.
    """
    base = getattr(env, "unwrapped", None)
    env_model = model if model is not None else getattr(base, "model", None)
    pi = _adapt(obj, env, base, observe, model, dt, action_low, action_high, normalized, codegen)
    if isinstance(pi, ReferencePolicy) and not codegen:
        pi.codegen = False
    if check and (env is not None or model is not None):
        check_policy(pi, env, model=env_model, observe=observe)
    return pi


def _adapt(
    obj: Any,
    env: Any,
    base: Any,
    observe: Any,
    model: Model | None,
    dt: float | None,
    action_low: Any,
    action_high: Any,
    normalized: bool | None,
    codegen: bool,
) -> ReferencePolicy | CallablePolicy:
    if isinstance(obj, ReferencePolicy | CallablePolicy | StatePolicy):
        return obj
    if base is not None:
        if action_low is None and hasattr(base, "action_space"):
            action_low, action_high = base.action_space.low, base.action_space.high
        if observe is None:
            try:
                observe = observation_for(env)
            except ValueError:
                observe = None
        model = model if model is not None else getattr(base, "model", None)
        dt = dt if dt is not None else getattr(base, "dt", None)
    if isinstance(obj, str):
        if obj.endswith(".zip"):
            return ReferencePolicy.from_zip(
                obj, action_low, action_high, observe=observe, model=model, dt=dt, codegen=codegen
            )
        from nmpc_gym.policies.registry import load_policy

        return load_policy(obj, model=model, codegen=codegen)
    sb3_policy = getattr(obj, "policy", None)
    if sb3_policy is not None and hasattr(obj, "predict") and hasattr(sb3_policy, "action_space"):
        return _adapt_sb3(obj, observe, model, dt, action_low, action_high, normalized, codegen)
    if _is_torch_module(obj):
        kw = {"observe": observe, "model": model, "dt": dt}
        try:
            return ReferencePolicy.from_torch(obj, action_low, action_high, codegen=codegen, **kw)
        except NotAnMLP:
            return CallablePolicy(
                _TorchCallable(obj), observe, model, dt, action_low, action_high,
                batched=True, obs_dim=_first_linear_in(obj), label=type(obj).__name__,
            )  # fmt: skip
    act_state = getattr(obj, "act_state", None)
    if callable(act_state):  # a state-feedback policy without its own rollout
        return CallablePolicy(act_state, None, model, dt, label=type(obj).__name__)  # unclipped
    if callable(obj):
        return CallablePolicy(obj, observe, model, dt, action_low, action_high)
    raise TypeError(f"as_policy: cannot make a policy out of {type(obj).__name__}")


def _adapt_sb3(
    obj: Any,
    observe: Any,
    model: Model | None,
    dt: float | None,
    action_low: Any,
    action_high: Any,
    normalized: bool | None,
    codegen: bool,
) -> ReferencePolicy | CallablePolicy:
    import gymnasium as gym

    sb3_policy = obj.policy
    space = sb3_policy.action_space
    algo = type(obj).__name__
    if not isinstance(space, gym.spaces.Box):
        raise TypeError(
            f"as_policy: {algo} acts in {space}; the safety filter needs a continuous "
            "(Box) action space"
        )
    is_unit = bool(np.all(space.low == -1) and np.all(space.high == 1))
    if normalized is None:
        normalized = is_unit and action_low is not None
    low = action_low if normalized else space.low
    high = action_high if normalized else space.high
    n = int(np.prod(space.shape))
    for b in (low, high):
        if b is not None and np.size(b) != n:
            raise PolicyMismatch(
                f"as_policy: {algo} gives {n} action(s); the env takes {np.size(b)} input(s)"
            )
    try:
        return ReferencePolicy.from_sb3(
            obj, low, high, observe=observe, model=model, dt=dt, codegen=codegen
        )
    except NotAnMLP:
        pass
    s_low, s_high = space.low.astype(float), space.high.astype(float)
    p_low, p_high = np.asarray(low, float), np.asarray(high, float)

    def act(o: np.ndarray) -> np.ndarray:
        a = np.asarray(obj.predict(np.asarray(o, dtype=np.float32), deterministic=True)[0], float)
        if not normalized:
            return a
        return p_low + (a - s_low) / (s_high - s_low) * (p_high - p_low)

    o_space = sb3_policy.observation_space
    obs_dim = int(np.prod(o_space.shape)) if isinstance(o_space, gym.spaces.Box) else None
    return CallablePolicy(
        act, observe, model, dt, low, high, batched=True, obs_dim=obs_dim,
        action_dim=int(np.prod(space.shape)), label=f"{algo}.predict",
    )  # fmt: skip


def _fmt(a: Any) -> str:
    return np.array2string(np.asarray(a, float), precision=4, separator=", ")


def _label(pi: Any) -> str:
    name = getattr(pi, "name", None)
    return f"policy {name!r}" if name else f"policy {pi!r}"


def check_policy(
    pi: Any,
    env: Any = None,
    *,
    model: Model | None = None,
    observe: Any = None,
    rtol: float = 1e-6,
) -> None:
    """Check that ``pi`` was built for ``env`` (and its ``model``); raise naming the mismatch.

    Checked where known: the robot (the model class of the policy's rollout model and
    of a shipped card's ``env_id``), the number of actions (the model's inputs), the
    observation (its size, and the observation map's class against the env's), and the
    action range: the policy's physical bounds must equal the env's action space (to
    ``rtol``), or contain it (the env narrows the actuator; the filter then holds the
    narrower bounds). A policy whose range does not cover the env's (another robot,
    another scaling) is rejected.

    Raises:
        PolicyMismatch: a ``ValueError`` whose message names the mismatch.
    """
    base = getattr(env, "unwrapped", None)
    model = model if model is not None else getattr(base, "model", None)
    label = _label(pi)
    where = type(base).__name__ if base is not None else type(model).__name__
    # the robot
    card = getattr(pi, "card", None) or {}
    if model is not None and card.get("env_id"):
        from nmpc_gym.policies.registry import card_model_class

        trained = card_model_class(card)
        if trained is not None and trained is not type(model):
            raise PolicyMismatch(
                f"as_policy: {label} was trained on {card['env_id']} (model "
                f"{trained.__name__}); this env's model is {type(model).__name__}"
            )
    pi_model = getattr(pi, "model", None)
    if model is not None and isinstance(pi_model, Model) and type(pi_model) is not type(model):
        raise PolicyMismatch(
            f"as_policy: {label} rolls out on a {type(pi_model).__name__} model; this env's "
            f"model is {type(model).__name__}"
        )
    # actions
    nu = model.nu if model is not None else None
    if nu is None and base is not None and hasattr(base, "action_space"):
        nu = int(np.prod(base.action_space.shape))
    a_dim = getattr(pi, "action_dim", None)
    if nu is not None and a_dim is not None and int(a_dim) != nu:
        names = getattr(model, "input_names", None)
        named = f" ({', '.join(names)})" if names else ""
        raise PolicyMismatch(
            f"as_policy: {label} gives {a_dim} action(s); {where} takes {nu} input(s){named}"
        )
    # observations
    env_map = None
    if base is not None:
        env_map = getattr(base, "observation_map", None)
    if observe is not None:
        env_map = as_observation_map(observe)
    pi_map = getattr(pi, "observe_fn", None)
    env_size = getattr(env_map, "size", -1) if env_map is not None else -1
    if env_size < 0 and base is not None and hasattr(base, "observation_space"):
        shape = getattr(base.observation_space, "shape", None)
        env_size = int(np.prod(shape)) if shape else -1
    pi_size = getattr(pi_map, "size", -1) if pi_map is not None else -1
    o_dim = getattr(pi, "obs_dim", None)
    if o_dim is not None and pi_size >= 0 and int(o_dim) != pi_size:
        raise PolicyMismatch(
            f"as_policy: {label} takes {o_dim} observation entries; its observation map "
            f"{type(pi_map).__name__} gives {pi_size}"
        )
    if pi_map is not None and env_map is not None and pi_map is not env_map:
        if pi_size >= 0 and env_size >= 0 and pi_size != env_size:
            raise PolicyMismatch(
                f"as_policy: {label} observes {pi_size} entries ({type(pi_map).__name__}); "
                f"{where}'s observation has {env_size} ({type(env_map).__name__})"
            )
        generic = "_CallableObservation"
        names = (type(pi_map).__name__, type(env_map).__name__)
        if generic not in names and names[0] != names[1]:
            raise PolicyMismatch(
                f"as_policy: {label} observes through {names[0]}; {where} observes "
                f"through {names[1]}"
            )
    elif o_dim is not None and pi_map is None and env_size >= 0 and int(o_dim) != env_size:
        raise PolicyMismatch(
            f"as_policy: {label} takes {o_dim} observation entries; {where}'s observation "
            f"has {env_size}"
        )
    # action range
    p_lo, p_hi = getattr(pi, "action_low", None), getattr(pi, "action_high", None)
    if p_lo is None or p_hi is None:
        return
    e_lo = e_hi = None
    if base is not None and hasattr(base, "action_space") and hasattr(base.action_space, "low"):
        e_lo, e_hi = base.action_space.low, base.action_space.high
    elif model is not None and hasattr(model, "u_min"):
        e_lo, e_hi = model.u_min, model.u_max
    if e_lo is None:
        return
    p_lo, p_hi = np.asarray(p_lo, float).ravel(), np.asarray(p_hi, float).ravel()
    e_lo, e_hi = np.asarray(e_lo, float).ravel(), np.asarray(e_hi, float).ravel()
    if p_lo.shape != e_lo.shape:
        return  # already reported as an action-count mismatch where known
    scale = np.maximum(1.0, np.abs(np.where(np.isfinite(e_hi - e_lo), e_hi - e_lo, 1.0)))
    tol = rtol * scale + 1e-7 * np.maximum(np.abs(np.nan_to_num(e_lo)), np.abs(np.nan_to_num(e_hi)))
    covers = np.all(p_lo <= e_lo + tol) and np.all(p_hi >= e_hi - tol)
    if not covers:
        raise PolicyMismatch(
            f"as_policy: {label} acts in [{_fmt(p_lo)}, {_fmt(p_hi)}]; {where}'s action "
            f"space is [{_fmt(e_lo)}, {_fmt(e_hi)}] (action bounds differ: a policy for "
            "another robot or action scaling; pass normalized=True/False or "
            "action_low/action_high for an SB3 model, or check=False)"
        )
