"""The NMPC safety filter as a Gymnasium wrapper, a thin layer over the core.

The core is :class:`nmpc_gym.safety.SafetyFilter`.

The model, the limits and the control period come from ``env.unwrapped``; the OCP's
weights and horizon from the robot's preset (:mod:`nmpc_gym.presets`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from nmpc_gym._rebuild import Rebuildable
from nmpc_gym.models.base import Model
from nmpc_gym.nmpc.ocp import OCP
from nmpc_gym.nmpc.solver import RTIResult, RTISolver
from nmpc_gym.safety import SafetyFilter, filter_ocp

__all__ = ["NMPCSafetyFilter", "make_filtered_env"]


class NMPCSafetyFilter(Rebuildable, gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Run RTI NMPC every step to keep a policy's actions within the env's limits.

    Two ways to use it:

    1. **Action filter** — ``NMPCSafetyFilter(env)``: ``step(a)`` treats ``a`` as the
       proposed input, holds it over the horizon (a rollout of the constant input on
       the model is the reference) and applies the first NMPC input. An RL agent can
       be trained *through* the filter.
    2. **Reference policy** (thesis ch. 4) — ``NMPCSafetyFilter(env, policy=pi)``:
       ``step()`` (or ``step(None)``) rolls ``pi`` out on the model over the horizon
       from the current state and tracks that state-control trajectory. ``pi`` may be
       a :class:`~nmpc_gym.policies.ReferencePolicy`, an SB3 model, a registry name
       (``"pendubot-ddpg"``) or any callable ``obs -> action`` (see
       :func:`nmpc_gym.policies.as_policy`). Passing an action to ``step`` overrides the
       policy for that step (e.g. a balancing LQR near the goal).

    What is enforced is the env's own: the input bounds of ``env.unwrapped.model``
    (hard) and its :attr:`~nmpc_gym.models.Model.state_limits` (soft), e.g. a Pendubot
    made with ``u_max=0.3, dq_max=(6, 4)`` gets exactly those. The shooting interval
    defaults to the env's control period and each interval is integrated with the env's
    own ERK4 sub-steps (:func:`nmpc_gym.safety.filter_ocp`); horizon, weights, penalties
    and warm start come from the robot's preset for the mode
    (:meth:`nmpc_gym.presets.Preset.filter_settings`): a reference policy gets the
    thesis OCP (Pendubot: (4.1), N = 10 x env period, L2 rho = 40), the action filter a
    configuration that holds the limits against any proposal (Pendubot: a 0.6 s
    look-ahead of 2 ms + 58 x 10 ms, exact L1 rho = 1e4, the proposal as the first
    input's reference; quadrotors: the flight envelope of
    :class:`~nmpc_gym.presets._quadrotor.FlightLimits`). Explicit options win. A QP
    failure never crashes the loop: the solver falls back to the shifted previous
    solution and ``info`` says so.

    Args:
        env: an env whose ``unwrapped`` has ``model`` (:class:`~nmpc_gym.models.Model`)
            and ``dt`` (any ``nmpc_gym`` env).
        policy: optional reference policy (mode 2).
        ocp: a ready :class:`~nmpc_gym.nmpc.OCP` instead of the preset's.
        dt: shooting interval [s] (default: the env's period).
        steps: ERK4 sub-steps per interval (default: the env's integration step).
        warm_start: ``"reference"`` (initialise each RTI at the rollout), ``"shift"``
            (the shifted previous solution) or ``"auto"`` (the rollout when it is feasible,
            else the shift); default: the robot preset's choice for the mode
            (``filter_settings``: auto for the action filter, reference for a policy).
        qp_solver, qp_options, codegen: passed to :class:`~nmpc_gym.nmpc.RTISolver`.
        solver_options: further RTI solver options (``sqp_iters``, ``levenberg_marquardt``,
            ``line_search``, ``time_budget_us``, ...); default: the preset's.
        state_fn: ``env -> x`` giving the state the filter uses (default: the env's
            raw state ``env.unwrapped.state``, i.e. perfect state feedback); pass an
            estimator here when the plant is observed through noise.
        stage_params: ``(env, node_times) -> (N+1, n_p)`` stage parameters of the OCP for
            this step (``node_times`` relative to now, s), e.g. obstacle positions
            predicted over the horizon; ``None``: the OCP's own ``p``.
        tol: tolerance below which ``|applied - proposed|`` counts as unchanged.
        proposal_reference: ``"held"`` or ``"first"``
            (:class:`~nmpc_gym.safety.SafetyFilter`); default: the robot preset's choice
            (Pendubot action filter: ``"first"``; otherwise ``"held"``).
        **ocp_options: options of the preset's OCP (``N``, ``rho``, ``slack``, ``W``, ...).

    Over an env made with ``normalize_actions=True`` the wrapper speaks the env's units:
    proposals are in ``[-1, 1]`` (mapped onto the physical box before filtering) and the
    filtered input is sent to ``env.step`` normalised again; the OCP, its bounds and
    ``info["safety_filter"]`` stay in physical units.

    ``info["safety_filter"]`` after each step is the core's
    :class:`~nmpc_gym.safety.FilterReport`: ``proposed``, ``applied``, ``modified``,
    ``max_slack``, ``predicted_violation``, ``qp_status``, ``fallback``,
    ``reference_repaired``, ``qp_iter``, ``solve_time_us``, ``rollout_time_us``,
    ``loop_time_us``. At the end of an episode (terminated or truncated)
    ``info["safety_filter_episode"]`` holds :meth:`episode_report`: the max excess per
    constraint, modified steps and the mean modification, fallbacks, QP statuses and
    timing percentiles.

    Example:
        >>> import gymnasium as gym
        >>> import nmpc_gym
        >>> raw = gym.make("nmpc_gym/Pendubot-v0", dt=0.002, substeps=1, u_max=0.3)
        >>> env = NMPCSafetyFilter(raw, codegen=False)
        >>> env.ocp.N, float(env.ocp.dt[0]), float(env.ocp.dt[1]), float(env.ocp.ubu[0])
        (59, 0.002, 0.01, 0.3)
        >>> obs, info = env.reset(seed=0)
        >>> obs, r, term, trunc, info = env.step([1.0])   # beyond the 0.3 N m actuator
        >>> u = float(info["applied_action"][0])           # what the plant received:
        >>> 0.0 < u < 0.3   # held for 0.6 s, even 0.3 N m would break a velocity limit
        True
    """

    def __init__(
        self,
        env: gym.Env,
        policy: Any = None,
        *,
        ocp: OCP | None = None,
        dt: float | None = None,
        steps: int | None = None,
        warm_start: str | None = None,
        qp_solver: str = "auto",
        qp_options: dict[str, Any] | None = None,
        codegen: bool = True,
        solver_options: dict[str, Any] | None = None,
        state_fn: Callable[[gym.Env], np.ndarray] | None = None,
        stage_params: Callable[[gym.Env, np.ndarray], Any] | None = None,
        tol: float = 1e-6,
        proposal_reference: str | None = None,
        **ocp_options: Any,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self, policy=policy if isinstance(policy, str | None) else repr(policy),
            ocp=None if ocp is None else repr(ocp), dt=dt, steps=steps, warm_start=warm_start,
            qp_solver=qp_solver, qp_options=qp_options, codegen=codegen,
            solver_options=solver_options, tol=tol, proposal_reference=proposal_reference,
            **ocp_options,
        )  # fmt: skip
        gym.Wrapper.__init__(self, env)
        base = env.unwrapped
        model = getattr(base, "model", None)
        if not isinstance(model, Model) or not hasattr(base, "dt"):
            raise TypeError(
                "NMPCSafetyFilter needs an env whose unwrapped env has a `model` "
                f"(nmpc_gym.models.Model) and `dt`; got {type(base).__name__}"
            )
        if not isinstance(env.action_space, gym.spaces.Box) or env.action_space.shape != (
            model.nu,
        ):
            raise TypeError(
                f"NMPCSafetyFilter needs a Box action space of shape ({model.nu},), "
                f"got {env.action_space}"
            )
        # an env made with normalize_actions=True: proposals and env.step in [-1, 1], the
        # filter itself (OCP, reports) in physical units
        normalized = bool(getattr(base, "normalize_actions", False))
        self._normalized = normalized
        if ocp is not None and (ocp_options or dt is not None or steps is not None):
            raise ValueError("NMPCSafetyFilter: give either ocp=... or OCP options, not both")
        from nmpc_gym.presets import preset_for

        preset = preset_for(model)
        mode = "action" if policy is None else "reference"
        settings = {} if ocp is not None else preset.filter_settings(mode, base.dt)
        if warm_start is None:
            warm_start = settings.pop("warm_start", "reference")
        settings.pop("warm_start", None)
        preset_solver = settings.pop("solver_options", {})
        preset_reference = settings.pop("proposal_reference", "held")
        if proposal_reference is None:
            # "first" tracks the carried-over plan: not with a per-step restart
            proposal_reference = preset_reference if warm_start != "reference" else "held"
        if solver_options is None:
            solver_options = preset_solver
        if ocp is None:
            if dt is None and steps is None:
                dt = settings.pop("dt", None)
                steps = settings.pop("steps", None)
                n = ocp_options.get("N")
                if np.ndim(dt) and isinstance(n, int | np.integer) and 1 <= n != len(dt):
                    # a preset's non-uniform grid for another N: keep its first interval,
                    # repeat its last
                    dt = np.r_[dt[:1], np.full(int(n) - 1, dt[-1])]
            settings.pop("dt", None)
            settings.pop("steps", None)
            # the input bounds the plant accepts: the model's, within the env's declared
            # (float32) action space, so an applied bound is never "saturated" by the env
            space = env.action_space if not normalized else base.physical_action_space
            bounds = {
                "lbu": np.maximum(model.u_min, space.low.astype(np.float64)),
                "ubu": np.minimum(model.u_max, space.high.astype(np.float64)),
            }
            opts = {**bounds, **preset.env_options(base), **settings, **ocp_options}
            ocp = filter_ocp(
                model, base.dt, getattr(base, "substeps", 1), dt=dt, steps=steps, mode=mode,
                **opts,
            )  # fmt: skip
        if policy is not None:
            from nmpc_gym.policies import as_policy

            policy = as_policy(policy, env, model=model, codegen=codegen)
        self.core = SafetyFilter(
            model, ocp, period=base.dt, policy=policy, warm_start=warm_start,
            qp_solver=qp_solver, qp_options=qp_options, codegen=codegen, tol=tol,
            solver_options=solver_options, proposal_reference=proposal_reference,
        )  # fmt: skip
        self.state_fn = state_fn
        self.stage_params = stage_params

    # ------------------------------------------------------------------ views of the core
    @property
    def model(self) -> Model:
        """The prediction model (the env's nominal model)."""
        return self.core.model

    @property
    def ocp(self) -> OCP:
        """The OCP the filter solves."""
        return self.core.ocp

    @property
    def solver(self) -> RTISolver | None:
        """The RTI solver (``None`` after :meth:`close`)."""
        return self.core.solver

    @property
    def policy(self) -> Any:
        """The reference policy (``None``: action filter)."""
        return self.core.policy

    @property
    def warm_start(self) -> str:
        return self.core.warm_start

    def episode_report(self) -> dict[str, Any]:
        """The filter's report of the current episode
        (:meth:`nmpc_gym.safety.SafetyFilter.episode_report`)."""
        return self.core.episode_report()

    @property
    def last_result(self) -> RTIResult | None:
        """The last :class:`~nmpc_gym.nmpc.RTIResult`."""
        return self.core.last_result

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.core.reset()
        return obs, info

    def step(self, action: Any = None):
        x = self.state_fn(self.env) if self.state_fn is not None else self.env.unwrapped.state
        params = None
        if self.stage_params is not None:
            params = self.stage_params(self.env, self.core.node_times)
        if self._normalized and action is not None:
            try:
                action = self.env.unwrapped.to_physical(action)
            except (TypeError, ValueError):
                pass  # the core rejects it with its own, named error
        applied, report = self.core(x, action, params=params)
        if self._normalized:
            applied = self.env.unwrapped.to_normalized(applied)
        obs, reward, terminated, truncated, info = self.env.step(applied)
        info = dict(info)
        info["safety_filter"] = report
        if terminated or truncated:
            self.core.record_state(self.env.unwrapped.state)
            info["safety_filter_episode"] = self.core.episode_report()
        return obs, reward, terminated, truncated, info

    def close(self) -> None:
        self.core.close()
        super().close()


