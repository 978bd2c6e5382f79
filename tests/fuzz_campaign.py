# ruff: noqa: E501, RUF005, RUF059, RUF100
"""Seeded fuzz campaign over the public entry points (issue 14): counts defect classes.

Run: ``python tests/fuzz_campaign.py [--cases-per-entry 120] [--seed 0] [--timeout 10]``.

Every case makes one possibly-bad call, then a follow-up that uses the object normally,
and is classified against the contract:

* the bad call raises ``ValueError`` / ``TypeError`` whose message names the argument,
  and the object (or a fresh one) still works afterwards; or
* it succeeds, and every output of the call and of the follow-up (observations,
  rewards, numeric ``info`` values, returned arrays) is finite, and applied actions
  lie inside the declared action space.

Defect classes (issue 14): 1 silent non-finite output, 2 object broken after a rejected
call, 3 wrong exception type, 4 unhelpful message (does not name the argument),
5 late rejection (accepted, then a later normal call raises), 6 unbounded work
(the case exceeds ``--timeout``), 7 applied action outside the declared float32 space;
``crash``: the worker process died. Cases run in worker subprocesses (restarted after a
crash or timeout), so a hang or a crash is counted, not fatal.
"""

from __future__ import annotations

import argparse
import math
import multiprocessing as mp
import re
import sys
import time
import traceback
import zlib
from collections import Counter, defaultdict
from typing import Any

import numpy as np

CLASSES = {
    "1": "silent non-finite output",
    "2": "broken after a rejected call",
    "3": "wrong exception type",
    "4": "unhelpful message",
    "5": "late rejection",
    "5-eval": "(callable rejected at the bad evaluation)",
    "6": "unbounded work (timeout)",
    "7": "applied action outside the float32 space",
    "crash": "process died",
}

ENVS = ("nmpc_gym/Pendubot-v0", "nmpc_gym/Crazyflie-v0", "nmpc_gym/MikroKopter-v0")


class _Obj:
    def __repr__(self) -> str:
        return "object()"


def bad_scalars(v0: float) -> list[Any]:
    """Scalars a user might pass where a float ``v0`` is expected."""
    return [
        math.nan, math.inf, -math.inf, 1e300, -1e300, 1e30, -1.0, 0.0, 1e-300,
        10**400, -(10**400), "0.02", str(v0), None, [], [v0, v0], {}, True, 1j,
        np.float32(v0), np.int64(3), _Obj(), 10**6, 2**63, v0 * 1e6, -v0,
        np.array([v0]), np.array(math.nan),
    ]  # fmt: skip


def bad_vectors(n: int, scale: float, rng: np.random.Generator) -> list[Any]:
    big = rng.choice([1e3, 1e6, 1e30, 1e300])
    v = list(rng.uniform(-scale, scale, n))
    out = [
        v[:-1] if n > 1 else [], [*v, 0.0], [math.nan] * n, [big] * n, [-big] * n,
        np.array([10**400] * n, dtype=object), "x" * n, None, {"a": 1}, [v, v],
        np.full(n, math.inf), [str(a) for a in v], np.array(v, dtype=np.float32),
    ]  # fmt: skip
    w = np.array(v)
    w[rng.integers(n)] = rng.choice([math.nan, math.inf, 1e300, -1e300, 1e3, 1e5])
    out.append(w)
    return out


def pick(rng: np.random.Generator, seq: list[Any]) -> Any:
    return seq[int(rng.integers(len(seq)))]


# ------------------------------------------------------------------------ checking helpers
class Result:
    def __init__(self) -> None:
        self.classes: list[str] = []
        self.note = ""


def nonfinite(obj: Any, depth: int = 0) -> bool:
    """Any non-finite number in obs / rewards / info / arrays (recursively)."""
    if depth > 4 or obj is None or isinstance(obj, (str, bytes, bool)):
        return False
    if isinstance(obj, dict):
        return any(nonfinite(v, depth + 1) for v in obj.values())
    if isinstance(obj, (list, tuple)):
        return any(nonfinite(v, depth + 1) for v in obj)
    if isinstance(obj, (int, np.integer)):
        return False
    if isinstance(obj, (float, np.floating)):
        return not math.isfinite(obj)
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind in "fc":
            return not bool(np.all(np.isfinite(obj)))
        if obj.dtype.kind == "O":
            return any(nonfinite(v, depth + 1) for v in obj.ravel().tolist())
        return False
    for name in ("u0", "x", "u"):  # RTIResult-like
        if hasattr(obj, name):
            return any(nonfinite(getattr(obj, n, None), depth + 1) for n in ("u0", "x", "u"))
    return False


