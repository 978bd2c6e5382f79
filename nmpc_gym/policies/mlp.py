"""Reference policies evaluated in pure numpy (MLPs), with model rollouts.

A safety filter rolls the reference policy out on the model over its horizon every
control step, so the policy must be cheap: an SB3 ``predict()`` costs ~100-150 us
(torch dispatch, tensor conversion), a 10-step rollout through it over a
millisecond. :class:`ReferencePolicy` therefore holds the weights of an MLP actor
(``Linear -> act -> ... -> Linear [-> tanh]``) in numpy, folds the biases into the
matrices, preallocates every buffer, and maps the output straight to the physical
action range. The output stage covers every SB3 convention
(:mod:`nmpc_gym.policies.sb3` reads the actors):

* ``output="tanh"`` (TD3, DDPG, SAC: ``squash_output=True``): ``predict`` rescales
  ``tanh(.)`` in ``[-1, 1]`` to the model's action space (``unscale_action``); a model
  trained through ``RescaleAction(env, -1, 1)`` (:func:`nmpc_gym.train.make_train_env`)
  maps that back to ``low + (a + 1) / 2 (high - low)`` in physical units. Both affine
  maps compose to ``u = low + (tanh(.) + 1) / 2 (high - low)`` with the *physical*
  bounds ``low, high``.
* ``output="identity"`` with ``output_range`` = the model's action space and
  ``clip=True`` (PPO, A2C: the Gaussian's mean, clipped to the action space by
  ``predict``): ``u = clip(affine(mean))``, the affine map taking the model's action
  space onto the physical bounds.

Rollout backends (:meth:`ReferencePolicy.rollout`): numpy (always available), CasADi's
VM and compiled C. What pays depends on the network's size (measured on the Pendubot,
10 steps of 2 ms, one core): numpy costs ~70 us + ~1.2 ns per weight, the VM ~9 ns per
weight, the compiled C ~6.4 ns per weight (and 0.3 s + ~0.3 ms per weight to compile:
1.7 s for [64, 64], minutes for [400, 300]). ``backend="auto"`` therefore uses the
compiled C only for networks of at most :data:`COMPILE_MAX_WEIGHTS` weights, compiles
it in a background thread (never inside a ``step()``; a cached library is loaded at
once), uses the VM meanwhile for networks of at most :data:`CASADI_MAX_WEIGHTS`
weights and numpy otherwise.
"""

from __future__ import annotations

import hashlib
import math
import subprocess
import threading
import warnings
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from nmpc_gym import _codegen
from nmpc_gym.models.base import Model
from nmpc_gym.policies.sb3 import (
    MLPSpec,
    NotAnMLP,
    activation_name,
    layers_from_state,
    mlp_from_modules,
    sb3_spec,
)
from nmpc_gym.protocols import as_observation_map

__all__ = [
    "CASADI_MAX_WEIGHTS",
    "COMPILE_MAX_WEIGHTS",
    "PolicyMismatch",
    "ReferencePolicy",
    "default_substeps",
]


_ACTIVATIONS = {"relu", "tanh", "identity"}
_OUTPUTS = {"tanh", "identity"}
_BACKENDS = ("auto", "numpy", "casadi", "compiled")

#: Largest network (weights + biases) whose rollout ``backend="auto"`` compiles to C
#: (in the background): below it compiled C beats numpy and compiles in <~4 s.
COMPILE_MAX_WEIGHTS = 12_000
#: Largest network ``backend="auto"`` evaluates in CasADi's VM (when nothing compiled
#: is ready); above it numpy's BLAS mat-vecs are faster.
CASADI_MAX_WEIGHTS = 8_000


class PolicyMismatch(ValueError):
    """A policy built for another robot, observation or action range than the env's."""


def _check_bounds_size(what: str, n: int, low: Any, high: Any) -> None:
    for b in (low, high):
        if b is not None and np.size(b) != n:
            raise PolicyMismatch(
                f"as_policy: {what} gives {n} action(s); the bounds given (the env's action "
                f"space) have {np.size(b)} entries, the env takes {np.size(b)} input(s)"
            )


