"""Issue 10.4: models, envs, solvers and safety filters pickle, deep-copy and travel to
subprocesses; a copy continues exactly where the original was (same iterates, same
random stream), so checkpoints and ``SubprocVecEnv`` work with filtered envs."""

from __future__ import annotations

import copy
import multiprocessing as mp
import pickle

import casadi as ca
import gymnasium as gym
import numpy as np
import pytest

import nmpc_gym
from nmpc_gym.models import Crazyflie, MikroKopter, Pendubot
from nmpc_gym.nmpc import OCP, RTISolver
from nmpc_gym.wrappers import NMPCSafetyFilter

gym.register_envs(nmpc_gym)

RAW_IDS = [
    "nmpc_gym/Pendubot-v0",
    "nmpc_gym/Crazyflie-v0",
    "nmpc_gym/MikroKopter-v0",
    "nmpc_gym/CrazyflieBalls-v0",
    "nmpc_gym/CrazyflieClutter-v0",
]

COPIES = {
    "pickle": lambda o: pickle.loads(pickle.dumps(o)),
    "deepcopy": copy.deepcopy,
}


def _rollout(env: gym.Env, actions: list[np.ndarray]) -> np.ndarray:
    rows = []
    for a in actions:
        obs, reward, term, trunc, info = env.step(a)
        row = [*np.ravel(obs), reward, float(term), float(trunc)]
        if "safety_filter" in info:
            row += list(np.ravel(info["safety_filter"]["applied"]))
        rows.append(row)
        if term or trunc:
            break
    return np.array(rows)


def _actions(env: gym.Env, n: int, seed: int = 1) -> list[np.ndarray]:
    space = env.action_space
    rng = np.random.default_rng(seed)
    lo, hi = space.low.astype(float), space.high.astype(float)
    return [rng.uniform(lo, hi).astype(space.dtype) for _ in range(n)]


@pytest.mark.parametrize("model_cls", [Pendubot, Crazyflie, MikroKopter])
@pytest.mark.parametrize("how", sorted(COPIES))
def test_model_copies_are_the_same_model(model_cls, how):
    model = model_cls(model_cls.params_cls())
    twin = COPIES[how](model)
    assert twin is not model and twin.params == model.params
    x = np.linspace(0.1, 0.9, model.nx)
    u = model.u_max * 0.3
    np.testing.assert_array_equal(np.array(twin.f(x, u)), np.array(model.f(x, u)))


@pytest.mark.parametrize("env_id", RAW_IDS)
@pytest.mark.parametrize("how", sorted(COPIES))
def test_env_copy_continues_exactly(env_id, how):
    env = gym.make(env_id)
    env.reset(seed=3)
    actions = _actions(env, 40)
    for a in actions[:10]:
        env.step(a)
    twin = COPIES[how](env)
    np.testing.assert_array_equal(_rollout(twin, actions[10:]), _rollout(env, actions[10:]))
    # the random stream travels too: the next seeded-by-state reset is the same
    np.testing.assert_array_equal(twin.reset()[0], env.reset()[0])


def test_randomised_plant_survives_a_pickle():
    env = gym.make("nmpc_gym/Pendubot-v0", randomize={"m1": 0.2, "l2": 0.2})
    env.reset(seed=5)
    nominal = env.unwrapped.model.param_vector(env.unwrapped.model.params)
    assert not np.allclose(env.unwrapped.plant_p, nominal)  # the draw changed the plant
    twin = pickle.loads(pickle.dumps(env))
    np.testing.assert_array_equal(twin.unwrapped.plant_p, env.unwrapped.plant_p)
    assert twin.unwrapped.plant_params == env.unwrapped.plant_params
    actions = _actions(env, 30)
    np.testing.assert_array_equal(_rollout(twin, actions), _rollout(env, actions))