def make_filtered_env(
    env_id: str,
    preset: str | None = None,
    filter_kwargs: dict[str, Any] | None = None,
    **env_kwargs: Any,
) -> NMPCSafetyFilter:
    """Entry point of the registered filtered ids: ``env_id`` (raw) behind the safety filter.

    The action is the *proposed* input; the filter (action-filter mode) applies the
    closest input that keeps the env's limits. Train an RL agent on such an id to learn
    *through* the filter.

    Args:
        env_id: the raw env's id (made without its time limit; the filtered id has its own).
        preset: name of filter settings in the robot preset's ``filter_presets``
            (e.g. ``"filtered"`` for the Pendubot), or ``None`` for the defaults.
        filter_kwargs: :class:`NMPCSafetyFilter` options, merged over the preset's.
        **env_kwargs: arguments of the raw env.

    Raises:
        ValueError: for a preset name the robot does not define.
    """
    from gymnasium.envs.registration import load_env_creator

    from nmpc_gym.presets import preset_for

    spec = gym.spec(env_id)
    creator = (
        load_env_creator(spec.entry_point)
        if isinstance(spec.entry_point, str)
        else spec.entry_point
    )
    env = creator(**{**spec.kwargs, **env_kwargs})
    settings: dict[str, Any] = {}
    if preset is not None:
        known = preset_for(env.unwrapped.model).filter_presets
        if preset not in known:
            raise ValueError(
                f"make_filtered_env: unknown preset {preset!r} for {env_id}; known: {sorted(known)}"
            )
        settings = dict(known[preset])
    return NMPCSafetyFilter(env, **{**settings, **(filter_kwargs or {})})