def names_arg(msg: str, names: tuple[str, ...]) -> bool:
    return any(
        re.search(r"(?<![A-Za-z0-9])" + re.escape(n) + r"(?![A-Za-z0-9])", msg) for n in names
    )


def nominal_action(env: Any) -> np.ndarray:
    m = env.unwrapped.model
    if hasattr(m, "hover"):
        return np.asarray(m.hover()[1], dtype=np.float64)
    return np.zeros(m.nu)


def run_env(
    env: Any, steps: int, rng: np.random.Generator, res: Result, reset: bool = True
) -> None:
    """Normal use: reset (optionally) and step; record non-finite outputs / space violations."""
    import gymnasium as gym

    if reset:
        out = env.reset(seed=int(rng.integers(1000)))
        if nonfinite(out):
            res.classes.append("1")
            res.note += " reset->nonfinite"
            return
    u0 = nominal_action(env)
    m = env.unwrapped.model
    span = m.u_max - m.u_min
    space = env.action_space
    for _ in range(steps):
        a = u0 + 0.05 * np.where(np.isfinite(span), span, 1.0) * rng.uniform(-1, 1, m.nu)
        out = env.step(a.astype(np.float32))
        obs, r, term, trunc, info = out
        if nonfinite((obs, r, info)):
            res.classes.append("1")
            res.note += " step->nonfinite"
            return
        applied = info.get("applied_action")
        if isinstance(space, gym.spaces.Box) and applied is not None:
            ap = np.asarray(applied, dtype=np.float64)
            if np.any(ap > space.high.astype(np.float64)) or np.any(
                ap < space.low.astype(np.float64)
            ):
                res.classes.append("7")
                return
        if term or trunc:
            env.reset(seed=int(rng.integers(1000)))


# ------------------------------------------------------------------------ the entry points
def _env_kwargs(env_id: str) -> dict[str, float]:
    common = {"dt": 0.02, "substeps": 10, "obs_noise_std": 0.0, "render_mode": None,
              "plant_params": None, "randomize": None}  # fmt: skip
    if "Pendubot" in env_id:
        return {**common, "u_max": 0.4, "dq_max": (7.8, 5.0), "velocity_penalty": 1e-3,
                "torque_penalty": 1e-2, "limit_penalty": 0.0, "init_noise": 0.05, "params": None}  # fmt: skip
    return {**common, "dt": 0.015, "substeps": 3, "reference": (1.0, -1.0, 1.0),
            "reference_dt": 0.015, "start": (0.0, 0.0, 1.0), "init_noise": 0.01,
            "arena": ((-3, 3), (-3, 3), (0, 3)), "max_tilt": 1.0, "input_penalty": 0.01,
            "crash_penalty": 100.0, "alive_bonus": 0.0, "params": None}  # fmt: skip


def case_make(rng: np.random.Generator) -> tuple[str, Any]:
    import gymnasium as gym

    env_id = pick(rng, list(ENVS))
    kw = _env_kwargs(env_id)
    name = pick(rng, list(kw))
    v0 = kw[name]
    if isinstance(v0, tuple) or name in ("obs_noise_std",):
        n = len(np.ravel(np.asarray(v0, dtype=object))) if v0 is not None else 4
        val = pick(rng, bad_vectors(max(n, 1), 1.0, rng) + bad_scalars(1.0))
    elif name in ("plant_params", "params"):
        val = pick(rng, [{}, {"m1": -1}, {"m": math.nan}, {"bogus": 1}, "m", 3, [1, 2],
                         {"g": 1e300}, {"u_max": math.inf}, {"dq_max": (math.nan, 5)},
                         {"m": 1e-300}, {"J_m": 1e-300}, {"quat_gain": 1e6}])  # fmt: skip
    elif name == "randomize":
        val = pick(rng, ["m", {"m": math.nan}, {"m": 1e300}, {"bogus": 0.1}, [("m", 1)],
                         {"m1": "0.1"}, {"g": -1}, 3, {"u_max": 0.5}, {"m": 10.0}])  # fmt: skip
    elif name == "render_mode":
        val = pick(rng, [1, "rgb", "human2", b"rgb_array", [], {}, 0.0])
    else:
        val = pick(rng, bad_scalars(float(v0)))
    desc = f"gym.make({env_id!r}, {name}={val!r})"

    def call() -> Any:
        return gym.make(env_id, **{name: val})

    def follow(env: Any, res: Result) -> None:
        run_env(env, 20, rng, res)

    def probe(res: Result) -> None:
        run_env(gym.make(env_id), 3, rng, res)

    keys = tuple(str(k) for k in val) if isinstance(val, dict) else ()
    return desc, (call, follow, probe, (name, *keys))


