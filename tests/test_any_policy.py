"""Any policy over the safety filter (issue 10, point 3): SB3 DDPG/TD3/SAC/PPO/A2C, torch
modules and callables give SB3's deterministic actions, rollouts agree across backends,
nothing compiles when told not to (or inside a step), and a policy built for another
robot, observation or action range is rejected naming the mismatch."""

from __future__ import annotations

import copy
import itertools
import pickle
import sys
import threading
import time

import gymnasium as gym
import numpy as np
import pytest

import nmpc_gym
from nmpc_gym import _codegen
from nmpc_gym.models import Pendubot
from nmpc_gym.policies import (
    CallablePolicy,
    PolicyMismatch,
    ReferencePolicy,
    as_policy,
    load_policy,
)
from nmpc_gym.policies import mlp as mlp_mod

gym.register_envs(nmpc_gym)

PENDUBOT = "nmpc_gym/Pendubot-v0"
CRAZYFLIE = "nmpc_gym/Crazyflie-v0"


@pytest.fixture(autouse=True)
def _one_thread():
    import torch

    torch.set_num_threads(1)


def _obs(n=40, seed=1):
    rng = np.random.default_rng(seed)
    q = rng.uniform(-np.pi, np.pi, (n, 2))
    dq = rng.normal(0, 20, (n, 2))
    return np.column_stack(
        [np.cos(q[:, 0]), np.sin(q[:, 0]), np.cos(q[:, 1]), np.sin(q[:, 1]), dq]
    ).astype(np.float32)


def _sb3(algo, normalized=True, net=(8, 8), **kw):
    import stable_baselines3 as sb3

    from nmpc_gym.train import make_train_env

    cls = getattr(sb3, algo)
    env = make_train_env(PENDUBOT) if normalized else gym.make(PENDUBOT)
    extra = {"buffer_size": 100} if algo in ("TD3", "DDPG", "SAC") else {"n_steps": 8}
    if algo == "PPO":
        extra["batch_size"] = 8
    pk = {"net_arch": list(net), **kw.pop("policy_kwargs", {})}
    model = cls("MlpPolicy", env, policy_kwargs=pk, seed=0, device="cpu", **extra, **kw)
    _amplify(model)
    return model


def _amplify(model):
    """Scale the output layer so that the squashing / clipping is exercised."""
    import torch

    pol = model.policy
    heads, gain = [], 20.0
    if hasattr(pol, "action_net"):  # PPO/A2C: orthogonal init with gain 0.01
        heads.append(pol.action_net)
        gain = 2000.0
    actor = getattr(pol, "actor", None)
    if actor is not None:
        mu = actor.mu
        heads.extend(m for m in (mu if isinstance(mu, torch.nn.Sequential) else [mu]))
    with torch.no_grad():
        for h in heads:
            if isinstance(h, torch.nn.Linear):
                h.weight.mul_(gain)
                h.bias.add_(0.3)


ALGOS = [
    ("TD3", {}),
    ("DDPG", {}),
    ("SAC", {}),
    ("SAC", {"use_sde": True}),
    ("PPO", {}),
    ("A2C", {}),
    ("PPO", {"use_sde": True}),
    ("PPO", {"use_sde": True, "policy_kwargs": {"squash_output": True}}),
]


@pytest.mark.parametrize("normalized", [True, False], ids=["rescaled", "physical"])
@pytest.mark.parametrize(("algo", "kw"), ALGOS, ids=[a + "-".join(k) for a, k in ALGOS])
def test_extracted_actor_equals_predict(algo, kw, normalized):
    sb = _sb3(algo, normalized, **copy.deepcopy(kw))
    env = gym.make(PENDUBOT)
    pi = as_policy(sb, env, codegen=False)
    assert isinstance(pi, ReferencePolicy), pi
    lo, hi = env.action_space.low.astype(float), env.action_space.high.astype(float)
    obs = _obs()
    a = sb.predict(obs, deterministic=True)[0].astype(float)
    want = lo + (a + 1) / 2 * (hi - lo) if normalized else a
    assert np.ptp(want) > 0.1 and np.any(np.abs(want) >= 0.38)  # saturated somewhere
    for o, w in zip(obs, want, strict=True):
        np.testing.assert_allclose(pi(o), w, atol=1e-5)
        single = sb.predict(o, deterministic=True)[0].astype(float)
        np.testing.assert_allclose(
            pi(o), lo + (single + 1) / 2 * (hi - lo) if normalized else single, atol=1e-5
        )
    np.testing.assert_allclose(pi(obs), want, atol=1e-5)  # batched
    env.close()


