"""Delay compensation by state prediction over the round-trip time (thesis sec. 5.3.1).

With a measurement delay ``tau_1`` and an actuation delay ``tau_2``, the input a
controller sends now acts on the plant ``tau_2`` from now, and the state it gets
is ``tau_1`` old. Over the interval between the two the plant is driven by inputs
the controller has *already sent* (in the last ``tau_r = tau_1 + tau_2`` seconds),
so ERK4 integration of the model from the measurement over ``tau_r`` with those
inputs yields the state at which the new input starts to act: the controller can
then be designed delay-free. Only the RTT enters (``tau_1`` and ``tau_2``
separately do not): the predictor needs no clock synchronisation.

:class:`StatePredictor` does the prediction for any model, RTT (whole periods or
any duration, also time-varying), :class:`RTTEstimator` turns measured RTT samples
into the RTT to compensate (the online estimation of thesis ch. 8), and
:class:`DelayCompensated` puts a predictor in front of any controller.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from typing import Any

import casadi as ca
import numpy as np

from nmpc_gym._casadi import BufferedFunction
from nmpc_gym._validate import as_bool, as_choice, as_finite_float, as_int
from nmpc_gym.models.base import MAX_DT, MAX_SUBSTEPS, Model, erk4

__all__ = ["DelayCompensated", "RTTEstimator", "StatePredictor"]

_EPS = 1e-9
#: Longest RTT buffer, in control periods.
MAX_RTT_PERIODS = 10_000
#: Largest RTT an :class:`RTTEstimator` accepts [s].
MAX_RTT_S = 1e3


class StatePredictor:
    """Forward ERK4 prediction of the state over the RTT with the inputs already sent.

    Call :meth:`push` with every input sent to the plant (once per control period)
    and :meth:`predict` with each new (delayed) measurement.

    Timing: at period ``n`` the measurement is ``x(t_n - tau_1)``, the inputs sent
    are ``u_0 .. u_{n-1}`` (``u_j`` sent at ``t_j``, acting from ``t_j + tau_2`` for
    one period). With ``tau_r = (M + f) dt`` (``M`` whole periods, ``0 <= f < 1``)
    the prediction integrates ``u_{n-M-1}`` for ``f dt`` and ``u_{n-M} .. u_{n-1}``
    for one period each, and returns ``x(t_n + tau_2)``.

    Args:
        model: the prediction model (e.g. ``env.unwrapped.model``).
        dt: control period [s].
        rtt: round-trip time to compensate [s] (overridable per call).
        substeps: ERK4 sub-steps per full period (the env's ``substeps`` makes a
            whole-period prediction with the true model match the simulator to
            round-off); a fraction of a period uses proportionally fewer (>= 1).
        u_init: the input assumed before the first :meth:`push` (default: the input of
            the model's :meth:`~nmpc_gym.models.Model.equilibrium`, e.g. the hover input).
        max_rtt: longest RTT the input buffer must cover [s] (default ``max(4 rtt,
            10 dt)``); a longer RTT raises ``ValueError``.
        clip: saturate buffered inputs at the model's bounds (the plant does). Without
            it, inputs more than ten actuator ranges outside the bounds are rejected.

    Raises:
        TypeError: for a model that is not a :class:`~nmpc_gym.models.Model` or arguments
            of the wrong type.
        ValueError: for ``dt`` outside ``(0, 10]``, ``substeps`` outside ``[1, 1000]``, an
            RTT < 0 or above ``max_rtt`` (at most ``MAX_RTT_PERIODS`` periods), or a
            non-finite ``u_init``; measurements are checked against the model's
            :attr:`~nmpc_gym.models.Model.state_range`. Everything is checked before
            anything is stored.

    Example:
        >>> from nmpc_gym.models import Crazyflie
        >>> cf = Crazyflie()
        >>> pred = StatePredictor(cf, dt=0.015, rtt=0.06)
        >>> x, u = cf.hover((0.0, 0.0, 1.0))
        >>> bool(abs(pred.predict(x) - x).max() < 1e-12)   # hover stays hover
        True
    """

    def __init__(
        self,
        model: Model,
        dt: float,
        rtt: float = 0.0,
        substeps: int = 3,
        u_init: Any = None,
        max_rtt: float | None = None,
        clip: bool = True,
    ) -> None:
        if not isinstance(model, Model):
            raise TypeError(
                f"StatePredictor: model must be a nmpc_gym Model, got {type(model).__name__}"
            )
        where = "StatePredictor"
        dt = as_finite_float("dt", dt, 0.0, MAX_DT, lo_open=True, where=where)
        substeps = as_int("substeps", substeps, 1, MAX_SUBSTEPS, where=where)
        rtt_cap = MAX_RTT_PERIODS * dt
        if max_rtt is None:
            rtt = as_finite_float(
                "rtt", rtt, 0.0, rtt_cap, where=f"{where} (<= {MAX_RTT_PERIODS} periods, dt={dt:g})"
            )
            max_rtt = min(max(4 * rtt, 10 * dt), rtt_cap)
        else:
            max_rtt = as_finite_float("max_rtt", max_rtt, 0.0, rtt_cap, where=where)
            rtt = as_finite_float("rtt", rtt, 0.0, max_rtt, where=f"{where} (max_rtt={max_rtt:g})")
        clip = as_bool("clip", clip, where=where)
        if u_init is None:
            u_init = model.equilibrium()[1]
        u_init = model.check_input(u_init, "StatePredictor u_init")
        self.model = model
        self.dt = dt
        self.substeps = substeps
        self.rtt = rtt
        self.max_rtt = float(max_rtt)
        self.clip = clip
        self._lo, self._hi = model.u_min.astype(float), model.u_max.astype(float)
        span = np.where(np.isfinite(self._hi - self._lo), self._hi - self._lo, np.inf)
        #: unclipped inputs must lie within ten actuator ranges of the bounds
        self._u_sane = (self._lo - 10 * span, self._hi + 10 * span)
        self.u_init = self._clip(self._check_u(u_init, "StatePredictor u_init"))
        self._F = model.simulator(self.dt, self.substeps)
        h = ca.SX.sym("h")
        self._Fh = BufferedFunction(
            ca.Function("F_h", [model.x, model.u, h], [erk4(model.f, model.x, model.u, h, 1)])
        )
        self._buf: deque[np.ndarray] = deque(maxlen=math.ceil(self.max_rtt / self.dt) + 2)
        self.reset()

    def _check_rtt(self, rtt: float) -> float:
        return as_finite_float("rtt", rtt, 0.0, self.max_rtt + _EPS, where="StatePredictor")

    def _check_u(self, u: Any, what: str) -> np.ndarray:
        u = self.model.check_input(u, what)
        if not self.clip:
            lo, hi = self._u_sane
            if np.any(u < lo) or np.any(u > hi):
                raise ValueError(
                    f"{what}: {u.tolist()} is more than ten actuator ranges outside the input "
                    f"bounds [{self._lo.tolist()}, {self._hi.tolist()}] (clip=False)"
                )
        return u

    def _clip(self, u: np.ndarray) -> np.ndarray:
        return np.clip(u, self._lo, self._hi) if self.clip else u

    def reset(self, u_init: Any = None) -> None:
        """Forget the sent inputs (the buffer is refilled with ``u_init``)."""
        if u_init is not None:
            self.u_init = self._clip(self._check_u(u_init, "StatePredictor u_init"))
        self._buf.clear()
        for _ in range(self._buf.maxlen or 0):
            self._buf.append(self.u_init.copy())

    def push(self, u: Any) -> None:
        """Record the input sent in this control period."""
        self._buf.append(self._clip(self._check_u(u, "StatePredictor input")))

    def predict(self, x: Any, rtt: float | None = None) -> np.ndarray:
        """The state ``rtt`` seconds after the measurement ``x`` (default ``self.rtt``)."""
        x = self.model.check_state(x, "StatePredictor measurement")
        if rtt is not None:
            rtt = as_finite_float("rtt", rtt, where="StatePredictor.predict")
            if not 0.0 <= rtt <= self.max_rtt + _EPS:
                raise ValueError(
                    f"StatePredictor: rtt={rtt:.4g} s must be in [0, max_rtt={self.max_rtt:.4g}] s "
                    "(the input buffer); construct the predictor with a larger max_rtt"
                )
        rtt = self.rtt if rtt is None else rtt
        s = rtt / self.dt
        M = math.floor(s + _EPS)
        f = s - M
        buf = self._buf
        n = len(buf)
        if f > _EPS:  # the partial first period
            sub = max(1, math.ceil(self.substeps * f - _EPS))
            h = f * self.dt / sub
            u = buf[n - M - 1]
            for _ in range(sub):
                x = self._Fh(x, u, h)[0].copy()
        F, Fx, Fu, Fo = self._F, self._F.args[0], self._F.args[1], self._F.res[0]
        Fx[:] = x
        for j in range(n - M, n):
            Fu[:] = buf[j]
            F.eval()
            Fx[:] = Fo
        return Fx.copy()


class RTTEstimator:
    """Online RTT estimate from measured round trips (thesis ch. 8, future work).

    Keeps the last ``window`` samples and returns their median (robust to the odd
    late packet) or, with ``method="ema"``, an exponential moving average with
    weight ``alpha``; before the first sample it returns ``initial``.

    Args:
        initial: estimate before any sample [s], in ``[0, 1000]``.
        window: number of samples kept (median), in ``[1, 100000]``.
        method: ``"median"`` or ``"ema"``.
        alpha: EMA weight of a new sample, in (0, 1].

    Raises:
        TypeError / ValueError: for an argument (or an RTT sample) of the wrong type or
            outside its range.
    """

    def __init__(
        self, initial: float = 0.0, window: int = 20, method: str = "median", alpha: float = 0.2
    ) -> None:
        where = "RTTEstimator"
        initial = as_finite_float("initial", initial, 0.0, MAX_RTT_S, where=where)
        window = as_int("window", window, 1, 100_000, where=where)
        method = as_choice("method", method, ("median", "ema"), where=where)
        alpha = as_finite_float("alpha", alpha, 0.0, 1.0, lo_open=True, where=where)
        self.initial = initial
        self.method = method
        self.alpha = alpha
        self._samples: deque[float] = deque(maxlen=window)
        self._ema = self.initial

    def update(self, rtt: float) -> float:
        """Add a measured RTT [s]; return the new estimate."""
        rtt = as_finite_float("rtt", rtt, 0.0, MAX_RTT_S, where="RTTEstimator.update")
        self._ema = rtt if not self._samples else self.alpha * rtt + (1 - self.alpha) * self._ema
        self._samples.append(rtt)
        return self.value

    @property
    def value(self) -> float:
        """Current estimate [s]."""
        if not self._samples:
            return self.initial
        return float(np.median(self._samples)) if self.method == "median" else self._ema

    def reset(self) -> None:
        """Forget the samples."""
        self._samples.clear()
        self._ema = self.initial


class DelayCompensated:
    """Any controller ``(x, t) -> u`` made delay-free by a :class:`StatePredictor`.

    ``__call__(x_meas, t_meas, rtt=None)``: predict the state ``rtt`` after the
    measurement, call ``controller(x_pred, t_meas + rtt)`` (the reference is sampled
    at the time the input starts to act), push the input into the predictor, return
    it. With an :class:`RTTEstimator`, each measured ``rtt`` passed in updates it and
    the *estimate* is compensated (online RTT); without, a passed ``rtt`` is used as
    is, else the predictor's nominal one.

    Args:
        controller: callable ``(x, t) -> u`` (e.g. :class:`~nmpc_gym.presets.crazyflie.PositionNMPC`
            or :class:`~nmpc_gym.presets.crazyflie.PositionLQR`); a ``reset()`` method, if any, is
            called by :meth:`reset`.
        predictor: the state predictor.
        estimator: optional online RTT estimator.
    """

    def __init__(
        self,
        controller: Callable[..., Any],
        predictor: StatePredictor,
        estimator: RTTEstimator | None = None,
    ) -> None:
        if not callable(controller):
            raise TypeError(
                f"DelayCompensated: controller must be callable (x, t) -> u, got {controller!r}"
            )
        if not isinstance(predictor, StatePredictor):
            raise TypeError(
                f"DelayCompensated: predictor must be a StatePredictor, got "
                f"{type(predictor).__name__}"
            )
        if estimator is not None and not isinstance(estimator, RTTEstimator):
            raise TypeError(
                f"DelayCompensated: estimator must be an RTTEstimator or None, got "
                f"{type(estimator).__name__}"
            )
        self.controller = controller
        self.predictor = predictor
        self.estimator = estimator
        self.last_prediction: np.ndarray | None = None
        self.last_rtt = predictor.rtt

    def __call__(self, x: Any, t: float = 0.0, rtt: float | None = None) -> np.ndarray:
        if self.estimator is not None:
            if rtt is not None:
                self.estimator.update(rtt)
            rtt = self.estimator.value
        elif rtt is None:
            rtt = self.predictor.rtt
        x_pred = self.predictor.predict(x, rtt)
        u = np.asarray(self.controller(x_pred, float(t) + rtt), dtype=float)
        self.predictor.push(u)
        self.last_prediction = x_pred
        self.last_rtt = float(rtt)
        return u

    def reset(self, *args: Any, **kwargs: Any) -> None:
        """Reset the predictor, the estimator and (if it can) the controller."""
        self.predictor.reset()
        if self.estimator is not None:
            self.estimator.reset()
        reset = getattr(self.controller, "reset", None)
        if callable(reset):
            reset(*args, **kwargs)