def case_reset_options(rng: np.random.Generator) -> tuple[str, Any]:
    import gymnasium as gym

    env_id = pick(rng, list(ENVS))
    env = gym.make(env_id)
    env.reset(seed=0)
    nx = env.unwrapped.model.nx
    x_nom = env.unwrapped.state
    kind = int(rng.integers(4))
    names: tuple[str, ...] = ("options", "state")
    if kind == 0:
        val: Any = pick(rng, ["state", 3, [("state", 1)], {"bogus": 1}, {"state": None},
                              {"state": "abc"}, {"reference": (0, 0)}, {"reference": "x"},
                              {"reference": (math.nan, 0, 1)}, {"reference": (1e300, 0, 1)},
                              {"reference": lambda t: (0, 0, 1) if t < 0.05 else (math.nan, 0, 1)},
                              {"reference": lambda t: (0, 0)}, {"reference": np.zeros((0, 3))}])  # fmt: skip
        names = ("options", "state", "reference", "bogus")
    else:
        x = x_nom.copy()
        k = int(rng.integers(nx))
        x[k] = pick(rng, [1e300, -1e300, 1e30, 1e3, -1e3, 1e5, 50.0, math.nan, math.inf, 1e10])
        if kind == 2:  # several entries perturbed
            for j in rng.integers(nx, size=3):
                x[j] = x[j] + rng.choice([1e2, 1e3, 1e6]) * rng.standard_normal()
        val = {"state": x if kind != 3 else list(x) + [0.0]}
    desc = f"{env_id}.reset(options={val!r})"

    def call() -> Any:
        env.reset(options=val)
        return env

    def follow(e: Any, res: Result) -> None:
        run_env(e, 30, rng, res, reset=False)

    def probe(res: Result) -> None:
        run_env(env, 5, rng, res)

    return desc, (call, follow, probe, names)


def case_step(rng: np.random.Generator) -> tuple[str, Any]:
    import gymnasium as gym

    env_id = pick(rng, list(ENVS))
    env = gym.make(env_id)
    env.reset(seed=0)
    m = env.unwrapped.model
    sp = env.action_space
    hi32 = sp.high.astype(np.float64)
    cands = bad_vectors(m.nu, 1.0, rng) + [
        m.u_max.copy(), m.u_min.copy(), hi32, np.nextafter(hi32, np.inf), m.u_max + 1e-9,
        sp.high.copy(), sp.low.copy(), m.u_max * 10, m.u_min - 1, np.float64(1.0),
        np.array([[0.1] * m.nu]), np.array(list(m.u_max), dtype=object),
    ]  # fmt: skip
    val = pick(rng, cands)
    desc = f"{env_id}.step({val!r})"

    def call() -> Any:
        out = env.step(val)
        holder.append(out)
        return env

    holder: list[Any] = []

    def follow(e: Any, res: Result) -> None:
        if holder:
            obs, r, term, trunc, info = holder[0]
            if nonfinite((obs, r, info)):
                res.classes.append("1")
                return
            ap = np.asarray(info["applied_action"], dtype=np.float64)
            if np.any(ap > sp.high.astype(np.float64)) or np.any(ap < sp.low.astype(np.float64)):
                res.classes.append("7")
                res.note += f" applied={ap.tolist()} high={sp.high.tolist()}"
                return
        run_env(e, 10, rng, res, reset=False)

    def probe(res: Result) -> None:
        run_env(env, 5, rng, res, reset=False)

    return desc, (call, follow, probe, ("action",))


