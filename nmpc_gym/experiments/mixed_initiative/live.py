"""Fly the MikroKopter yourself (beyond the thesis, its ch. 8 future work): ``nmpc-gym pilot``.

A pygame window (``render_mode="human"``) shows the arena of ch. 7 (top and side view),
the safe ball ``B`` around the moving reference and the PH index ``lambda`` as a bar.
You give the joystick command ``(phi_h, theta_h, F_z,h)`` of sec. 7.5.1 with the keyboard
(or a gamepad: left stick roll/pitch, right stick vertical thrust):

====================  ===============================================
arrow up / down       pitch forward (theta > 0: +x) / back
arrow left / right    roll left / right
W / S                 thrust up / down (around the hover thrust m g)
Esc or closing        end the session
====================  ===============================================

With assistance (default) the mixed-initiative NMPC blends your command with the
reference by ``lambda`` (7.5)-(7.8); ``--no-assist`` fixes ``lambda`` just below 1, so the
NMPC only tracks your attitude and thrust (it is the inner loop a real pilot's flight
controller would be). The session (time, command, ``nu^r``, MI command, state, ``lambda``,
torques, solve times) is written to an ``.npz`` file that
``nmpc-gym mixed-initiative replay FILE --out DIR`` plots like the simulated pilots.

The input path is :class:`KeyboardPilot`: it keeps the held keys from pygame's
``KEYDOWN`` / ``KEYUP`` events (so scripted events, ``pygame.event.post``, drive it under
``SDL_VIDEODRIVER=dummy`` exactly as a keyboard does) and low-pass filters the command.
"""

from __future__ import annotations

import argparse
import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["KeyboardPilot", "add_arguments", "fly", "load_session", "main", "replay"]

#: ``lambda`` of ``--no-assist``: the pilot-input cost only (the open interval of (7.8)).
NO_ASSIST_LAMBDA = 1.0 - 1e-6


class KeyboardPilot:
    """Keyboard / gamepad -> the joystick command ``(phi_h, theta_h, F_z,h)``.

    Args:
        hover_thrust: ``m g`` [N] (the command with no key held).
        max_tilt: roll / pitch with a key held [rad].
        thrust_range: thrust change with W / S held, as a fraction of ``hover_thrust``.
        tau: time constant of the command's low-pass filter [s].
        dt: update period [s].
        joystick: a ``pygame.joystick.Joystick`` (or ``None``).
    """

    def __init__(
        self,
        hover_thrust: float,
        max_tilt: float = 0.12,
        thrust_range: float = 0.25,
        tau: float = 0.15,
        dt: float = 0.015,
        joystick: Any = None,
    ) -> None:
        import pygame

        self.pg = pygame
        self.hover_thrust = float(hover_thrust)
        self.max_tilt = float(max_tilt)
        self.thrust_range = float(thrust_range)
        self.alpha = 1.0 - math.exp(-float(dt) / float(tau))
        self.joystick = joystick
        self.held: set[int] = set()
        self.quit = False
        self.command = np.array([0.0, 0.0, self.hover_thrust])

    def target(self) -> np.ndarray:
        """The command the held keys (and the stick) ask for, unfiltered."""
        k = self.pg
        held = self.held
        roll = (k.K_RIGHT in held) - (k.K_LEFT in held)
        pitch = (k.K_UP in held) - (k.K_DOWN in held)
        lift = (k.K_w in held) - (k.K_s in held)
        if self.joystick is not None:
            axes = [self.joystick.get_axis(i) for i in range(self.joystick.get_numaxes())]
            axes += [0.0] * (4 - len(axes))
            roll += axes[0]
            pitch -= axes[1]
            lift -= axes[3]
        roll, pitch, lift = (float(np.clip(v, -1.0, 1.0)) for v in (roll, pitch, lift))
        # body +x forward: a positive pitch tilts thrust towards +x, a positive roll
        # towards -y (Z-Y-X angles of (3.10)); "right" is -y in the North-West-Up frame
        return np.array([
            roll * self.max_tilt,
            pitch * self.max_tilt,
            self.hover_thrust * (1.0 + self.thrust_range * lift),
        ])  # fmt: skip

    def update(self, events: list[Any] | None = None) -> np.ndarray:
        """Read the events (default: ``pygame.event.get()``), return the filtered command."""
        pg = self.pg
        for ev in pg.event.get() if events is None else events:
            if ev.type == pg.QUIT:
                self.quit = True
            elif ev.type == pg.KEYDOWN:
                if ev.key == pg.K_ESCAPE:
                    self.quit = True
                self.held.add(ev.key)
            elif ev.type == pg.KEYUP:
                self.held.discard(ev.key)
        self.command = self.command + self.alpha * (self.target() - self.command)
        return self.command.copy()


