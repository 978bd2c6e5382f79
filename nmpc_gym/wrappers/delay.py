"""Communication delay between a controller and the robot (thesis sec. 5.3.1).

The Crazyflie of chapter 5 is flown over a radio link: measurements reach the
controller ``tau_1`` late, inputs reach the motors ``tau_2`` late (plus the solve
time ``tau_c``); only the round-trip time ``tau_r = tau_1 + tau_2 + tau_c`` can be
measured. :class:`CommunicationDelay` puts such a link between any ``nmpc_gym``
env and the agent.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import casadi as ca
import gymnasium as gym
import numpy as np

from nmpc_gym._casadi import BufferedFunction
from nmpc_gym._validate import as_choice, as_finite_float, as_int, as_vector
from nmpc_gym.models.base import erk4

__all__ = ["CommunicationDelay"]

_EPS = 1e-9
#: Longest delay accepted, in control periods (bounds the history and the action queue).
MAX_DELAY_PERIODS = 10_000


class CommunicationDelay(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Delay the measurements and the actuation of an ``nmpc_gym`` environment.

    * **Actuation delay** ``tau_2`` (a whole number of control periods ``a``): the
      action passed to ``step`` at period ``n`` is applied by the plant at period
      ``n + a``; the first ``a`` periods apply ``initial_action`` (the hover input for
      a quadrotor, as if the vehicle were hovering before the episode).
    * **Measurement delay** ``tau_1`` (any duration >= 0, optionally with seeded
      jitter): after period ``n`` the agent gets the observation and raw state of
      time ``t_{n+1} - tau_1``. Whole periods are the stored samples, exactly; a
      fraction of a period is obtained *with the model*: the plant's ERK4 from the
      sample before, under the input the plant applied then. Before ``t = 0`` the
      measurement is the initial one.

    The RTT ``tau_1 + tau_2`` is all a delay compensator needs (thesis sec. 5.3.1:
    the latencies can be placed where convenient as long as the RTT is unchanged);
    :meth:`from_rtt` splits an RTT into a whole-period actuation part and the rest on
    the measurement side. A fractional *actuation* delay would switch the input
    inside a control period, which the env's zero-order hold cannot apply, so it
    raises ``ValueError`` (move the fraction to ``measurement_delay``).

    What the agent sees (what a real controller would):

    * the observation: the env's observation of the delayed time (linearly
      interpolated between the two bracketing samples for a fractional delay);
    * ``info["state"]``: the **delayed raw-state measurement**;
    * ``info["true_state"]``: the undelayed plant state (for logging and metrics);
    * ``info["delay"]``: ``measurement_delay``, ``actuation_delay``, ``rtt`` (this
      step's realised values [s]), ``measurement_time`` (time stamp of the
      measurement, env clock [s]), ``sent_action`` and ``applied_action``.

    Rewards and terminations are those of the plant (undelayed).

    Args:
        env: an env whose ``unwrapped`` has ``model``, ``plant``, ``dt`` and
            ``substeps`` (any :class:`~nmpc_gym.envs.base.ModelEnv`).
        measurement_delay: ``tau_1`` [s], >= 0.
        actuation_delay: ``tau_2`` [s], a whole multiple of ``dt``.
        jitter: half-open uniform jitter ``[0, jitter)`` [s] added to each step's
            measurement delay (seeded: ``seed`` or ``reset(seed=...)``).
        initial_action: what the plant applies before the first delayed action
            arrives (default: the model's hover input if it has ``hover()``, else the
            action-space point closest to 0).
        seed: seed of the jitter generator.

    Raises:
        TypeError: for an env that is not an ``nmpc_gym`` env, or arguments of a wrong type.
        ValueError: for delays that are negative, non-finite or longer than
            ``MAX_DELAY_PERIODS`` periods, a fractional actuation delay, or an
            ``initial_action`` of the wrong shape or non-finite. Every argument is checked
            before anything is set; :meth:`step` rejects a bad action at the call that
            brings it (not when it reaches the plant).

    Example:
        >>> import gymnasium as gym
        >>> import nmpc_gym
        >>> env = CommunicationDelay.from_rtt(gym.make("nmpc_gym/Crazyflie-v0"), 0.06)
        >>> env.measurement_delay, env.actuation_delay
        (0.03, 0.03)
        >>> obs, info = env.reset(seed=0)
        >>> obs, r, term, trunc, info = env.step(env.initial_action)
        >>> round(info["delay"]["rtt"], 3), info["delay"]["measurement_time"] < 0
        (0.06, True)
    """

    def __init__(
        self,
        env: gym.Env,
        measurement_delay: float = 0.0,
        actuation_delay: float = 0.0,
        *,
        jitter: float = 0.0,
        initial_action: Any = None,
        seed: int | None = None,
    ) -> None:
        where = "CommunicationDelay"
        if not isinstance(env, gym.Env):
            raise TypeError(f"{where}: env must be a gymnasium Env, got {type(env).__name__}")
        base = env.unwrapped
        for attr in ("model", "plant", "dt", "substeps"):
            if not hasattr(base, attr):
                raise TypeError(
                    f"CommunicationDelay: env.unwrapped must be an nmpc_gym ModelEnv with "
                    f"`{attr}`, got {type(base).__name__}"
                )
        if not isinstance(env.action_space, gym.spaces.Box):
            raise TypeError(f"CommunicationDelay: needs a Box action space, got {env.action_space}")
        dt = float(base.dt)
        d_max = MAX_DELAY_PERIODS * dt
        measurement_delay = as_finite_float(
            "measurement_delay", measurement_delay, 0.0, d_max, where=where
        )
        actuation_delay = as_finite_float(
            "actuation_delay", actuation_delay, 0.0, d_max, where=where
        )
        jitter = as_finite_float("jitter", jitter, 0.0, d_max - measurement_delay, where=where)
        if seed is not None:
            seed = as_int("seed", seed, 0, 2**63 - 1, where=where)
        model = base.model
        if initial_action is not None:
            initial_action = as_vector("initial_action", initial_action, model.nu, where=where)
        gym.utils.RecordConstructorArgs.__init__(
            self, measurement_delay=measurement_delay, actuation_delay=actuation_delay,
            jitter=jitter, initial_action=None if initial_action is None else list(initial_action),
            seed=seed,
        )  # fmt: skip
        gym.Wrapper.__init__(self, env)
        self.dt = dt
        a = actuation_delay / self.dt
        if abs(a - round(a)) > 1e-6:
            raise ValueError(
                f"CommunicationDelay: actuation_delay={actuation_delay} s is not a whole number "
                f"of control periods (dt={self.dt} s); put the fraction on measurement_delay "
                "(only the round-trip time matters to a compensator, thesis sec. 5.3.1)"
            )
        self.actuation_steps = round(a)
        self.actuation_delay = self.actuation_steps * self.dt
        self.measurement_delay = float(measurement_delay)
        self.jitter = float(jitter)
        if initial_action is None:  # the input that holds the robot's operating point
            initial_action = model.equilibrium()[1]
        self.initial_action = np.asarray(initial_action, dtype=np.float64).reshape(model.nu)
        self._rng = np.random.default_rng(seed)
        n_hist = math.ceil((self.measurement_delay + self.jitter) / self.dt) + 3
        self._xs: deque[np.ndarray] = deque(maxlen=n_hist)  # x_k, k = n - len + 1 .. n
        # _us[i]: the input applied from _xs[i] on (the newest entry is not known yet)
        self._us: deque[np.ndarray] = deque(maxlen=n_hist)
        self._obs: deque[np.ndarray] = deque(maxlen=n_hist)
        self._queue: deque[np.ndarray] = deque()
        self._n = 0
        self._frac_fun: BufferedFunction | None = None
        self._frac_plant: Any = None

    # ---------------------------------------------------------------- construction
    @classmethod
    def from_rtt(
        cls,
        env: gym.Env,
        rtt: float,
        *,
        unit: str = "s",
        actuation_steps: int | None = None,
        **kwargs: Any,
    ) -> CommunicationDelay:
        """Wrap ``env`` with a round-trip time ``rtt`` split over both directions.

        Args:
            env: the env.
            rtt: round-trip time, in seconds (``unit="s"``) or control periods
                (``unit="periods"``, any non-negative number).
            actuation_steps: whole periods of actuation delay (default: half of the
                whole periods in the RTT, rounded down); the rest is measurement delay.
            **kwargs: ``jitter``, ``initial_action``, ``seed``.
        """
        where = "CommunicationDelay.from_rtt"
        dt = float(env.unwrapped.dt)
        unit = as_choice("unit", unit, ("s", "periods"), where=where)
        rtt = as_finite_float(
            "rtt", rtt, 0.0, MAX_DELAY_PERIODS * (1.0 if unit == "periods" else dt), where=where
        )
        rtt_s = rtt * (dt if unit == "periods" else 1.0)
        whole = math.floor(rtt_s / dt + 1e-9)
        if actuation_steps is not None:
            actuation_steps = as_int("actuation_steps", actuation_steps, 0, whole, where=where)
        a = whole // 2 if actuation_steps is None else actuation_steps
        if a < 0 or a * dt > rtt_s + 1e-12:
            raise ValueError(
                f"CommunicationDelay.from_rtt: actuation_steps={a} does not fit in rtt={rtt_s} s"
            )
        return cls(env, max(rtt_s - a * dt, 0.0), a * dt, **kwargs)

    @property
    def rtt(self) -> float:
        """Nominal round-trip time ``tau_1 + tau_2`` [s] (without jitter)."""
        return self.measurement_delay + self.actuation_delay

    # ---------------------------------------------------------------- gym API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        if seed is not None:
            seed = as_int("seed", seed, 0, 2**63 - 1, where="CommunicationDelay.reset")
        obs, info = self.env.reset(seed=seed, options=options)
        if seed is not None:
            self._rng = np.random.default_rng([seed, 0x5E1A])
        x0 = np.array(info["state"], dtype=np.float64)
        self._xs.clear()
        self._us.clear()
        self._obs.clear()
        self._xs.append(x0)
        self._us.append(np.full(self.initial_action.shape, np.nan))
        self._obs.append(np.array(obs, copy=True))
        self._queue = deque(self.initial_action.copy() for _ in range(self.actuation_steps))
        self._n = 0
        d = self._draw_delay()
        info = self._delayed_info(info, d, None, None)
        return self._delayed_obs(d), info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        # rejected here, at the call that brings it, not periods later at the plant
        sent = as_vector(
            "action", action, self.initial_action.size, where="CommunicationDelay.step"
        )
        self._queue.append(sent)
        applied = self._queue.popleft()
        obs, reward, terminated, truncated, info = self.env.step(applied)
        self._us[-1] = np.array(info.get("applied_action", applied), dtype=np.float64)
        self._xs.append(np.array(info["state"], dtype=np.float64))
        self._us.append(np.full(self.initial_action.shape, np.nan))
        self._obs.append(np.array(obs, copy=True))
        self._n += 1
        d = self._draw_delay()
        info = self._delayed_info(info, d, sent, applied)
        return self._delayed_obs(d), reward, terminated, truncated, info

    # ---------------------------------------------------------------- internals
    def _draw_delay(self) -> float:
        d = self.measurement_delay
        if self.jitter > 0:
            d += float(self._rng.uniform(0.0, self.jitter))
        return d

    def _locate(self, d: float) -> tuple[int, float]:
        """Index into the history (0 = oldest kept) and fraction of a period after it."""
        s = self._n - d / self.dt  # delayed time in periods
        if s <= 0:
            return -1, 0.0
        k = math.floor(s + _EPS)
        frac = s - k
        if frac < _EPS:
            frac = 0.0
        idx = k - (self._n - len(self._xs) + 1)
        return max(idx, 0), frac

    def delayed_state(self, d: float | None = None) -> np.ndarray:
        """The raw state of time ``t_n - d`` (default: the nominal measurement delay)."""
        if d is not None:
            d = as_finite_float(
                "d", d, 0.0, self.measurement_delay + self.jitter, where="delayed_state"
            )
        d = self.measurement_delay if d is None else d
        idx, frac = self._locate(d)
        if idx < 0:
            return self._xs[0].copy()  # before t = 0: the initial state
        x = self._xs[idx]
        if frac == 0.0:
            return x.copy()
        return self._integrate(x, self._us[idx], frac * self.dt)

    def _delayed_obs(self, d: float) -> Any:
        idx, frac = self._locate(d)
        if idx < 0:
            return self._obs[0].copy()
        o = self._obs[idx]
        if frac == 0.0:
            return o.copy()
        o1 = self._obs[idx + 1]
        return ((1.0 - frac) * o + frac * o1).astype(o.dtype)

    def _integrate(self, x: np.ndarray, u: np.ndarray, h: float) -> np.ndarray:
        """ERK4 of the plant over ``h`` < dt with sub-steps no longer than the env's."""
        plant = self.env.unwrapped.plant
        if self._frac_fun is None or self._frac_plant is not plant:
            hs = ca.SX.sym("h")
            xn = erk4(plant.f, plant.x, plant.u, hs, 1)
            self._frac_fun = BufferedFunction(ca.Function("F_frac", [plant.x, plant.u, hs], [xn]))
            self._frac_plant = plant
        sub = max(1, math.ceil(self.env.unwrapped.substeps * h / self.dt - 1e-9))
        hh = h / sub
        for _ in range(sub):
            x = self._frac_fun(x, u, hh)[0].copy()
        return x

    def _delayed_info(
        self, info: dict[str, Any], d: float, sent: np.ndarray | None, applied: np.ndarray | None
    ) -> dict[str, Any]:
        info = dict(info)
        info["true_state"] = info["state"]
        info["state"] = self.delayed_state(d)
        t = self._n * self.dt
        info["delay"] = {
            "measurement_delay": d,
            "actuation_delay": self.actuation_delay,
            "rtt": d + self.actuation_delay,
            "measurement_time": t - d,
            "sent_action": sent,
            "applied_action": applied,
        }
        return info
