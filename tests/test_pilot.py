"""``nmpc-gym pilot``: the keyboard input path under SDL's dummy driver, a scripted session
recorded and replayed."""

from __future__ import annotations

import os

import numpy as np
import pytest

pygame = pytest.importorskip("pygame")


@pytest.fixture(autouse=True)
def _dummy_video(monkeypatch):
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    monkeypatch.setenv("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    yield
    pygame.display.quit()


def _key(kind, key):
    return pygame.event.Event(kind, key=key, mod=0, unicode="", scancode=0)


def test_keyboard_pilot_from_posted_events() -> None:
    from nmpc_gym.experiments.mixed_initiative.live import KeyboardPilot

    pygame.display.init()
    pygame.display.set_mode((10, 10))
    pilot = KeyboardPilot(hover_thrust=10.0, max_tilt=0.1, thrust_range=0.2, tau=0.015, dt=0.015)
    pygame.event.get()  # drain
    pygame.event.post(_key(pygame.KEYDOWN, pygame.K_UP))
    pygame.event.post(_key(pygame.KEYDOWN, pygame.K_RIGHT))
    pygame.event.post(_key(pygame.KEYDOWN, pygame.K_w))
    for _ in range(20):
        cmd = pilot.update()
    np.testing.assert_allclose(cmd, [0.1, 0.1, 12.0], rtol=1e-6)
    pygame.event.post(_key(pygame.KEYUP, pygame.K_UP))
    pygame.event.post(_key(pygame.KEYUP, pygame.K_w))
    pygame.event.post(_key(pygame.KEYDOWN, pygame.K_s))
    for _ in range(20):
        cmd = pilot.update()
    np.testing.assert_allclose(cmd, [0.1, 0.0, 8.0], atol=1e-6)
    assert not pilot.quit
    pygame.event.post(_key(pygame.KEYDOWN, pygame.K_ESCAPE))
    pilot.update()
    assert pilot.quit


@pytest.mark.slow
def test_scripted_session_recorded_and_replayed(tmp_path) -> None:
    from nmpc_gym.experiments.mixed_initiative.live import fly, load_session, replay

    def events(k):  # roll right for 20 steps, then release
        if k == 2:
            return [_key(pygame.KEYDOWN, pygame.K_RIGHT)]
        if k == 22:
            return [_key(pygame.KEYUP, pygame.K_RIGHT)]
        return []

    path = tmp_path / "session.npz"
    fly(path, assist=True, max_steps=40, codegen=True, events=events)
    s = load_session(path)
    assert len(s["t"]) == 40 and s["meta"]["assist"] and s["meta"]["crash"] == ""
    assert s["command"][21, 0] > 0.05 and s["command"][1, 0] == 0.0  # the roll command
    assert np.all((s["lam"] > 0) & (s["lam"] < 1)) and s["state"].shape == (40, 16)
    metrics = replay(path, tmp_path / "plots")
    assert metrics["steps"] == 40 and metrics["max_distance"] < 0.175
    assert (tmp_path / "plots" / "fig7_6_inputs_human.png").stat().st_size > 0
    with pytest.raises(ValueError, match="session"):
        np.savez(tmp_path / "bad.npz", x=np.zeros(3))
        load_session(tmp_path / "bad.npz")
    assert os.environ["SDL_VIDEODRIVER"] == "dummy"


def test_no_assist_fixes_lambda(tmp_path) -> None:
    from nmpc_gym.experiments.mixed_initiative.live import NO_ASSIST_LAMBDA, fly

    data = fly(None, assist=False, max_steps=5, codegen=True, events=lambda k: [])
    assert np.all(data["lam"] == NO_ASSIST_LAMBDA)
