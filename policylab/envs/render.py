"""Frames of policylab's tasks: render-mode checks, a 2-D pygame canvas, a window, GIF writing.

Every policylab task renders ``render_mode="rgb_array"`` (an ``(H, W, 3)`` uint8 frame) and, as a
single Gymnasium env, ``"human"`` (the same frame in a pygame window, where a display exists):

- the native classic tasks (``policylab/CartPole-v1`` …) hand each copy's state to Gymnasium's
  own classic-control env and let its pygame renderer draw it;
- the rllab Box2D-style tasks (cart-poles, acrobot, mountain car) draw their bodies on a
  :class:`Canvas` (pygame, Gymnasium's classic-control palette and frame sizes);
- the MuJoCo tasks draw through ``mujoco.Renderer`` (:func:`pick_gl_backend` chooses EGL, then
  OSMesa, where no display is set).

Nothing here runs unless a render mode was asked for: stepping costs the same as before, and
pygame is imported only when a frame is drawn. The one exception is :func:`pick_gl_backend`,
which ``import policylab`` calls (~3 ms, Linux without a display only) because MuJoCo fixes its
OpenGL backend when it is first imported.
"""

from __future__ import annotations

import ctypes.util
import math
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from policylab.errors import EnvError

# Gymnasium's classic-control colours (RGB)
BLACK = (0, 0, 0)
WHITE = (255, 255, 255)
POLE = (202, 152, 101)
AXLE = (129, 132, 203)
LINK = (0, 204, 204)
JOINT = (204, 204, 0)
FLAG = (204, 204, 0)
TRACK = (150, 150, 150)
GROUND = (225, 225, 225)
LIMIT = (204, 77, 77)


def check_render_mode(owner: str, render_mode: str | None, modes: Sequence[str]) -> str | None:
    """``render_mode`` if ``owner`` supports it (None always is), else an :class:`EnvError`."""
    if render_mode is None or render_mode in modes:
        return render_mode
    choices = ", ".join(repr(m) for m in modes)
    raise EnvError(f"{owner} has no render_mode {render_mode!r}; pass {choices} or None")


def import_pygame() -> Any:
    """The ``pygame`` module (without its banner), or an :class:`EnvError` naming the extra."""
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    try:
        import pygame
        import pygame.gfxdraw  # noqa: F401  (a submodule: import it once here)
    except ImportError as e:
        raise EnvError(
            "drawing this task's frames needs pygame, which is not installed; install it with "
            "pip install 'policylab[render]'"
        ) from e
    return pygame


def _headless() -> bool:
    """True on Linux without an X11 or Wayland display."""
    return sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    )


def pick_gl_backend() -> str | None:
    """Choose MuJoCo's OpenGL backend before ``mujoco`` is imported; returns ``MUJOCO_GL``.

    MuJoCo reads ``MUJOCO_GL`` once, when it is imported, and defaults to GLFW, which needs a
    display. Where none is set (a server, CI) this picks ``egl`` when the EGL library is
    present, else ``osmesa`` when OSMesa is; a value the user set is kept. Only the variable is
    set: nothing is loaded until a renderer is made.
    """
    if "MUJOCO_GL" in os.environ or "mujoco" in sys.modules or not _headless():
        return os.environ.get("MUJOCO_GL")
    for backend, lib in (("egl", "EGL"), ("osmesa", "OSMesa")):
        if ctypes.util.find_library(lib):
            os.environ["MUJOCO_GL"] = backend
            return backend
    return None


def mujoco_renderer(mujoco: Any, model: Any, height: int, width: int) -> Any:
    """A ``mujoco.Renderer``, or an :class:`EnvError` saying which OpenGL backend failed."""
    try:
        return mujoco.Renderer(model, height, width)
    except Exception as e:  # ImportError, mujoco.FatalError, RuntimeError from the GL layer
        backend = os.environ.get("MUJOCO_GL") or "glfw (the default)"
        raise EnvError(
            f"MuJoCo could not open an OpenGL context with MUJOCO_GL={backend} "
            f"({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}); set MUJOCO_GL=egl "
            "or MUJOCO_GL=osmesa before Python starts (Debian packages libegl1 or libosmesa6)"
        ) from None