def case_filter(rng: np.random.Generator) -> tuple[str, Any]:
    import gymnasium as gym

    from nmpc_gym.wrappers import NMPCSafetyFilter

    env_id = pick(rng, list(ENVS))
    kind = int(rng.integers(3))
    kw_nom = {"dt": 0.02, "steps": 2, "warm_start": "shift", "qp_solver": "daqp_condensed",
              "tol": 1e-6, "N": 10, "rho": 40.0, "slack": "l1", "qp_options": {}}  # fmt: skip
    if kind == 0:  # constructor kwargs
        name = pick(rng, list(kw_nom))
        v0 = kw_nom[name]
        val: Any = (
            pick(rng, bad_scalars(float(v0)))
            if isinstance(v0, float | int)
            else pick(rng, [1, None, "bogus", {"iter_limit": -1}, {"bogus": 1}, [], "L1", 0.0])
        )
        if name == "N" and isinstance(val, (int, float)) and not isinstance(val, bool):
            if isinstance(val, int) and val > 200:
                val = 10**12  # a size a user might mistype
        desc = f"NMPCSafetyFilter(gym.make({env_id!r}), codegen=False, {name}={val!r})"

        def call() -> Any:
            return NMPCSafetyFilter(gym.make(env_id), codegen=False, **{name: val})

        names: tuple[str, ...] = (name,)
    else:
        base = NMPCSafetyFilter(gym.make(env_id), codegen=False)
        base.reset(seed=0)
        if kind == 1:
            val = pick(
                rng,
                bad_vectors(base.model.nu, 1.0, rng)
                + [np.array([10**400] * base.model.nu, dtype=object)],
            )
            desc = f"NMPCSafetyFilter({env_id}).step({val!r})"

            def call() -> Any:
                base.step(val)
                return base

            names = ("action", "proposal")
        else:  # an extreme but finite state, then proposals
            x = base.unwrapped.state
            k = int(rng.integers(len(x)))
            x[k] = pick(rng, [1e300, 1e30, 1e3, -1e3, 1e5, 1e10, 200.0])
            val = x
            desc = f"NMPCSafetyFilter({env_id}).reset(options={{'state': {x.tolist()!r}}})"

            def call() -> Any:
                base.reset(options={"state": val})
                return base

            names = ("state", "options")

    def follow(f: Any, res: Result) -> None:
        if kind == 0:  # a new filter: an episode starts with reset
            f.reset(seed=0)
        u0 = nominal_action(f)
        m = f.unwrapped.model
        for _ in range(10):
            a = u0 + 0.5 * (m.u_max - m.u_min) * rng.uniform(-1, 1, m.nu)
            obs, r, term, trunc, info = f.step(a)
            if nonfinite((obs, r, info)):
                res.classes.append("1")
                res.note += " filter step nonfinite"
                return
            if term or trunc:
                break

    def probe(res: Result) -> None:
        f = base if kind else NMPCSafetyFilter(gym.make(env_id), codegen=False)
        f.reset(seed=1)
        follow(f, res)

    return desc, (call, follow, probe, names)


def case_core(rng: np.random.Generator) -> tuple[str, Any]:
    from nmpc_gym.models import Pendubot
    from nmpc_gym.safety import SafetyFilter, filter_ocp

    m = Pendubot()
    ocp = filter_ocp(m, 0.002, 1)
    kind = int(rng.integers(2))
    if kind == 0:
        name = pick(rng, ["period", "tol", "warm_start", "qp_solver", "policy", "qp_options"])
        val: Any = (
            pick(rng, bad_scalars(0.002))
            if name in ("period", "tol")
            else pick(rng, [1, "x", None, {}, [], lambda x: x, {"iter_limit": 0}])
        )
        desc = f"SafetyFilter(Pendubot(), filter_ocp(...), {name}={val!r})"

        def call() -> Any:
            return SafetyFilter(m, ocp, codegen=False, **{name: val})

        names: tuple[str, ...] = (name,)
    else:
        filt = SafetyFilter(m, ocp, codegen=False)
        name = pick(rng, ["x", "proposal"])
        val = pick(rng, bad_vectors(4 if name == "x" else 1, 1.0, rng))
        desc = f"SafetyFilter(Pendubot())({name}={val!r})"

        def call() -> Any:
            if name == "x":
                out = filt(val, [0.0])
            else:
                out = filt([-3.0, 0, 0, 0], val)
            holder.append(out)
            return filt

        names = ("state", "x") if name == "x" else ("proposal",)

    holder: list[Any] = []

    def follow(f: Any, res: Result) -> None:
        if holder:
            u, rep = holder[0]
            if nonfinite(u) or np.any(np.abs(u) > 0.4):
                res.classes.append("1")
                return
        x = np.array([-3.0, 0.0, 0.0, 0.0])
        sim = m.simulator(0.002, 1)
        for _ in range(10):
            u, rep = f(x, rng.uniform(-1, 1, 1))
            if nonfinite((u, rep)):
                res.classes.append("1")
                return
            x = np.array(sim(x, u)[0]).ravel()

    def probe(res: Result) -> None:
        f = filt if kind else SafetyFilter(m, ocp, codegen=False)
        f.reset()
        follow(f, res)

    return desc, (call, follow, probe, names)


