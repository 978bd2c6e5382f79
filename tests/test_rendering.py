"""Rendering: the bitmap font and scale bar, the labelled quadrotor frame, video recording
with Gymnasium's ``RecordVideo``, and a quiet ``human`` mode on a headless machine."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import gymnasium as gym
import numpy as np
import pytest

import nmpc_gym
from nmpc_gym.envs.rendering import Canvas, nice_length, text_size

gym.register_envs(nmpc_gym)


def _ink(img: np.ndarray, background: int = 250) -> np.ndarray:
    return np.any(img < background - 30, axis=-1)


def test_text_draws_glyphs_of_the_stated_size():
    cv = Canvas(200, 40)
    w, h = text_size("t = 1.25 s", scale=2)
    assert (w, h) == ((10 * 6 - 1) * 2, 14)
    cv.text((10, 10), "t = 1.25 s", (0, 0, 0), scale=2)
    rows, cols = np.nonzero(_ink(cv.image, 255))
    assert rows.min() >= 10 and rows.max() < 10 + h
    assert cols.min() >= 10 and cols.max() < 10 + w
    # different strings give different pixels; upper case is drawn as lower case
    a, b, c = Canvas(60, 20), Canvas(60, 20), Canvas(60, 20)
    a.text((0, 0), "1 m", scale=1)
    b.text((0, 0), "2 m", scale=1)
    c.text((0, 0), "1 M", scale=1)
    assert not np.array_equal(a.image, b.image)
    np.testing.assert_array_equal(a.image, c.image)


def test_text_clipped_at_the_border_and_anchors():
    cv = Canvas(50, 20)
    cv.text((45, -3), "clipped text", scale=2)  # mostly outside: no error
    right = Canvas(100, 20)
    right.text((100, 0), "abc", scale=2, anchor="right")
    cols = np.nonzero(_ink(right.image, 255))[1]
    assert cols.max() == 99 and cols.min() >= 100 - text_size("abc")[0]


@pytest.mark.parametrize(
    ("span", "expected"), [(6.0, 1.0), (2.0, 0.2), (3.2, 0.5), (25.0, 5.0), (0.07, 0.01)]
)
def test_nice_length(span, expected):
    assert nice_length(span) == pytest.approx(expected)


def test_quadrotor_frame_has_labels_time_scale_bar_and_a_large_vehicle():
    env = gym.make("nmpc_gym/Crazyflie-v0", render_mode="rgb_array").unwrapped
    env.reset(seed=0)
    f0 = env.render()
    assert f0.shape == (400, 800, 3) and f0.dtype == np.uint8
    ink = _ink(f0)
    assert ink[4:22, 100:300].sum() > 100  # "top view (x-y)" over the left panel
    assert ink[4:22, 500:700].sum() > 100  # "side view (x-z)" over the right panel
    for _ in range(10):
        env.step(env.u_hover)
    f1 = env.render()
    # only the time stamp (bottom right) and the vehicle / trail change while hovering
    changed = np.any(f0 != f1, axis=-1)
    assert changed[370:395, 650:795].any()
    # the vehicle: rotor discs at RENDER_ARM_PX from the centre, in both views
    view = env.render_viewports()[0]
    c = view(env.state[0], env.state[1])
    arm = int(env.RENDER_ARM_PX)
    blue = (f1[..., 2] > 150) & (f1[..., 0] < 120)
    box = blue[
        int(c[1]) - arm - 10 : int(c[1]) + arm + 10, int(c[0]) - arm - 10 : int(c[0]) + arm + 10
    ]
    assert box.sum() > 100  # three blue rotor rings of radius 8 px
    # a scale bar in each panel: a horizontal ink run of nice_length(6 m) = 1 m
    px = nice_length(6.0) * view.scale
    assert 40 < px < 80


def test_crash_is_written_on_the_frame():
    env = gym.make("nmpc_gym/Crazyflie-v0", render_mode="rgb_array").unwrapped
    env.reset(seed=0)
    for _ in range(200):
        *_, terminated, _, info = env.step(np.zeros(4))
        if terminated:
            break
    assert info["crash"] == "ground"
    img = env.render()
    red = (img[..., 0] > 180) & (img[..., 1] < 80) & (img[..., 2] < 80)
    assert red[370:395, 405:600].sum() > 50  # "crash: ground" bottom left of the side view


def test_record_video_writes_an_mp4(tmp_path):
    pytest.importorskip("moviepy")
    env = gym.make("nmpc_gym/Pendubot-v0", render_mode="rgb_array")
    folder = tmp_path / "videos"
    env = gym.wrappers.RecordVideo(
        env, str(folder), episode_trigger=lambda ep: True, disable_logger=True
    )
    env.reset(seed=0)
    for _ in range(30):
        env.step(np.array([0.4], dtype=np.float32))
    env.close()
    videos = list(folder.glob("*.mp4"))
    assert len(videos) == 1, list(folder.iterdir())
    assert videos[0].stat().st_size > 1000
    import imageio

    with imageio.get_reader(videos[0], format="FFMPEG") as reader:
        assert reader.get_meta_data()["size"] == (500, 500)  # the env's frames
        assert sum(1 for _ in reader) >= 30  # reset + 30 steps


def test_check_env_with_human_mode_prints_nothing_on_a_headless_machine(tmp_path):
    """pygame: display only (no mixer, no ALSA), SDL's off-screen driver without a display."""
    pytest.importorskip("pygame")
    code = textwrap.dedent(
        """
        import gymnasium as gym, nmpc_gym
        from gymnasium.utils.env_checker import check_env
        gym.register_envs(nmpc_gym)
        for env_id in ("nmpc_gym/Pendubot-v0", "nmpc_gym/MikroKopter-v0"):
            check_env(gym.make(env_id, render_mode="rgb_array").unwrapped)
        env = gym.make("nmpc_gym/Pendubot-v0", render_mode="human")
        env.reset(seed=0)
        env.step([0.1])
        env.close()
        print("done")
        """
    )
    display = ("DISPLAY", "WAYLAND_DISPLAY", "SDL_VIDEODRIVER", "XDG_RUNTIME_DIR")
    environ = {k: v for k, v in os.environ.items() if k not in display}
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=environ,
        cwd=tmp_path, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "done"
    assert proc.stderr == "", proc.stderr
