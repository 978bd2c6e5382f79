"""Thesis ch. 6: obstacle constraints (6.1)/(6.2), Proposition 1, obstacle envs, the planner."""

from __future__ import annotations

import json

import casadi as ca
import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import nmpc_gym  # noqa: F401  (registers the ids)
from nmpc_gym.nmpc.constraints import ObstacleConstraints, linearized_halfspace, max_incursion
from nmpc_gym.nmpc.solver import RTISolver
from nmpc_gym.obstacles import (
    BallisticPredictor,
    CallablePredictor,
    ObstacleSet,
    StaticPredictor,
    ballistic,
)
from nmpc_gym.presets.crazyflie import (
    OBSTACLE_BAND_WEIGHT,
    OBSTACLE_CLEARANCE,
    obstacle_filter,
    obstacle_ocp,
    obstacle_reference,
    obstacle_stage_params,
    obstacle_weights,
)

D_C = OBSTACLE_CLEARANCE


# ---------------------------------------------------------------------------- constraints
def _h(cons: ObstacleConstraints, pos, P) -> np.ndarray:
    x, u, p = ca.SX.sym("x", 3), ca.SX.sym("u", 0), ca.SX.sym("p", cons.n_p)
    f = ca.Function("h", [x, u, p], [cons.h(x, u, p)])
    return np.array(f(pos, [], P)).ravel()


@pytest.mark.parametrize("form", ["lcl", "squared"])
def test_rows_are_6_1_and_6_2(form: str) -> None:
    cons = ObstacleConstraints(lambda x: x, 3, clearance=D_C, formulation=form)
    P = cons.stage_params([[1.0, 0.0, 0.0], [0.0, 0.5, 0.0]], n_stages=1)[0]
    h = _h(cons, [0.0, 0.0, 0.0], P)
    r = np.array([1.0, 0.5])
    want = r - D_C if form == "lcl" else r**2 - D_C**2
    np.testing.assert_allclose(h[:2], want, atol=1e-8)
    # the third slot is parked: far away, inactive (row far above 0, below the upper bound)
    assert h[2] > 100 and h[2] < cons.upper


def test_stage_params_layout_and_clearance_per_stage() -> None:
    cons = ObstacleConstraints(lambda x: x, 2)
    C = np.arange(3 * 1 * 3, dtype=float).reshape(3, 1, 3)
    P = cons.stage_params(C, 3, clearance=np.array([[0.3], [0.4], [0.5]]))
    assert P.shape == (3, 8)
    np.testing.assert_array_equal(P[:, 0:3], C[:, 0])
    np.testing.assert_array_equal(P[:, 3], [0.3, 0.4, 0.5])
    assert np.all(P[:, 4:7] == cons.PARK) and np.all(P[:, 7] == cons.clearance)
    # no obstacles: everything parked
    assert np.all(cons.stage_params(np.zeros((0, 3)), 4)[:, [0, 1, 2, 4, 5, 6]] == cons.PARK)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"formulation": "cubic"}, "formulation"),
        ({"capacity": 0}, "capacity"),
        ({"clearance": -0.1}, "clearance"),
        ({"mu_l": 0.0}, "mu_l"),
        ({"d_max": 0.1}, "d_max"),
    ],
)
def test_constraints_reject_bad_options(kwargs, match) -> None:
    args = {"capacity": 2, **kwargs}
    with pytest.raises(ValueError, match=match):
        ObstacleConstraints(lambda x: x, **args)


def test_bad_obstacles_raise_clear_errors() -> None:
    cons = ObstacleConstraints(lambda x: x, 2)
    with pytest.raises(ValueError, match="capacity=2"):
        cons.stage_params(np.zeros((3, 3)), 5)
    with pytest.raises(ValueError, match="not finite"):
        cons.stage_params([[np.nan, 0.0, 0.0]], 5)
    with pytest.raises(ValueError, match="centres must be"):
        cons.stage_params(np.zeros((2, 2)), 5)
    with pytest.raises(ValueError, match="clearances"):
        cons.stage_params([[1.0, 0.0, 0.0]], 5, clearance=0.0)