def case_delay(rng: np.random.Generator) -> tuple[str, Any]:
    import gymnasium as gym

    from nmpc_gym.wrappers import CommunicationDelay

    env_id = pick(rng, list(ENVS))
    kind = int(rng.integers(2))
    if kind == 0:
        name = pick(
            rng, ["measurement_delay", "actuation_delay", "jitter", "initial_action", "seed"]
        )
        if name == "initial_action":
            val: Any = pick(rng, bad_vectors(gym.make(env_id).unwrapped.model.nu, 1.0, rng))
        else:
            val = pick(rng, bad_scalars(0.03))
        desc = f"CommunicationDelay(gym.make({env_id!r}), {name}={val!r})"
        if name == "actuation_delay":
            pass

        def call() -> Any:
            kw = {name: val}
            return CommunicationDelay(gym.make(env_id), **kw)

        names: tuple[str, ...] = (name,)
        wrapped = None
    else:
        wrapped = CommunicationDelay(
            gym.make(env_id), 0.02, 0.03 if "Pendubot" not in env_id else 0.04
        )
        wrapped.reset(seed=0)
        val = pick(rng, bad_vectors(wrapped.unwrapped.model.nu, 1.0, rng))
        desc = f"CommunicationDelay({env_id}, 0.02, 2 periods).step({val!r})"

        def call() -> Any:
            wrapped.step(val)
            return wrapped

        names = ("action",)

    def follow(e: Any, res: Result) -> None:
        run_env(e, 10, rng, res, reset=kind == 0)

    def probe(res: Result) -> None:
        e = wrapped if wrapped is not None else CommunicationDelay(gym.make(env_id), 0.02)
        run_env(e, 5, rng, res)

    return desc, (call, follow, probe, names)


def case_control(rng: np.random.Generator) -> tuple[str, Any]:
    from nmpc_gym.control import RTTEstimator, StatePredictor
    from nmpc_gym.models import Crazyflie

    cf = Crazyflie()
    kind = int(rng.integers(4))
    if kind == 0:
        nom = {"dt": 0.015, "rtt": 0.06, "substeps": 3, "max_rtt": 0.2}
        name = pick(rng, [*nom, "u_init"])
        val: Any = (
            pick(rng, bad_vectors(4, 15.0, rng))
            if name == "u_init"
            else pick(rng, bad_scalars(nom[name]))
        )
        desc = f"StatePredictor(Crazyflie(), {name}={val!r})"

        def call() -> Any:
            kw = {"dt": 0.015, "rtt": 0.06, name: val}
            return StatePredictor(cf, **kw)

        names: tuple[str, ...] = (name,)
        obj = None
    elif kind == 1:
        obj = StatePredictor(cf, dt=0.015, rtt=0.06)
        which = pick(rng, ["push", "predict_x", "predict_rtt"])
        val = (
            pick(rng, bad_scalars(0.06))
            if which == "predict_rtt"
            else pick(rng, bad_vectors(4 if which == "push" else 13, 15.0, rng))
        )
        desc = f"StatePredictor(Crazyflie(), 0.015, 0.06).{which}({val!r})"
        holder: list[Any] = []

        def call() -> Any:
            if which == "push":
                obj.push(val)
            elif which == "predict_x":
                holder.append(obj.predict(val))
            else:
                holder.append(obj.predict(cf.hover((0, 0, 1))[0], val))
            return obj

        names = {
            "push": ("input", "u"),
            "predict_x": ("measurement", "x"),
            "predict_rtt": ("rtt",),
        }[which]
    elif kind == 2:
        nom = {"initial": 0.06, "window": 20, "method": "median", "alpha": 0.2}
        name = pick(rng, list(nom))
        val = pick(rng, bad_scalars(0.2) + ["ema", "mean"])
        desc = f"RTTEstimator({name}={val!r})"

        def call() -> Any:
            return RTTEstimator(**{name: val})

        names = (name,)
        obj = None
    else:
        obj = RTTEstimator(0.06)
        val = pick(rng, bad_scalars(0.06))
        desc = f"RTTEstimator(0.06).update({val!r})"

        def call() -> Any:
            obj.update(val)
            return obj

        names = ("rtt", "RTT")

    def follow(o: Any, res: Result) -> None:
        if kind == 1 and holder and nonfinite(holder[0]):
            res.classes.append("1")
            return
        if isinstance(o, StatePredictor):
            x = cf.hover((0, 0, 1))[0]
            for _ in range(5):
                o.push(cf.hover()[1])
                if nonfinite(o.predict(x)):
                    res.classes.append("1")
                    return
        else:
            for s in (0.05, 0.07):
                if nonfinite(o.update(s)) or nonfinite(o.value):
                    res.classes.append("1")
                    return
            o.reset()
            if nonfinite(o.value):
                res.classes.append("1")

    def probe(res: Result) -> None:
        o = (
            obj
            if obj is not None
            else (StatePredictor(cf, 0.015, 0.06) if kind == 0 else RTTEstimator())
        )
        if hasattr(o, "reset") and isinstance(o, RTTEstimator):
            pass
        follow(o, res)

    return desc, (call, follow, probe, names)