@pytest.mark.parametrize(("algo", "kw"), [("PPO", {}), ("SAC", {"use_sde": True}), ("TD3", {})])
def test_rollout_backends_agree(algo, kw):
    sb = _sb3(algo, **kw)
    env = gym.make(PENDUBOT, dt=0.002, substeps=1)
    pi = as_policy(sb, env)
    x0 = pi.model.down_down + np.array([0.3, -0.2, 5.0, -3.0])
    Xn, Un = pi.rollout(x0, 10, 0.002, 1, backend="numpy")
    x = x0.copy()
    sim = pi.model.simulator(0.002, 1)
    for k in range(10):  # the numpy rollout is the closed loop of pi
        np.testing.assert_allclose(Un[k], pi(pi.observe(x, dtype=np.float64)), atol=1e-12)
        x = sim(x, Un[k])[0].copy()
    np.testing.assert_allclose(Xn[10], x, atol=1e-12)
    backends = ["casadi", "auto"] + (["compiled"] if _codegen.compiler() else [])
    for b in backends:
        X, U = pi.rollout(x0, 10, 0.002, 1, backend=b)
        np.testing.assert_allclose(U, Un, atol=1e-10, err_msg=b)
        np.testing.assert_allclose(X, Xn, atol=1e-10, err_msg=b)
    env.close()