def test_obstacle_ocp_is_6_3() -> None:
    ocp, cons = obstacle_ocp(capacity=3, formulation="squared", N=50,
                             constraint_options={"penalty": "l1"})  # fmt: skip
    W, _ = obstacle_weights()
    assert ocp.N == 50 and float(ocp.dt[0]) == gym.spec("nmpc_gym/CrazyflieBalls-v0").kwargs.get(
        "dt", 0.015
    )
    np.testing.assert_array_equal(ocp.W, W)
    np.testing.assert_array_equal(np.diag(W)[:3], [30, 30, 60])
    assert ocp.nh == ocp.nh_e == 3 and ocp.n_p == cons.n_p == 12
    np.testing.assert_array_equal(ocp.zl, 14.5e3)
    np.testing.assert_array_equal(ocp.zu, 14.2e3)
    np.testing.assert_array_equal(ocp.Zl, 0.0)
    np.testing.assert_array_equal(ocp.lbu, 0.0)
    np.testing.assert_array_equal(ocp.ubu, 22.0)


# ---------------------------------------------------------------------------- Proposition 1
def test_proposition_1_on_samples() -> None:
    from nmpc_gym.experiments.obstacles.proposition import check_proposition

    res = check_proposition(200, 300, seed=3)
    for side in ("feasible", "infeasible"):
        c = res[side]
        assert c["H2_not_H1"] == 0
        assert c["H1_not_S"] == 0 and c["H2_not_S"] == 0
        assert c["in_H2"] < c["in_H1"]  # strictly more conservative on these samples
        assert c["conservativeness_m"]["max_abs_error_vs_formula"] < 1e-9


def test_halfspace_offsets() -> None:
    o = np.array([0.1, -0.2, 0.3])
    n = np.array([0.0, 0.6, 0.8])
    for r in (0.25, 0.6, 2.0):
        pb = o + r * n
        a1, b1 = linearized_halfspace(pb, o, D_C, "lcl")
        a2, b2 = linearized_halfspace(pb, o, D_C, "squared")
        # boundaries along n, measured from the obstacle
        off1 = (b1 - a1 @ o) / np.linalg.norm(a1)
        off2 = (b2 - a2 @ o) / np.linalg.norm(a2)
        assert off1 == pytest.approx(D_C)
        assert off2 == pytest.approx((r**2 + D_C**2) / (2 * r))
    with pytest.raises(ValueError, match="centre"):
        linearized_halfspace(o, o, D_C, "lcl")


def test_max_incursion_sees_between_nodes() -> None:
    # both nodes outside the clearance, the segment passes through the obstacle
    assert max_incursion([-0.3, 0.0, 0.0], [0.3, 0.0, 0.0], [0.0, 0.0, 0.0]) == 0.0
    assert max_incursion([-0.3, 0.1, 0], [0.3, 0.1, 0], [0, 0, 0]) == pytest.approx(0.1)


# ---------------------------------------------------------------------------- predictors
def test_predictors() -> None:
    obs = ObstacleSet(
        [[0, 0, 1.0], [1, 1, 1.0], [2, 0, 1.0]],
        [[1.0, 0, 2.0], [0, 0, 0], [0, 0, 0]],
        0.05,
        active=[True, False, True],
        ballistic=[True, True, False],
    )
    ts = np.array([0.0, 0.1, 0.2])
    S = StaticPredictor()(obs, ts)
    assert S.shape == (3, 2, 3) and np.all(S[:, 0] == [0, 0, 1.0])
    B = BallisticPredictor(9.81)(obs, ts)
    np.testing.assert_allclose(B[2, 0], [0.2, 0.0, 1.0 + 0.4 - 0.5 * 9.81 * 0.04])
    np.testing.assert_array_equal(B[:, 1], [[2, 0, 1.0]] * 3)  # not in free flight: stays
    C = CallablePredictor(lambda o, t: np.zeros((t.size, o.n_active, 3)))(obs, ts)
    assert C.shape == (3, 2, 3)
    with pytest.raises(ValueError, match="expected"):
        CallablePredictor(lambda o, t: np.zeros((2, 2)))(obs, ts)
    with pytest.raises(ValueError, match="g must"):
        BallisticPredictor(float("nan"))