def case_ocp(rng: np.random.Generator) -> tuple[str, Any]:
    from nmpc_gym.models import Pendubot
    from nmpc_gym.nmpc import OCP, RTISolver

    m = Pendubot()
    nom: dict[str, Any] = {"N": 10, "dt": 0.002, "steps": 1, "W": [3, 3, 1, 1, 5],
                           "W_e": [3, 3, 1, 1], "yref": np.zeros(5), "lbu": [-0.4], "ubu": [0.4],
                           "idxbx": [2, 3], "lbx": [-7.8, -5], "ubx": [7.8, 5], "idxsbx": [0, 1],
                           "Zl": 40.0, "zl": 0.0, "Zu": 40.0, "zu": 0.0, "name": "p"}  # fmt: skip
    name = pick(rng, list(nom))
    v0 = nom[name]
    if isinstance(v0, (list, np.ndarray)):
        val: Any = pick(rng, bad_vectors(len(v0), 1.0, rng) + bad_scalars(1.0))
    elif name == "name":
        val = pick(rng, [1, "1x", "", None, "a b", b"x"])
    else:
        val = pick(rng, bad_scalars(float(v0)) + [10**12, 10**5])
    desc = f"OCP(Pendubot(), <pendubot filter options>, {name}={val!r})"

    def call() -> Any:
        opts = {**nom, name: val}
        return OCP(m, **opts)

    def follow(ocp: Any, res: Result) -> None:
        s = RTISolver(ocp, codegen=False)
        for _ in range(3):
            r = s.step([-3.0, 0.0, 0.0, 0.0])
            if nonfinite(r.u0):
                res.classes.append("1")
                return

    def probe(res: Result) -> None:
        follow(OCP(m, **nom), res)

    return desc, (call, follow, probe, (name,))