def test_torch_sequential_is_extracted_and_other_modules_are_called_batched():
    import torch

    torch.manual_seed(0)
    seq = torch.nn.Sequential(
        torch.nn.Linear(6, 16), torch.nn.Tanh(), torch.nn.Linear(16, 1), torch.nn.Tanh()
    )
    with torch.no_grad():
        seq[2].weight.mul_(10)
    env = gym.make(PENDUBOT)
    pi = as_policy(seq, env)
    assert isinstance(pi, ReferencePolicy) and pi.activation == "tanh"
    obs = _obs()
    with torch.no_grad():
        ref = np.clip(seq(torch.from_numpy(obs)).numpy(), -0.4, 0.4)
    np.testing.assert_allclose(pi(obs), ref, atol=1e-6)

    class Custom(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.lin = torch.nn.Linear(6, 1)

        def forward(self, x):
            return torch.sin(self.lin(x))

    mod = Custom()
    pc = as_policy(mod, env)
    assert isinstance(pc, CallablePolicy) and pc.batched
    with torch.no_grad():
        ref = np.clip(mod(torch.from_numpy(obs)).numpy(), -0.4, 0.4)
    np.testing.assert_allclose(pc(obs), ref, atol=1e-6)
    np.testing.assert_allclose(pc(obs[0]), ref[0], atol=1e-6)
    X, U = pc.rollout(pc.model.down_down, 5, 0.02)
    assert X.shape == (6, 4) and U.shape == (5, 1)
    env.close()


def test_unsupported_sb3_network_goes_through_predict():
    import torch

    sb = _sb3("TD3", policy_kwargs={"activation_fn": torch.nn.ELU})
    env = gym.make(PENDUBOT)
    pi = as_policy(sb, env)
    assert isinstance(pi, CallablePolicy) and pi.batched
    obs = _obs(10)
    a = sb.predict(obs, deterministic=True)[0].astype(float)
    np.testing.assert_allclose(pi(obs), 0.4 * a, atol=1e-6)
    np.testing.assert_allclose(pi(obs[3]), 0.4 * a[3], atol=1e-6)
    env.close()


def test_discrete_sb3_model_is_rejected():
    from stable_baselines3 import PPO

    sb = PPO("MlpPolicy", gym.make("CartPole-v1"), n_steps=8, device="cpu")
    with pytest.raises(TypeError, match="continuous"):
        as_policy(sb, gym.make(PENDUBOT))


# --------------------------------------------------------------------- mismatches
def test_pendubot_policy_over_a_crazyflie_is_rejected():
    from nmpc_gym.wrappers import NMPCSafetyFilter

    env = gym.make(CRAZYFLIE)
    with pytest.raises(PolicyMismatch, match=r"Pendubot.*Crazyflie"):
        as_policy("pendubot-ddpg", env)
    with pytest.raises(PolicyMismatch, match=r"Pendubot.*Crazyflie"):
        as_policy(load_policy("pendubot-ddpg"), env)
    with pytest.raises(PolicyMismatch, match=r"Pendubot.*Crazyflie"):
        NMPCSafetyFilter(env, policy="pendubot-ddpg", codegen=False)
    with pytest.raises(PolicyMismatch, match=r"gives 1 action\(s\).*takes 4"):
        as_policy(_sb3("TD3"), env)
    with pytest.raises(PolicyMismatch, match="trained on"):
        load_policy("pendubot-ddpg", model=env.unwrapped.model)
    env.close()


def test_observation_and_bound_mismatches_are_named():
    rng = np.random.default_rng(0)
    env = gym.make(PENDUBOT)
    w5 = [(rng.normal(size=(4, 5)), np.zeros(4)), (rng.normal(size=(1, 4)), np.zeros(1))]
    with pytest.raises(PolicyMismatch, match=r"takes 5 observation entries.*has 6"):
        as_policy(ReferencePolicy(w5, action_low=[-0.4], action_high=[0.4]), env)
    w6 = [(rng.normal(size=(4, 6)), np.zeros(4)), (rng.normal(size=(1, 4)), np.zeros(1))]
    narrow = ReferencePolicy(w6, action_low=[-0.2], action_high=[0.2])
    with pytest.raises(PolicyMismatch, match=r"action bounds differ"):
        as_policy(narrow, env)
    as_policy(narrow, env, check=False)  # opt out
    # the env may narrow the actuator (the filter then holds the narrower bounds)
    pi = as_policy("pendubot-ddpg", gym.make(PENDUBOT, u_max=0.3))
    assert pi.action_high[0] == pytest.approx(0.4)
    # an SB3 model trained on physical actions of another range
    sb = _sb3("PPO", normalized=False)
    with pytest.raises(PolicyMismatch, match="action bounds differ"):
        as_policy(sb, gym.make(PENDUBOT, u_max=0.8))
    # a callable that returns the wrong number of actions: an error, never a broadcast
    cf = gym.make(CRAZYFLIE)
    pc = as_policy(lambda o: np.array([0.1]), cf)
    with pytest.raises(ValueError, match=r"returned 1 action\(s\), the model takes 4"):
        pc.rollout(np.zeros(cf.unwrapped.model.nx), 3, 0.01)
    env.close()
    cf.close()


# --------------------------------------------------------------------- compilation
@pytest.fixture
def no_compiler(monkeypatch):
    """Make every entry into the compiler raise (also names imported elsewhere)."""
    calls = []

    def boom(*a, **k):
        calls.append(a)
        raise AssertionError("the C compiler was invoked")

    for name in ("compile_shared", "compile_function", "compile_c_source"):
        monkeypatch.setattr(_codegen, name, boom)
        for mod in list(sys.modules.values()):
            if getattr(mod, "__name__", "").startswith("nmpc_gym") and hasattr(mod, name):
                monkeypatch.setattr(mod, name, boom)
    return calls


def _tiny_policy(nets=(8,), seed=0, **kw):
    rng = np.random.default_rng(seed)
    sizes = [6, *nets, 1]
    W = [
        (rng.normal(0, 1 / np.sqrt(i), (o, i)), rng.normal(0, 0.1, o))
        for i, o in itertools.pairwise(sizes)
    ]
    env = gym.make(PENDUBOT, dt=0.002, substeps=1)
    return ReferencePolicy(
        W, "relu", [-0.4], [0.4], observe=env.unwrapped.observation_map,
        model=env.unwrapped.model, dt=0.002, **kw,
    )  # fmt: skip


def test_codegen_false_never_invokes_the_compiler(no_compiler):
    from nmpc_gym.wrappers import NMPCSafetyFilter

    sb3_models = [_sb3(a) for a in ("TD3", "DDPG", "SAC", "PPO", "A2C")]
    for policy in (*sb3_models, "pendubot-ddpg", _tiny_policy()):
        env = gym.make(PENDUBOT, dt=0.002, substeps=1)
        f = NMPCSafetyFilter(env, policy=policy, codegen=False)
        f.reset(seed=0)
        for _ in range(3):
            _, _, _, _, info = f.step()
        assert f.policy.codegen is False
        assert info["safety_filter"]["qp_status"] == "success"
        X, U = f.core.reference  # the policy's own closed loop on the model
        _Xp, Up = f.policy.rollout(X[0], f.ocp.N, float(f.ocp.dt[0]), f.ocp.steps, backend="numpy")
        np.testing.assert_allclose(U, Up, atol=1e-9)
        f.close()
    assert not no_compiler


def test_auto_backend_never_compiles_in_the_callers_thread(monkeypatch):
    release = threading.Event()
    seen = []

    def slow_compile(fun, **kw):
        seen.append(threading.current_thread() is threading.main_thread())
        release.wait(30)
        raise OSError("no compiler today")

    monkeypatch.setattr(_codegen, "compile_shared", slow_compile)
    monkeypatch.setattr(_codegen, "compiler", lambda *a: "/usr/bin/cc")
    monkeypatch.setattr(_codegen, "codegen_disabled", lambda: False)
    pi = _tiny_policy()
    x0 = pi.model.down_down + 0.1
    t0 = time.perf_counter()
    X, _U = pi.rollout(x0, 10, 0.002, 1)
    assert time.perf_counter() - t0 < 5.0  # did not wait for the compiler
    assert seen == [False]  # compiled in a background thread
    assert pi.auto_backend(10, 0.002, 1) == "casadi"  # the VM meanwhile
    Xn, _ = pi.rollout(x0, 10, 0.002, 1, backend="numpy")
    np.testing.assert_allclose(X, Xn, atol=1e-10)
    release.set()
    with pytest.warns(RuntimeWarning, match="no compiled rollout"):
        assert pi.prepare(10, 0.002, 1, wait=True) == "casadi"


def test_large_networks_use_numpy_and_never_compile(no_compiler):
    pi = _tiny_policy((400, 300))
    assert pi.n_weights > mlp_mod.COMPILE_MAX_WEIGHTS
    x0 = pi.model.down_down + 0.1
    _X, U = pi.rollout(x0, 10, 0.002, 1)
    assert pi.auto_backend(10, 0.002, 1) == "numpy"
    _Xc, Uc = pi.rollout(x0, 10, 0.002, 1, backend="casadi")
    np.testing.assert_allclose(U, Uc, atol=1e-10)
    assert not no_compiler


@pytest.mark.skipif(_codegen.compiler() is None, reason="no C compiler")
def test_small_network_compiles_in_the_background_and_agrees():
    pi = _tiny_policy((4,), seed=3)
    x0 = pi.model.down_down + 0.2
    Xn, Un = pi.rollout(x0, 6, 0.002, 1, backend="numpy")
    pi.rollout(x0, 6, 0.002, 1)
    assert pi.prepare(6, 0.002, 1, wait=True) == "compiled"
    X, U = pi.rollout(x0, 6, 0.002, 1)
    np.testing.assert_allclose(U, Un, atol=1e-10)
    np.testing.assert_allclose(X, Xn, atol=1e-10)


def test_reference_policy_pickles_and_copies():
    pi = _tiny_policy((8, 8))
    x0 = pi.model.down_down + 0.1
    pi.rollout(x0, 5, 0.002, 1)  # caches CasADi functions (dropped when pickled)
    pi.model = None  # (the CasADi model pickles in its own way)
    obs = _obs(5)
    for clone in (pickle.loads(pickle.dumps(pi)), copy.deepcopy(pi)):
        np.testing.assert_array_equal(clone(obs), pi(obs))
        np.testing.assert_array_equal(clone(obs[0]), pi(obs[0]))


def test_pendubot_model_check_uses_the_class():
    pi = as_policy("pendubot-ddpg", model=Pendubot(m2=0.12))
    assert isinstance(pi.model, Pendubot)