# ---------------------------------------------------------------------------- envs
@pytest.mark.parametrize("env_id", ["nmpc_gym/CrazyflieBalls-v0", "nmpc_gym/CrazyflieClutter-v0"])
def test_env_checker(env_id: str) -> None:
    env = gym.make(env_id, render_mode="rgb_array")
    check_env(env.unwrapped, skip_render_check=True)
    _, info = env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (400, 800, 3)
    for key in ("obstacles", "obstacle_distance", "clearance", "min_clearance", "collision"):
        assert key in info
    M = len(info["obstacle_distance"])
    assert info["obstacles"]["centre"].shape == (M, 3)


def test_balls_are_seeded_ballistic_and_replayable() -> None:
    env = gym.make("nmpc_gym/CrazyflieBalls-v0")
    base = env.unwrapped
    env.reset(seed=4)
    scene = base.scene
    env.reset(seed=4)
    assert base.scene == scene
    env.reset(seed=5)
    assert base.scene != scene
    env.reset(seed=123, options={"scene": json.loads(json.dumps(scene))})
    assert base.scene == scene
    b = scene["throws"][0]
    t = b["t_throw"] + 0.2
    o = base.obstacles_at(t)
    want = ballistic(b["origin"], b["velocity"], 0.2, base.model.params.g)
    np.testing.assert_allclose(o.centre[0], want)
    assert o.active[0]
    # before the throw the ball is absent
    assert not base.obstacles_at(b["t_throw"] - 0.01).active[0]
    # the balls aim at the reference
    aim_t = b["t_throw"] + 0.4
    assert np.isfinite(base.obstacles_at(aim_t).centre).all()


def test_default_prediction_holds_the_spheres_and_drops_the_balls() -> None:
    cons = ObstacleConstraints(lambda x: x[0:3], 6)
    ts = 0.015 * np.arange(51)
    env = gym.make("nmpc_gym/CrazyflieClutter-v0")
    env.reset(seed=0)
    P = obstacle_stage_params(cons)(env, ts).reshape(51, 6, 4)
    np.testing.assert_allclose(P[-1, :, :3], env.unwrapped.obstacles.centre)
    env = gym.make("nmpc_gym/CrazyflieBalls-v0")
    env.reset(seed=0)
    b = env.unwrapped.scene["throws"][0]
    for _ in range(round((b["t_throw"] + 0.05) / 0.015)):
        env.step(env.unwrapped.u_hover)
    base = env.unwrapped
    P = obstacle_stage_params(ObstacleConstraints(lambda x: x[0:3], 2))(env, ts)
    truth = base.obstacles_at(base.time + ts[-1]).centre[0]
    np.testing.assert_allclose(P[-1, 0:3], truth, atol=1e-9)  # exact: ballistic


def test_collision_terminates_and_is_reported() -> None:
    env = gym.make("nmpc_gym/CrazyflieClutter-v0", init_noise=0.0)
    base = env.unwrapped
    _, info = env.reset(seed=0, options={"scene": {"centres": [[0.15, 0.0, 0.4]], "radii": [0.05]}})
    assert info["crash"] == "" and info["clearance"][0] == pytest.approx(0.15 - 0.05 - 0.06)
    _, info = env.reset(options={"scene": {"centres": [[0.08, 0.0, 0.4]], "radii": [0.05]}})
    assert info["collision"] and info["min_clearance"] < 0
    # fly into a sphere: terminated with "collision"
    env.reset(options={"scene": {"centres": [[0.0, 0.0, 0.7]], "radii": [0.1]}})
    u = base.u_hover + 1.5
    for _ in range(100):
        _, _, term, _, info = env.step(u)
        if term:
            break
    assert term and info["crash"] == "collision"


