"""Reference policies evaluated in pure numpy, and adapters for any policy object.

A safety filter rolls the reference policy out on the model over its horizon every
control step, so the policy must be cheap: an SB3 ``predict()`` costs ~100-150 us
(torch dispatch, tensor conversion), a 10-step rollout through it over a
millisecond. :class:`ReferencePolicy` therefore extracts the weights of an SB3
TD3/DDPG actor (``Linear -> act -> ... -> Linear -> tanh``) into numpy, folds the
biases into the matrices, preallocates every buffer, and maps the ``tanh`` output
straight to the physical action range:

* SB3's TD3/DDPG actor ends in ``tanh`` (``squash_output=True``), and ``predict``
  rescales ``[-1, 1]`` to the *model's* action space (``unscale_action``);
* the training script (:func:`nmpc_gym.train.make_train_env`) wraps the env in
  ``RescaleAction(env, -1, 1)``, which maps ``a`` back to
  ``low + (a + 1) / 2 (high - low)`` in N m.

Both affine maps compose to ``u = low + (tanh(.) + 1) / 2 (high - low)`` with the
*physical* bounds ``low, high``, whatever the model's action space was.
"""

from __future__ import annotations

import hashlib
import math
import subprocess
import warnings
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from nmpc_gym._codegen import cflags, compile_function
from nmpc_gym.models.base import Model
from nmpc_gym.policies.sb3 import activation_name, hidden_activation, layers_from_state
from nmpc_gym.protocols import as_observation_map

__all__ = ["ReferencePolicy", "default_substeps"]


_ACTIVATIONS = {"relu", "tanh", "identity"}


def default_substeps(dt: float, h_max: float = 0.002) -> int:
    return max(1, math.ceil(dt / h_max - 1e-9))


