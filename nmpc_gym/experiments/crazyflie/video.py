"""``nmpc-gym crazyflie ... --video``: the thesis' step flown by the NMPC and by the LQR.

Two episodes of Fig. 5.5's full step ``START -> TARGET`` (``--quick``: the shortened
step of the quick run): the NMPC with the clamped position reference
(``nmpc-clamped``) and the saturated LQR baseline (``lqr``), each written as a video of the
env's frames (top and side view) above the rotor speeds it commanded against the
0..22 krpm bounds (for the LQR also its unsaturated command, dotted: what the motors'
saturation cut off) and the position against the reference. The episodes are flown
again after the experiment, so no number of the experiment changes.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from nmpc_gym.experiments.crazyflie.harness import (
    NMPC_CLAMP,
    QUICK_TARGET,
    START,
    TARGET,
    Options,
    lqr,
    make_env,
)
from nmpc_gym.experiments.video import Line, Panel, episode_video, replay

__all__ = ["VIDEO_RUNS", "run_videos"]

#: The controllers of the videos (names of ``lqr-vs-nmpc``).
VIDEO_RUNS = ("nmpc-clamped", "lqr")


def _video(opts: Options, name: str, fmt: str) -> Path:
    target = QUICK_TARGET if opts.quick else TARGET
    duration = 2.0 if opts.quick else 5.0
    if name == "nmpc-clamped":
        factory = opts.nmpc(target, 10 if opts.quick else 50, max_position_error=NMPC_CLAMP)
    else:
        factory = lqr(target)
    run = opts.simulate(factory, target, duration, label=name)
    env = make_env(target, duration, dt=opts.period, render_mode="rgb_array")
    frames, states = replay(env.unwrapped, 0, run.u)  # the base env: no delay at RTT = 0
    env.close()
    if not np.allclose(states[1:, 0:3], run.p, rtol=0, atol=1e-6):
        raise RuntimeError(f"crazyflie video: the replay of {name} departs from the flight")
    model = env.unwrapped.model
    t = np.concatenate([[0.0], run.t])
    # the command held over each period, padded at both ends to the frame times
    u = np.vstack([run.u[:1], run.u])
    rotors = [Line(f"rotor {i + 1}", u[:, i], f"C{i}") for i in range(model.nu)]
    if name == "lqr":  # the LQR is stateless: its unsaturated command at the flown states
        ctrl: Any = run.controller
        raw = []
        for k, x in enumerate(states[:-1]):
            ctrl(x, k * run.dt)
            raw.append(ctrl.last_unsaturated)
        raw = np.vstack([raw[:1], raw])
        rotors.append(Line("rotor 1 unsaturated", raw[:, 0], "C0", ":"))
    lo, hi = float(model.u_min[0]), float(model.u_max[0])
    p = np.vstack([np.array(START)[None], run.p])
    ref = np.vstack([run.ref[:1], run.ref])
    panels = [
        Panel("rotor speed [krpm]", rotors, [(hi, "input bound"), (lo, "input bound")]),
        Panel(
            "position [m]",
            [Line(a, p[:, i], f"C{i}") for i, a in enumerate("xyz")]
            + [Line(f"{a} reference", ref[:, i], f"C{i}", "--", 1.0) for i, a in enumerate("xyz")],
        ),
    ]
    end = f", {run.end}" if run.crashed else ""
    title = f"Crazyflie step {START} -> {tuple(round(v, 2) for v in target)}: {name}{end}"
    path = opts.out / f"crazyflie_{name}.{fmt}"
    return episode_video(frames, t, panels, path, opts.period, title=title, layout="below")


def run_videos(opts: Options, fmt: str = "mp4") -> list[Path]:
    """Write ``OUT/crazyflie_<controller>.<fmt>`` for each of :data:`VIDEO_RUNS`."""
    paths = [_video(opts, name, fmt) for name in opts.bar(VIDEO_RUNS, "videos")]
    print("wrote " + ", ".join(map(str, paths)))
    return paths