def test_bad_scene_raises() -> None:
    env = gym.make("nmpc_gym/CrazyflieClutter-v0")
    with pytest.raises(ValueError, match="finite"):
        env.reset(options={"scene": {"centres": [[np.nan, 0, 0]]}})
    env = gym.make("nmpc_gym/CrazyflieBalls-v0")
    with pytest.raises(ValueError, match="scene"):
        env.reset(options={"scene": {"throws": [{"t_throw": 0.0}]}})
    with pytest.raises(ValueError, match="n_balls"):
        gym.make("nmpc_gym/CrazyflieBalls-v0", n_balls=-1)


# ---------------------------------------------------------------------------- the planner
@pytest.fixture(scope="module")
def reference():
    return obstacle_reference().trajectory


def _one_rti(reference, form: str, obstacle) -> np.ndarray:
    """One RTI from the obstacle-unaware reference (the linearisation point)."""
    ocp, cons = obstacle_ocp(1, form, steps=3)
    s = RTISolver(ocp, codegen=False)
    N = ocp.N
    ts = 0.015 * np.arange(N + 1)
    X, U = reference.state(ts), reference.input(ts[:N])
    s.set_params(cons.stage_params([obstacle], N + 1))
    s.set_reference(np.hstack([X[:N], U]), X[N])
    s.init_trajectory(X, U)
    res = s.step(X[0])
    return np.linalg.norm(res.x[:, 0:3] - obstacle, axis=1)


def test_lcl_less_conservative_than_squared(reference) -> None:
    # an obstacle just off the reference, 0.45 s ahead: the reference (the linearisation
    # point) passes at 0.1 m < d_C, so both QPs must move the plan
    ts = 0.015 * np.arange(51)
    o = reference.position(0.45) + np.array([0.0, 0.0, 0.1])
    d_ref = np.linalg.norm(reference.position(ts) - o, axis=1).min()
    assert d_ref < D_C
    d_lcl = _one_rti(reference, "lcl", o)
    d_sq = _one_rti(reference, "squared", o)
    assert d_lcl.min() >= D_C - 2e-3
    assert d_sq.min() >= D_C - 2e-3
    # the squared form keeps further away (Proposition 1: H2 inside H1)
    assert d_sq.min() > d_lcl.min() + 5e-3


def _closed_loop(reference, env_id: str, form: str, seeds, steps: int, **env_kw):
    from nmpc_gym.experiments.obstacles.harness import Planner, run_metrics, simulate

    env = gym.make(env_id, reference=reference, start=(0.0, 0.0, 0.4), init_noise=0.0, **env_kw)
    cap = 2 if "Balls" in env_id else 6
    planner = Planner(env, reference, form, capacity=cap, codegen=False)
    return [
        run_metrics(simulate(env, planner, s, steps, form, (1.0, -1.0, 1.0)), D_C) for s in seeds
    ]


def test_planner_keeps_clearance_among_balls(reference) -> None:
    for m in _closed_loop(reference, "nmpc_gym/CrazyflieBalls-v0", "lcl", [0], 140):
        assert not m["collision"]
        assert m["min_distance"] >= D_C - 1e-3


@pytest.mark.slow
@pytest.mark.parametrize("form", ["lcl", "squared"])
def test_planner_keeps_clearance_over_seeded_ball_scenes(reference, form: str) -> None:
    for m in _closed_loop(reference, "nmpc_gym/CrazyflieBalls-v0", form, range(10), 200):
        assert not m["collision"]
        assert m["min_distance"] >= D_C - 1e-3
        assert m["final_error"] < 0.05