@pytest.mark.parametrize(
    "make",
    [
        lambda: NMPCSafetyFilter(gym.make("nmpc_gym/Pendubot-v0", dt=0.002, substeps=1)),
        lambda: gym.make("nmpc_gym/PendubotFiltered-v0"),
        lambda: NMPCSafetyFilter(gym.make("nmpc_gym/Crazyflie-v0")),
        lambda: NMPCSafetyFilter(gym.make("nmpc_gym/MikroKopter-v0")),
    ],
    ids=["pendubot-action", "pendubot-registered", "crazyflie", "mikrokopter"],
)
@pytest.mark.parametrize("how", sorted(COPIES))
def test_filtered_env_copy_continues_with_the_same_plan(make, how):
    env = make()
    env.reset(seed=0)
    actions = _actions(env, 40)
    for a in actions[:15]:
        env.step(a)
    twin = COPIES[how](env)
    # the solver's iterates travel with the copy: identical applied inputs (up to the
    # QP solver's tolerance: its internal working set is rebuilt, not copied)
    np.testing.assert_allclose(_rollout(twin, actions[15:]), _rollout(env, actions[15:]), atol=1e-7)


def test_filter_core_episode_statistics_travel():
    env = NMPCSafetyFilter(gym.make("nmpc_gym/Pendubot-v0", dt=0.002, substeps=1))
    env.reset(seed=0)
    for a in _actions(env, 20, seed=4):
        env.step(a * 50)  # large proposals: the filter modifies them
    twin = pickle.loads(pickle.dumps(env))
    report, twin_report = env.episode_report(), twin.episode_report()
    for key in ("steps", "modified_steps", "fallbacks"):
        assert twin_report[key] == report[key]
    assert report["steps"] == 20


def test_ocp_with_lambda_constraints_pickles():
    model = Crazyflie()
    centre = np.array([0.5, 0.0, 0.4])
    ocp = OCP(
        model, N=10, dt=0.015, n_p=0,
        con_h_expr=lambda x, u, p: ca.sqrt(ca.sumsqr(x[:3] - centre) + 1e-9),
        lh=[0.2], uh=[1e3], idxsh=[0], zl=1e3, zu=1e3, Zl=0.0, Zu=0.0,
    )  # fmt: skip
    twin = pickle.loads(pickle.dumps(ocp))
    x0 = np.zeros(model.nx)
    x0[6] = 1.0  # unit quaternion
    x0[:3] = [0.1, 0.0, 0.4]
    results = []
    for o in (ocp, twin):
        solver = RTISolver(o, codegen=False)
        x_eq, u_eq = model.equilibrium()
        solver.set_reference(np.tile(np.r_[x_eq, u_eq], (10, 1)))
        results.append([solver.step(x0).u0 for _ in range(3)])
    np.testing.assert_allclose(results[1], results[0], atol=1e-10)


def _continue_in_child(blob: bytes, actions: list[np.ndarray], queue) -> None:
    env = pickle.loads(blob)
    queue.put(_rollout(env, actions))


def test_filtered_env_checkpoint_resumes_in_a_spawned_process():
    env = gym.make("nmpc_gym/PendubotFiltered-v0")
    env.reset(seed=2)
    actions = _actions(env, 25)
    for a in actions[:5]:
        env.step(a)
    blob = pickle.dumps(env)
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    proc = ctx.Process(target=_continue_in_child, args=(blob, actions[5:], queue))
    proc.start()
    child = queue.get(timeout=120)
    proc.join(timeout=60)
    np.testing.assert_allclose(child, _rollout(env, actions[5:]), atol=1e-7)


def test_subproc_vec_env_steps_filtered_envs():
    from stable_baselines3.common.vec_env import SubprocVecEnv

    def factory(seed: int):
        def make():
            import nmpc_gym  # noqa: F401  (a spawned child registers the ids itself)

            env = gym.make("nmpc_gym/PendubotFiltered-v0")
            env.reset(seed=seed)
            return env

        return make

    vec = SubprocVecEnv([factory(0), factory(1)], start_method="spawn")
    try:
        vec.seed(0)
        obs = vec.reset()
        assert obs.shape == (2, 6)
        for _ in range(5):
            obs, _reward, _done, infos = vec.step(np.full((2, 1), 0.3, dtype=np.float32))
        assert np.all(np.isfinite(obs)) and all("safety_filter" in i for i in infos)
        # the vec env's own envs can be fetched back (they are pickled to the parent)
        (remote_env,) = vec.get_attr("unwrapped", indices=[0])
        assert type(remote_env).__name__ == "PendubotEnv"
    finally:
        vec.close()