def fly(
    record: str | Path | None = None,
    assist: bool = True,
    max_steps: int | None = None,
    seed: int = 0,
    codegen: bool = True,
    events: Any = None,
) -> dict[str, Any]:
    """Run a live session; returns the recording (also saved to ``record``).

    Args:
        record: ``.npz`` file of the session (``None``: not saved).
        assist: mixed-initiative blending (``False``: ``lambda`` fixed near 1).
        max_steps: end after this many steps (default: the episode, 22 s).
        seed: reset seed.
        codegen: compile the NMPC (C) or use the CasADi VM.
        events: a callable ``step -> list of pygame events`` replacing the keyboard (tests,
            scripted demos); the window's own events are read otherwise.
    """
    import gymnasium as gym

    import nmpc_gym  # noqa: F401  (registers the ids)
    from nmpc_gym.presets.mixed_initiative import MixedInitiativeParams

    params = MixedInitiativeParams()
    env = gym.make(
        "nmpc_gym/MikroKopterMixedInitiative-v0", render_mode="human", params=params,
        codegen=codegen,
    )  # fmt: skip
    mi = env.get_wrapper_attr("mi")
    if not assist:
        mi.fixed_lambda = NO_ASSIST_LAMBDA
    base = env.unwrapped
    p = base.model.params
    _, info = env.reset(seed=seed)
    pg = __import__("pygame")
    joystick = None
    if events is None:
        pg.joystick.init()
        if pg.joystick.get_count() > 0:
            joystick = pg.joystick.Joystick(0)
    pilot = KeyboardPilot(p.m * p.g, dt=base.dt, joystick=joystick)
    n = max_steps if max_steps is not None else len(base.reference_samples) - 1
    keys = ("t", "command", "nu_ref", "nu_cmd", "state", "ref", "lam", "dist", "u", "time_us",
            "cpu_us", "clear")  # fmt: skip
    rec: dict[str, list[Any]] = {k: [] for k in keys}
    status: list[str] = []
    crash = ""
    for k in range(n):
        cmd = pilot.update(None if events is None else events(k))
        if pilot.quit:
            break
        base.hud_text = f"lambda {mi.lam:.2f}" + ("" if assist else " (no assist)")
        base.hud_lambda = mi.lam
        _, _, term, trunc, info = env.step(cmd.astype(np.float32))
        s = mi.last
        for key, val in (
            ("t", info["time"]), ("command", info["pilot_command"]), ("nu_ref", s.nu_ref),
            ("nu_cmd", s.nu_cmd), ("state", info["state"]), ("ref", info["reference"]),
            ("lam", s.lam), ("dist", info["distance_to_reference"]), ("u", s.u),
            ("time_us", s.time_us), ("cpu_us", s.cpu_us),
            ("clear", min(info["min_clearance"], info["step_min_clearance"])),
        ):  # fmt: skip
            rec[key].append(val)
        status.append(s.status)
        if term or trunc:
            crash = info.get("crash", "")
            break
    env.close()
    data = {k: np.asarray(v, dtype=float) for k, v in rec.items()}
    meta = {"assist": assist, "seed": seed, "crash": crash, "status": status, "r": params.r,
            "dt": base.dt, "pilot": "human" if assist else "human (no assist)"}  # fmt: skip
    if record is not None:
        path = Path(record)
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, meta=json.dumps(meta), **data)
    return {"meta": meta, **data}