def test_obstacle_inside_clearance_at_start_is_a_soft_violation(reference) -> None:
    from nmpc_gym.experiments.obstacles.harness import Planner

    env = gym.make("nmpc_gym/CrazyflieClutter-v0", reference=reference, init_noise=0.0)
    planner = Planner(env, reference, "lcl", capacity=2, codegen=False)
    env.reset(options={"scene": {"centres": [[0.15, 0.0, 0.4]], "radii": [0.02]}})
    planner.reset()
    u = planner(env)
    res = planner.nmpc.last
    assert np.all(np.isfinite(u)) and np.all((u >= 0) & (u <= 22))
    assert max(res.sl.max(), res.su.max()) > 0.04  # the violation is reported as slack
    with pytest.raises(ValueError, match="capacity=2"):
        env.reset(options={"scene": {"centres": np.zeros((3, 3)) + 1.0}})
        Planner(env, reference, "lcl", capacity=2, codegen=False, overflow="raise")(env)


def test_stage_params_nearest_keeps_the_closest() -> None:
    env = gym.make("nmpc_gym/CrazyflieClutter-v0", init_noise=0.0)
    env.reset(options={"scene": {"centres": [[2.0, 0, 0.4], [0.5, 0, 0.4], [1.0, 0, 0.4]]}})
    cons = ObstacleConstraints(lambda x: x[0:3], 2)
    P = obstacle_stage_params(cons, overflow="nearest")(env, np.zeros(1))
    np.testing.assert_allclose(P[0, [0, 4]], [0.5, 1.0])
    with pytest.raises(ValueError, match="capacity"):
        obstacle_stage_params(cons)(env, np.zeros(1))


# ---------------------------------------------------------------------------- the command
def test_proposition_command_writes_files(tmp_path) -> None:
    from nmpc_gym.experiments.obstacles import run_experiment

    data = run_experiment("proposition", tmp_path, quick=True, show_progress=False)
    assert (tmp_path / "proposition.png").stat().st_size > 10_000
    assert (
        json.loads((tmp_path / "proposition.json").read_text())["check"]["feasible"]["H2_not_H1"]
        == 0
    )
    assert data["check"]["infeasible"]["H1_not_S"] == 0
    with pytest.raises(ValueError, match="unknown experiment"):
        run_experiment("nope", tmp_path)


@pytest.mark.slow
def test_balls_command_quick(tmp_path) -> None:
    from nmpc_gym.experiments.obstacles import run_experiment

    data = run_experiment("balls", tmp_path, quick=True, show_progress=False, scenes=1,
                          codegen=False)  # fmt: skip
    assert {r["formulation"] for r in data["summary"]} == {
        "lcl",
        "lcl_tight",
        "squared",
        "lcl_l1",
        "squared_l1",
        "reference",
    }
    for name in ("balls.json", "balls.csv", "balls_scenes.json", "balls_trajectories.png"):
        assert (tmp_path / name).exists()


# ---------------------------------------------------------------------------- the filter
@pytest.mark.parametrize("bounds", [True, False])
def test_obstacle_filter_ocp_stacks_envelope_and_obstacles(bounds: bool) -> None:
    env = gym.make("nmpc_gym/CrazyflieClutter-v0", n_spheres=3)
    ocp, sp = obstacle_filter(env, "lcl", N=20, bounds=bounds)
    n_env = 2 if bounds else 3  # tilt, speed (+ the floor as a row)
    assert ocp.N == 20 and ocp.nh == n_env + 3 and ocp.nh_e == 3 and ocp.n_p == 12
    # the thesis' exact L1 rows (6.3e-f) with the penalties (6.5); the L2 band on request
    np.testing.assert_array_equal(ocp.zl[-3:], 14.5e3)
    np.testing.assert_array_equal(ocp.Zl[-3:], 0.0)
    np.testing.assert_array_equal(ocp.lh[-3:], 0.0)
    ocp1, _ = obstacle_filter(env, "lcl", N=20, bounds=bounds,
                              constraint_options={"penalty": "l2"})  # fmt: skip
    np.testing.assert_array_equal(ocp1.zl[-3:], 0.0)
    np.testing.assert_array_equal(ocp1.Zl[-3:], OBSTACLE_BAND_WEIGHT)
    assert (len(ocp.idxsbx) > 0) == bounds
    env.reset(seed=0)
    P = sp(env, 0.015 * np.arange(21))
    assert P.shape == (21, 12)
    np.testing.assert_allclose(P[0].reshape(3, 4)[:, :3], env.unwrapped.obstacles.centre)


