"""Property-based tests of the reliability contract (issue 14, README "Guarantees").

For every public entry point, with arbitrary (hypothesis-generated) states, actions,
options, OCP fields, parameters and policies, a call either

* raises ``ValueError`` / ``TypeError`` with a message naming the argument, and the
  object it was made on still works afterwards (validate-then-mutate); or
* succeeds, and every output (observations, rewards, numeric ``info`` values, applied
  actions, predictions, solver inputs) is finite and inside its declared bounds.

CI runs a few hundred examples in total; ``pytest -m slow tests/test_properties.py``
runs the same properties with more than 10,000 examples.
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import nmpc_gym
from nmpc_gym._validate import as_finite_float, as_int, as_vector
from nmpc_gym.control import RTTEstimator, StatePredictor
from nmpc_gym.models import Crazyflie, CrazyflieParams, MikroKopterParams, Pendubot, PendubotParams
from nmpc_gym.nmpc import OCP, RTISolver
from nmpc_gym.references import position_reference
from nmpc_gym.wrappers import CommunicationDelay

gym.register_envs(nmpc_gym)
warnings.filterwarnings("ignore", module="gymnasium")

ENV_IDS = ("nmpc_gym/Pendubot-v0", "nmpc_gym/Crazyflie-v0", "nmpc_gym/MikroKopter-v0")
CLEAN = (ValueError, TypeError)

# ----------------------------------------------------------------------------- strategies
#: finite floats of every magnitude, plus the non-finite ones
any_float = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-1e3, 1e3),
    st.sampled_from([0.0, -0.0, 1e-300, 1e300, -1e300, 5e-324, 1.7976931348623157e308]),
)
#: things a user might pass where a number is expected
junk = st.one_of(
    st.none(),
    st.text(max_size=4),
    st.booleans(),
    st.complex_numbers(allow_nan=False, max_magnitude=10),
    st.dictionaries(st.text(max_size=2), st.integers(), max_size=2),
    st.integers(min_value=-(10**400), max_value=10**400),
    st.lists(st.floats(allow_nan=False), max_size=3),
)
scalar = st.one_of(any_float, junk)


def vectors(n: int) -> st.SearchStrategy[Any]:
    """Arrays of length ``n`` (mostly), other lengths, nested lists and junk."""
    return st.one_of(
        st.lists(any_float, min_size=n, max_size=n).map(np.array),
        st.lists(st.floats(-10, 10), min_size=n, max_size=n).map(np.array),
        st.lists(any_float, min_size=0, max_size=n + 2),
        st.lists(st.integers(-(10**400), 10**400), min_size=n, max_size=n).map(
            lambda v: np.array(v, dtype=object)
        ),
        junk,
    )


def _env(env_id: str) -> gym.Env:
    return gym.make(env_id)


_ENVS: dict[str, gym.Env] = {}


def cached_env(env_id: str) -> gym.Env:
    """One env per id for the whole module (the properties check that it stays usable)."""
    if env_id not in _ENVS:
        _ENVS[env_id] = _env(env_id)
    return _ENVS[env_id]


def finite(obj: Any) -> bool:
    if obj is None or isinstance(obj, str | bool | np.bool_):
        return True
    if isinstance(obj, dict):
        return all(finite(v) for v in obj.values())
    if isinstance(obj, list | tuple):
        return all(finite(v) for v in obj)
    if isinstance(obj, np.ndarray):
        return obj.dtype.kind not in "fc" or bool(np.all(np.isfinite(obj)))
    if isinstance(obj, float | np.floating):
        return math.isfinite(obj)
    return True


def nominal(env: gym.Env) -> np.ndarray:
    m = env.unwrapped.model
    return np.asarray(m.hover()[1] if hasattr(m, "hover") else np.zeros(m.nu), dtype=np.float32)


def assert_usable(env: gym.Env, steps: int = 3) -> None:
    """After a rejected call: a reset and a few steps work and give finite outputs."""
    out = env.reset(seed=1)
    assert finite(out)
    for _ in range(steps):
        obs, r, _, _, info = env.step(nominal(env))
        assert finite((obs, r, info))


def assert_step_contract(env: gym.Env, out: tuple) -> None:
    obs, r, term, _, info = out
    assert finite((obs, r, info)), out
    assert isinstance(r, float) and isinstance(term, bool)
    space = env.action_space
    ap = np.asarray(info["applied_action"], dtype=np.float64)
    m = env.unwrapped.model
    # exactly inside the declared float32 space and the model's limits
    assert np.all(ap <= space.high.astype(np.float64)) and np.all(
        ap >= space.low.astype(np.float64)
    )
    assert np.all(ap <= m.u_max) and np.all(ap >= m.u_min)
    assert space.contains(ap.astype(np.float32))
    assert env.unwrapped.model.in_state_range(env.unwrapped.state)
    if info["nonfinite_state"] or info["state_out_of_range"]:
        assert term


def clean_error(exc: BaseException, *names: str) -> None:
    msg = str(exc)
    assert msg, "empty error message"
    assert any(n in msg for n in names), f"{msg!r} does not name any of {names}"


# ----------------------------------------------------------------------------- properties
def prop_reset_state(n: int):
    @settings(max_examples=n, deadline=None, suppress_health_check=list(HealthCheck))
    @given(env_id=st.sampled_from(ENV_IDS), data=st.data())
    def prop(env_id: str, data: st.DataObject) -> None:
        env = cached_env(env_id)
        env.reset(seed=0)
        m = env.unwrapped.model
        x0 = env.unwrapped.state
        # states near (and beyond) the valid range, or arbitrary vectors
        lo, hi = m.state_range
        k = data.draw(st.integers(0, m.nx - 1))
        x = x0.copy()
        x[k] = data.draw(
            st.one_of(
                any_float,
                st.floats(float(max(lo[k], -1e9)), float(min(hi[k], 1e9))),
                st.sampled_from([float(lo[k]), float(hi[k])]),
            )
        )
        state = data.draw(st.one_of(st.just(x), vectors(m.nx)))
        try:
            env.reset(options={"state": state})
        except CLEAN as exc:
            clean_error(exc, "state")
            assert_usable(env)
            return
        assert m.in_state_range(env.unwrapped.state)
        for _ in range(data.draw(st.integers(1, 20))):
            u = data.draw(st.lists(st.floats(-1e3, 1e3), min_size=m.nu, max_size=m.nu))
            out = env.step(np.array(u))
            assert_step_contract(env, out)
            if out[2] or out[3]:
                break

    return prop


def prop_step_action(n: int):
    @settings(max_examples=n, deadline=None, suppress_health_check=list(HealthCheck))
    @given(env_id=st.sampled_from(ENV_IDS), data=st.data())
    def prop(env_id: str, data: st.DataObject) -> None:
        env = cached_env(env_id)
        env.reset(seed=data.draw(st.integers(0, 2**32)))
        m = env.unwrapped.model
        sp = env.action_space
        edge = st.sampled_from(
            [sp.high, sp.low, sp.high.astype(np.float64), m.u_max, m.u_min,
             np.nextafter(sp.high.astype(np.float64), np.inf), m.u_max * 2]
        )  # fmt: skip
        action = data.draw(st.one_of(vectors(m.nu), edge))
        t = env.unwrapped.time
        try:
            out = env.step(action)
        except CLEAN as exc:
            clean_error(exc, "action")
            assert env.unwrapped.time == t  # nothing changed
            assert_step_contract(env, env.step(nominal(env)))
            return
        assert_step_contract(env, out)

    return prop


def _param_dicts(*names: str) -> st.SearchStrategy[Any]:
    return st.one_of(junk, st.dictionaries(st.sampled_from(names), scalar, max_size=2))


MAKE_KWARGS = {
    "dt": scalar, "substeps": scalar, "init_noise": scalar,
    "obs_noise_std": st.one_of(scalar, vectors(4)),
    "render_mode": st.one_of(st.none(), st.text(max_size=9), st.integers()),
    "randomize": _param_dicts("m", "g", "m1", "bogus", "dq_max"),
    "plant_params": _param_dicts("m", "g", "m1", "C_T", "l", "bogus"),
}  # fmt: skip
PENDUBOT_KWARGS = {
    "u_max": scalar, "dq_max": st.one_of(scalar, vectors(2)), "velocity_penalty": scalar,
    "torque_penalty": scalar, "limit_penalty": scalar,
}  # fmt: skip
QUAD_KWARGS = {
    "reference": st.one_of(vectors(3), scalar), "start": vectors(3), "max_tilt": scalar,
    "reference_dt": scalar, "input_penalty": scalar, "crash_penalty": scalar,
    "alive_bonus": scalar, "arena": st.one_of(junk, st.lists(vectors(2), max_size=4)),
}  # fmt: skip


def prop_make(n: int):
    @settings(max_examples=n, deadline=None, suppress_health_check=list(HealthCheck))
    @given(env_id=st.sampled_from(ENV_IDS), data=st.data())
    def prop(env_id: str, data: st.DataObject) -> None:
        table = {**MAKE_KWARGS, **(PENDUBOT_KWARGS if "Pendubot" in env_id else QUAD_KWARGS)}
        name = data.draw(st.sampled_from(sorted(table)))
        value = data.draw(table[name])
        if name == "substeps" and isinstance(value, int) and 200 < value <= 1000:
            value = 1001  # legal but slow to build: test the bound instead
        make = gym.make
        if name == "render_mode" and value is not None and not isinstance(value, str):
            # gym.make itself calls render_mode.endswith() (AttributeError, upstream):
            # the env class gets the value directly
            from gymnasium.envs.registration import load_env_creator

            cls = load_env_creator(gym.spec(env_id).entry_point)

            def make(_id: str, **kw: Any) -> gym.Env:
                return cls(**kw)

        try:
            env = make(env_id, **{name: value})
        except CLEAN as exc:
            keys = list(value) if isinstance(value, dict) else []
            clean_error(exc, name, *map(str, keys), *(repr(k)[1:-1] for k in keys))
            return
        env.reset(seed=0)
        for _ in range(5):
            out = env.step(nominal(env))
            assert_step_contract(env, out)
            if out[2]:
                env.reset(seed=1)

    return prop


def prop_reset_options(n: int):
    @settings(max_examples=n, deadline=None, suppress_health_check=list(HealthCheck))
    @given(env_id=st.sampled_from(ENV_IDS), data=st.data())
    def prop(env_id: str, data: st.DataObject) -> None:
        env = cached_env(env_id)
        env.reset(seed=0)

        def ref_fn(bad_after: float, value: Any):
            return lambda t: (0.0, 0.0, 1.0) if t < bad_after else value

        reference = st.one_of(
            vectors(3),
            st.builds(ref_fn, st.floats(0.0, 0.05), st.one_of(vectors(3), junk)),
            st.lists(vectors(3), max_size=3),
            junk,
        )
        options = data.draw(
            st.one_of(
                junk,
                st.text(max_size=5),
                st.dictionaries(
                    st.sampled_from(["state", "reference", "bogus", "scene"]),
                    st.one_of(reference, vectors(13)),
                    max_size=2,
                ),
            )
        )
        try:
            env.reset(seed=data.draw(st.one_of(st.none(), st.integers(0, 10))), options=options)
        except CLEAN as exc:
            clean_error(exc, "options", "state", "reference", "bogus", "scene", "seed")
            assert_usable(env)
            return
        for _ in range(6):
            try:
                out = env.step(nominal(env))
            except ValueError as exc:  # a callable reference gone bad: rejected, env unchanged
                clean_error(exc, "reference")
                assert_usable(env) if "Pendubot" in env_id else None
                env.reset(seed=0, options={"reference": (0.0, 0.0, 1.0)})
                return
            assert_step_contract(env, out)
            if out[2]:
                break

    return prop


def prop_ocp_fields(n: int):
    model = Pendubot()
    nominal_opts: dict[str, Any] = {
        "N": 5, "dt": 0.002, "W": [3, 3, 1, 1, 5], "W_e": [3, 3, 1, 1], "idxbx": [2, 3],
        "lbx": [-7.8, -5.0], "ubx": [7.8, 5.0], "idxsbx": [0, 1], "Zl": 40.0, "Zu": 40.0,
        "zl": 0.0, "zu": 0.0,
    }  # fmt: skip
    fields = {
        "N": st.one_of(scalar, st.integers(-3, 30), st.just(10**12)),
        "dt": st.one_of(scalar, vectors(5)), "steps": st.one_of(scalar, st.integers(-2, 5)),
        "W": st.one_of(vectors(5), scalar), "W_e": vectors(4), "lbu": vectors(1), "ubu": vectors(1),
        "lbx": vectors(2), "ubx": vectors(2), "Zl": st.one_of(scalar, vectors(2)),
        "yref": st.one_of(vectors(5), scalar), "name": st.one_of(st.text(max_size=5), junk),
    }  # fmt: skip

    @settings(max_examples=n, deadline=None, suppress_health_check=list(HealthCheck))
    @given(data=st.data())
    def prop(data: st.DataObject) -> None:
        name = data.draw(st.sampled_from(sorted(fields)))
        value = data.draw(fields[name])
        try:
            ocp = OCP(model, **{**nominal_opts, name: value})
        except CLEAN as exc:
            clean_error(exc, name)
            return
        solver = RTISolver(ocp, codegen=False)
        res = solver.step(np.array([-3.0, 0.0, 0.0, 0.0]))
        assert np.all(np.isfinite(res.u0))
        assert np.all(res.u0 <= ocp.ubu + 1e-9) and np.all(res.u0 >= ocp.lbu - 1e-9)

    return prop


_SOLVER: list[RTISolver] = []


def prop_solver_args(n: int):
    from nmpc_gym.presets.pendubot import pendubot_ocp

    @settings(max_examples=n, deadline=None, suppress_health_check=list(HealthCheck))
    @given(data=st.data())
    def prop(data: st.DataObject) -> None:
        if not _SOLVER:
            _SOLVER.append(RTISolver(pendubot_ocp(), codegen=False))
        s = _SOLVER[0]
        which = data.draw(st.sampled_from(["x0", "tol", "max_iter", "step"]))
        x_ok = np.array([-3.0, 0.0, 0.0, 0.0])
        try:
            if which == "x0":
                res = s.solve(data.draw(vectors(4)), max_iter=5)
            elif which == "tol":
                res = s.solve(x_ok, tol=data.draw(scalar), max_iter=5)
            elif which == "max_iter":
                res = s.solve(
                    x_ok, tol=0.0, max_iter=data.draw(st.one_of(scalar, st.integers(-2, 30)))
                )
            else:
                res = s.step(data.draw(vectors(4)))
        except CLEAN as exc:
            clean_error(exc, which if which != "step" else "x0")
        else:  # a NaN x0 falls back (finite input, status nan_input)
            assert np.all(np.isfinite(res.u0)) and abs(float(res.u0[0])) <= 0.4 + 1e-9
        s.reset()
        assert np.all(np.isfinite(s.step(x_ok).u0))

    return prop


def prop_delay(n: int):
    @settings(max_examples=n, deadline=None, suppress_health_check=list(HealthCheck))
    @given(env_id=st.sampled_from(ENV_IDS), data=st.data())
    def prop(env_id: str, data: st.DataObject) -> None:
        nu = 1 if "Pendubot" in env_id else 4
        name = data.draw(
            st.sampled_from(
                ["measurement_delay", "actuation_delay", "jitter", "initial_action", "seed", "step"]
            )
        )
        kw: dict[str, Any] = {"measurement_delay": 0.01}
        if name == "initial_action":
            kw[name] = data.draw(vectors(nu))
        elif name != "step":
            kw[name] = data.draw(st.one_of(scalar, st.sampled_from([0.0, 0.02, 0.04, 0.06])))
        try:
            env = CommunicationDelay(gym.make(env_id), **kw)
        except CLEAN as exc:
            clean_error(exc, name)
            return
        env.reset(seed=0)
        if name == "step":
            try:
                env.step(data.draw(vectors(nu)))
            except CLEAN as exc:
                clean_error(exc, "action")
        for _ in range(4):
            out = env.step(nominal(env))
            assert finite(out)
            if out[2]:
                break

    return prop


def prop_control(n: int):
    cf = Crazyflie()
    x_hover = cf.hover((0.0, 0.0, 1.0))[0]

    @settings(max_examples=n, deadline=None, suppress_health_check=list(HealthCheck))
    @given(data=st.data())
    def prop(data: st.DataObject) -> None:
        which = data.draw(
            st.sampled_from(["ctor", "push", "predict", "rtt", "estimator", "update"])
        )
        try:
            if which == "ctor":
                name = data.draw(
                    st.sampled_from(["dt", "rtt", "substeps", "max_rtt", "u_init", "clip"])
                )
                value = data.draw(vectors(4) if name == "u_init" else scalar)
                arg = name
                kw = {"dt": 0.015, "rtt": 0.03, name: value}
                obj: Any = StatePredictor(cf, **kw)
            elif which in ("push", "predict", "rtt"):
                obj = StatePredictor(cf, 0.015, 0.045)
                arg = {"push": "input", "predict": "measurement", "rtt": "rtt"}[which]
                if which == "push":
                    obj.push(data.draw(vectors(4)))
                elif which == "predict":
                    assert np.all(np.isfinite(obj.predict(data.draw(vectors(13)))))
                else:
                    assert np.all(np.isfinite(obj.predict(x_hover, data.draw(scalar))))
            elif which == "estimator":
                name = data.draw(st.sampled_from(["initial", "window", "method", "alpha"]))
                arg = name
                obj = RTTEstimator(
                    **{name: data.draw(st.one_of(scalar, st.sampled_from(["ema", "median"])))}
                )
            else:
                obj = RTTEstimator(0.05)
                arg = "rtt"
                obj.update(data.draw(scalar))
        except CLEAN as exc:
            clean_error(exc, arg)
            return
        if isinstance(obj, StatePredictor):
            obj.push(cf.hover()[1])
            assert np.all(np.isfinite(obj.predict(x_hover)))
        else:
            assert math.isfinite(obj.update(0.05)) and math.isfinite(obj.value)

    return prop


def prop_params(n: int):
    import dataclasses

    classes = (PendubotParams, CrazyflieParams, MikroKopterParams)

    @settings(max_examples=n, deadline=None, suppress_health_check=list(HealthCheck))
    @given(data=st.data())
    def prop(data: st.DataObject) -> None:
        cls = data.draw(st.sampled_from(classes))
        fields = [f.name for f in dataclasses.fields(cls)]
        name = data.draw(st.sampled_from(fields))
        value = data.draw(st.one_of(scalar, vectors(2)))
        try:
            p = cls(**{name: value})
        except CLEAN as exc:
            clean_error(exc, name)
            return
        model = {
            PendubotParams: nmpc_gym.models.Pendubot,
            CrazyflieParams: nmpc_gym.models.Crazyflie,
            MikroKopterParams: nmpc_gym.models.MikroKopter,
        }[cls](p)
        x, u = model.equilibrium()
        assert np.all(np.isfinite(model.xdot(x, u)))

    return prop


def prop_references(n: int):
    @settings(max_examples=n, deadline=None, suppress_health_check=list(HealthCheck))
    @given(data=st.data())
    def prop(data: st.DataObject) -> None:
        value = data.draw(st.one_of(vectors(3), st.lists(vectors(3), max_size=3), junk))
        bad_t = data.draw(st.floats(0.0, 1.0))
        use_fn = data.draw(st.booleans())
        ref_in = (lambda t: (0.0, 0.0, 1.0) if t < bad_t else value) if use_fn else value
        try:
            ref = position_reference(ref_in, dt=0.1, what="reference")
        except CLEAN as exc:
            clean_error(exc, "reference")
            return
        for t in np.linspace(0.0, 1.0, 5):
            try:
                p = ref(float(t))
            except CLEAN as exc:  # a callable gone bad is rejected at that evaluation
                clean_error(exc, "reference")
                return
            assert p.shape == (3,) and np.all(np.isfinite(p))

    return prop


def prop_validators(n: int):
    @settings(max_examples=n, deadline=None, suppress_health_check=list(HealthCheck))
    @given(value=st.one_of(scalar, vectors(3)), lo=st.floats(-10, 0), hi=st.floats(0, 10))
    def prop(value: Any, lo: float, hi: float) -> None:
        for fn in (
            lambda: as_finite_float("arg", value, lo, hi),
            lambda: as_int("arg", value, int(lo), int(hi)),
            lambda: as_vector("arg", value, 3, lo, hi),
        ):
            try:
                out = fn()
            except CLEAN as exc:
                clean_error(exc, "arg")
                continue
            arr = np.asarray(out, dtype=float)
            assert np.all(np.isfinite(arr)) and np.all(arr >= lo) and np.all(arr <= hi)

    return prop


#: name -> (factory, CI examples, slow-run examples); CI total 420, slow total 10,250
PROPERTIES = {
    "reset_state": (prop_reset_state, 60, 2000),
    "step_action": (prop_step_action, 60, 2000),
    "make": (prop_make, 40, 800),
    "reset_options": (prop_reset_options, 40, 1000),
    "ocp_fields": (prop_ocp_fields, 25, 400),
    "solver_args": (prop_solver_args, 25, 400),
    "delay": (prop_delay, 30, 600),
    "control": (prop_control, 40, 1000),
    "params": (prop_params, 40, 800),
    "references": (prop_references, 30, 650),
    "validators": (prop_validators, 30, 600),
}


@pytest.mark.parametrize("name", sorted(PROPERTIES))
def test_property(name: str) -> None:
    factory, n_ci, _ = PROPERTIES[name]
    factory(n_ci)()


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(PROPERTIES))
def test_property_slow(name: str) -> None:
    """The same properties with >= 10,000 examples in total (``-m slow``)."""
    factory, _, n_slow = PROPERTIES[name]
    factory(n_slow)()


def test_property_sizes() -> None:
    assert sum(v[1] for v in PROPERTIES.values()) >= 300
    assert sum(v[2] for v in PROPERTIES.values()) >= 10_000
