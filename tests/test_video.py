"""``--video``: the replay reproduces the episode, videos are written, numbers do not change."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

import nmpc_gym
from nmpc_gym.experiments.video import Line, Panel, episode_video, replay, write_video

pytest.importorskip("imageio")
pytest.importorskip("imageio_ffmpeg")
pytest.importorskip("matplotlib")
gym.register_envs(nmpc_gym)


def _frames(path):
    import imageio

    with imageio.get_reader(path, format="FFMPEG") as r:
        return r.get_meta_data(), [f for f in r]


def test_replay_reproduces_the_states_and_rejects_other_inputs():
    env = gym.make("nmpc_gym/Pendubot-v0", dt=0.002, substeps=1)
    env.reset(seed=4)
    rng = np.random.default_rng(0)
    U = rng.uniform(-0.4, 0.4, size=(40, 1))
    X = [env.unwrapped.state]
    for u in U:
        *_, info = env.step(u)
        X.append(info["state"])
    render_env = gym.make("nmpc_gym/Pendubot-v0", dt=0.002, substeps=1, render_mode="rgb_array")
    frames, states = replay(render_env, 4, U, np.array(X))
    assert len(frames) == 41 and frames[0].shape == (500, 500, 3)
    np.testing.assert_array_equal(states, np.array(X))
    with pytest.raises(RuntimeError, match="departs from the recorded one at step"):
        replay(render_env, 4, U[::-1], np.array(X))


def test_episode_video_writes_real_time_mp4_and_gif(tmp_path):
    dt = 0.01
    t = dt * np.arange(41)  # 0.4 s
    frames = [np.full((120, 160, 3), int(2 * k), np.uint8) for k in range(t.size)]
    panels = [
        Panel("y", [Line("sin", np.sin(t)), Line("cos", np.cos(t), style=":")], [(1, "limit")])
    ]
    mp4 = episode_video(frames, t, panels, tmp_path / "v.mp4", dt, title="test", fps=25)
    meta, got = _frames(mp4)
    assert meta["fps"] == pytest.approx(25.0)  # every 4th period of 10 ms: real time
    assert len(got) == 11  # frames 0, 4, ..., 40
    assert got[0].shape[0] % 2 == 0 and got[0].shape[1] % 2 == 0
    gif = episode_video(frames, t, panels, tmp_path / "v.gif", dt, fps=25, layout="below")
    import imageio.v3 as iio

    assert iio.imread(gif).shape[0] == 11
    with pytest.raises(ValueError, match=r"must end in \.mp4 or \.gif"):
        write_video(iter(frames), tmp_path / "v.avi", 25)
    with pytest.raises(ValueError, match="frames for"):
        episode_video(frames[:-1], t, panels, tmp_path / "w.mp4", dt)


def test_swingup_video_does_not_change_the_numbers(tmp_path):
    from nmpc_gym.experiments.swingup import main

    common = ["--variants", "thesis-l2", "--t-max", "0.2", "--no-codegen"]
    assert main([*common, "--out", str(tmp_path / "plain")]) == 0
    assert main([*common, "--out", str(tmp_path / "video"), "--video", "--video-seed", "3"]) == 0

    def numbers(folder):
        m = json.loads((folder / "metrics.json").read_text())
        timing = ("solve_us", "loop_us", "wall_time")  # measurements, not results
        return [{k: v for k, v in s.items() if k not in timing} for s in m["variants"]]

    assert numbers(tmp_path / "plain") == numbers(tmp_path / "video")
    assert (tmp_path / "plain" / "episodes.csv").read_text().count("\n") == (
        tmp_path / "video" / "episodes.csv"
    ).read_text().count("\n")
    for name in ("thesis-l2",):
        meta, got = _frames(tmp_path / "video" / f"swingup_{name}.mp4")
        assert meta["fps"] == pytest.approx(25.0)  # a frame every 20 periods of 2 ms
        assert len(got) == 6  # 101 states over 0.2 s: every 20th (40 ms), 0..200 ms
        assert not (tmp_path / "plain" / f"swingup_{name}.mp4").exists()


@pytest.mark.slow
def test_crazyflie_video_quick(tmp_path):
    from nmpc_gym.cli import main

    assert main(["crazyflie", "lqr-vs-nmpc", "--quick", "--no-progress", "--out", str(tmp_path),
                 "--video", "gif"]) == 0  # fmt: skip
    for name in ("nmpc-clamped", "lqr"):
        assert (tmp_path / f"crazyflie_{name}.gif").stat().st_size > 10_000