def test_filter_moves_a_plan_through_a_sphere(reference) -> None:
    from nmpc_gym.experiments.obstacles.filtering import StraightLinePolicy
    from nmpc_gym.wrappers import NMPCSafetyFilter

    goal = (1.0, -1.0, 1.0)
    env = gym.make("nmpc_gym/CrazyflieClutter-v0", reference=goal, init_noise=0.0)
    ocp, sp = obstacle_filter(env, "lcl", N=20, bounds=False)
    pol = StraightLinePolicy(env, goal)
    f = NMPCSafetyFilter(env, policy=pol, ocp=ocp, stage_params=sp, codegen=False)
    # a sphere 0.3 m ahead on the straight line, fly at it at 0.5 m/s
    d = np.array(goal) - np.array([0.0, 0.0, 0.4])
    d /= np.linalg.norm(d)
    c = np.array([0.0, 0.0, 0.4]) + 0.3 * d
    x0, _ = env.unwrapped.model.hover((0.0, 0.0, 0.4))
    x0[7:10] = 0.5 * d  # body = inertial velocity at level attitude
    f.reset(options={"scene": {"centres": [c.tolist()], "radii": [0.02]}, "state": x0})
    _, _, _, _, info = f.step(None)
    rep = info["safety_filter"]
    X, _ = f.core.reference
    assert np.linalg.norm(X[:, 0:3] - c, axis=1).min() < D_C  # the policy flies through
    plan = f.last_result.x[:, 0:3]
    assert rep["modified"]
    assert np.linalg.norm(plan - c, axis=1).min() >= D_C - 2e-3


def test_tightened_clearance_keeps_d_between_the_nodes() -> None:
    from nmpc_gym.nmpc.constraints import tightened_clearance

    v, dt = 6.0, 0.015
    dp = float(tightened_clearance(D_C, v, dt))
    assert dp > D_C
    # two nodes at exactly d' on a chord of length v dt: the midpoint is at d
    L = v * dt
    a = np.array([-L / 2, np.sqrt(dp**2 - L**2 / 4), 0.0])
    b = a + np.array([L, 0.0, 0.0])
    assert max_incursion(a, b, np.zeros(3)) == pytest.approx(D_C)
    assert float(tightened_clearance(D_C, 0.0, dt)) == D_C
    with pytest.raises(ValueError):
        tightened_clearance(D_C, -1.0, dt)


# ---------------------------------------------------------------------------- real-time rows
@pytest.mark.parametrize("form", ["lcl", "squared"])
def test_band_rows_hold_d_plus_band_with_the_same_weight_per_metre(form: str) -> None:
    cons = ObstacleConstraints(lambda x: x, 1, formulation=form, penalty="l2", band=0.01,
                               band_weight=1e6)  # fmt: skip
    o = cons.ocp_options()
    assert o["zl"][0] == 0.0 and o["Zl"][0] > 0
    P = cons.stage_params([[0.0, 0.0, 0.0]], 1)
    # zero on the sphere of radius d_C + band
    assert _h(cons, [0.21, 0.0, 0.0], P[0])[0] == pytest.approx(0.0, abs=1e-8)
    # the L2 cost of a 1 mm violation of the band is the same for both formulations
    r = 0.209
    cost = 0.5 * o["Zl"][0] * _h(cons, [r, 0.0, 0.0], P[0])[0] ** 2
    assert cost == pytest.approx(0.5 * 1e6 * 1e-3**2, rel=0.02)
    both = ObstacleConstraints(lambda x: x, 2, penalty="l1+l2", band=0.01)
    assert both.n_rows == 4
    np.testing.assert_array_equal(both.ocp_options()["zl"], [14.5e3, 14.5e3, 0.0, 0.0])


