"""NMPC safety filter: real-time-iteration NMPC that enforces a robot's limits over any policy.

The thesis' design (ch. 4, "Reference trajectory"): at every sampling instant the
(unconstrained) policy is rolled out on the dynamic model with ERK4 over the
prediction horizon, from the current state; the state-control trajectory becomes
the time-varying reference of OCP (4.1), and the RTI NMPC (Algorithm 1) returns the
closest input that respects the hard input bounds and the soft state constraints.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from nmpc_gym.models.base import Model
from nmpc_gym.nmpc import OCP, RTISolver
from nmpc_gym.nmpc.solver import RTIResult

__all__ = ["NMPCSafetyFilter", "default_ocp"]


def default_ocp(model: Model, *, dt: float | None = None, **options: Any) -> OCP:
    """The package's default filter OCP for a model (thesis values where the thesis has them).

    * Pendubot: OCP (4.1) — N = 10, W = diag(3, 3, 1, 1, 5), W_N = diag(3, 3, 1, 1),
      ``|u| <= 0.4`` hard, ``|dq| <= (7.8, 5)`` soft with rho = 40 (``slack="l2"``, or
      ``"l1"`` for the exact penalty); shooting interval ``dt`` (default 2 ms).
    * Crazyflie: OCP (5.1) with the weights of sec. 5.4.3, N = 20, dt = 15 ms.
    * Any other model: ``N = 10`` intervals of ``dt``, identity weights on (x, u),
      the model's input bounds.

    Keyword options are passed to the builder (e.g. ``N``, ``rho``, ``slack``) or to
    :class:`~nmpc_gym.nmpc.OCP` (``W``, ``idxbx``, ...).
    """
    from nmpc_gym.models.pendubot import Pendubot
    from nmpc_gym.models.quadrotor import Crazyflie
    from nmpc_gym.nmpc.problems import crazyflie_ocp, pendubot_ocp

    if isinstance(model, Pendubot):
        return pendubot_ocp(model, dt=0.002 if dt is None else dt, **options)
    if isinstance(model, Crazyflie):
        options.setdefault("N", 20)
        return crazyflie_ocp(model=model, dt=0.015 if dt is None else dt, **options)
    options.setdefault("N", 10)
    return OCP(model, dt=0.01 if dt is None else dt, **options)


class NMPCSafetyFilter(gym.Wrapper):
    """Run RTI NMPC every step to keep a policy's actions within the robot's limits.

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

    If the reference satisfies every constraint the NMPC's optimum *is* the reference,
    so a benign policy passes through unchanged; otherwise the filter returns the
    closest (in the weighted LS sense) input that keeps the predicted motion inside
    the limits, with soft state constraints penalised by L2 (``slack="l2"``, thesis) or
    exact L1 (``slack="l1"``) slacks. A QP failure never crashes the loop: the solver
    falls back to the shifted previous solution and ``info`` says so.

    Args:
        env: an env whose ``unwrapped`` has ``model`` and ``dt`` (any ``nmpc_gym`` env).
        policy: optional reference policy (mode 2).
        ocp: a ready :class:`~nmpc_gym.nmpc.OCP` to use instead of :func:`default_ocp`.
        dt: NMPC shooting interval [s] (default: the model's default in
            :func:`default_ocp`); need not equal the env's control period.
        warm_start: ``"reference"`` (initialise each RTI at the rollout, default) or
            ``"shift"`` (the classical shifted previous solution, thesis sec. 2.5).
        qp_solver, qp_options, codegen: passed to :class:`~nmpc_gym.nmpc.RTISolver`.
        state_fn: ``env -> x`` giving the state the filter uses (default: the env's
            raw state ``env.unwrapped.state``, i.e. perfect state feedback); pass an
            estimator here when the plant is observed through noise.
        tol: tolerance below which ``|applied - proposed|`` counts as unchanged.
        **ocp_options: options of the OCP builder (``N``, ``rho``, ``slack``, ``W``, ...).

    ``info["safety_filter"]`` after each step holds ``proposed``, ``applied``,
    ``modified``, ``max_slack``, ``predicted_violation``, ``qp_status``, ``fallback``,
    ``reference_repaired`` (the rollout diverged and was held at its last finite state),
    ``qp_iter``, ``solve_time_us``, ``rollout_time_us`` and ``loop_time_us``.

    Example:
        >>> import gymnasium as gym
        >>> import nmpc_gym
        >>> raw = gym.make("nmpc_gym/Pendubot-v0", dt=0.002, substeps=1)
        >>> env = NMPCSafetyFilter(raw, codegen=False)
        >>> obs, info = env.reset(seed=0)
        >>> obs, r, term, trunc, info = env.step([1.0])   # beyond the 0.4 N m actuator
        >>> float(info["safety_filter"]["applied"][0]) <= 0.4
        True
    """

    def __init__(
        self,
        env: gym.Env,
        policy: Any = None,
        *,
        ocp: OCP | None = None,
        dt: float | None = None,
        warm_start: str = "reference",
        qp_solver: str = "auto",
        qp_options: dict[str, Any] | None = None,
        codegen: bool = True,
        state_fn: Callable[[gym.Env], np.ndarray] | None = None,
        tol: float = 1e-6,
        **ocp_options: Any,
    ) -> None:
        super().__init__(env)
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
        if warm_start not in ("reference", "shift"):
            raise ValueError(
                f"NMPCSafetyFilter.warm_start: expected 'reference' or 'shift', got {warm_start!r}"
            )
        self.model = model
        if ocp is not None and (ocp_options or dt is not None):
            raise ValueError("NMPCSafetyFilter: give either ocp=... or OCP options, not both")
        self.ocp = ocp if ocp is not None else default_ocp(model, dt=dt, **ocp_options)
        if self.ocp.nx != model.nx or self.ocp.nu != model.nu:
            raise ValueError(
                f"NMPCSafetyFilter: OCP has nx={self.ocp.nx}, nu={self.ocp.nu}; "
                f"the env's model has nx={model.nx}, nu={model.nu}"
            )
        self.warm_start = warm_start
        h = self.ocp.dt
        self._uniform = bool(np.all(h == h[0]))
        # The solver's own shift drops one shooting node; it is the right warm start only
        # when the filter runs once per shooting interval. Otherwise the filter shifts
        # the previous solution by the env's period itself (interpolating states).
        self._solver_shift = warm_start == "shift" and self._uniform and abs(h[0] - base.dt) < 1e-12
        self.solver = RTISolver(
            self.ocp,
            qp_solver=qp_solver,
            codegen=codegen,
            shift=self._solver_shift,
            qp_options=qp_options,
        )
        self.tol = float(tol)
        self.state_fn = state_fn
        self.policy = None
        if policy is not None:
            if hasattr(policy, "act_state"):  # already a state-feedback reference policy
                self.policy = policy
            else:
                from nmpc_gym.policies import as_policy

                self.policy = as_policy(policy, env, model=model)
        N, nx, nu = self.ocp.N, model.nx, model.nu
        self._X = np.zeros((N + 1, nx))
        self._U = np.zeros((N, nu))
        self._yref = np.zeros((N, nx + nu))
        self._sims = [model.simulator(float(h), self.ocp.steps) for h in self.ocp.dt]
        self._hold = None
        if self._uniform:
            from nmpc_gym._casadi import BufferedFunction

            F = model.discretize(float(h[0]), self.ocp.steps)
            self._hold = BufferedFunction(F.mapaccum(N))
        self._t_nodes = np.concatenate([[0.0], np.cumsum(h)])
        self._env_dt = float(base.dt)
        self._lbu = np.asarray(self.ocp.lbu, dtype=float)
        self._ubu = np.asarray(self.ocp.ubu, dtype=float)
        self._idxbx = np.asarray(getattr(self.ocp, "idxbx", []), dtype=int)
        self._lbx = np.asarray(getattr(self.ocp, "lbx", []), dtype=float)
        self._ubx = np.asarray(getattr(self.ocp, "ubx", []), dtype=float)
        self._initialised = False
        self.last_result: RTIResult | None = None

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.solver.reset()
        self._initialised = False
        self.last_result = None
        return obs, info

    def step(self, action: Any = None):
        t0 = time.perf_counter()
        x = self._state()
        if action is None and self.policy is None:
            raise ValueError(
                "NMPCSafetyFilter.step: action is None but no reference policy was given"
            )
        a = None if action is None else self._check_action(action)
        repaired = False
        if np.all(np.isfinite(x)):
            if a is None:
                self._rollout_policy(x)
            else:
                self._rollout_hold(x, a)
            repaired = self._sanitize_reference()
            t1 = time.perf_counter()
            self._yref[:, : self.model.nx] = self._X[:-1]
            self._yref[:, self.model.nx :] = self._U
            self.solver.set_reference(self._yref, self._X[-1])
            if self.warm_start == "reference" or not self._initialised:
                self.solver.init_trajectory(self._X, np.clip(self._U, self._lbu, self._ubu))
                self._initialised = True
        else:  # a broken state estimate: the solver falls back (status "nan_input")
            t1 = time.perf_counter()
            if a is not None:
                self._U[0] = a
        res = self.solver.step(x)
        self.last_result = res
        if self.warm_start == "shift" and not self._solver_shift:
            self._shift_by_env_period(res)
        applied = np.clip(res.u0, self._lbu, self._ubu)
        proposed = self._U[0].copy()
        t2 = time.perf_counter()
        obs, reward, terminated, truncated, info = self.env.step(applied)
        info = dict(info)
        info["safety_filter"] = {
            "proposed": proposed,
            "applied": applied.copy(),
            "modified": bool(np.max(np.abs(applied - proposed)) > self.tol),
            "max_slack": float(max(np.max(res.sl, initial=0.0), np.max(res.su, initial=0.0))),
            "predicted_violation": self._predicted_violation(res.x),
            "qp_status": str(res.status),
            "fallback": bool(res.fallback),
            "reference_repaired": repaired,
            "qp_iter": int(res.qp_iter),
            "solve_time_us": float(res.time_total),
            "rollout_time_us": (t1 - t0) * 1e6,
            "loop_time_us": (t2 - t0) * 1e6,
        }
        return obs, reward, terminated, truncated, info

    def close(self) -> None:
        self.solver = None  # type: ignore[assignment]
        self._sims = []
        super().close()

    # ------------------------------------------------------------------ internals
    def _state(self) -> np.ndarray:
        x = self.state_fn(self.env) if self.state_fn is not None else self.env.unwrapped.state
        return np.asarray(x, dtype=float).reshape(self.model.nx)

    def _check_action(self, action: Any) -> np.ndarray:
        try:
            a = np.asarray(action, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ValueError(
                f"NMPCSafetyFilter.step: action must be numeric of shape ({self.model.nu},), "
                f"got {action!r}"
            ) from exc
        if a.size != self.model.nu or a.ndim > 2:
            raise ValueError(
                f"NMPCSafetyFilter.step: expected action of shape ({self.model.nu},), "
                f"got shape {a.shape}"
            )
        a = a.reshape(self.model.nu)
        if not np.all(np.isfinite(a)):
            raise ValueError(f"NMPCSafetyFilter.step: action must be finite, got {a.tolist()}")
        return a

    def _rollout_hold(self, x: np.ndarray, a: np.ndarray) -> None:
        """Reference = the model driven by the proposed input held over the horizon.

        The input reference is the proposal itself; the state reference is what the
        robot would do with it, i.e. with the proposal saturated by the actuator.
        """
        X, U = self._X, self._U
        X[0] = x
        U[:] = np.clip(a, self._lbu, self._ubu)
        if self._hold is not None:
            X[1:] = self._hold(x, U.T)[0].T
        else:
            for k, sim in enumerate(self._sims):
                X[k + 1] = sim(X[k], U[k])[0]
        U[:] = a

    def _sanitize_reference(self) -> bool:
        """Replace a diverging (non-finite) rollout by holding its last finite state.

        Returns whether the reference had to be repaired (reported in ``info``).
        """
        X, U = self._X, self._U
        ok_x = np.all(np.isfinite(X), axis=1)
        ok_u = np.all(np.isfinite(U), axis=1)
        if ok_x.all() and ok_u.all():
            return False
        if not ok_u.all():
            U[~ok_u] = np.clip(0.0, self._lbu, self._ubu)
        if not ok_x.all():
            bad = max(int(np.argmin(ok_x)), 1)  # X[0] is the (finite) measured state
            X[bad:] = X[bad - 1]
        return True

    def _shift_by_env_period(self, res: RTIResult) -> None:
        """Warm start: the new solution shifted by one env period (states interpolated)."""
        t = self._t_nodes
        tq = np.minimum(t + self._env_dt, t[-1])
        Xw = np.empty_like(res.x)
        for i in range(Xw.shape[1]):
            Xw[:, i] = np.interp(tq, t, res.x[:, i])
        k = np.minimum(np.searchsorted(t, tq[:-1], side="right") - 1, self.ocp.N - 1)
        self.solver.init_trajectory(Xw, res.u[k])

    def _rollout_policy(self, x: np.ndarray) -> None:
        """Reference = the policy rolled out on the model (ERK4) from ``x``."""
        pol = self.policy
        if self._uniform and hasattr(pol, "rollout"):
            pol.rollout(
                x, self.ocp.N, float(self.ocp.dt[0]), self.ocp.steps, out=(self._X, self._U)
            )
            return
        X, U = self._X, self._U
        X[0] = x
        for k, sim in enumerate(self._sims):
            U[k] = pol.act_state(X[k])
            X[k + 1] = sim(X[k], U[k])[0]

    def _predicted_violation(self, Xp: np.ndarray) -> float:
        if self._idxbx.size == 0:
            return 0.0
        z = Xp[1:, self._idxbx]
        return float(max(np.max(self._lbx - z), np.max(z - self._ubx), 0.0))


#: Filter settings of ``nmpc_gym/PendubotFiltered-v0``: one RTI per 20 ms env step,
#: 10 shooting intervals of 20 ms (a 200 ms look-ahead), ERK4 with 4 sub-steps (5 ms,
#: as accurate as the plant's 2 ms steps for this motion), a stiff L2 slack penalty.
PENDUBOT_FILTERED_DEFAULTS: dict[str, Any] = {
    "N": 10,
    "dt": 0.02,
    "steps": 4,
    "slack": "l2",
    "rho": 1e4,
    "warm_start": "shift",
}


def make_filtered_pendubot(
    filter_kwargs: dict[str, Any] | None = None, **env_kwargs: Any
) -> NMPCSafetyFilter:
    """Entry point of ``nmpc_gym/PendubotFiltered-v0``: the Pendubot behind the filter.

    The action is the *proposed* torque; the filter (action-filter mode) applies the
    closest torque that keeps the chapter-4 velocity bounds. Train an RL agent on this
    id to learn a swing-up *through* the filter.

    Args:
        filter_kwargs: :class:`NMPCSafetyFilter` options, merged over
            :data:`PENDUBOT_FILTERED_DEFAULTS`.
        **env_kwargs: :class:`~nmpc_gym.envs.pendubot.PendubotEnv` arguments.
    """
    from nmpc_gym.envs.pendubot import PendubotEnv

    return NMPCSafetyFilter(
        PendubotEnv(**env_kwargs), **{**PENDUBOT_FILTERED_DEFAULTS, **(filter_kwargs or {})}
    )


#: Filter settings of ``nmpc_gym/PendubotFilteredShort-v0``: those of
#: :data:`PENDUBOT_FILTERED_DEFAULTS` with a 3-interval (60 ms) look-ahead. In action-filter
#: mode the reference is the proposed torque *held* over the whole horizon; a policy does
#: not hold its torque for 200 ms, so with N = 10 the filter reacts to violations the
#: policy would never cause and blunts the energy pumping (the shipped swing-up policies
#: succeed 0/20 through ``PendubotFiltered-v0``, 20/20 through this env; the cliff lies
#: between N = 6 and N = 7, measured). The velocity bounds are kept just the same.
PENDUBOT_FILTERED_SHORT_DEFAULTS: dict[str, Any] = {**PENDUBOT_FILTERED_DEFAULTS, "N": 3}


def make_filtered_pendubot_short(
    filter_kwargs: dict[str, Any] | None = None, **env_kwargs: Any
) -> NMPCSafetyFilter:
    """Entry point of ``nmpc_gym/PendubotFilteredShort-v0``: as :func:`make_filtered_pendubot`
    with :data:`PENDUBOT_FILTERED_SHORT_DEFAULTS` (a 60 ms look-ahead of the held proposal),
    the env to train a swing-up policy *through* the filter on.

    Args:
        filter_kwargs: :class:`NMPCSafetyFilter` options, merged over
            :data:`PENDUBOT_FILTERED_SHORT_DEFAULTS`.
        **env_kwargs: :class:`~nmpc_gym.envs.pendubot.PendubotEnv` arguments.
    """
    return make_filtered_pendubot(
        {**PENDUBOT_FILTERED_SHORT_DEFAULTS, **(filter_kwargs or {})}, **env_kwargs
    )