def default_substeps(dt: float, h_max: float = 0.002) -> int:
    return max(1, math.ceil(dt / h_max - 1e-9))


class _CompileJob:
    """The C of a rollout function compiled in a background thread (the library only;
    loading it with ``casadi.external`` happens in the caller's thread)."""

    def __init__(self, fun: Any) -> None:
        self.fun = fun
        self.lib: Any = None
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, name="nmpc_gym-compile", daemon=True)
        self.thread.start()

    def _run(self) -> None:
        try:
            self.lib = _codegen.compile_shared(self.fun, on_error="raise")[0]
        except (OSError, RuntimeError, subprocess.SubprocessError) as exc:
            self.error = exc

    def done(self) -> bool:
        return not self.thread.is_alive()


class ReferencePolicy:
    """An MLP policy ``obs -> physical action`` evaluated in numpy, with model rollouts.

    Args:
        weights: ``[(W0, b0), (W1, b1), ...]``, ``W_i`` of shape ``(out, in)``
            (torch ``Linear`` layout); the last layer is the output layer.
        activation: hidden activation, ``"relu"``, ``"tanh"`` or ``"identity"``.
        action_low, action_high: physical action bounds (may be infinite when
            ``output_range`` is ``None``).
        observe: raw state -> observation (an :class:`~nmpc_gym.protocols.ObservationMap`,
            e.g. the env's ``unwrapped.observation_map``, or a plain callable).
        model: the dynamics used by :meth:`rollout` (e.g. ``env.unwrapped.model``).
        dt: the policy's control period [s] (default period of :meth:`rollout`).
        name: registry name, if any.
        card: the training card (command, seed, evaluation figures) if any.
        output: what follows the last ``Linear``: ``"tanh"`` (squashed actors) or
            ``"identity"``.
        output_range: ``(low, high)`` of the network's output that maps affinely onto
            ``[action_low, action_high]``; default ``(-1, 1)`` for ``output="tanh"``,
            else ``None`` (the network outputs physical actions).
        pre_clip: clip the last ``Linear``'s output to ``[-pre_clip, pre_clip]`` before
            the squashing (SAC with gSDE: ``Hardtanh(-clip_mean, clip_mean)``).
        clip: clip the action to ``[action_low, action_high]``; default: unless the
            ``tanh`` output is mapped onto the bounds (then they hold already).
        codegen: allow compiling the rollout to C (``False``: never invoke a compiler).
        backend: default backend of :meth:`rollout`.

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
        *,
        output: str = "tanh",
        output_range: tuple[Any, Any] | str | None = "default",
        pre_clip: float | None = None,
        clip: bool | None = None,
        codegen: bool = True,
        backend: str = "auto",
    ) -> None:
        if activation not in _ACTIVATIONS:
            raise ValueError(f"ReferencePolicy: activation must be one of {sorted(_ACTIVATIONS)}")
        if output not in _OUTPUTS:
            raise ValueError(f"ReferencePolicy: output must be one of {sorted(_OUTPUTS)}")
        if backend not in _BACKENDS:
            raise ValueError(
                f"ReferencePolicy: unknown backend {backend!r}; choose from {list(_BACKENDS)}"
            )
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
        self.n_weights = int(sum(W.size + b.size for W, b in self.weights))
        self.action_low = np.asarray(action_low, dtype=np.float64).ravel()
        self.action_high = np.asarray(action_high, dtype=np.float64).ravel()
        if self.action_low.shape != (self.action_dim,) or self.action_high.shape != (
            self.action_dim,
        ):
            raise ValueError(f"ReferencePolicy: action bounds must have {self.action_dim} entries")
        if np.any(self.action_high <= self.action_low):
            raise ValueError("ReferencePolicy: need action_low < action_high")
        self.output = output
        if isinstance(output_range, str):
            output_range = (-1.0, 1.0) if output == "tanh" else None
        self.pre_clip = None if pre_clip is None else float(pre_clip)
        if output_range is None:
            self._mid = np.zeros(self.action_dim)
            self._half = np.ones(self.action_dim)
            self.output_range = None
        else:
            n_lo = np.broadcast_to(np.asarray(output_range[0], float), (self.action_dim,))
            n_hi = np.broadcast_to(np.asarray(output_range[1], float), (self.action_dim,))
            if not (np.all(np.isfinite(n_lo)) and np.all(np.isfinite(n_hi))) or np.any(
                n_hi <= n_lo
            ):
                raise ValueError("ReferencePolicy: output_range must be finite with low < high")
            if not (np.all(np.isfinite(self.action_low)) and np.all(np.isfinite(self.action_high))):
                raise ValueError(
                    "ReferencePolicy: finite action bounds needed to scale the output onto them"
                )
            lo, hi = self.action_low, self.action_high
            self._half = (hi - lo) / (n_hi - n_lo)
            self._mid = (lo * n_hi - hi * n_lo) / (n_hi - n_lo)
            self.output_range = (n_lo.copy(), n_hi.copy())
        exact = (
            output == "tanh"
            and self.output_range is not None
            and np.all(self.output_range[0] == -1.0)
            and np.all(self.output_range[1] == 1.0)
        )
        self.clip = (not exact) if clip is None else bool(clip)
        self.observe_fn = as_observation_map(observe)
        self.model = model
        self.dt = None if dt is None else float(dt)
        self.name = name
        self.card = dict(card or {})
        self.codegen = bool(codegen)
        self.backend = backend
        self._build_buffers()

    def _build_buffers(self) -> None:
        # fast path: biases folded into [W | b], inputs carry a trailing 1
        self._Wa = [np.ascontiguousarray(np.hstack([W, b[:, None]])) for W, b in self.weights]
        self._in = np.ones(self.obs_dim + 1)
        self._hid = [np.ones(W.shape[0] + 1) for W, _ in self.weights[:-1]]
        self._hid_views = [h[:-1] for h in self._hid]
        self._out = np.zeros(self.action_dim)
        self._u = np.zeros(self.action_dim)
        self._obs_into = None if self.observe_fn is None else self.observe_fn.into
        self._sims: dict[Any, Any] = {}
        self._jobs: dict[Any, _CompileJob] = {}
        self._kind: dict[Any, str] = {}

    # pickling / deepcopy: the CasADi caches and compile threads are rebuilt lazily
    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        for k in (
            "_Wa",
            "_in",
            "_hid",
            "_hid_views",
            "_out",
            "_u",
            "_obs_into",
            "_sims",
            "_jobs",
            "_kind",
        ):
            state.pop(k, None)
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._build_buffers()

    # ------------------------------------------------------------------ evaluation
    def _forward(self) -> np.ndarray:
        """Evaluate on ``self._in`` (already filled) into ``self._out`` (the network's
        output after the squashing, before the map onto the bounds)."""
        h = self._in
        act = self.activation
        for W, buf, view in zip(self._Wa[:-1], self._hid, self._hid_views, strict=True):
            np.dot(W, h, out=view)
            if act == "relu":
                np.maximum(view, 0.0, out=view)
            elif act == "tanh":
                np.tanh(view, out=view)
            h = buf
        out = self._out
        np.dot(self._Wa[-1], h, out=out)
        if self.pre_clip is not None:
            np.clip(out, -self.pre_clip, self.pre_clip, out=out)
        if self.output == "tanh":
            np.tanh(out, out=out)
        return out

    def _act(self) -> np.ndarray:
        """Physical action of ``self._in`` into ``self._u`` (no allocation)."""
        u = self._u
        np.multiply(self._half, self._forward(), out=u)
        u += self._mid
        if self.clip:
            np.clip(u, self.action_low, self.action_high, out=u)
        return u

    def _check_obs(self, n: int) -> None:
        if n != self.obs_dim:
            raise ValueError(
                f"ReferencePolicy: observation must have {self.obs_dim} entries, got {n}"
            )

    def normalized(self, obs: Sequence[float] | np.ndarray) -> np.ndarray:
        """The network's output after its squashing (for ``output="tanh"``: in
        ``[-1, 1]``, what SB3's ``predict`` returns for a model trained on a
        ``RescaleAction(-1, 1)`` env)."""
        obs = np.asarray(obs, dtype=np.float64).ravel()
        self._check_obs(obs.size)
        self._in[:-1] = obs
        return self._forward().copy()

    def __call__(self, obs: Sequence[float] | np.ndarray) -> np.ndarray:
        """Physical action for one observation ``(obs_dim,)`` or a batch ``(n, obs_dim)``."""
        obs = np.asarray(obs, dtype=np.float64)
        if obs.ndim == 2:
            self._check_obs(obs.shape[1])
            h = obs
            for i, (W, b) in enumerate(self.weights):
                h = h @ W.T + b
                if i < len(self.weights) - 1:
                    if self.activation == "relu":
                        h = np.maximum(h, 0.0)
                    elif self.activation == "tanh":
                        h = np.tanh(h)
            if self.pre_clip is not None:
                h = np.clip(h, -self.pre_clip, self.pre_clip)
            if self.output == "tanh":
                h = np.tanh(h)
            u = self._mid + self._half * h
            return np.clip(u, self.action_low, self.action_high) if self.clip else u
        obs = obs.ravel()
        self._check_obs(obs.size)
        self._in[:-1] = obs
        return self._act().copy()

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
        backend: str | None = None,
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
                compiled with the system C compiler, cached on disk; compiles *now*
                if not cached), ``"auto"`` (what pays for the network's size, never
                compiling in the caller's thread: see the module docstring), or
                ``None``: the policy's own :attr:`backend`. All agree to rounding
                (the tests check it).

        Returns:
            ``(X, U)``: states ``x_0 .. x_N`` and inputs ``u_0 .. u_{N-1}``.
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
        backend = self.backend if backend is None else backend
        if backend not in _BACKENDS:
            raise ValueError(
                f"ReferencePolicy.rollout: unknown backend {backend!r}; "
                "choose from 'auto', 'numpy', 'casadi', 'compiled'"
            )
        if n_steps == 0:
            X[0] = np.asarray(x0, dtype=float).ravel()
            return X, U
        symbolic = hasattr(self.observe_fn, "symbolic")
        if backend in ("casadi", "compiled") and not symbolic:
            raise ValueError(
                f"ReferencePolicy.rollout: backend {backend!r} needs an observation "
                "map with a symbolic() method"
            )
        if backend == "compiled" and not self.codegen:
            raise ValueError("ReferencePolicy.rollout: backend 'compiled' with codegen=False")
        fn = None
        if backend == "auto":
            fn = self._auto_function(n_steps, dt, ns) if symbolic else None
        elif backend != "numpy":
            fn = self.rollout_function(n_steps, dt, ns, backend)
        if fn is None:
            return self._rollout_numpy(x0, n_steps, dt, ns, X, U)
        Xr, Ur = fn(x0)
        X[0] = np.asarray(x0, dtype=float).ravel()
        X[1:] = Xr.T
        U[:] = Ur.T
        return X, U

    def auto_backend(self, n_steps: int, dt: float, substeps: int) -> str:
        """The backend ``backend="auto"`` uses now for this rollout (``"compiled"`` once a
        background compilation has finished)."""
        if not hasattr(self.observe_fn, "symbolic"):
            return "numpy"
        fn = self._auto_function(int(n_steps), float(dt), int(substeps))
        if fn is None:
            return "numpy"
        return self._kind.get(("auto", int(n_steps), float(dt), int(substeps)), "casadi")

    def prepare(
        self, n_steps: int, dt: float, substeps: int, wait: bool = True, timeout: float = 600.0
    ) -> str:
        """Build the ``"auto"`` rollout ahead of time (e.g. before timing a loop);
        ``wait``: block until a background compilation has finished. Returns the
        backend then in use."""
        kind = self.auto_backend(n_steps, dt, substeps)
        key = ("auto", int(n_steps), float(dt), int(substeps))
        job = self._jobs.get(key)
        if wait and job is not None:
            job.thread.join(timeout)
            kind = self.auto_backend(n_steps, dt, substeps)
        return kind

    def _auto_function(self, n_steps: int, dt: float, ns: int) -> Any:
        """The rollout function ``backend="auto"`` uses now, or ``None`` (numpy)."""
        key = ("auto", n_steps, dt, ns)
        final = self._sims.get(key, key)
        if final is not key:
            return final
        nw = self.n_weights
        interim = None
        if nw <= CASADI_MAX_WEIGHTS:
            interim = self.rollout_function(n_steps, dt, ns, "casadi")
        can_compile = self.codegen and nw <= COMPILE_MAX_WEIGHTS
        if can_compile and (_codegen.codegen_disabled() or _codegen.compiler() is None):
            why = (
                "compiling is disabled (NMPC_GYM_NO_CODEGEN=1)"
                if _codegen.codegen_disabled()
                else "no C compiler found"
            )
            warnings.warn(
                f"nmpc_gym: no compiled rollout ({why}); using "
                f"{'numpy' if interim is None else 'CasADi VM'}",
                RuntimeWarning,
                stacklevel=3,
            )
            can_compile = False
        if not can_compile:
            self._sims[key] = interim
            return interim
        job = self._jobs.get(key)
        if job is None:
            fun = self._c_function(n_steps, dt, ns)
            job = self._jobs[key] = _CompileJob(fun)
            job.thread.join(0.05)  # a cached library is found at once
        if not job.done():
            return interim
        del self._jobs[key]
        fn = interim
        if job.lib is not None:
            try:
                import casadi as ca

                from nmpc_gym._casadi import BufferedFunction

                fn = BufferedFunction(ca.external(job.fun.name(), str(job.lib)))
                self._kind[key] = "compiled"
            except Exception as exc:  # casadi raises RuntimeError; never stop a controller
                job.error = exc
        if job.error is not None:
            warnings.warn(
                f"nmpc_gym: no compiled rollout ({job.error}); using "
                f"{'numpy' if interim is None else 'CasADi VM'}",
                RuntimeWarning,
                stacklevel=3,
            )
        self._sims[key] = fn
        return fn

    def _rollout_numpy(
        self, x0: Any, n_steps: int, dt: float, ns: int, X: np.ndarray, U: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        sim = self.simulator(dt, ns)
        xa, ua, xo = sim.args[0], sim.args[1], sim.res[0]
        xa[:] = x0
        X[0] = xa
        into, inbuf, act = self._obs_into, self._in, self._act
        if into is None:
            for k in range(n_steps):
                inbuf[:-1] = self.observe(xa, dtype=np.float64)
                u = act()
                ua[:] = u
                U[k] = u
                sim.eval()
                X[k + 1] = xo
                xa[:] = xo
            return X, U
        for k in range(n_steps):
            into(xa, inbuf)
            u = act()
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
        if self.pre_clip is not None:
            h = ca.fmin(ca.fmax(h, -self.pre_clip), self.pre_clip)
        if self.output == "tanh":
            h = ca.tanh(h)
        u = ca.DM(self._mid) + ca.DM(self._half) * h
        if self.clip:
            u = ca.fmin(ca.fmax(u, ca.DM(self.action_low)), ca.DM(self.action_high))
        return u

    def _step_function(self, dt: float, substeps: int) -> Any:
        import casadi as ca

        F = self.model.discretize(dt, substeps)  # type: ignore[union-attr]
        # MX: dense mat-vecs stay single nodes (fast in CasADi's VM)
        x = ca.MX.sym("x", self.model.nx)  # type: ignore[union-attr]
        u = self.casadi_function(self.observe_fn.symbolic(x))  # type: ignore[union-attr]
        return ca.Function("policy_step", [x], [F(x, u), u], ["x"], ["x_next", "u"])

    def _c_function(self, n_steps: int, dt: float, substeps: int) -> Any:
        """The rollout as the CasADi function whose C gets compiled (named by a hash)."""
        import casadi as ca

        tag = hashlib.sha1(
            b"".join(W.tobytes() + b.tobytes() for W, b in self.weights)
            + repr(
                (
                    self.activation,
                    self.output,
                    self.pre_clip,
                    self.clip,
                    self.action_low.tolist(),
                    self.action_high.tolist(),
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
        roll_c = self._step_function(dt, substeps).expand().mapaccum("policy_rollout", n_steps)
        xm = ca.MX.sym("x0", self.model.nx)  # type: ignore[union-attr]
        return ca.Function(name, [xm], roll_c(xm), ["x0"], ["X", "U"])

    def rollout_function(
        self, n_steps: int, dt: float, substeps: int, backend: str = "casadi"
    ) -> Any:
        """A buffered CasADi function ``x0 -> (X[:, 1:], U)`` of the ``n_steps`` rollout.

        ``backend``: ``"casadi"`` (the VM) or ``"compiled"`` (compiled now if not cached
        on disk; raises ``RuntimeError`` if that fails). Built once per
        ``(n_steps, dt, substeps, backend)`` and cached on the policy.
        """
        if backend not in ("casadi", "compiled"):
            raise ValueError(
                f"ReferencePolicy.rollout_function: backend must be 'casadi' or 'compiled', "
                f"got {backend!r}"
            )
        key = ("fn", int(n_steps), float(dt), int(substeps), backend)
        if key in self._sims:
            return self._sims[key]
        from nmpc_gym._casadi import BufferedFunction

        if backend == "casadi":
            fun = self._step_function(dt, substeps).mapaccum("policy_rollout", int(n_steps))
        else:
            if not self.codegen:
                raise RuntimeError("ReferencePolicy: compiling is off (codegen=False)")
            try:
                fun = _compile(self._c_function(int(n_steps), float(dt), int(substeps)))
            except (OSError, RuntimeError, subprocess.SubprocessError) as exc:
                raise RuntimeError(f"ReferencePolicy: compiling the rollout failed: {exc}") from exc
        bf = BufferedFunction(fun)
        self._sims[key] = bf
        return bf

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_spec(
        cls,
        spec: MLPSpec,
        space_low: Any,
        space_high: Any,
        action_low: Sequence[float] | np.ndarray | None = None,
        action_high: Sequence[float] | np.ndarray | None = None,
        **kwargs: Any,
    ) -> ReferencePolicy:
        """From an :class:`~nmpc_gym.policies.sb3.MLPSpec` read from an SB3 model.

        Args:
            spec: the network and SB3's output convention (``"squash"``/``"clip"``).
            space_low, space_high: the SB3 model's action space.
            action_low, action_high: *physical* bounds the action space maps onto
                (default: the space itself, a model trained on physical actions).
            **kwargs: ``observe``, ``model``, ``dt``, ``name``, ``card``, ``codegen``, ...
        """
        s_lo = np.asarray(space_low, float).ravel()
        s_hi = np.asarray(space_high, float).ravel()
        lo = s_lo if action_low is None else np.asarray(action_low, float).ravel()
        hi = s_hi if action_high is None else np.asarray(action_high, float).ravel()
        if spec.convention == "squash":
            rng: Any = (-1.0, 1.0)
        elif spec.convention == "clip":
            finite = np.all(np.isfinite(s_lo)) and np.all(np.isfinite(s_hi))
            if not finite and (action_low is not None or action_high is not None):
                raise ValueError(
                    "ReferencePolicy.from_spec: an unbounded action space cannot be "
                    "mapped onto physical bounds"
                )
            rng = (s_lo, s_hi) if finite else None
        else:
            rng = None
        return cls(
            spec.weights, spec.activation, lo, hi, output=spec.output, output_range=rng,
            pre_clip=spec.pre_clip, **kwargs,
        )  # fmt: skip

    @classmethod
    def from_sb3(
        cls,
        sb3_model: Any,
        action_low: Sequence[float] | np.ndarray | None = None,
        action_high: Sequence[float] | np.ndarray | None = None,
        **kwargs: Any,
    ) -> ReferencePolicy:
        """From a live SB3 model: TD3, DDPG, SAC (deterministic: the squashed mean),
        PPO, A2C (the Gaussian's mean, clipped to the action space), equal to its
        ``predict(obs, deterministic=True)`` mapped onto the physical bounds.

        Args:
            sb3_model: the SB3 algorithm (or its policy).
            action_low, action_high: *physical* bounds (default: the model's action
                space, i.e. a model trained directly on physical actions).
            **kwargs: ``observe``, ``model``, ``dt``, ``name``, ``card``, ``codegen``.

        Raises:
            TypeError: for a non-Box action space.
            NotAnMLP: when the actor is no plain MLP (wrap ``predict`` instead:
                :func:`~nmpc_gym.policies.as_policy` does).
        """
        spec = sb3_spec(sb3_model)
        space = getattr(sb3_model, "policy", sb3_model).action_space
        _check_bounds_size(spec.algorithm, spec.action_dim, action_low, action_high)
        return cls.from_spec(spec, space.low, space.high, action_low, action_high, **kwargs)

    @classmethod
    def from_torch(
        cls,
        module: Any,
        action_low: Sequence[float] | np.ndarray | None = None,
        action_high: Sequence[float] | np.ndarray | None = None,
        **kwargs: Any,
    ) -> ReferencePolicy:
        """From a torch ``nn.Sequential`` (or ``Linear``) MLP whose output is the
        physical action; actions are clipped to the bounds if given.

        Raises:
            NotAnMLP: for other modules (wrap them as a callable instead).
        """
        mods = [module] if type(module).__name__ == "Linear" else None
        if mods is None:
            if type(module).__name__ != "Sequential":
                raise NotAnMLP(f"{type(module).__name__} is not an nn.Sequential MLP")
            mods = list(module)
        spec = mlp_from_modules(mods)
        n = spec.action_dim
        _check_bounds_size(type(module).__name__, n, action_low, action_high)
        lo = np.full(n, -np.inf) if action_low is None else action_low
        hi = np.full(n, np.inf) if action_high is None else action_high
        return cls(
            spec.weights, spec.activation, lo, hi, output=spec.output, output_range=None,
            pre_clip=spec.pre_clip, clip=True, **kwargs,
        )  # fmt: skip

    @classmethod
    def from_zip(
        cls,
        path: str,
        action_low: Sequence[float] | np.ndarray | None = None,
        action_high: Sequence[float] | np.ndarray | None = None,
        **kwargs: Any,
    ) -> ReferencePolicy:
        """From an SB3 TD3/DDPG zip, without building the SB3 model (other algorithms:
        ``Algo.load(path)`` and :meth:`from_sb3`).

        Args:
            path: the ``.zip`` written by ``model.save``.
            action_low, action_high: *physical* bounds (default: the saved action space).
            **kwargs: ``observe``, ``model``, ``dt``, ``name``, ``card``, ``codegen``.
        """
        from stable_baselines3.common.save_util import load_from_zip_file

        data, params, _ = load_from_zip_file(path, device="cpu", print_system_info=False)
        state = params.get("policy", {})
        if not any(k.startswith("actor.mu.") for k in state) or any(
            k.startswith("actor.latent_pi.") for k in state
        ):
            raise ValueError(
                f"ReferencePolicy.from_zip: {path} holds no TD3/DDPG actor (actor.mu.*); "
                "load it with its SB3 class (e.g. SAC.load(path)) and pass the model"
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
            f"ReferencePolicy(name={self.name!r}, layers={sizes}, activation={self.activation!r}, "
            f"output={self.output!r})"
        )


#: Compiler flags of the compiled rollouts (part of their names; see
#: :func:`nmpc_gym._codegen.cflags`, ``$NMPC_GYM_CFLAGS`` overrides).
CFLAGS = _codegen.cflags()


def _compile(fun: Any) -> Any:
    """Compile ``fun`` with the package's helper (:func:`nmpc_gym._codegen.compile_function`).

    Cached and verified like every compiled object of the package. Raises ``OSError``
    (no compiler, or ``NMPC_GYM_NO_CODEGEN=1``) or ``RuntimeError`` (the compiler or
    the loader failed).
    """
    return _codegen.compile_function(fun, on_error="raise")[0]
