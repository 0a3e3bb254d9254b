r"""Pictures of the cart-pole and the walker as RGB arrays, for the envs' ``render_mode="rgb_array"``.

A small numpy rasteriser, kept apart from the physics: a :class:`Canvas` maps world
coordinates (metres, ``y`` up) to pixels and fills discs, boxes and thick segments (the points
within half the thickness of the segment), with no dependency beyond numpy. A frame is a
``(height, width, 3)`` ``uint8`` array, as Gymnasium's ``rgb_array`` mode expects.

* :func:`draw_cartpole`: the cart on its track at ``x``, the pole at ``theta`` from upright
  (tip at ``(x + L sin theta, L cos theta)``), the track's ends at ``+-track_limit``;
* :func:`draw_walker`: the simplest walker in a frame that follows its stance foot, the slope
  tilted down by ``gamma``; the hip at ``(-sin theta, cos theta)`` and the swing foot at
  ``hip + (sin(theta - phi), -cos(theta - phi))`` in slope coordinates, legs of length 1.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from ..cartpole import TRACK

WIDTH, HEIGHT = 600, 400
BACKGROUND = (255, 255, 255)
CART = (40, 40, 40)
POLE = (202, 152, 101)
AXLE = (129, 132, 203)
GROUND = (0, 0, 0)
STANCE = (60, 90, 170)
SWING = (200, 80, 60)


def _check_size(width: object, height: object) -> None:
    for name, pixels, usual in (("width", width, WIDTH), ("height", height, HEIGHT)):
        if isinstance(pixels, bool) or not isinstance(pixels, (int, np.integer)) or pixels < 1:
            raise ValueError(f"`{name}` must be a whole number of pixels >= 1, such as {usual}, got {pixels!r}")


class Canvas:
    """An RGB image over the world rectangle ``x_range x y_range`` (``y`` up, equal scales).

    Args:
        x_range: ``(x_min, x_max)`` shown across the width (m).
        y_min: the world ``y`` at the image's bottom; the top follows from the aspect ratio.
        width: the image's width in pixels.
        height: the image's height in pixels.
    """

    def __init__(self, x_range: tuple[float, float], y_min: float, width: int = WIDTH, height: int = HEIGHT) -> None:
        _check_size(width, height)
        self.x_min, x_max = x_range
        self.scale = width / (x_max - self.x_min)  # pixels per metre
        self.y_min = y_min
        self.image = np.empty((height, width, 3), dtype=np.uint8)
        self.image[:] = BACKGROUND
        # pixel centres in world coordinates
        self._x = self.x_min + (np.arange(width) + 0.5) / self.scale
        self._y = y_min + (height - 1 - np.arange(height) + 0.5) / self.scale

    def _window(self, x0: float, x1: float, y0: float, y1: float):
        """The pixel index ranges whose centres can lie in ``[x0, x1] x [y0, y1]``, and their world coordinates."""
        cols = np.flatnonzero((self._x >= x0) & (self._x <= x1))
        rows = np.flatnonzero((self._y >= y0) & (self._y <= y1))
        if cols.size == 0 or rows.size == 0:
            return None
        c, r = slice(cols[0], cols[-1] + 1), slice(rows[0], rows[-1] + 1)
        return r, c, self._x[c][None, :], self._y[r][:, None]

    def _fill(self, window, inside: np.ndarray, color: tuple[int, int, int]) -> None:
        r, c = window[0], window[1]
        self.image[r, c][inside] = color

    def segment(self, a: tuple[float, float], b: tuple[float, float], thickness: float,
                color: tuple[int, int, int]) -> None:
        """Points within ``thickness / 2`` of the segment ``a b`` (rounded ends)."""
        h = thickness / 2
        window = self._window(min(a[0], b[0]) - h, max(a[0], b[0]) + h, min(a[1], b[1]) - h, max(a[1], b[1]) + h)
        if window is None:
            return
        _, _, x, y = window
        dx, dy = b[0] - a[0], b[1] - a[1]
        length2 = dx * dx + dy * dy
        t = np.zeros_like(x * y) if length2 == 0 else np.clip(((x - a[0]) * dx + (y - a[1]) * dy) / length2, 0, 1)
        inside = (x - a[0] - t * dx) ** 2 + (y - a[1] - t * dy) ** 2 <= h * h
        self._fill(window, inside, color)

    def disc(self, centre: tuple[float, float], radius: float, color: tuple[int, int, int]) -> None:
        self.segment(centre, centre, 2 * radius, color)

    def box(self, centre: tuple[float, float], half_width: float, half_height: float,
            color: tuple[int, int, int]) -> None:
        window = self._window(centre[0] - half_width, centre[0] + half_width,
                              centre[1] - half_height, centre[1] + half_height)
        if window is not None:
            _, _, x, y = window
            self._fill(window, np.ones(np.broadcast_shapes(x.shape, y.shape), dtype=bool), color)


def draw_cartpole(x: float, theta: float, *, pole_length: float, track_limit: float = TRACK,
                  width: int = WIDTH, height: int = HEIGHT) -> np.ndarray:
    """The cart-pole at cart position ``x`` (m) and pole angle ``theta`` (rad from upright).

    The view spans ``+-(track_limit + 0.6)`` m across; a cart beyond it is drawn cut off at the edge.

    Args:
        x: the cart's position (m).
        theta: the pole's angle from upright (rad).
        pole_length: the drawn pole's length ``L`` (m): the point-mass pole's ``l``, twice a rod's half-length.
        track_limit: where the track's end marks are drawn (m).
        width: the image's width in pixels.
        height: the image's height in pixels.

    Returns:
        ``(height, width, 3)`` uint8.
    """
    _check_size(width, height)  # before the aspect ratio divides by the width
    half = track_limit + 0.6
    canvas = Canvas((-half, half), -0.4 * (2 * half) * height / width, width, height)
    canvas.segment((-half, 0.0), (half, 0.0), 0.01, GROUND)
    for end in (-track_limit, track_limit):
        canvas.segment((end, -0.1), (end, 0.1), 0.02, GROUND)
    if not (math.isfinite(x) and math.isfinite(theta)):
        return canvas.image  # a diverged state: the empty track
    canvas.box((x, 0.0), 0.25, 0.15, CART)
    tip = (x + pole_length * math.sin(theta), pole_length * math.cos(theta))
    canvas.segment((x, 0.0), tip, 0.08, POLE)
    canvas.disc((x, 0.0), 0.04, AXLE)
    return canvas.image


def draw_walker(theta: float, phi: float, *, gamma: float, width: int = WIDTH, height: int = HEIGHT) -> np.ndarray:
    """The simplest walker with stance angle ``theta`` and inter-leg angle ``phi`` (rad), on slope ``gamma``.

    The stance foot is at the origin, the legs have length 1, and the slope runs down to the
    right at ``gamma``; the stance leg is blue, the swing leg red.

    Args:
        theta: the stance leg's angle from the slope's normal (rad).
        phi: the angle between the legs (rad).
        gamma: the slope (rad).
        width: the image's width in pixels.
        height: the image's height in pixels.

    Returns:
        ``(height, width, 3)`` uint8.
    """
    canvas = Canvas((-1.5, 1.5), -0.6, width, height)
    c, s = math.cos(gamma), math.sin(gamma)

    def world(u: float, v: float) -> tuple[float, float]:  # slope coordinates -> the picture's
        return (c * u + s * v, -s * u + c * v)

    canvas.segment(world(-3.0, 0.0), world(3.0, 0.0), 0.015, GROUND)
    if not (math.isfinite(theta) and math.isfinite(phi)):
        return canvas.image
    hip = (-math.sin(theta), math.cos(theta))
    swing = (hip[0] + math.sin(theta - phi), hip[1] - math.cos(theta - phi))
    canvas.segment(world(*hip), world(*swing), 0.04, SWING)
    canvas.segment(world(0.0, 0.0), world(*hip), 0.04, STANCE)
    canvas.disc(world(*hip), 0.06, CART)
    return canvas.image


RENDER_MODES = ("rgb_array",)


def check_render_mode(render_mode: object) -> str | None:
    """``render_mode`` must be None or ``"rgb_array"`` (Gymnasium conventions)."""
    if render_mode is not None and render_mode not in RENDER_MODES:
        raise ValueError(f"`render_mode` must be None or 'rgb_array', got {render_mode!r}; for a window use "
                         "gymnasium.make(id, render_mode='human'), which shows the rgb_array frames (needs pygame)")
    return render_mode


def frame(render_mode: str | None, started: bool, draw: Callable[[], Any]) -> Any:
    """What an env's ``render()`` returns: ``draw()`` under ``render_mode="rgb_array"``; ``None``
    (with Gymnasium's warning) without a render mode; ``RuntimeError`` before the first ``reset()``."""
    if render_mode is None:
        no_render_mode()
        return None
    if not started:
        raise RuntimeError("call `reset()` before `render()`")
    return draw()


def no_render_mode() -> None:
    """What ``render()`` does without a render mode: warn, as Gymnasium's own envs do, and draw nothing."""
    import gymnasium

    gymnasium.logger.warn("render() was called without a render mode; pass render_mode='rgb_array' to the env "
                          "(gymnasium.make(id, render_mode='rgb_array')) to get frames")