@pytest.mark.parametrize(
    "args",
    [{"penalty": "l3"}, {"band": -0.1}, {"band": np.nan}, {"band_weight": 0.0},
     {"band_weight": np.inf}],
)  # fmt: skip
def test_band_arguments_are_validated(args) -> None:
    with pytest.raises(ValueError, match=next(iter(args))):
        ObstacleConstraints(lambda x: x, 2, **args)


def test_stage_params_nearest_per_stage_along_the_plan() -> None:
    # the vehicle at the start; two spheres near it, one 1 m ahead on the plan
    env = gym.make("nmpc_gym/CrazyflieClutter-v0", init_noise=0.0)
    env.reset(options={"scene": {"centres": [[0.3, 0, 0.4], [0, 0.3, 0.4], [1.0, 0, 0.4]]}})
    cons = ObstacleConstraints(lambda x: x[0:3], 2)
    ts = np.linspace(0.0, 1.0, 11)
    plan = np.zeros((11, 3))
    plan[:, 0], plan[:, 2] = ts, 0.4  # flies along x at 1 m/s
    P = obstacle_stage_params(cons, overflow="nearest")(env, ts, plan).reshape(11, 2, 4)
    assert {tuple(c) for c in P[0, :, :3]} == {(0.3, 0, 0.4), (0, 0.3, 0.4)}
    assert (1.0, 0.0, 0.4) in {tuple(c) for c in P[-1, :, :3]}  # the sphere ahead, later
    # without a plan: the vehicle moves on with its velocity (hovering: stays)
    P0 = obstacle_stage_params(cons, overflow="nearest")(env, ts).reshape(11, 2, 4)
    assert all((1.0, 0.0, 0.4) not in {tuple(c) for c in P0[k, :, :3]} for k in range(11))
    with pytest.raises(ValueError, match="plan"):
        obstacle_stage_params(cons, overflow="nearest")(env, ts, np.full((11, 3), np.nan))


def test_bad_obstacles_give_named_errors_not_crashes(reference) -> None:
    from nmpc_gym.experiments.obstacles.harness import Planner

    # a NaN obstacle is rejected by the env (named), before anything changes
    with pytest.raises(ValueError, match="finite"):
        gym.make("nmpc_gym/CrazyflieClutter-v0").reset(
            options={"scene": {"centres": [[np.nan, 0.0, 0.4]]}}
        )
    env = gym.make("nmpc_gym/CrazyflieClutter-v0", reference=reference, init_noise=0.0)
    # a NaN predicted by a user predictor: a named error from the stage parameters
    cons = ObstacleConstraints(lambda x: x[0:3], 2)
    env.reset(options={"scene": {"centres": [[1.0, 0.0, 0.4]]}})
    bad = obstacle_stage_params(cons, predictor=lambda o, t: np.full((t.size, 1, 3), np.nan))
    with pytest.raises(ValueError, match="not finite"):
        bad(env, np.zeros(3))
    # more obstacles than slots with overflow="raise": named; "nearest": flies on
    env.reset(options={"scene": {"centres": [[1.0, 0, 0.4], [1.5, 0, 0.4], [2.0, 0, 0.4]]}})
    with pytest.raises(ValueError, match="capacity=2"):
        obstacle_stage_params(cons)(env, np.zeros(3))
    planner = Planner(env, reference, "squared", capacity=2, codegen=False)
    planner.reset()
    for _ in range(3):
        u = planner(env)
        assert np.all(np.isfinite(u)) and np.all((u >= 0) & (u <= 22))
        env.step(u)


def test_obstacle_filter_fence_contains_the_thesis_start() -> None:
    # the obstacle envs start at 0.4 m (sec. 6.4.1); the fence's lower side is the floor
    env = gym.make("nmpc_gym/CrazyflieBalls-v0")
    ocp, _ = obstacle_filter(env, "lcl", N=20)
    z = list(ocp.idxbx).index(2)
    start = env.unwrapped.start
    assert ocp.lbx[z] < start[2] < ocp.ubx[z]


