"""Minimal rendering for the environments: numpy rasterisation plus an optional window.

``render_mode="rgb_array"`` needs nothing beyond numpy: :class:`Canvas` draws thick
lines, circles, rectangles and crosses straight into an ``HxWx3`` ``uint8`` array
(no anti-aliasing; fast enough for videos: about a millisecond per frame).
``render_mode="human"`` shows those frames in a pygame window (:class:`Window`);
pygame is the optional extra ``viz`` and imported only when a window opens, quietly:
no support prompt, and only its display module is initialised (``pygame.init()`` would
also open the audio mixer, which prints ALSA / ``XDG_RUNTIME_DIR`` errors on a headless
machine, e.g. in ``gymnasium.utils.env_checker.check_env``, which makes every render
mode once).
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Sequence

import numpy as np

__all__ = ["Canvas", "Viewport", "Window", "nice_length", "text_size"]

Color = tuple[int, int, int]

# 5 x 7 bitmap font (rows top to bottom, "#" = ink): digits, lower-case letters (upper case
# is drawn in lower case) and the punctuation labels need. Enough for time stamps, units
# and view labels without a font library.
_GLYPHS: dict[str, str] = {
    "0": ".###. #...# #..## #.#.# ##..# #...# .###.",
    "1": "..#.. .##.. ..#.. ..#.. ..#.. ..#.. .###.",
    "2": ".###. #...# ....# ...#. ..#.. .#... #####",
    "3": "##### ...#. ..#.. ...#. ....# #...# .###.",
    "4": "...#. ..##. .#.#. #..#. ##### ...#. ...#.",
    "5": "##### #.... ####. ....# ....# #...# .###.",
    "6": "..##. .#... #.... ####. #...# #...# .###.",
    "7": "##### ....# ...#. ..#.. .#... .#... .#...",
    "8": ".###. #...# #...# .###. #...# #...# .###.",
    "9": ".###. #...# #...# .#### ....# ...#. .##..",
    "a": "..... ..... .###. ....# .#### #...# .####",
    "b": "#.... #.... #.##. ##..# #...# #...# ####.",
    "c": "..... ..... .###. #.... #.... #...# .###.",
    "d": "....# ....# .##.# #..## #...# #...# .####",
    "e": "..... ..... .###. #...# ##### #.... .###.",
    "f": "..##. .#..# .#... ###.. .#... .#... .#...",
    "g": "..... ..... .#### #...# .#### ....# ####.",
    "h": "#.... #.... #.##. ##..# #...# #...# #...#",
    "i": "..#.. ..... .##.. ..#.. ..#.. ..#.. .###.",
    "j": "...#. ..... ..##. ...#. ...#. #..#. .##..",
    "k": "#.... #.... #..#. #.#.. ##... #.#.. #..#.",
    "l": ".##.. ..#.. ..#.. ..#.. ..#.. ..#.. .###.",
    "m": "..... ..... ##.#. #.#.# #.#.# #...# #...#",
    "n": "..... ..... #.##. ##..# #...# #...# #...#",
    "o": "..... ..... .###. #...# #...# #...# .###.",
    "p": "..... ####. #...# #...# ####. #.... #....",
    "q": "..... .#### #...# #...# .#### ....# ....#",
    "r": "..... ..... #.##. ##..# #.... #.... #....",
    "s": "..... ..... .###. #.... .###. ....# ####.",
    "t": ".#... .#... ###.. .#... .#... .#..# ..##.",
    "u": "..... ..... #...# #...# #...# #..## .##.#",
    "v": "..... ..... #...# #...# #...# .#.#. ..#..",
    "w": "..... ..... #...# #...# #.#.# #.#.# .#.#.",
    "x": "..... ..... #...# .#.#. ..#.. .#.#. #...#",
    "y": "..... ..... #...# #...# .#### ....# ####.",
    "z": "..... ..... ##### ...#. ..#.. .#... #####",
    " ": "..... ..... ..... ..... ..... ..... .....",
    ".": "..... ..... ..... ..... ..... .##.. .##..",
    ",": "..... ..... ..... ..... .##.. ..#.. .#...",
    ":": "..... .##.. .##.. ..... .##.. .##.. .....",
    "=": "..... ..... ##### ..... ##### ..... .....",
    "+": "..... ..#.. ..#.. ##### ..#.. ..#.. .....",
    "-": "..... ..... ..... ##### ..... ..... .....",
    "(": "...#. ..#.. .#... .#... .#... ..#.. ...#.",
    ")": ".#... ..#.. ...#. ...#. ...#. ..#.. .#...",
    "/": "..... ....# ...#. ..#.. .#... #.... .....",
    "%": "##... ##..# ...#. ..#.. .#... #..## ...##",
    "_": "..... ..... ..... ..... ..... ..... #####",
    "|": "..#.. ..#.. ..#.. ..#.. ..#.. ..#.. ..#..",
    "?": ".###. #...# ....# ...#. ..#.. ..... ..#..",
}
_GLYPH_MASKS = {
    ch: np.array([[c == "#" for c in row] for row in rows.split()], dtype=bool)
    for ch, rows in _GLYPHS.items()
}
#: glyph cell (width incl. one column of spacing, height) in font pixels
GLYPH_W, GLYPH_H = 6, 7


def text_size(text: str, scale: int = 2) -> tuple[int, int]:
    """``(width, height)`` in pixels of :meth:`Canvas.text` for ``text`` at ``scale``."""
    return max(len(text) * GLYPH_W - 1, 0) * scale, GLYPH_H * scale


class Canvas:
    """An RGB image with a few filled primitives, in pixel coordinates.

    Pixel coordinates are ``(col, row)`` floats, ``(0, 0)`` the top-left corner.

    Args:
        width, height: image size [px].
        background: fill colour.
    """

    def __init__(self, width: int, height: int, background: Color = (255, 255, 255)) -> None:
        self.width = int(width)
        self.height = int(height)
        self.image = np.empty((self.height, self.width, 3), dtype=np.uint8)
        self.image[...] = background

    # -------------------------------------------------------------- helpers
    def _box(
        self, xmin: float, xmax: float, ymin: float, ymax: float
    ) -> tuple[int, int, int, int] | None:
        c0 = max(int(np.floor(xmin)), 0)
        c1 = min(int(np.ceil(xmax)) + 1, self.width)
        r0 = max(int(np.floor(ymin)), 0)
        r1 = min(int(np.ceil(ymax)) + 1, self.height)
        if c0 >= c1 or r0 >= r1:
            return None
        return c0, c1, r0, r1

    def _paint(self, box: tuple[int, int, int, int], mask: np.ndarray, color: Color) -> None:
        c0, c1, r0, r1 = box
        self.image[r0:r1, c0:c1][mask] = color

    # -------------------------------------------------------------- primitives
    def line(
        self, p0: Sequence[float], p1: Sequence[float], color: Color, width: float = 1.0
    ) -> None:
        """A segment with round caps, ``width`` pixels thick."""
        (x0, y0), (x1, y1) = (float(p0[0]), float(p0[1])), (float(p1[0]), float(p1[1]))
        if not all(np.isfinite((x0, y0, x1, y1))):
            return
        r = max(width, 1.0) / 2.0
        box = self._box(min(x0, x1) - r, max(x0, x1) + r, min(y0, y1) - r, max(y0, y1) + r)
        if box is None:
            return
        c0, c1, r0, r1 = box
        cols = np.arange(c0, c1, dtype=np.float64)[None, :] + 0.5
        rows = np.arange(r0, r1, dtype=np.float64)[:, None] + 0.5
        dx, dy = x1 - x0, y1 - y0
        L2 = dx * dx + dy * dy
        if L2 == 0.0:
            t = 0.0
        else:
            t = np.clip(((cols - x0) * dx + (rows - y0) * dy) / L2, 0.0, 1.0)
        ex = cols - (x0 + t * dx)
        ey = rows - (y0 + t * dy)
        self._paint(box, ex * ex + ey * ey <= r * r, color)

    def polyline(self, points: Sequence[Sequence[float]], color: Color, width: float = 1.0) -> None:
        """Consecutive segments through ``points``."""
        for a, b in itertools.pairwise(points):
            self.line(a, b, color, width)

    def dashed_line(
        self,
        p0: Sequence[float],
        p1: Sequence[float],
        color: Color,
        width: float = 1.0,
        dash: float = 8.0,
    ) -> None:
        """A dashed segment (dashes and gaps ``dash`` pixels long)."""
        a, b = np.asarray(p0, dtype=float), np.asarray(p1, dtype=float)
        n = max(int(np.linalg.norm(b - a) / dash), 1)
        for k in range(0, n, 2):
            self.line(a + (b - a) * k / n, a + (b - a) * min(k + 1, n) / n, color, width)

    def circle(
        self, center: Sequence[float], radius: float, color: Color, width: float | None = None
    ) -> None:
        """A filled disc (``width=None``) or a ring ``width`` pixels thick."""
        cx, cy = float(center[0]), float(center[1])
        if not (np.isfinite(cx) and np.isfinite(cy)):
            return
        outer = radius + (width / 2.0 if width else 0.0)
        box = self._box(cx - outer, cx + outer, cy - outer, cy + outer)
        if box is None:
            return
        c0, c1, r0, r1 = box
        cols = np.arange(c0, c1, dtype=np.float64)[None, :] + 0.5 - cx
        rows = np.arange(r0, r1, dtype=np.float64)[:, None] + 0.5 - cy
        d2 = cols * cols + rows * rows
        if width is None:
            mask = d2 <= radius * radius
        else:
            inner = max(radius - width / 2.0, 0.0)
            mask = (d2 <= outer * outer) & (d2 >= inner * inner)
        self._paint(box, mask, color)

    def rect(
        self, x0: float, y0: float, x1: float, y1: float, color: Color, width: float | None = None
    ) -> None:
        """An axis-aligned rectangle, filled (``width=None``) or outlined."""
        xa, xb = sorted((float(x0), float(x1)))
        ya, yb = sorted((float(y0), float(y1)))
        if width is None:
            box = self._box(xa, xb - 1, ya, yb - 1)
            if box is not None:
                c0, c1, r0, r1 = box
                self.image[r0:r1, c0:c1] = color
            return
        for a, b in (
            ((xa, ya), (xb, ya)),
            ((xb, ya), (xb, yb)),
            ((xb, yb), (xa, yb)),
            ((xa, yb), (xa, ya)),
        ):
            self.line(a, b, color, width)

    def cross(self, center: Sequence[float], size: float, color: Color, width: float = 2.0) -> None:
        """An ``x``-shaped marker of half-size ``size`` pixels."""
        cx, cy = float(center[0]), float(center[1])
        self.line((cx - size, cy - size), (cx + size, cy + size), color, width)
        self.line((cx - size, cy + size), (cx + size, cy - size), color, width)

    def text(
        self,
        pos: Sequence[float],
        text: str,
        color: Color = (30, 30, 30),
        scale: int = 2,
        anchor: str = "left",
        background: Color | None = None,
    ) -> None:
        """``text`` in the built-in 5x7 bitmap font, ``scale`` pixels per font pixel.

        ``pos`` is the top-left corner (``anchor="left"``), the top centre (``"center"``)
        or the top-right corner (``"right"``); upper case is drawn in lower case and
        characters outside the font as ``?``. ``background`` fills the text's box first
        (one font pixel of padding), so labels stay legible over drawings.
        """
        scale = max(int(scale), 1)
        w, h = text_size(text, scale)
        x0 = float(pos[0]) - {"left": 0.0, "center": w / 2.0, "right": float(w)}[anchor]
        x0, y0 = round(x0), round(float(pos[1]))
        if background is not None:
            self.rect(x0 - scale, y0 - scale, x0 + w + scale, y0 + h + scale, background)
        for i, ch in enumerate(text.lower()):
            mask = _GLYPH_MASKS.get(ch, _GLYPH_MASKS["?"])
            if ch == " ":
                continue
            big = np.kron(mask, np.ones((scale, scale), dtype=bool))
            c0, r0 = x0 + i * GLYPH_W * scale, y0
            box = self._box(c0, c0 + big.shape[1] - 1, r0, r0 + big.shape[0] - 1)
            if box is None:
                continue
            bc0, bc1, br0, br1 = box
            self._paint(box, big[br0 - r0 : br1 - r0, bc0 - c0 : bc1 - c0], color)

    def scale_bar(
        self,
        start: Sequence[float],
        length_px: float,
        label: str,
        color: Color = (30, 30, 30),
        scale: int = 2,
    ) -> None:
        """A horizontal scale bar from ``start`` (left end, pixels) with end ticks and
        ``label`` centred above it."""
        x, y = float(start[0]), float(start[1])
        self.line((x, y), (x + length_px, y), color, width=2)
        for xe in (x, x + length_px):
            self.line((xe, y - 4), (xe, y + 4), color, width=2)
        self.text((x + length_px / 2.0, y - 6 - GLYPH_H * scale), label, color, scale, "center")


def nice_length(span: float, fraction: float = 0.2) -> float:
    """A round length (1, 2 or 5 times a power of ten) near ``fraction * span``, for a
    scale bar."""
    target = max(float(span) * fraction, 1e-12)
    exp = np.floor(np.log10(target))
    for m in (5.0, 2.0, 1.0):
        if m * 10**exp <= target:
            return float(m * 10**exp)
    return float(10**exp)


class Viewport:
    """Maps world coordinates (``u`` right, ``v`` up) into a pixel rectangle, equal scale.

    Args:
        u_range, v_range: world intervals that must be visible.
        rect: ``(col0, row0, width, height)`` of the target pixel rectangle.
        margin: extra border as a fraction of the larger span.
    """

    def __init__(
        self,
        u_range: tuple[float, float],
        v_range: tuple[float, float],
        rect: tuple[int, int, int, int],
        margin: float = 0.05,
    ) -> None:
        c0, r0, w, h = rect
        du = u_range[1] - u_range[0]
        dv = v_range[1] - v_range[0]
        span = max(du, dv) * (1.0 + 2.0 * margin)
        self.scale = min(w, h) / span  # px per world unit
        self.uc = 0.5 * (u_range[0] + u_range[1])
        self.vc = 0.5 * (v_range[0] + v_range[1])
        self.cc = c0 + 0.5 * w
        self.rc = r0 + 0.5 * h

    def __call__(self, u: float, v: float) -> tuple[float, float]:
        """Pixel ``(col, row)`` of the world point ``(u, v)``."""
        return self.cc + (u - self.uc) * self.scale, self.rc - (v - self.vc) * self.scale


class Window:
    """A pygame window that shows ``HxWx3`` frames (``render_mode="human"``).

    On a machine without a display (neither ``DISPLAY`` nor ``WAYLAND_DISPLAY`` set) the
    window is SDL's off-screen one: nothing is shown and nothing is printed.

    Raises:
        gymnasium.error.DependencyNotInstalled: pygame is missing.
        RuntimeError: no display is available.
    """

    def __init__(self, title: str, width: int, height: int) -> None:
        try:
            os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
            import pygame
        except ImportError as exc:
            from gymnasium.error import DependencyNotInstalled

            raise DependencyNotInstalled(
                'pygame is not installed; render_mode="human" needs it: '
                'pip install "nmpc_gym[viz]" (render_mode="rgb_array" works without it)'
            ) from exc
        self._pg = pygame
        # Without an X11 or Wayland display SDL probes its drivers and prints an
        # XDG_RUNTIME_DIR error before falling back to its off-screen driver: choose that
        # driver directly (for this initialisation only; an explicit SDL_VIDEODRIVER wins).
        headless = not any(os.environ.get(k) for k in ("DISPLAY", "WAYLAND_DISPLAY"))
        driver_set = "SDL_VIDEODRIVER" in os.environ
        if headless and not driver_set:
            os.environ["SDL_VIDEODRIVER"] = "offscreen"
        try:  # the display only: pygame.init() would open the audio mixer as well
            pygame.display.init()
            self.screen = pygame.display.set_mode((int(width), int(height)))
        except pygame.error as exc:
            raise RuntimeError(
                f'render_mode="human" needs a display ({exc}); use render_mode="rgb_array", '
                "or set SDL_VIDEODRIVER=dummy for a headless window"
            ) from exc
        finally:
            if headless and not driver_set:
                del os.environ["SDL_VIDEODRIVER"]
        pygame.display.set_caption(title)
        self.clock = pygame.time.Clock()

    def show(self, frame: np.ndarray, fps: float) -> None:
        """Blit ``frame`` and wait to keep ``fps`` frames per second."""
        pg = self._pg
        pg.event.pump()
        surface = pg.surfarray.make_surface(np.ascontiguousarray(frame.swapaxes(0, 1)))
        self.screen.blit(surface, (0, 0))
        pg.display.flip()
        self.clock.tick(fps)

    def close(self) -> None:
        self._pg.display.quit()