def case_solver(rng: np.random.Generator) -> tuple[str, Any]:
    from nmpc_gym.models import Pendubot
    from nmpc_gym.nmpc import RTISolver
    from nmpc_gym.presets.pendubot import pendubot_ocp

    ocp = pendubot_ocp()
    kind = int(rng.integers(3))
    solver = RTISolver(ocp, codegen=False) if kind else None
    x_ok = [-3.0, 0.0, 0.0, 0.0]
    if kind == 0:
        name = pick(rng, ["qp_solver", "condensing", "qp_options", "shift", "codegen"])
        val: Any = pick(
            rng, [1, None, "x", {}, {"iter_limit": -1}, {"bogus": 1}, [], 0.5, math.nan]
        )
        desc = f"RTISolver(pendubot_ocp(), {name}={val!r})"

        def call() -> Any:
            kw = {"codegen": False, name: val}
            return RTISolver(ocp, **kw)

        names: tuple[str, ...] = (name,)
    elif kind == 1:
        name = pick(rng, ["tol", "max_iter", "x0"])
        if name == "x0":
            val = pick(rng, bad_vectors(4, 3.0, rng))
        elif name == "tol":
            val = pick(rng, bad_scalars(1e-10))
        else:
            val = pick(rng, [0, -1, 10**6, 1.5, "3", None, math.nan, 10**400, True])
        desc = f"RTISolver(pendubot_ocp()).solve({name}={val!r}{', tol=0.0' if name == 'max_iter' else ''})"

        def call() -> Any:
            if name == "x0":
                r = solver.solve(val)
            elif name == "tol":
                r = solver.solve(x_ok, tol=val, max_iter=50)
            else:
                r = solver.solve(x_ok, tol=0.0, max_iter=val)
            holder.append(r)
            return solver

        names = (name,)
    else:
        val = pick(rng, bad_vectors(4, 3.0, rng))
        desc = f"RTISolver(pendubot_ocp()).step({val!r})"

        def call() -> Any:
            holder.append(solver.step(val))
            return solver

        names = ("x0",)
    holder: list[Any] = []

    def follow(s: Any, res: Result) -> None:
        if holder and nonfinite(holder[0].u0):
            res.classes.append("1")
            return
        s.reset()
        for _ in range(3):
            if nonfinite(s.step(x_ok).u0):
                res.classes.append("1")
                return

    def probe(res: Result) -> None:
        follow(solver if solver is not None else RTISolver(ocp, codegen=False), res)

    _ = Pendubot
    return desc, (call, follow, probe, names)


def case_params(rng: np.random.Generator) -> tuple[str, Any]:
    from nmpc_gym import models as M

    cls_name = pick(rng, ["PendubotParams", "CrazyflieParams", "MikroKopterParams"])
    pcls = getattr(M, cls_name)
    mcls = getattr(M, cls_name.replace("Params", ""))
    import dataclasses

    fields = {f.name: f.default for f in dataclasses.fields(pcls)}
    name = pick(rng, list(fields))
    v0 = fields[name]
    if isinstance(v0, tuple):
        val: Any = pick(rng, bad_vectors(2, 5.0, rng) + ["7.8", (math.nan, 5.0), 7.8])
    else:
        val = pick(rng, bad_scalars(float(v0)))
    via = int(rng.integers(2))
    desc = f"{cls_name}({name}={val!r})" if via == 0 else f"{mcls.__name__}({{{name!r}: {val!r}}})"

    def call() -> Any:
        if via == 0:
            return mcls(pcls(**{name: val}))
        return mcls({name: val})

    def follow(model: Any, res: Result) -> None:
        x, u = model.equilibrium()
        if nonfinite(model.xdot(x, u)) or nonfinite(np.array(model.discretize(0.01, 2)(x, u))):
            res.classes.append("1")

    def probe(res: Result) -> None:
        follow(mcls(), res)

    return desc, (call, follow, probe, (name,))


def case_reference(rng: np.random.Generator) -> tuple[str, Any]:
    from nmpc_gym.presets.crazyflie import PositionLQR

    val: Any = pick(rng, [
        (0, 0), (math.nan, 0, 1), (1e300, 0, 1), "abc", None, lambda t: (0.0, 0.0, 1.0 / (1.0 - t) if t < 1.0 else math.inf),
        lambda t: (0.0, 0.0, math.nan if t > 0.1 else 1.0), lambda t: "x", np.zeros((5, 3)) + 1e300,
        lambda t: (0, 0, 1e300 * (t + 1)), np.ones((0, 3)), np.full((4, 3), math.inf),
    ])  # fmt: skip
    desc = f"PositionLQR(reference={val!r}) called over t in [0, 1]"

    def call() -> Any:
        return PositionLQR(val)

    def follow(lqr: Any, res: Result) -> None:
        from nmpc_gym.models import Crazyflie

        x = Crazyflie().hover((0, 0, 1))[0]
        for t in np.linspace(0, 1, 11):
            if nonfinite(lqr(x, float(t))):
                res.classes.append("1")
                return

    def probe(res: Result) -> None:
        follow(PositionLQR(), res)

    return desc, (call, follow, probe, ("reference",))


ENTRIES = {
    "make": case_make, "reset": case_reset_options, "step": case_step, "filter": case_filter,
    "core": case_core, "delay": case_delay, "control": case_control, "ocp": case_ocp,
    "solver": case_solver, "params": case_params, "reference": case_reference,
}  # fmt: skip

_LATE = ("ValueError", "TypeError")


