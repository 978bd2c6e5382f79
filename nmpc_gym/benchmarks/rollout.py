"""Benchmark: reference-policy rollouts and the filter loop over any SB3 policy.

``nmpc-gym bench rollout`` (default: ``--algos TD3 DDPG SAC PPO A2C``, each with SB3's
default network, plus ``--nets``) builds an untrained SB3 model per algorithm and
network on the Pendubot (``make_train_env``: actions in ``[-1, 1]``), adapts it with
:func:`nmpc_gym.policies.as_policy` and prints, for ``codegen=False`` and ``True``:

* the backend the ``"auto"`` rollout uses and the median / p99 of a 10-step rollout;
* through :class:`~nmpc_gym.wrappers.NMPCSafetyFilter` on ``nmpc_gym/Pendubot-v0``
  (``dt=0.002, substeps=1``, reference-policy mode): the time to build the filter,
  of its first ``step()`` and the median / p99 of the following steps.

``--baseline`` adds the same loop with the policy wrapped around SB3's ``predict``
(what ``as_policy`` did for SAC/PPO/A2C before they were extracted). ``--shipped``
runs the older comparison of the shipped ``pendubot-ddpg`` rollout backends against
SB3 ``predict``. BLAS and torch run on one thread. Timings depend on the machine and
its load; run it on an idle machine.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from nmpc_gym._json import dumps as json_dumps

__all__ = ["benchmark_policies", "benchmark_rollout", "main"]

#: SB3's default actor networks (``net_arch`` of ``MlpPolicy``).
DEFAULT_NETS = {"TD3": (400, 300), "DDPG": (400, 300), "SAC": (256, 256), "PPO": (64, 64),
                "A2C": (64, 64)}  # fmt: skip


def _time(fn: Callable[[], Any], number: int, repeat: int) -> dict[str, float]:
    fn()
    wall, cpu = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(number):
            fn()
        wall.append((time.perf_counter() - t0) / number * 1e6)
        cpu.append((time.process_time() - c0) / number * 1e6)
    w, c = np.array(wall), np.array(cpu)
    return {
        "median_us": float(np.median(w)),
        "p10_us": float(np.percentile(w, 10)),
        "cpu_median_us": float(np.median(c)),
    }


def benchmark_rollout(
    name: str = "pendubot-ddpg",
    n_steps: int = 10,
    dt: float = 0.002,
    number: int = 200,
    repeat: int = 25,
) -> dict[str, Any]:
    """Time the rollouts; returns ``{label: {"median_us", "p10_us"}}`` plus settings."""
    import torch
    from stable_baselines3 import DDPG

    from nmpc_gym.policies.registry import load_policy, policy_path

    torch.set_num_threads(1)
    pi = load_policy(name)
    sb = DDPG.load(policy_path(name), device="cpu")
    model = pi.model
    x0 = model.down_down + np.array([0.05, -0.03, 0.2, 0.1])
    sim = pi.simulator(dt)
    lo, hi = pi.action_low, pi.action_high
    obs = pi.observe(x0)

    def sb3_rollout() -> None:
        x = x0.copy()
        for _ in range(n_steps):
            a = sb.predict(pi.observe(x), deterministic=True)[0]
            x = sim(x, lo + (a + 1) / 2 * (hi - lo))[0].copy()

    res: dict[str, Any] = {"policy": name, "n_steps": n_steps, "dt": dt}
    res["sb3_predict"] = _time(lambda: sb.predict(obs, deterministic=True), number, repeat)
    res["sb3_rollout"] = _time(sb3_rollout, max(1, number // n_steps), repeat)
    res["numpy_call"] = _time(lambda: pi(obs), number, repeat)
    for backend in ("numpy", "casadi", "compiled"):
        try:
            pi.rollout(x0, n_steps, dt, backend=backend)
        except (RuntimeError, ValueError) as exc:
            res[f"rollout_{backend}"] = {"error": str(exc)}
            continue
        res[f"rollout_{backend}"] = _time(
            lambda b=backend: pi.rollout(x0, n_steps, dt, backend=b), number, repeat
        )
    return res


def _percentiles(ts: Sequence[float], scale: float) -> dict[str, float]:
    a = np.asarray(ts) * scale
    return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99))}


def _sb3_model(algo: str, net: Sequence[int], seed: int = 0) -> Any:
    import stable_baselines3 as sb3

    from nmpc_gym.train import make_train_env

    extra: dict[str, Any] = {"n_steps": 8}
    if algo in ("TD3", "DDPG", "SAC"):
        extra = {"buffer_size": 100}
    elif algo == "PPO":
        extra["batch_size"] = 8
    return getattr(sb3, algo)(
        "MlpPolicy", make_train_env("nmpc_gym/Pendubot-v0"), device="cpu", seed=seed,
        policy_kwargs={"net_arch": list(net)}, **extra,
    )  # fmt: skip


def benchmark_policies(
    algos: Sequence[str] = ("TD3", "DDPG", "SAC", "PPO", "A2C"),
    nets: Sequence[Sequence[int]] = (),
    codegen: Sequence[bool] = (False, True),
    steps: int = 300,
    n_steps: int = 10,
    baseline: bool = False,
) -> list[dict[str, Any]]:
    """One row per (algorithm, network, codegen): rollout and filter-loop timings."""
    import gymnasium as gym
    import torch

    import nmpc_gym
    from nmpc_gym.policies import CallablePolicy, as_policy
    from nmpc_gym.wrappers import NMPCSafetyFilter

    torch.set_num_threads(1)
    gym.register_envs(nmpc_gym)
    rows = []
    for algo in algos:
        for net in [DEFAULT_NETS.get(algo, (64, 64)), *[tuple(n) for n in nets]]:
            sb = _sb3_model(algo, net)
            variants: list[tuple[str, bool]] = [("as_policy", cg) for cg in codegen]
            if baseline:
                variants.append(("predict", False))
            for how, cg in variants:
                env = gym.make("nmpc_gym/Pendubot-v0", dt=0.002, substeps=1)
                pi: Any = as_policy(sb, env, codegen=cg)
                if how == "predict":
                    space = sb.policy.action_space
                    lo, hi = env.action_space.low.astype(float), env.action_space.high.astype(float)

                    def act(
                        o: Any, sb: Any = sb, s: Any = space, lo: Any = lo, hi: Any = hi
                    ) -> Any:
                        a = sb.predict(np.asarray(o, np.float32), deterministic=True)[0]
                        return lo + (a - s.low) / (s.high - s.low) * (hi - lo)

                    pi = CallablePolicy(act, pi.observe_fn, pi.model, pi.dt, lo, hi)
                x0 = env.unwrapped.model.down_down + np.array([0.05, -0.03, 0.2, 0.1])
                t = time.perf_counter()
                pi.rollout(x0, n_steps, 0.002, 1)
                first_roll = time.perf_counter() - t
                rts = []
                for _ in range(200):
                    t = time.perf_counter()
                    pi.rollout(x0, n_steps, 0.002, 1)
                    rts.append(time.perf_counter() - t)
                kind = pi.auto_backend(n_steps, 0.002, 1) if hasattr(pi, "auto_backend") else how
                env2 = gym.make("nmpc_gym/Pendubot-v0", dt=0.002, substeps=1)
                t = time.perf_counter()
                filt = NMPCSafetyFilter(env2, policy=sb if how != "predict" else pi, codegen=cg)
                build = time.perf_counter() - t
                filt.reset(seed=0)
                t = time.perf_counter()
                filt.step()
                first = time.perf_counter() - t
                lts = []
                for _ in range(steps):
                    t = time.perf_counter()
                    filt.step()
                    lts.append(time.perf_counter() - t)
                fpol = filt.policy
                fkind = (
                    fpol.auto_backend(filt.ocp.N, float(filt.ocp.dt[0]), filt.ocp.steps)
                    if hasattr(fpol, "auto_backend")
                    else how
                )
                n_w = getattr(pi, "n_weights", None)
                rows.append({
                    "algo": algo, "net": list(net), "codegen": cg, "how": how,
                    "policy": type(pi).__name__, "weights": n_w, "backend": kind,
                    "rollout_first_s": first_roll, "rollout_us": _percentiles(rts, 1e6),
                    "filter_build_s": build, "first_step_s": first,
                    "loop_ms": _percentiles(lts, 1e3), "filter_backend": fkind,
                })  # fmt: skip
                filt.close()
                env.close()
    return rows


def main(argv: Sequence[str] | None = None, prog: str | None = None) -> int:
    """Command-line entry point (``nmpc-gym bench rollout``)."""
    p = argparse.ArgumentParser(
        prog=prog or "python -m nmpc_gym.benchmarks.rollout",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument(
        "--algos", nargs="+", default=["TD3", "DDPG", "SAC", "PPO", "A2C"],
        help="SB3 algorithms whose actors are timed (default: %(default)s)",
    )  # fmt: skip
    p.add_argument(
        "--nets", nargs="*", default=[], help="extra networks, e.g. 64,64 (besides SB3's default)"
    )
    p.add_argument(
        "--codegen", nargs="+", default=["false", "true"], choices=["false", "true"],
        help="time the rollout without / with compiled C (default: both)",
    )  # fmt: skip
    p.add_argument(
        "--steps", type=int, default=300, help="filter steps timed (default %(default)s)"
    )
    p.add_argument("--baseline", action="store_true", help="also the loop through SB3 predict")
    p.add_argument("--shipped", action="store_true", help="the shipped-policy backend comparison")
    p.add_argument("--policy", default="pendubot-ddpg", help="with --shipped (default %(default)s)")
    p.add_argument("--n-steps", type=int, default=10, help="rollout length (default %(default)s)")
    p.add_argument("--dt", type=float, default=0.002, help="with --shipped (default %(default)s)")
    p.add_argument("--number", type=int, default=200, help="with --shipped (default %(default)s)")
    p.add_argument("--repeat", type=int, default=25, help="with --shipped (default %(default)s)")
    p.add_argument("--json", default=None, help="write the results to this JSON file")
    a = p.parse_args(argv)
    if not a.shipped:
        rows = benchmark_policies(
            a.algos, [tuple(int(v) for v in n.split(",")) for n in a.nets],
            [c == "true" for c in a.codegen], a.steps, a.n_steps, a.baseline,
        )  # fmt: skip
        print(
            f"any policy on nmpc_gym/Pendubot-v0 (dt 2 ms), {a.n_steps}-step rollouts, "
            "NMPCSafetyFilter reference-policy mode"
        )
        print(
            f"{'algo':5s} {'net':>9s} {'codegen':7s} {'policy':15s} {'weights':>7s} "
            f"{'backend':8s} {'roll med':>8s} {'roll p99':>8s} {'build':>6s} {'1st step':>8s} "
            f"{'loop med':>8s} {'loop p99':>8s}"
        )
        print(f"{'':5s} {'':9s} {'':7s} {'':15s} {'':7s} {'':8s} {'us':>8s} {'us':>8s} "
              f"{'s':>6s} {'s':>8s} {'ms':>8s} {'ms':>8s}")  # fmt: skip
        for r in rows:
            net = "x".join(str(n) for n in r["net"])
            pol = r["policy"] if r["how"] == "as_policy" else "SB3 predict"
            print(
                f"{r['algo']:5s} {net:>9s} {r['codegen']!s:7s} {pol:15s} "
                f"{r['weights'] if r['weights'] is not None else '-':>7} "
                f"{r['filter_backend']:8s} {r['rollout_us']['median']:8.1f} "
                f"{r['rollout_us']['p99']:8.1f} {r['filter_build_s']:6.2f} "
                f"{r['first_step_s']:8.3f} {r['loop_ms']['median']:8.3f} {r['loop_ms']['p99']:8.3f}"
            )
        if a.json:
            with open(a.json, "w") as f:
                f.write(json_dumps(rows))
        return 0
    res = benchmark_rollout(a.policy, a.n_steps, a.dt, a.number, a.repeat)
    base = res["sb3_rollout"]["median_us"]
    print(
        f"{a.policy}: {a.n_steps}-step rollout at dt = {a.dt} s "
        "(wall median / wall p10 / CPU-time median per call)"
    )
    for k, v in res.items():
        if isinstance(v, dict) and "median_us" in v:
            ratio = (
                f"  x{base / v['median_us']:.1f} vs SB3 rollout" if k.startswith("rollout") else ""
            )
            print(
                f"  {k:18s} {v['median_us']:9.1f} us {v['p10_us']:9.1f} us "
                f"{v['cpu_median_us']:9.1f} us{ratio}"
            )
        elif isinstance(v, dict):
            print(f"  {k:18s} unavailable: {v['error']}")
    if a.json:
        with open(a.json, "w") as f:
            f.write(json_dumps(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