class Canvas:
    """A pygame surface with a world frame: metres in, pixels out, y pointing up.

    ``xlim`` is the world's visible x range; the y range has the same scale, centred on
    ``ycenter``. Shapes are drawn anti-aliased (``gfxdraw``), as Gymnasium's renderers do.
    """

    def __init__(self, width: int, height: int, xlim: tuple[float, float], ycenter: float,
                 background: tuple[int, int, int] = WHITE) -> None:
        pg = self.pg = import_pygame()
        self.gfx = pg.gfxdraw
        self.width, self.height = int(width), int(height)
        self.surface = pg.Surface((self.width, self.height))
        self.surface.fill(background)
        self.scale = self.width / (xlim[1] - xlim[0])  # pixels per metre
        self.x0 = xlim[0]
        self.y0 = ycenter - 0.5 * self.height / self.scale  # world y at the bottom edge

    def px(self, x: float, y: float) -> tuple[int, int]:
        """The pixel of the world point ``(x, y)``."""
        return (round((x - self.x0) * self.scale),
                round(self.height - (y - self.y0) * self.scale))

    def polygon(self, points: Any, color: tuple[int, int, int]) -> None:
        """A filled polygon through the world points ``points`` ``(k, 2)``."""
        pix = [self.px(float(x), float(y)) for x, y in points]
        self.gfx.aapolygon(self.surface, pix, color)
        self.gfx.filled_polygon(self.surface, pix, color)

    def box(self, cx: float, cy: float, angle: float, length: float, width: float,
            color: tuple[int, int, int]) -> None:
        """A ``length`` × ``width`` rectangle centred at ``(cx, cy)``, its length along
        ``(cos angle, sin angle)``."""
        c, s = np.cos(angle), np.sin(angle)
        u = np.array([c, s]) * (0.5 * length)
        v = np.array([-s, c]) * (0.5 * width)
        centre = np.array([cx, cy])
        self.polygon([centre - u - v, centre + u - v, centre + u + v, centre - u + v], color)

    def bar(self, start: tuple[float, float], end: tuple[float, float], width: float,
            color: tuple[int, int, int]) -> None:
        """A rectangle of ``width`` from the world point ``start`` to ``end`` (a link)."""
        dx, dy = end[0] - start[0], end[1] - start[1]
        self.box(0.5 * (start[0] + end[0]), 0.5 * (start[1] + end[1]), float(np.arctan2(dy, dx)),
                 float(np.hypot(dx, dy)), width, color)

    def circle(self, x: float, y: float, radius: float, color: tuple[int, int, int]) -> None:
        """A filled disc of ``radius`` metres (at least one pixel)."""
        px, py = self.px(x, y)
        r = max(1, round(radius * self.scale))
        self.gfx.aacircle(self.surface, px, py, r, color)
        self.gfx.filled_circle(self.surface, px, py, r, color)

    def line(self, points: Any, color: tuple[int, int, int], width: int = 1) -> None:
        """A polyline through the world points (``width`` in pixels; 1: anti-aliased)."""
        pix = [self.px(float(x), float(y)) for x, y in points]
        if width <= 1:
            self.pg.draw.aalines(self.surface, color, False, pix)
        else:
            self.pg.draw.lines(self.surface, color, False, pix, width)

    def frame(self) -> np.ndarray:
        """The picture as an ``(H, W, 3)`` uint8 array (a copy)."""
        return np.ascontiguousarray(self.pg.surfarray.array3d(self.surface).transpose(1, 0, 2))


class Window:
    """``render_mode="human"``: frames shown in a pygame window at the task's frame rate.

    Made when the env is made, so a missing display is said at once: SDL falls back to its
    ``offscreen`` driver where there is none, which would show nothing. Setting
    ``SDL_VIDEODRIVER=dummy`` (or ``offscreen``) yourself runs "human" mode headless on purpose.
    """

    def __init__(self, title: str) -> None:
        pg = self.pg = import_pygame()
        pg.display.init()
        driver = pg.display.get_driver()
        if driver in ("offscreen", "dummy") and "SDL_VIDEODRIVER" not in os.environ:
            pg.display.quit()
            raise EnvError(
                "render_mode='human' needs a display and none was found; use "
                "render_mode='rgb_array' (policylab eval RUN --gif out.gif writes an "
                "animation), or set SDL_VIDEODRIVER=dummy to run 'human' mode without one"
            )
        self.title = title
        self.screen: Any = None
        self.clock = pg.time.Clock()

    def show(self, frame: np.ndarray, fps: float) -> None:
        """Blit ``frame`` ``(H, W, 3)`` and wait so that frames come ``fps`` per second."""
        pg = self.pg
        h, w = frame.shape[:2]
        if self.screen is None or self.screen.get_size() != (w, h):
            self.screen = pg.display.set_mode((w, h))
            pg.display.set_caption(self.title)
        pg.surfarray.blit_array(self.screen, np.ascontiguousarray(frame.transpose(1, 0, 2)))
        pg.event.pump()
        self.clock.tick(fps)
        pg.display.flip()

    def close(self) -> None:
        if self.screen is not None:
            self.pg.display.quit()
            self.screen = None


GIF_MAX_FPS = 50.0  # GIF delays are whole hundredths of a second; viewers treat < 0.02 s as slow


def write_gif(path: str | Path, frames: Sequence[np.ndarray], fps: float) -> Path:
    """Write ``frames`` (each ``(H, W, 3)`` uint8) as a looping GIF, atomically.

    Above 50 frames per second only every k-th frame is kept (k = ⌈fps / 50⌉), so the
    animation still plays at about the env's own speed.
    """
    from PIL import Image

    if not frames:
        raise EnvError("no frames to write; the episode produced none")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fps = max(float(fps), 1e-6)
    every = max(1, math.ceil(fps / GIF_MAX_FPS - 1e-9))
    images = [Image.fromarray(np.asarray(f, dtype=np.uint8)) for f in frames[::every]]
    delay = max(2, round(100.0 * every / fps)) * 10  # milliseconds, whole hundredths
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:],
                       duration=delay, loop=0, optimize=False)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path