def run_case(entry: str, seed: int, index: int) -> tuple[list[str], str, str]:
    """Classify one case; returns (classes, description, note)."""
    import warnings

    warnings.simplefilter("ignore")
    rng = np.random.default_rng([seed, index, zlib.crc32(entry.encode())])
    res = Result()
    try:
        desc, (call, follow, probe, names) = ENTRIES[entry](rng)
    except Exception as exc:  # setup of a valid case failed: a defect of its own
        return ["setup"], f"{entry}#{index}", f"setup: {type(exc).__name__}: {exc}"
    try:
        obj = call()
    except (ValueError, TypeError) as exc:
        msg = str(exc)
        if not names_arg(msg, names):
            res.classes.append("4")
            res.note += f" msg={msg[:120]!r}"
        try:
            probe(res)
            if "1" in res.classes:  # non-finite after a rejection: the object is broken
                res.classes.remove("1")
                res.classes.append("2")
        except Exception as exc2:
            res.classes.append("2")
            res.note += f" probe: {type(exc2).__name__}: {str(exc2)[:100]}"
        return res.classes, desc, res.note
    except Exception as exc:
        res.classes.append("3")
        res.note += f" {type(exc).__name__}: {str(exc)[:100]}"
        return res.classes, desc, res.note
    try:
        follow(obj, res)
    except (ValueError, TypeError) as exc:
        # a callable (reference) cannot be validated ahead: rejected at the evaluation
        # that produced the bad value (the earliest possible point) is counted apart
        at_eval = re.search(r"reference\([0-9.e+-]+\)", str(exc)) is not None
        res.classes.append("5-eval" if at_eval else "5")
        res.note += f" later {type(exc).__name__}: {str(exc)[:100]}"
    except Exception as exc:
        res.classes.append("3")
        res.note += f" later {type(exc).__name__}: {str(exc)[:100]}"
    return res.classes, desc, res.note


def _worker(conn: Any) -> None:
    import nmpc_gym  # noqa: F401

    while True:
        job = conn.recv()
        if job is None:
            return
        try:
            out = run_case(*job)
        except BaseException as exc:  # noqa: BLE001
            out = (["harness"], str(job), traceback.format_exc()[-300:] + repr(exc))
        conn.send(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cases-per-entry", type=int, default=120)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--timeout", type=float, default=10.0)
    ap.add_argument("--entries", default=",".join(ENTRIES))
    ap.add_argument("--show", type=int, default=2, help="reproducers shown per class")
    args = ap.parse_args(argv)
    ctx = mp.get_context("spawn")
    jobs = [(e, args.seed, i) for e in args.entries.split(",") for i in range(args.cases_per_entry)]
    counts: Counter[str] = Counter()
    per_entry: dict[str, Counter[str]] = defaultdict(Counter)
    examples: dict[str, list[str]] = defaultdict(list)
    t0 = time.time()

    def start() -> tuple[Any, Any]:
        a, b = ctx.Pipe()
        p = ctx.Process(target=_worker, args=(b,), daemon=True)
        p.start()
        return p, a

    proc, conn = start()
    for job in jobs:
        conn.send(job)
        if conn.poll(args.timeout + 30.0 * (job == jobs[0])):
            try:
                classes, desc, note = conn.recv()
            except EOFError:
                classes, desc, note = ["crash"], f"{job}", "worker died"
        else:
            alive = proc.is_alive()
            classes, desc, note = (["6"] if alive else ["crash"]), f"{job[0]}#{job[2]}", ""
            proc.kill()
            proc.join()
            proc, conn = start()
        if not proc.is_alive():
            proc, conn = start()
        for c in sorted(set(classes)):
            counts[c] += 1
            per_entry[job[0]][c] += 1
            if len(examples[c]) < args.show:
                examples[c].append(f"{desc}  [{note.strip()}]")
    conn.send(None)
    proc.join(5)
    print(f"{len(jobs)} cases, seed {args.seed}, {time.time() - t0:.0f} s")
    for c, label in CLASSES.items():
        print(f"class {c:>5} {label:<44} {counts.get(c, 0):5d}")
    for c in sorted(set(counts) - set(CLASSES)):
        print(f"other {c:>5} {counts[c]:5d}")
    print("per entry:", {e: dict(v) for e, v in per_entry.items() if v})
    for c, ex in examples.items():
        for line in ex:
            print(f"  [{c}] {line[:300]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