def load_session(path: str | Path) -> dict[str, Any]:
    """A session file of :func:`fly`.

    Raises:
        ValueError: not a session file (a missing array or metadata).
    """
    with np.load(Path(path), allow_pickle=False) as z:
        try:
            meta = json.loads(str(z["meta"]))
            data = {k: z[k] for k in ("t", "command", "nu_ref", "nu_cmd", "state", "ref", "lam",
                                      "dist", "u", "time_us", "cpu_us", "clear")}  # fmt: skip
        except KeyError as exc:
            raise ValueError(f"{path}: not an nmpc-gym pilot session ({exc})") from exc
    if len(data["t"]) == 0:
        raise ValueError(f"{path}: the session has no steps")
    return {"meta": meta, **data}


def replay(path: str | Path, out: str | Path) -> dict[str, Any]:
    """Plot a recorded session (Figs. 7.5-7.8 of one run) and write its metrics to ``out``."""
    from nmpc_gym.experiments.common import output_dir, write_json
    from nmpc_gym.experiments.mixed_initiative import pilots
    from nmpc_gym.experiments.mixed_initiative.harness import Options, Run

    s = load_session(path)
    meta = s["meta"]
    x = s["state"]
    name = "human"
    run = Run(
        name, int(meta["seed"]), 10, s["t"], x[:, 0:3], s["ref"], s["lam"], s["dist"],
        s["nu_ref"], s["nu_cmd"], x[:, 12:16], s["u"], s["time_us"], s["cpu_us"],
        list(meta["status"]), s["clear"], str(meta["crash"]), {},
    )  # fmt: skip
    r = float(meta["r"])
    run.metrics = {
        "assist": meta["assist"], "steps": len(run.t), "crash": run.crash,
        "max_distance": float(run.dist.max()),
        "time_outside_ball": float(np.sum(run.dist > r) * float(meta["dt"])),
        "mean_lambda": float(run.lam.mean()), "min_clearance": float(run.min_clearance.min()),
        "solve_median_us": float(np.median(run.time_us)),
        "solve_p99_us": float(np.percentile(run.time_us, 99)),
    }  # fmt: skip
    opts = Options(output_dir(out), False, True, False, None)
    runs = {name: [run]}
    pilots.fig_trajectories(opts, runs)
    pilots.fig_distance_lambda(opts, runs)
    pilots.fig_inputs(opts, runs)
    pilots.fig_rotors(opts, runs)
    write_json(Path(out) / "replay.json", {"file": str(path), "metrics": run.metrics})
    print(json.dumps(run.metrics, indent=1))
    return run.metrics


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``nmpc-gym pilot``."""
    p.description = __doc__.split("\n\n")[0] if __doc__ else None
    p.add_argument("--no-assist", action="store_true", help="no blending: lambda fixed near 1")
    p.add_argument("--record", default="pilot_session.npz", help="session file (%(default)s)")
    p.add_argument("--steps", type=int, default=None, help="end after N steps (default: 22 s)")
    p.add_argument("--seed", type=int, default=0, help="reset seed of the episode")
    p.add_argument("--no-codegen", action="store_true", help="CasADi VM instead of compiled C")


def main(args: argparse.Namespace) -> int:
    """``nmpc-gym pilot``."""
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    data = fly(args.record, assist=not args.no_assist, max_steps=args.steps, seed=args.seed,
               codegen=not args.no_codegen)  # fmt: skip
    n = len(data["t"])
    print(f"{n} steps recorded to {args.record}; plot them with "
          f"`nmpc-gym mixed-initiative replay {args.record} --out DIR`")  # fmt: skip
    return 0
