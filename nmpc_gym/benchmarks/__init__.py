"""Benchmarks shipped with the package, run by ``nmpc-gym bench <name>``.

Each module has ``main(argv, prog=None)`` and prints medians / 99th percentiles with a
ratio against a baseline measured in the same process:

* ``rti`` — RTI step times per QP backend (Pendubot OCP (4.1), Crazyflie OCP (5.1)),
  baseline: a converged IPOPT solve of the same OCP;
* ``envs`` — env steps per second, baseline: Gymnasium's Acrobot-v1;
* ``rollout`` — reference-policy rollouts (numpy, CasADi, compiled), baseline: SB3 ``predict``;
* ``filter`` — the safety filter over adversarial proposals, baseline: the raw env;
* ``soak`` — 1e6 env steps and 1e5 filter steps (RSS sampled, steps/s, outputs checked)
  and a cross-process determinism check (hashes of seeded trajectories);
* ``vector`` — native vector envs (one CasADi map call per step), baseline:
  ``SyncVectorEnv`` over the single env.

Importing this package (or ``nmpc-gym --help``) loads none of them.
"""

from __future__ import annotations

from typing import Any

__all__ = ["BENCHMARKS", "write_results"]

#: ``name -> one-line summary`` (the modules themselves are imported on demand)
BENCHMARKS: dict[str, str] = {
    "rti": "RTI step median/p99 per QP backend and horizon vs a converged IPOPT solve",
    "envs": "env steps per second (gym.make-wrapped) vs Gymnasium's Acrobot-v1",
    "rollout": "reference-policy rollout time (numpy/CasADi/compiled) vs SB3 predict",
    "filter": "safety filter over adversarial proposals: limit excess, crashes, loop time",
    "soak": "1e6 env + 1e5 filter steps: RSS, steps/s, finite outputs; cross-process determinism",
    "vector": "native vector env steps/s (one CasADi map call) vs SyncVectorEnv, 1-256 envs",
}


def write_results(path: Any, results: list[dict[str, Any]], **meta: Any) -> None:
    """Write ``{"meta": ..., "results": results}`` as strict JSON to ``path`` (the
    platform, Gymnasium and package versions in ``meta``, plus ``meta`` given here) and
    say so on stderr."""
    import platform
    import sys
    from pathlib import Path

    import gymnasium as gym

    import nmpc_gym
    from nmpc_gym._json import dumps as json_dumps

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    info = {
        "python": platform.python_version(),
        "machine": platform.machine(),
        "processor": platform.processor(),
        "gymnasium": gym.__version__,
        "nmpc_gym": nmpc_gym.__version__,
        **meta,
    }
    path.write_text(json_dumps({"meta": info, "results": results}))
    print(f"wrote {path}", file=sys.stderr)
