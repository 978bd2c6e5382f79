"""Adapters: any policy object as a reference policy, and the env's observation map.

:func:`as_policy` turns an SB3 model (TD3/DDPG extracted into numpy, other algorithms
around ``predict``), a registry name, a zip, a state-feedback object or a plain callable
into a :class:`~nmpc_gym.protocols.StatePolicy` the safety filter can roll out.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from nmpc_gym.models.base import Model
from nmpc_gym.policies.mlp import ReferencePolicy, default_substeps
from nmpc_gym.protocols import ObservationMap, StatePolicy, as_observation_map

__all__ = ["CallablePolicy", "as_policy", "observation_for"]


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

        import nmpc_gym

        gym.register_envs(nmpc_gym)
        spec = gym.spec(env_or_id)
        base_id = (spec.kwargs or {}).get("env_id")
        if base_id is not None:
            return observation_for(base_id)
        env = gym.make(env_or_id)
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
    """

    def __init__(
        self,
        fn: Callable[[np.ndarray], Any],
        observe: Callable[..., np.ndarray] | None = None,
        model: Model | None = None,
        dt: float | None = None,
        action_low: Sequence[float] | np.ndarray | None = None,
        action_high: Sequence[float] | np.ndarray | None = None,
    ) -> None:
        if not callable(fn):
            raise TypeError(f"CallablePolicy: {fn!r} is not callable")
        self.fn = fn
        self.observe_fn = as_observation_map(observe)
        self.model = model
        self.dt = None if dt is None else float(dt)
        self.action_low = None if action_low is None else np.asarray(action_low, float).ravel()
        self.action_high = None if action_high is None else np.asarray(action_high, float).ravel()

    def __call__(self, obs: Any) -> np.ndarray:
        u = np.asarray(self.fn(obs), dtype=np.float64).ravel()
        if self.action_low is not None and self.action_high is not None:
            u = np.clip(u, self.action_low, self.action_high)
        return u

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
) -> ReferencePolicy | CallablePolicy:
    """Adapt any policy object to ``obs -> physical action`` with ``observe``/``rollout``.

    Args:
        obj: a :class:`ReferencePolicy` / :class:`CallablePolicy` / any
            :class:`~nmpc_gym.protocols.StatePolicy` (returned as is), an object with
            ``act_state(x)`` only (raw states, rolled out here), a
            registry name (:func:`~nmpc_gym.policies.load_policy`), a path to an SB3
            TD3/DDPG zip, an SB3 model (TD3/DDPG: extracted into numpy; others: wrapped
            around ``predict(deterministic=True)``), or any callable ``obs -> action``.
        env: optional env supplying the defaults: physical bounds
            (``env.unwrapped.action_space``), observation map, model and ``dt``.
        observe, model, dt: override the env's defaults.
        action_low, action_high: physical action bounds.
        normalized: for SB3 models and zips: whether the model acts in ``[-1, 1]``
            (trained through ``RescaleAction``). Default: ``True`` if its action space
            is ``[-1, 1]`` and physical bounds are known, else ``False``.

    Returns:
        The adapted policy.
    """
    if isinstance(obj, ReferencePolicy | CallablePolicy | StatePolicy):
        return obj
    base = getattr(env, "unwrapped", None)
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
                obj, action_low, action_high, observe=observe, model=model, dt=dt
            )
        from nmpc_gym.policies.registry import load_policy

        return load_policy(obj, model=model)
    sb3_policy = getattr(obj, "policy", None)
    if sb3_policy is not None and hasattr(obj, "predict") and hasattr(sb3_policy, "action_space"):
        space = sb3_policy.action_space
        is_unit = bool(np.all(space.low == -1) and np.all(space.high == 1))
        if normalized is None:
            normalized = is_unit and action_low is not None
        low = action_low if normalized else space.low
        high = action_high if normalized else space.high
        if getattr(getattr(sb3_policy, "actor", None), "mu", None) is not None:
            return ReferencePolicy.from_sb3(obj, low, high, observe=observe, model=model, dt=dt)
        s_low, s_high = space.low.astype(float), space.high.astype(float)
        p_low, p_high = np.asarray(low, float), np.asarray(high, float)

        def act(o: np.ndarray) -> np.ndarray:
            a = np.asarray(
                obj.predict(np.asarray(o, dtype=np.float32), deterministic=True)[0], float
            )
            return p_low + (a - s_low) / (s_high - s_low) * (p_high - p_low)

        return CallablePolicy(act, observe, model, dt, low, high)
    act_state = getattr(obj, "act_state", None)
    if callable(act_state):  # a state-feedback policy without its own rollout
        return CallablePolicy(act_state, None, model, dt)  # its own actions, unclipped
    if callable(obj):
        return CallablePolicy(obj, observe, model, dt, action_low, action_high)
    raise TypeError(f"as_policy: cannot make a policy out of {type(obj).__name__}")