def test_obstacle_filter_looks_ahead_over_a_ball_flight_with_exact_l1_rows() -> None:
    from nmpc_gym.presets.crazyflie import OBSTACLE_FILTER_N

    env = gym.make("nmpc_gym/CrazyflieBalls-v0")
    ocp, _ = obstacle_filter(env, "lcl")
    base = env.unwrapped
    # the look-ahead holds a ball over (nearly) its whole flight: 0.75 s of 0.4-0.8 s
    assert ocp.N == OBSTACLE_FILTER_N
    assert ocp.N * base.dt >= 0.9 * base.flight_time[1]
    # the obstacle rows (last two, 2 balls) are the thesis' exact L1 rows (6.3e-f), (6.5)
    np.testing.assert_array_equal(ocp.zl[-2:], 14.5e3)
    np.testing.assert_array_equal(ocp.zu[-2:], 14.2e3)
    np.testing.assert_array_equal(ocp.Zl[-2:], 0.0)


def _filter_episode(policy: str, seed: int, **filter_kwargs):
    """One seeded episode of the obstacle filter over the hover / random policy among the
    balls (the experiment's cases): ``(crash, closest centre distance [m])``."""
    from nmpc_gym.experiments.obstacles import filtering as F
    from nmpc_gym.experiments.obstacles.scenarios import START
    from nmpc_gym.wrappers import NMPCSafetyFilter

    env = gym.make("nmpc_gym/CrazyflieBalls-v0", reference=START, start=START)
    keys = ("N", "constraint_options")
    ocp, sp = obstacle_filter(env, "lcl", **{k: filter_kwargs.pop(k) for k in keys
                                               if k in filter_kwargs})  # fmt: skip
    pol = F.HoverPolicy(env, START) if policy == "hover" else F.RandomPolicy(env, START, seed)
    ws = filter_kwargs.pop("warm_start", F.WARM_START)
    f = NMPCSafetyFilter(env, policy=pol, ocp=ocp, stage_params=sp, warm_start=ws)
    _, info = f.reset(seed=seed)
    dmin = np.inf
    for _ in range(round(F.EPISODE / env.unwrapped.dt)):
        _, _, term, trunc, info = f.step(None)
        dmin = min(dmin, info["step_min_obstacle_distance"])
        if term or trunc:
            break
    return info["crash"], dmin


@pytest.mark.slow
@pytest.mark.parametrize(
    ("policy", "seed"), [("hover", 0), ("hover", 3), ("hover", 73), ("random", 88)]
)
def test_obstacle_filter_dodges_the_balls(policy: str, seed: int) -> None:
    # the filter guarantee on a few of the experiment's episodes; the raw policy is hit on
    # each (the balls aim at it), and so was the filter before: 20 intervals restarted at
    # the rollout every sample (hover seed 0 collided at t = 0.54 s, seed 3 too with 50
    # intervals); 50 intervals with the L2 band rows (hover 73 collided, random 88 flipped
    # in the 100-episode run)
    crash, dmin = _filter_episode(policy, seed)
    assert crash == ""
    base = gym.make("nmpc_gym/CrazyflieBalls-v0").unwrapped
    contact = base.radius + base.vehicle_radius  # 0.11 m: the collision distance
    assert dmin > contact + 0.05  # d_C = 0.2 m up to a few cm between the samples


@pytest.mark.slow
def test_old_obstacle_filter_setting_is_hit_by_a_ball() -> None:
    # the setting before issue 12's fix (20 intervals, restarted at the rollout every
    # sample, the L2 band rows), on the same episode: the test above can fail
    old = {"N": 20, "warm_start": "reference", "constraint_options": {"penalty": "l2"}}
    crash, _ = _filter_episode("hover", 0, **old)
    assert crash == "collision"
