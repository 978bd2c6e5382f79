"""Videos of experiment episodes: the env's own frames next to time series (``--video``).

An episode is *replayed* for the video: the env is made again with
``render_mode="rgb_array"``, reset with the episode's seed and stepped with the inputs the
episode applied (the envs are deterministic, so the replay is the episode; the replay
checks it against the recorded states). Each video frame shows the env frame and, beside
or below it, panels of time series drawn up to the frame's time against the limits
(dashed), e.g. the joint velocities against ``dq_max`` and the proposed vs the applied
input, so a filter's modification is visible. Frames are written in real time (the
period between frames is a whole number of control periods) as MP4 (H.264 through
``imageio-ffmpeg``) or GIF (``.gif``), both in the ``viz`` extra. Running an experiment
with ``--video`` changes none of its numbers: the video is made after the experiment.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["VIDEO_FORMATS", "Line", "Panel", "episode_video", "replay", "write_video"]

#: File formats of ``--video``.
VIDEO_FORMATS = ("mp4", "gif")


@dataclass
class Line:
    """One time series of a :class:`Panel`: ``values[k]`` at ``t[k]``."""

    label: str
    values: np.ndarray
    color: str | None = None
    style: str = "-"
    width: float = 1.6


@dataclass
class Panel:
    """A panel of time series with horizontal limit lines (``(value, label)``, dashed)."""

    ylabel: str
    lines: list[Line]
    limits: Sequence[tuple[float, str]] = ()
    ylim: tuple[float, float] | None = None
    title: str = ""
    limit_color: str = "0.35"
    extra: dict[str, Any] = field(default_factory=dict)


def replay(
    env: Any, seed: int, inputs: np.ndarray, states: np.ndarray | None = None, tol: float = 1e-6
) -> tuple[list[np.ndarray], np.ndarray]:
    """Frames of an episode replayed on ``env`` (``render_mode="rgb_array"``).

    Args:
        env: the episode's env, made again with ``render_mode="rgb_array"``.
        seed: the episode's reset seed (the same initial state).
        inputs: the applied inputs, ``(T, nu)`` (physical units).
        states: the recorded raw states ``(T + 1, nx)`` to check the replay against.
        tol: largest accepted difference between replayed and recorded states.

    Returns:
        ``T + 1`` frames and the ``(T + 1, nx)`` raw states, after the reset and after
        every step.

    Raises:
        RuntimeError: the replay departs from the recorded states (a non-deterministic
            env or inputs that are not the applied ones).
    """
    env.reset(seed=seed)
    base = env.unwrapped
    frames, visited = [env.render()], [base.state]
    for k, u in enumerate(np.asarray(inputs, dtype=float)):
        if states is not None and not np.allclose(base.state, states[k], rtol=0, atol=tol):
            raise RuntimeError(
                f"replay: the replayed state departs from the recorded one at step {k} "
                f"(max difference {np.max(np.abs(base.state - states[k])):.3g})"
            )
        env.step(u)
        frames.append(env.render())
        visited.append(base.state)
    return frames, np.array(visited)


def _figure(n_panels: int, frame_shape: tuple[int, ...], layout: str) -> tuple[Any, Any, list]:
    from nmpc_gym.experiments.common import new_figure

    h, w = frame_shape[:2]
    if layout == "right":  # frame left, panels stacked on the right
        fig, _ = new_figure(1, 1, figsize=(12.0, 6.0), constrained_layout=False)
        fig.clf()
        gs = fig.add_gridspec(
            n_panels, 2, width_ratios=[w / h, 1.25], wspace=0.25, hspace=0.35,
            left=0.02, right=0.98, top=0.93, bottom=0.09,
        )  # fmt: skip
        ax_img = fig.add_subplot(gs[:, 0])
        axes = [fig.add_subplot(gs[i, 1]) for i in range(n_panels)]
    else:  # frame on top, panels side by side below
        fig, _ = new_figure(1, 1, figsize=(12.0, 9.0), constrained_layout=False)
        fig.clf()
        gs = fig.add_gridspec(
            2, n_panels, height_ratios=[h / w * 2.0, 0.9], hspace=0.2, wspace=0.25,
            left=0.07, right=0.98, top=0.95, bottom=0.07,
        )  # fmt: skip
        ax_img = fig.add_subplot(gs[0, :])
        axes = [fig.add_subplot(gs[1, i]) for i in range(n_panels)]
    ax_img.set_axis_off()
    for ax in axes[:-1] if layout == "right" else []:
        ax.tick_params(labelbottom=False)
    return fig, ax_img, axes


def episode_video(
    frames: Sequence[np.ndarray],
    t: np.ndarray,
    panels: Sequence[Panel],
    path: str | Path,
    dt: float,
    title: str = "",
    fps: float = 25.0,
    layout: str = "right",
) -> Path:
    """Write a video: ``frames[k]`` (the env at ``t[k]``) with ``panels`` drawn up to ``t[k]``.

    Args:
        frames: env frames, one per time of ``t``.
        t: times [s] of the frames and of every panel line's values.
        panels: the time-series panels.
        path: ``.mp4`` or ``.gif`` file.
        dt: control period [s] between consecutive frames of ``frames``.
        title: figure title.
        fps: target frame rate; frames are taken every ``round(1 / (fps dt))`` periods
            and written at the rate that keeps real time.
        layout: ``"right"`` (panels right of the frame) or ``"below"``.

    Returns:
        The path written.
    """
    t = np.asarray(t, dtype=float)
    if len(frames) != t.size:
        raise ValueError(f"episode_video: {len(frames)} frames for {t.size} times")
    stride = max(1, round(1.0 / (fps * dt)))
    fig, ax_img, axes = _figure(len(panels), frames[0].shape, layout)
    if title:
        fig.suptitle(title, fontsize=12)
    image = ax_img.imshow(frames[0], interpolation="antialiased")
    cursors, artists = [], []
    for ax, panel in zip(axes, panels, strict=True):
        for value, label in panel.limits:
            ax.axhline(value, color=panel.limit_color, ls="--", lw=1.0)
            ax.annotate(label, (1.0, value), xycoords=("axes fraction", "data"),
                        xytext=(-3, 2), textcoords="offset points", ha="right", va="bottom",
                        fontsize=8, color=panel.limit_color)  # fmt: skip
        drawn = []
        for line in panel.lines:
            (art,) = ax.plot([], [], line.style, color=line.color, lw=line.width, label=line.label)
            drawn.append((art, np.asarray(line.values, dtype=float)))
        artists.append(drawn)
        ax.set_xlim(float(t[0]), float(t[-1]) if t[-1] > t[0] else float(t[0]) + dt)
        if panel.ylim is not None:
            ax.set_ylim(*panel.ylim)
        else:
            vals = np.concatenate([np.asarray(li.values, dtype=float).ravel() for li in panel.lines]
                                  + [np.array([v for v, _ in panel.limits])])  # fmt: skip
            vals = vals[np.isfinite(vals)]
            lo, hi = float(vals.min()), float(vals.max())
            pad = 0.08 * (hi - lo if hi > lo else 1.0)
            ax.set_ylim(lo - pad, hi + pad)
        ax.set_ylabel(panel.ylabel)
        if panel.title:
            ax.set_title(panel.title, fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(loc="upper left", fontsize=8, framealpha=0.85)
        cursors.append(ax.axvline(float(t[0]), color="0.2", lw=0.8))
    for ax in axes if layout != "right" else axes[-1:]:
        ax.set_xlabel("time [s]")

    def render() -> Iterable[np.ndarray]:
        for k in range(0, t.size, stride):
            image.set_data(frames[k])
            for drawn, cursor in zip(artists, cursors, strict=True):
                for art, values in drawn:
                    art.set_data(t[: k + 1], values[: k + 1])
                cursor.set_xdata([t[k], t[k]])
            fig.canvas.draw()
            yield np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()

    try:
        return write_video(render(), path, fps=1.0 / (stride * dt))
    finally:
        import matplotlib.pyplot as plt

        plt.close(fig)


def write_video(frames: Iterable[np.ndarray], path: str | Path, fps: float) -> Path:
    """Write ``HxWx3`` ``uint8`` frames as MP4 (H.264, ``imageio-ffmpeg``) or GIF.

    Raises:
        ValueError: for a suffix other than ``.mp4`` / ``.gif``.
        ImportError: imageio (or imageio-ffmpeg for MP4) is missing, with the install hint.
    """
    path = Path(path)
    fmt = path.suffix.lower().lstrip(".")
    if fmt not in VIDEO_FORMATS:
        raise ValueError(f"write_video: path must end in .mp4 or .gif, got {path.name!r}")
    try:
        import imageio.v2 as imageio

        if fmt == "mp4":
            import imageio_ffmpeg  # noqa: F401
    except ImportError as exc:
        raise ImportError(
            f'--video needs imageio{" and imageio-ffmpeg" if fmt == "mp4" else ""}: '
            'pip install "nmpc_gym[viz]"'
        ) from exc
    path.parent.mkdir(parents=True, exist_ok=True)
    if fmt == "gif":  # Pillow through imageio (duration per frame in ms)
        import imageio.v3 as iio

        iio.imwrite(path, np.stack(list(frames)), extension=".gif", duration=1e3 / fps, loop=0)
        return path
    writer = imageio.get_writer(
        path, format="FFMPEG", fps=fps, codec="libx264", quality=8, pixelformat="yuv420p",
        macro_block_size=2, ffmpeg_log_level="error",
    )  # fmt: skip
    with writer:
        for frame in frames:
            if frame.shape[0] % 2 or frame.shape[1] % 2:  # yuv420p needs even sizes
                frame = frame[: frame.shape[0] // 2 * 2, : frame.shape[1] // 2 * 2]
            writer.append_data(frame)
    return path
