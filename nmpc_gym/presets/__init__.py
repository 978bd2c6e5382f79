"""Robot presets: the one layer that knows which robot it holds.

A :class:`Preset` configures the generic parts (the OCP of the RTI engine, the safety
filter's defaults, LQRs, switch sets) for one robot class, from that robot's model
parameters; nothing else in the package tests which robot it has. The engine, the
filter and the trainer ask :func:`preset_for` ``(model)``, which walks the model's class
hierarchy and falls back to :class:`Preset` itself (generic defaults) for a robot
without one. A new robot adds one model module and one preset module that calls
:func:`register_preset`; see ``examples/cartpole/``.

>>> from nmpc_gym.models import Pendubot
>>> from nmpc_gym.presets import preset_for
>>> ocp = preset_for(Pendubot(u_max=0.3)).ocp(Pendubot(u_max=0.3), dt=0.002)
>>> float(ocp.ubu[0]), ocp.N
(0.3, 10)
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from nmpc_gym._validate import as_vector
from nmpc_gym.models.base import Model
from nmpc_gym.nmpc.ocp import OCP

__all__ = ["Preset", "preset_for", "register_preset", "soft_state_limits"]


def soft_state_limits(model: Model, rho: float | np.ndarray, slack: str = "l2") -> dict[str, Any]:
    """OCP options that make the model's operational state limits soft constraints.

    Reads :attr:`Model.state_limits`; ``slack="l2"`` puts ``rho`` on the quadratic slack
    weights ``Zl = Zu`` (thesis (4.1)), ``"l1"`` on the linear ones ``zl = zu`` (exact
    penalty, thesis sec. 2.5.2). Empty if the model has no state limits.

    Raises:
        ValueError: for another ``slack`` or a negative ``rho``.
    """
    if slack not in ("l1", "l2"):
        raise ValueError(f"slack: expected 'l1' or 'l2', got {slack!r}")
    lim = model.state_limits
    n = len(lim)
    if n == 0:
        return {}
    w = as_vector("rho", rho, n, 0.0, broadcast=True, where="soft_state_limits")
    z = np.zeros(n)
    quad, lin = (w, z) if slack == "l2" else (z, w)
    return {
        "idxbx": list(lim.idx),
        "lbx": np.asarray(lim.lb, dtype=float),
        "ubx": np.asarray(lim.ub, dtype=float),
        "idxsbx": list(range(n)),
        "Zl": quad,
        "Zu": quad.copy(),
        "zl": lin,
        "zu": lin.copy(),
    }


class Preset:
    """Controller defaults of one robot class; this base class holds the generic ones.

    The generic OCP: ``N`` intervals, identity weights on ``(x, u)`` and ``x_N``, the
    model's input bounds (hard) and its :attr:`~nmpc_gym.models.Model.state_limits`
    (soft, L2 with :attr:`rho`). Subclasses override :meth:`ocp` (and add robot
    builders such as an LQR) and set the class attributes.

    Attributes:
        N: default number of shooting intervals of the safety filter's OCP.
        rho: default penalty of the soft state limits.
        filter_presets: named :class:`~nmpc_gym.wrappers.NMPCSafetyFilter` settings
            (registered filtered env ids refer to them by name).
    """

    N: ClassVar[int] = 10
    rho: ClassVar[float] = 1e3
    filter_presets: ClassVar[dict[str, dict[str, Any]]] = {}

    def ocp(
        self,
        model: Model,
        *,
        dt: float,
        steps: int = 1,
        N: int | None = None,
        rho: float | None = None,
        slack: str = "l2",
        mode: str = "reference",
        **options: Any,
    ) -> OCP:
        """The safety filter's OCP for ``model``: ``N`` intervals of ``dt`` with ``steps`` ERK4
        sub-steps each (an array ``dt`` is a non-uniform grid and sets ``N``); ``options`` go
        to :class:`~nmpc_gym.nmpc.OCP` and win over the preset.

        ``mode`` is what the filter does with the OCP: ``"reference"`` (track a policy's
        rollout, thesis ch. 4) or ``"action"`` (keep a proposed input, minimal
        intervention); presets may weigh the two differently (this generic one does not).
        """
        if mode not in ("reference", "action"):
            raise ValueError(f"mode: expected 'reference' or 'action', got {mode!r}")
        kw: dict[str, Any] = {
            "N": (self.N if np.ndim(dt) == 0 else np.size(dt)) if N is None else N,
            "dt": dt,
            "steps": steps,
            "lbu": model.u_min,
            "ubu": model.u_max,
            **soft_state_limits(model, self.rho if rho is None else rho, slack),
        }
        kw.update(options)
        return OCP(model, **kw)

    def filter_settings(self, mode: str, period: float) -> dict[str, Any]:
        """Default :class:`~nmpc_gym.wrappers.NMPCSafetyFilter` options for ``mode`` and a
        loop of ``period`` s (the user's options win). Generic: the action filter warm-starts
        at the proposal's rollout only when that rollout is feasible (it is then the
        solution: the proposal passes exactly), else from the shifted previous solution (a
        safe plan; linearising at a held full-throttle rollout is far from the solution);
        the reference-policy mode warm-starts at the rollout (thesis ch. 4)."""
        return {"warm_start": "auto"} if mode == "action" else {}

    def env_options(self, env: Any) -> dict[str, Any]:
        """OCP options the filter takes from the (unwrapped) env it guards, e.g. the arena
        of a quadrotor env as its geofence; none by default."""
        return {}

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


_REGISTRY: dict[type, Preset] = {}


def register_preset(model_cls: type[Model], preset: Preset) -> None:
    """Make ``preset`` the preset of ``model_cls`` (and of its subclasses without their own).

    Raises:
        TypeError: if ``model_cls`` is not a :class:`~nmpc_gym.models.Model` subclass or
            ``preset`` not a :class:`Preset`.
    """
    if not (isinstance(model_cls, type) and issubclass(model_cls, Model)):
        raise TypeError(f"register_preset: model_cls must be a Model subclass, got {model_cls!r}")
    if not isinstance(preset, Preset):
        raise TypeError(f"register_preset: preset must be a Preset, got {type(preset).__name__}")
    _REGISTRY[model_cls] = preset


def preset_for(model: Model | type[Model]) -> Preset:
    """The preset registered for ``model``'s class (nearest in its MRO), else the generic one."""
    cls = model if isinstance(model, type) else type(model)
    for klass in cls.__mro__:
        if klass in _REGISTRY:
            return _REGISTRY[klass]
    return _GENERIC


_GENERIC = Preset()

# The package's robots (each module registers its preset at import).
from nmpc_gym.presets import crazyflie, mikrokopter, pendubot  # noqa: E402, F401