class ReferencePolicy:
    """An MLP policy ``obs -> physical action`` evaluated in numpy, with model rollouts.

    Args:
        weights: ``[(W0, b0), (W1, b1), ...]``, ``W_i`` of shape ``(out, in)``
            (torch ``Linear`` layout); the last layer is the output layer.
        activation: hidden activation, ``"relu"``, ``"tanh"`` or ``"identity"``.
        action_low, action_high: physical action bounds; the output ``tanh`` is
            mapped affinely onto them.
        observe: raw state -> observation (an :class:`~nmpc_gym.protocols.ObservationMap`,
            e.g. the env's ``unwrapped.observation_map``, or a plain callable).
        model: the dynamics used by :meth:`rollout` (e.g. ``env.unwrapped.model``).
        dt: the policy's control period [s] (default period of :meth:`rollout`).
        name: registry name, if any.
        card: the training card (command, seed, evaluation figures) if any.

    Example:
        >>> from nmpc_gym.policies import load_policy
        >>> pi = load_policy("pendubot-ddpg")
        >>> X, U = pi.rollout(pi.model.down_down, 10, 0.002)
        >>> X.shape, U.shape
        ((11, 4), (10, 1))
    """

    def __init__(
        self,
        weights: Sequence[tuple[np.ndarray, np.ndarray]],
        activation: str = "relu",
        action_low: Sequence[float] | np.ndarray = (-1.0,),
        action_high: Sequence[float] | np.ndarray = (1.0,),
        observe: Callable[..., np.ndarray] | None = None,
        model: Model | None = None,
        dt: float | None = None,
        name: str | None = None,
        card: dict[str, Any] | None = None,
    ) -> None:
        if activation not in _ACTIVATIONS:
            raise ValueError(f"ReferencePolicy: activation must be one of {sorted(_ACTIVATIONS)}")
        if len(weights) < 1:
            raise ValueError("ReferencePolicy: need at least one layer")
        Ws = [np.asarray(W, dtype=np.float64) for W, _ in weights]
        bs = [np.asarray(b, dtype=np.float64).ravel() for _, b in weights]
        for i, (W, b) in enumerate(zip(Ws, bs, strict=True)):
            if W.ndim != 2 or b.shape != (W.shape[0],):
                raise ValueError(f"ReferencePolicy: layer {i} has W {W.shape} and b {b.shape}")
            if i and W.shape[1] != Ws[i - 1].shape[0]:
                raise ValueError(
                    f"ReferencePolicy: layer {i} expects {W.shape[1]} inputs, "
                    f"previous layer gives {Ws[i - 1].shape[0]}"
                )
        self.weights = [(W.copy(), b.copy()) for W, b in zip(Ws, bs, strict=True)]
        self.activation = activation
        self.obs_dim = Ws[0].shape[1]
        self.action_dim = Ws[-1].shape[0]
        self.action_low = np.asarray(action_low, dtype=np.float64).ravel()
        self.action_high = np.asarray(action_high, dtype=np.float64).ravel()
        if self.action_low.shape != (self.action_dim,) or self.action_high.shape != (
            self.action_dim,
        ):
            raise ValueError(f"ReferencePolicy: action bounds must have {self.action_dim} entries")
        if np.any(self.action_high <= self.action_low):
            raise ValueError("ReferencePolicy: need action_low < action_high")
        self.observe_fn = as_observation_map(observe)
        self.model = model
        self.dt = None if dt is None else float(dt)
        self.name = name
        self.card = dict(card or {})
        # fast path: biases folded into [W | b], inputs carry a trailing 1
        self._Wa = [np.ascontiguousarray(np.hstack([W, b[:, None]])) for W, b in self.weights]
        self._in = np.ones(self.obs_dim + 1)
        self._hid = [np.ones(W.shape[0] + 1) for W in Ws[:-1]]
        self._hid_views = [h[:-1] for h in self._hid]
        self._out = np.zeros(self.action_dim)
        self._half = (self.action_high - self.action_low) / 2
        self._mid = (self.action_high + self.action_low) / 2
        self._obs_into = None if self.observe_fn is None else self.observe_fn.into
        self._sims: dict[tuple[float, int], Any] = {}

    # ------------------------------------------------------------------ evaluation
    def _forward(self) -> np.ndarray:
        """Evaluate on ``self._in`` (already filled) into ``self._out`` (tanh, normalised)."""
        h = self._in
        act = self.activation
        for W, buf, view in zip(self._Wa[:-1], self._hid, self._hid_views, strict=True):
            np.dot(W, h, out=view)
            if act == "relu":
                np.maximum(view, 0.0, out=view)
            elif act == "tanh":
                np.tanh(view, out=view)
            h = buf
        np.dot(self._Wa[-1], h, out=self._out)
        np.tanh(self._out, out=self._out)
        return self._out

    def normalized(self, obs: Sequence[float] | np.ndarray) -> np.ndarray:
        """The actor's ``tanh`` output in ``[-1, 1]`` (what SB3's ``predict`` returns
        for a model trained on a ``RescaleAction(-1, 1)`` env)."""
        obs = np.asarray(obs, dtype=np.float64).ravel()
        if obs.size != self.obs_dim:
            raise ValueError(
                f"ReferencePolicy: observation must have {self.obs_dim} entries, got {obs.size}"
            )
        self._in[:-1] = obs
        return self._forward().copy()

    def __call__(self, obs: Sequence[float] | np.ndarray) -> np.ndarray:
        """Physical action for one observation ``(obs_dim,)`` or a batch ``(n, obs_dim)``."""
        obs = np.asarray(obs, dtype=np.float64)
        if obs.ndim == 2:
            h = obs
            for i, (W, b) in enumerate(self.weights):
                h = h @ W.T + b
                if i < len(self.weights) - 1:
                    h = (
                        np.maximum(h, 0.0)
                        if self.activation == "relu"
                        else (np.tanh(h) if self.activation == "tanh" else h)
                    )
            return self._mid + self._half * np.tanh(h)
        return self._mid + self._half * self.normalized(obs)

    def observe(self, x: Sequence[float] | np.ndarray, dtype: Any = np.float32) -> np.ndarray:
        """Raw model state -> the env observation the policy was trained on."""
        if self.observe_fn is None:
            raise ValueError("ReferencePolicy: no observation map (pass observe=...)")
        return self.observe_fn(x, dtype=dtype)

    def act_state(self, x: Sequence[float] | np.ndarray) -> np.ndarray:
        """Physical action for a raw state: ``self(self.observe(x))``, kept in float64."""
        return self(self.observe(x, dtype=np.float64))

    # ------------------------------------------------------------------ rollouts
    def simulator(self, dt: float, substeps: int | None = None) -> Any:
        """The model's buffered ERK4 map over ``dt`` (``substeps`` default: <= 2 ms each)."""
        if self.model is None:
            raise ValueError("ReferencePolicy: no dynamics model for rollouts (pass model=...)")
        key = (float(dt), default_substeps(dt) if substeps is None else int(substeps))
        if key not in self._sims:
            self._sims[key] = self.model.simulator(*key)
        return self._sims[key]

    def rollout(
        self,
        x0: Sequence[float] | np.ndarray,
        n_steps: int,
        dt_policy: float | None = None,
        substeps: int | None = None,
        out: tuple[np.ndarray, np.ndarray] | None = None,
        backend: str = "auto",
    ) -> tuple[np.ndarray, np.ndarray]:
        """Roll the policy out on the model: ``u_k = pi(observe(x_k))``, ``x_{k+1} = F(x_k, u_k)``.

        Args:
            x0: initial raw state.
            n_steps: number of policy steps.
            dt_policy: interval [s] of each step (default: the policy's ``dt``); the
                input is held over it (zero-order hold).
            substeps: ERK4 sub-steps per interval (default: sub-steps of <= 2 ms).
            out: optional preallocated ``(X, U)`` of shapes ``(n_steps + 1, nx)`` and
                ``(n_steps, nu)`` (written in place).
            backend: ``"numpy"`` (a Python loop over numpy mat-vecs and the model's
                buffered ERK4 step), ``"casadi"`` (observation, MLP and ERK4 in one
                CasADi graph, ``mapaccum`` over the steps, evaluated by CasADi's
                virtual machine), ``"compiled"`` (that graph generated as C and
                compiled once with the system C compiler, cached on disk), or
                ``"auto"``: compiled if a compiler works, else casadi. All agree to
                rounding (the tests check it).

        Returns:
            ``(X, U)``: states ``x_0 .. x_N`` and inputs ``u_0 .. u_{N-1}``. Inputs are
            not clipped beyond the policy's own range (the ``tanh`` keeps them inside
            the bounds it was trained with).
        """
        dt = self.dt if dt_policy is None else float(dt_policy)
        if dt is None:
            raise ValueError("ReferencePolicy.rollout: give dt_policy (the policy has no dt)")
        if self.model is None:
            raise ValueError("ReferencePolicy: no dynamics model for rollouts (pass model=...)")
        n_steps = int(n_steps)
        if n_steps < 0:
            raise ValueError(f"ReferencePolicy.rollout: n_steps must be >= 0, got {n_steps}")
        ns = default_substeps(dt) if substeps is None else int(substeps)
        nx = self.model.nx
        if out is None:
            X = np.empty((n_steps + 1, nx))
            U = np.empty((n_steps, self.action_dim))
        else:
            X, U = out
        if backend not in ("auto", "numpy", "casadi", "compiled"):
            raise ValueError(
                f"ReferencePolicy.rollout: unknown backend {backend!r}; "
                "choose from 'auto', 'numpy', 'casadi', 'compiled'"
            )
        if backend != "numpy" and n_steps > 0 and hasattr(self.observe_fn, "symbolic"):
            fn = self.rollout_function(n_steps, dt, ns, backend)
            Xr, Ur = fn(x0)
            X[0] = np.asarray(x0, dtype=float).ravel()
            X[1:] = Xr.T
            U[:] = Ur.T
            return X, U
        if backend in ("casadi", "compiled") and n_steps > 0:
            raise ValueError(
                f"ReferencePolicy.rollout: backend {backend!r} needs an observation "
                "map with a symbolic() method"
            )
        return self._rollout_numpy(x0, n_steps, dt, ns, X, U)

    def _rollout_numpy(
        self, x0: Any, n_steps: int, dt: float, ns: int, X: np.ndarray, U: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        sim = self.simulator(dt, ns)
        xa, ua, xo = sim.args[0], sim.args[1], sim.res[0]
        xa[:] = x0
        X[0] = xa
        into, inbuf, fwd = self._obs_into, self._in, self._forward
        mid, half = self._mid, self._half
        if into is None:
            for k in range(n_steps):
                inbuf[:-1] = self.observe(xa, dtype=np.float64)
                u = mid + half * fwd()
                ua[:] = u
                U[k] = u
                sim.eval()
                X[k + 1] = xo
                xa[:] = xo
            return X, U
        for k in range(n_steps):
            into(xa, inbuf)
            u = mid + half * fwd()
            ua[:] = u
            U[k] = u
            sim.eval()
            X[k + 1] = xo
            xa[:] = xo
        return X, U

    def casadi_function(self, obs: Any) -> Any:
        """The MLP as a CasADi expression of a symbolic observation (physical action)."""
        import casadi as ca

        h = obs
        for i, (W, b) in enumerate(self.weights):
            h = ca.mtimes(ca.DM(W), h) + ca.DM(b)
            if i < len(self.weights) - 1:
                if self.activation == "relu":
                    h = ca.fmax(h, 0)
                elif self.activation == "tanh":
                    h = ca.tanh(h)
        return ca.DM(self._mid) + ca.DM(self._half) * ca.tanh(h)

    def rollout_function(
        self, n_steps: int, dt: float, substeps: int, backend: str = "auto"
    ) -> Any:
        """A buffered CasADi function ``x0 -> (X[:, 1:], U)`` of the ``n_steps`` rollout.

        Built once per ``(n_steps, dt, substeps, backend)`` and cached on the policy;
        the compiled variant is also cached on disk (see :func:`_compile`).
        """
        key = ("fn", int(n_steps), float(dt), int(substeps), backend)
        if key in self._sims:
            return self._sims[key]
        import casadi as ca

        from nmpc_gym._casadi import BufferedFunction

        F = self.model.discretize(dt, substeps)  # type: ignore[union-attr]
        # MX: dense mat-vecs stay single nodes (fast in CasADi's VM)
        x = ca.MX.sym("x", self.model.nx)  # type: ignore[union-attr]
        u = self.casadi_function(self.observe_fn.symbolic(x))  # type: ignore[union-attr]
        step = ca.Function("policy_step", [x], [F(x, u), u], ["x"], ["x_next", "u"])
        roll = step.mapaccum("policy_rollout", int(n_steps))
        fun = None
        if backend in ("auto", "compiled"):
            tag = hashlib.sha1(
                b"".join(W.tobytes() + b.tobytes() for W, b in self.weights)
                + repr(
                    (
                        self.activation,
                        self._mid.tolist(),
                        self._half.tolist(),
                        n_steps,
                        dt,
                        substeps,
                        repr(self.model),
                        self.observe_fn.__dict__,  # type: ignore[union-attr]
                        ca.__version__,
                        CFLAGS,
                        "sx",
                    )
                ).encode()
            ).hexdigest()[:16]
            name = f"nmpc_gym_rollout_{tag}"
            # for C, the step expanded to SX: straight-line code beats the generic
            # sparse mat-vec loops MX generates (~35 vs ~48 us for 10 steps here)
            roll_c = step.expand().mapaccum("policy_rollout", int(n_steps))
            xm = ca.MX.sym("x0", self.model.nx)  # type: ignore[union-attr]
            try:
                fun = _compile(ca.Function(name, [xm], roll_c(xm), ["x0"], ["X", "U"]))
            except (OSError, RuntimeError, subprocess.SubprocessError) as exc:
                if backend == "compiled":
                    raise RuntimeError(
                        f"ReferencePolicy: compiling the rollout failed: {exc}"
                    ) from exc
                warnings.warn(
                    f"nmpc_gym: no compiled rollout ({exc}); using CasADi's VM",
                    RuntimeWarning,
                    stacklevel=3,
                )
        if fun is None:
            fun = roll
        bf = BufferedFunction(fun)
        self._sims[key] = bf
        return bf

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_sb3(
        cls,
        sb3_model: Any,
        action_low: Sequence[float] | np.ndarray | None = None,
        action_high: Sequence[float] | np.ndarray | None = None,
        **kwargs: Any,
    ) -> ReferencePolicy:
        """From a live SB3 TD3/DDPG model (``model.actor.mu``).

        Args:
            sb3_model: the SB3 algorithm (or its policy).
            action_low, action_high: *physical* bounds (default: the model's action
                space, i.e. a model trained directly on physical actions).
            **kwargs: ``observe``, ``model``, ``dt``, ``name``, ``card``.
        """
        policy = getattr(sb3_model, "policy", sb3_model)
        actor = getattr(policy, "actor", None)
        mu = getattr(actor, "mu", None)
        if mu is None:
            raise TypeError(
                f"ReferencePolicy.from_sb3: {type(sb3_model).__name__} has no TD3/DDPG actor"
            )
        state = {k: v.detach().cpu().numpy() for k, v in mu.state_dict().items()}
        activation = hidden_activation(mu)
        space = policy.action_space
        low = space.low if action_low is None else action_low
        high = space.high if action_high is None else action_high
        return cls(layers_from_state(state, ""), activation, low, high, **kwargs)

    @classmethod
    def from_zip(
        cls,
        path: str,
        action_low: Sequence[float] | np.ndarray | None = None,
        action_high: Sequence[float] | np.ndarray | None = None,
        **kwargs: Any,
    ) -> ReferencePolicy:
        """From an SB3 TD3/DDPG zip, without building the SB3 model.

        Args:
            path: the ``.zip`` written by ``model.save``.
            action_low, action_high: *physical* bounds (default: the saved action space).
            **kwargs: ``observe``, ``model``, ``dt``, ``name``, ``card``.
        """
        from stable_baselines3.common.save_util import load_from_zip_file

        data, params, _ = load_from_zip_file(path, device="cpu", print_system_info=False)
        state = params.get("policy", {})
        if not any(k.startswith("actor.mu.") for k in state):
            raise ValueError(
                f"ReferencePolicy.from_zip: {path} holds no TD3/DDPG actor (actor.mu.*)"
            )
        pk = data.get("policy_kwargs") or {}
        fn = pk.get("activation_fn")
        activation = "relu" if fn is None else activation_name(fn)
        space = data["action_space"]
        low = space.low if action_low is None else action_low
        high = space.high if action_high is None else action_high
        layers = layers_from_state(
            {k: v.detach().cpu().numpy() for k, v in state.items()}, "actor.mu."
        )
        return cls(layers, activation, low, high, **kwargs)

    def __repr__(self) -> str:
        sizes = [self.obs_dim] + [W.shape[0] for W, _ in self.weights]
        return (
            f"ReferencePolicy(name={self.name!r}, layers={sizes}, activation={self.activation!r})"
        )


#: Compiler flags of the compiled rollouts (part of their names; see
#: :func:`nmpc_gym._codegen.cflags`, ``$NMPC_GYM_CFLAGS`` overrides).
CFLAGS = cflags()


def _compile(fun: Any) -> Any:
    """Compile ``fun`` with the package's helper (:func:`nmpc_gym._codegen.compile_function`).

    Cached and verified like every compiled object of the package. Raises ``OSError``
    (no compiler, or ``NMPC_GYM_NO_CODEGEN=1``) or ``RuntimeError`` (the compiler or
    the loader failed): :meth:`ReferencePolicy.rollout_function` turns that into the
    CasADi VM (``backend="auto"``) or an error (``backend="compiled"``).
    """
    return compile_function(fun, on_error="raise")[0]
