"""Drawing the formation task: frames, a window, and episode videos.

:class:`Renderer` draws one instant of a team, as the envs' ``render()`` shows it:

* each robot as an oriented unicycle: body circle (``body_radius``), two wheels on the
  axle (``axle_length`` apart, ``2 wheel_radius`` long) and a heading line to its front
  point ``alpha`` (``ell`` ahead of the axle, eq. 20), drawn as a dark dot;
* the circle of radius ``d`` around each front point (red while another front point is
  closer than ``VIOLATION_RATIO d``, the metrics' violation);
* the desired formation as ghosts: the formation offsets placed at the current
  centroid of the front points (the formation is free in position, as in the paper),
  or at the task's goal when it has one;
* static obstacles as grey discs (red while a body touches one);
* short trails of the front points, the formation graph's edges (faint), a metric grid
  with a scale bar, and the time, formation error and minimum distance as text.

The view fits itself to the team: it grows at once when a robot would leave the frame
and shrinks and scrolls smoothly otherwise, so robots always stay in view.

pygame is imported only when a :class:`Renderer` is built, never by
``import formation_env``. ``"rgb_array"`` mode draws on an offscreen surface and needs
no display. :func:`save_video` writes frames to GIF (Pillow) or MP4 (imageio-ffmpeg);
:func:`formation_env.rollout.record_episode` runs one episode of a controller and
writes it with these.
"""

from __future__ import annotations

import math
import os
from collections import deque
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import logger
from gymnasium.error import DependencyNotInstalled

from formation_env.config import RENDER_MODES
from formation_env.kinematics import front_point
from formation_env.metrics import VIOLATION_RATIO
from formation_env.task import TaskInfo

__all__ = ["Renderer", "save_video", "RENDER_MODES"]


_INSTALL_HINT = 'run `pip install "formation-env[render]"`'

# Per-robot colours (a ten-colour qualitative palette, cycled for larger teams).
_PALETTE = (
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (214, 39, 40),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
    (127, 127, 127),
    (188, 189, 34),
    (23, 190, 207),
)
_BACKGROUND = (250, 250, 247)
_GRID = (228, 228, 222)
_EDGE = (190, 190, 200)
_TEXT = (40, 40, 40)
_FRONT_POINT = (20, 20, 20)
_WHEEL = (70, 70, 70)
_ALERT = (220, 30, 30)
_OBSTACLE = (150, 150, 150)

_TRAIL_SECONDS = 2.0
"""Length of the front-point trails [s of simulated time]."""
_GROW_AT_ONCE_SHRINK_RATE = 0.05
"""Per frame, the view half-width moves this fraction towards a smaller target."""
_SCROLL_RATE = 0.2
"""Per frame, the view centre moves this fraction towards the team's centre."""


def _import_pygame(render_mode: str) -> Any:
    """Import pygame lazily; headless-safe for ``rgb_array``."""
    # Keep pygame's banner out of users' logs.
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        # With no display, SDL probes its drivers one by one, and the Wayland probe
        # prints "XDG_RUNTIME_DIR is invalid" (into Gymnasium's check_env, which
        # renders every mode) before a window-less fallback takes over. The dummy
        # driver is that fallback without the probe: "rgb_array" draws offscreen as
        # ever, and "human" paces its frames with no window to show them in. Only set
        # where there is no display anyway (and never over the user's own choice), so
        # a window is never disabled.
        os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    try:
        import pygame
        import pygame.gfxdraw
    except ImportError as err:
        raise DependencyNotInstalled(
            f"pygame is not installed, which rendering needs; {_INSTALL_HINT}"
        ) from err
    return pygame


def _lighten(colour: tuple[int, int, int], amount: float) -> tuple[int, int, int]:
    """Blend a colour towards white by ``amount`` in ``[0, 1]``."""
    return tuple(int(c + (255 - c) * amount) for c in colour)


def _nice_step(span: float) -> float:
    """A 1-2-5 grid spacing [m] giving roughly 4 to 10 lines over ``span`` [m]."""
    raw = span / 6.0
    power = 10.0 ** math.floor(math.log10(raw))
    for factor in (1.0, 2.0, 5.0, 10.0):
        if factor * power >= raw:
            return factor * power
    return 10.0 * power  # pragma: no cover


def _format_length(metres: float) -> str:
    if metres >= 1.0:
        return f"{metres:g} m"
    if metres >= 0.01:
        return f"{metres * 100:g} cm"
    return f"{metres * 1000:g} mm"


class Renderer:
    """Draws a formation task with pygame, offscreen or in a window.

    Args:
        task: the env's :class:`~formation_env.task.TaskInfo` (formation, ``d``,
            ``ell``, robot geometry, ``dt``).
        render_mode: ``"rgb_array"`` (return frames, no display needed) or
            ``"human"`` (show a window, paced at ``render_fps``; on a machine with
            no display, SDL's dummy driver: frames paced, no window).
        size: frame width and height [px].
        render_fps: window frame rate in ``"human"`` mode [1/s]; default
            ``round(1 / task.dt)`` (the env's ``metadata["render_fps"]``).

    Raises:
        ValueError: an unknown ``render_mode`` or a non-positive ``size``.
        gymnasium.error.DependencyNotInstalled: pygame is missing.
    """

    def __init__(
        self,
        task: TaskInfo,
        render_mode: str,
        size: int = 600,
        render_fps: float | None = None,
    ) -> None:
        if render_mode not in RENDER_MODES:
            raise ValueError(
                f"render_mode must be one of {RENDER_MODES}, got {render_mode!r}"
            )
        if (
            isinstance(size, bool)
            or not isinstance(size, (int, np.integer))
            or size < 64
        ):
            raise ValueError(
                f"size must be an integer number of pixels >= 64, got {size!r}"
            )
        self.task = task
        self.render_mode = render_mode
        self.size = int(size)
        self.render_fps = (
            float(render_fps) if render_fps else float(round(1.0 / task.dt))
        )
        pg = _import_pygame(render_mode)
        self._pg = pg
        self._surface = pg.Surface((self.size, self.size))
        self._font = None
        try:
            if not pg.font.get_init():
                pg.font.init()
            self._font = pg.font.Font(None, max(14, self.size // 32))
        except Exception:  # noqa: BLE001 - text is optional; a frame without it is fine
            self._font = None
        # Pixels kept free of robots at the top of the frame, for the text lines.
        self._top = 0 if self._font is None else 2 * self._font.get_linesize() + 10
        self._window = None
        self._clock = None
        self._closed = False
        n = task.n_agents
        self._colours = [_PALETTE[i % len(_PALETTE)] for i in range(n)]
        self.body_colours: list[tuple[int, int, int]] = [
            _lighten(c, 0.45) for c in self._colours
        ]
        """RGB fill of each robot's body, robot 0 first (a frame shows robot ``i``
        as pixels of ``body_colours[i]``)."""
        self._fills = self.body_colours
        self._faint = [_lighten(c, 0.75) for c in self._colours]
        self._edges_i, self._edges_j = task.formation.edges
        self._offsets = np.asarray(task.formation.offsets, dtype=np.float64)
        self._desired = self._offsets[self._edges_j] - self._offsets[self._edges_i]
        self._point = task.dynamics == "point"
        self._labels = n <= 10
        self.reset()

    # ------------------------------------------------------------------ public
    def reset(self) -> None:
        """Forget the trails and the view (call at the start of an episode)."""
        self._trail: deque[tuple[float, np.ndarray]] = deque(maxlen=1000)
        self._centre: np.ndarray | None = None
        self._half = 0.0
        self._last_t = -math.inf

    def draw(self, poses: np.ndarray, t_s: float) -> np.ndarray | None:
        """Draw one instant.

        Args:
            poses: ``(n, 3)`` robot poses ``[x, y, theta]`` [m, m, rad] (for point
                robots ``(n, 2)`` or ``(n, 3)`` with the heading ignored).
            t_s: simulated time [s], shown as text; a time earlier than the last
                drawn one starts new trails.

        Returns:
            ``(size, size, 3)`` uint8 RGB frame in ``"rgb_array"`` mode; ``None`` in
            ``"human"`` mode, after showing the frame in the window.

        Raises:
            RuntimeError: drawing after :meth:`close`.
            ValueError: poses of the wrong shape.
        """
        if self._closed:
            raise RuntimeError("this Renderer is closed; build a new one to draw again")
        poses = np.asarray(poses, dtype=np.float64)
        n = self.task.n_agents
        if poses.ndim != 2 or poses.shape[0] != n or poses.shape[1] not in (2, 3):
            raise ValueError(
                f"poses must have shape ({n}, 3) [m, m, rad], got {poses.shape}"
            )
        if poses.shape[1] == 2:
            poses = np.column_stack((poses, np.zeros(n)))
        centres = poses[:, :2]
        theta = poses[:, 2]
        heading = np.column_stack((np.cos(theta), np.sin(theta)))
        alpha = centres if self._point else front_point(poses, self.task.ell)
        ghosts = alpha.mean(axis=0) + self._offsets - self._offsets.mean(axis=0)
        if self.task.goal is not None:
            ghosts = np.asarray(self.task.goal) + self._offsets
        discs = np.asarray(self.task.obstacles, dtype=np.float64).reshape(-1, 3)

        t_s = float(t_s)
        if t_s < self._last_t:
            self._trail.clear()
        self._last_t = t_s
        self._trail.append((t_s, alpha.copy()))
        while self._trail and self._trail[0][0] < t_s - _TRAIL_SECONDS:
            self._trail.popleft()

        self._fit_view(np.vstack((alpha, centres, ghosts)))
        surface = self._surface
        surface.fill(_BACKGROUND)
        self._draw_grid(surface)
        touched = self._draw_obstacles(surface, discs, centres)
        self._draw_edges(surface, alpha)
        self._draw_ghosts(surface, ghosts)
        self._draw_trails(surface)
        gaps = np.linalg.norm(alpha[:, None] - alpha[None], axis=-1)
        np.fill_diagonal(gaps, np.inf)
        violated = gaps.min(axis=1) < VIOLATION_RATIO * self.task.d
        body_gaps = np.linalg.norm(centres[:, None] - centres[None], axis=-1)
        np.fill_diagonal(body_gaps, np.inf)
        collided = (body_gaps.min(axis=1) < 2.0 * self.task.body_radius) | touched
        self._draw_d_circles(surface, alpha, violated)
        self._draw_robots(surface, centres, heading, alpha, collided)
        self._draw_text(surface, t_s, alpha, float(gaps.min()))

        if self.render_mode == "human":
            self._show(surface)
            return None
        # surfarray is indexed (x, y); frames are (row, column) = (y, x).
        return np.ascontiguousarray(
            np.transpose(self._pg.surfarray.array3d(surface), (1, 0, 2)), dtype=np.uint8
        )

    def close(self) -> None:
        """Close the window, if any; safe to call more than once."""
        if self._closed:
            return
        self._closed = True
        if self._window is not None:
            self._pg.display.quit()
            self._window = None

    # ------------------------------------------------------------------ view
    def _fit_view(self, points: np.ndarray) -> None:
        # Room for the d circles around the front points and for the bodies.
        margin = self.task.d + self.task.body_radius
        lo, hi = points.min(axis=0), points.max(axis=0)
        target_centre = 0.5 * (lo + hi)
        target_half = max(0.5 * float((hi - lo).max()) + margin, 2.0 * margin)
        if self._centre is None:
            self._centre, self._half = target_centre, target_half
        else:
            self._centre = self._centre + _SCROLL_RATE * (target_centre - self._centre)
            self._half = self._half + _GROW_AT_ONCE_SHRINK_RATE * (
                target_half - self._half
            )
        # Never let anything leave the frame: grow at once to hold every point.
        needed = float(np.abs(points - self._centre).max()) + margin
        self._half = max(self._half, needed)
        # The square view sits below the text band at the top of the frame.
        self._ppm = (self.size - self._top) / (2.0 * self._half)

    def _px(self, xy: np.ndarray) -> np.ndarray:
        """World [m] to pixel coordinates (y up in the world, down on screen)."""
        mid_x = 0.5 * self.size
        mid_y = 0.5 * (self.size + self._top)
        out = np.empty(np.shape(xy))
        out[..., 0] = mid_x + (xy[..., 0] - self._centre[0]) * self._ppm
        out[..., 1] = mid_y - (xy[..., 1] - self._centre[1]) * self._ppm
        return out

    def _radius_px(self, metres: float, minimum: int = 1) -> int:
        return max(minimum, int(round(metres * self._ppm)))

    # --------------------------------------------------------------- layers
    def _draw_grid(self, surface: Any) -> None:
        pg = self._pg
        span = 2.0 * self._half
        step = _nice_step(span)
        # The frame is wider than the square view: cover the whole width.
        wide = self.size / self._ppm
        x0 = self._centre[0] - 0.5 * wide
        y0 = self._centre[1] - 0.5 * wide
        for k in range(math.floor(x0 / step), math.ceil((x0 + wide) / step) + 1):
            x = self._px(np.array([k * step, 0.0]))[0]
            pg.draw.line(surface, _GRID, (x, 0), (x, self.size))
        for k in range(math.floor(y0 / step), math.ceil((y0 + wide) / step) + 1):
            y = self._px(np.array([0.0, k * step]))[1]
            pg.draw.line(surface, _GRID, (0, y), (self.size, y))
        # Scale bar, bottom left, one grid step long.
        bar = step * self._ppm
        y = self.size - 14
        pg.draw.line(surface, _TEXT, (12, y), (12 + bar, y), 2)
        pg.draw.line(surface, _TEXT, (12, y - 4), (12, y + 4), 2)
        pg.draw.line(surface, _TEXT, (12 + bar, y - 4), (12 + bar, y + 4), 2)
        if self._font is not None:
            label = self._font.render(_format_length(step), True, _TEXT)
            surface.blit(label, (16, y - 6 - label.get_height()))

    def _draw_obstacles(
        self, surface: Any, discs: np.ndarray, centres: np.ndarray
    ) -> np.ndarray:
        """Grey discs, red while a body touches them; returns the touching robots."""
        touched = np.zeros(len(centres), dtype=bool)
        if len(discs) == 0:
            return touched
        gaps = np.linalg.norm(centres[:, None] - discs[None, :, :2], axis=-1)
        contact = gaps < discs[None, :, 2] + self.task.body_radius
        touched = contact.any(axis=1)
        pg = self._pg
        for k, (x, y, radius) in enumerate(discs):
            px, py = self._px(np.array([x, y]))
            colour = _ALERT if contact[:, k].any() else _OBSTACLE
            pg.draw.circle(surface, colour, (int(px), int(py)), self._radius_px(radius))
        return touched

    def _draw_edges(self, surface: Any, alpha: np.ndarray) -> None:
        pg = self._pg
        pts = self._px(alpha)
        for i, j in zip(self._edges_i, self._edges_j, strict=True):
            pg.draw.aaline(surface, _EDGE, pts[i], pts[j])

    def _draw_ghosts(self, surface: Any, ghosts: np.ndarray) -> None:
        gfx = self._pg.gfxdraw
        pts = np.rint(self._px(ghosts)).astype(int)
        r = self._radius_px(self.task.body_radius, 3)
        cross = max(2, r // 2)
        for i, (x, y) in enumerate(pts):
            colour = self._colours[i]
            gfx.aacircle(surface, int(x), int(y), r, _lighten(colour, 0.5))
            gfx.hline(
                surface, int(x - cross), int(x + cross), int(y), _lighten(colour, 0.3)
            )
            gfx.vline(
                surface, int(x), int(y - cross), int(y + cross), _lighten(colour, 0.3)
            )

    def _draw_trails(self, surface: Any) -> None:
        if len(self._trail) < 2:
            return
        pg = self._pg
        track = self._px(
            np.stack([alpha for _, alpha in self._trail], axis=1)
        )  # (n, T, 2)
        for i in range(track.shape[0]):
            pg.draw.aalines(surface, self._colours[i], False, track[i].tolist())

    def _draw_d_circles(
        self, surface: Any, alpha: np.ndarray, violated: np.ndarray
    ) -> None:
        gfx = self._pg.gfxdraw
        pts = np.rint(self._px(alpha)).astype(int)
        r = self._radius_px(self.task.d, 2)
        for i, (x, y) in enumerate(pts):
            gfx.aacircle(
                surface, int(x), int(y), r, _ALERT if violated[i] else self._faint[i]
            )

    def _draw_robots(
        self,
        surface: Any,
        centres: np.ndarray,
        heading: np.ndarray,
        alpha: np.ndarray,
        collided: np.ndarray,
    ) -> None:
        pg, gfx = self._pg, self._pg.gfxdraw
        task = self.task
        c_px = self._px(centres)
        a_px = self._px(alpha)
        body = self._radius_px(task.body_radius, 3)
        dot = self._radius_px(0.15 * task.body_radius, 2)
        # Wheel rectangles in the body frame: forward along the heading, lateral at
        # +-L/2; a wheel is 2 r long and a quarter of that wide.
        half_len = task.wheel_radius
        half_wid = 0.25 * task.wheel_radius
        half_axle = 0.5 * task.axle_length
        corners = np.array(
            [
                [half_len, half_wid],
                [half_len, -half_wid],
                [-half_len, -half_wid],
                [-half_len, half_wid],
            ]
        )
        for i in range(len(centres)):
            x, y = int(round(c_px[i, 0])), int(round(c_px[i, 1]))
            outline = _ALERT if collided[i] else self._colours[i]
            gfx.filled_circle(surface, x, y, body, self._fills[i])
            gfx.aacircle(surface, x, y, body, outline)
            if collided[i]:
                gfx.aacircle(surface, x, y, body + 1, outline)
            if not self._point:
                fwd = heading[i]
                lat = np.array([-fwd[1], fwd[0]])
                for side in (1.0, -1.0):
                    hub = centres[i] + side * half_axle * lat
                    world = hub + corners[:, :1] * fwd + corners[:, 1:] * lat
                    quad = self._px(world).tolist()
                    gfx.filled_polygon(surface, quad, _WHEEL)
                    gfx.aapolygon(surface, quad, _WHEEL)
                pg.draw.line(surface, outline, c_px[i], a_px[i], max(1, body // 6))
            ax, ay = int(round(a_px[i, 0])), int(round(a_px[i, 1]))
            gfx.filled_circle(surface, ax, ay, dot, _FRONT_POINT)
            gfx.aacircle(surface, ax, ay, dot, _FRONT_POINT)
            if self._labels and self._font is not None:
                label = self._font.render(str(i), True, _TEXT)
                surface.blit(label, (x + body + 2, y - body - label.get_height() // 2))

    def _draw_text(
        self, surface: Any, t_s: float, alpha: np.ndarray, min_gap: float
    ) -> None:
        if self._font is None:
            return
        rel = alpha[self._edges_j] - alpha[self._edges_i]
        error = float(np.linalg.norm(rel - self._desired, axis=1).max())
        d = self.task.d
        name = self.task.scenario or self.task.formation.name
        lines = (
            f"t = {t_s:7.2f} s    {name}, n = {self.task.n_agents}",
            f"formation error {error * 100:6.2f} cm    "
            f"min distance / d {min_gap / d:5.2f}",
        )
        y = 6
        for k, text in enumerate(lines):
            # The distance line turns red while the minimum allowed distance is broken.
            colour = _ALERT if (k == 1 and min_gap < VIOLATION_RATIO * d) else _TEXT
            label = self._font.render(text, True, colour)
            surface.blit(label, (8, y))
            y += label.get_height() + 2

    def _show(self, surface: Any) -> None:
        pg = self._pg
        if self._window is None:
            pg.display.init()
            pg.display.set_caption("formation-env")
            self._window = pg.display.set_mode((self.size, self.size))
            self._clock = pg.time.Clock()
        # Handle window events so the OS does not mark the window unresponsive.
        pg.event.pump()
        self._window.blit(surface, (0, 0))
        pg.display.flip()
        self._clock.tick(self.render_fps)


def save_video(
    frames: Sequence[np.ndarray], path: str | os.PathLike, fps: float
) -> Path:
    """Write frames to a GIF (Pillow) or an MP4 (imageio-ffmpeg, H.264).

    Args:
        frames: ``(H, W, 3)`` uint8 RGB frames, all the same shape.
        path: output file; the suffix picks the format (``.gif`` or ``.mp4``).
            Missing parent folders are created.
        fps: playback rate [frames/s]. GIF stores delays in hundredths of a second
            and most viewers slow down delays under 20 ms, so keep GIFs at or below
            50 fps (``formation_env.rollout.record_episode`` subsamples for that).

    Returns:
        The path written.

    Raises:
        ValueError: no frames, frames of different or wrong shapes, ``fps <= 0``,
            or an unknown suffix.
        gymnasium.error.DependencyNotInstalled: Pillow (GIF) or imageio-ffmpeg (MP4)
            is missing.
    """
    path = Path(path)
    frames = list(frames)
    if not frames:
        raise ValueError("save_video needs at least one frame")
    shape = np.shape(frames[0])
    if len(shape) != 3 or shape[2] != 3:
        raise ValueError(f"frames must be (H, W, 3) RGB arrays, got shape {shape}")
    for k, frame in enumerate(frames):
        if np.shape(frame) != shape:
            raise ValueError(
                f"frame {k} has shape {np.shape(frame)}, expected {shape} like frame 0"
            )
    if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
        raise ValueError(
            f"fps must be a positive number of frames per second, got {fps!r}"
        )
    suffix = path.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise ValueError(f"video path must end in .gif or .mp4, got {str(path)!r}")
    path.parent.mkdir(parents=True, exist_ok=True)
    if suffix == ".gif":
        _write_gif(frames, path, fps)
    else:
        _write_mp4(frames, path, fps)
    return path


def _write_gif(frames: list[np.ndarray], path: Path, fps: float) -> None:
    try:
        from PIL import Image
    except ImportError as err:
        raise DependencyNotInstalled(
            f"Pillow is not installed, which GIF output needs; {_INSTALL_HINT}"
        ) from err
    centis = max(2, round(100.0 / fps))
    if abs(100.0 / centis - fps) > 0.05 * fps:
        logger.warn(
            f"GIF frame delays are whole hundredths of a second of at least 0.02 s, so "
            f"{fps:g} fps plays at {100.0 / centis:g} fps; subsample frames or use .mp4"
        )
    images = [Image.fromarray(np.asarray(f, dtype=np.uint8), "RGB") for f in frames]
    images[0].save(
        path, save_all=True, append_images=images[1:], duration=10 * centis, loop=0
    )


def _write_mp4(frames: list[np.ndarray], path: Path, fps: float) -> None:
    try:
        import imageio_ffmpeg
    except ImportError as err:
        raise DependencyNotInstalled(
            "imageio-ffmpeg is not installed, which MP4 output needs; run `pip install "
            '"formation-env[video]"` (or `pip install imageio-ffmpeg`), or write a .gif'
        ) from err
    height, width = np.shape(frames[0])[:2]
    # H.264 with yuv420p (the format players accept) needs even sides: pad by one.
    pad_h, pad_w = height % 2, width % 2
    writer = imageio_ffmpeg.write_frames(
        str(path),
        (width + pad_w, height + pad_h),
        fps=float(fps),
        codec="libx264",
        pix_fmt_in="rgb24",
        pix_fmt_out="yuv420p",
        macro_block_size=1,
        quality=7,
    )
    writer.send(None)  # start the encoder
    try:
        for frame in frames:
            frame = np.asarray(frame, dtype=np.uint8)
            if pad_h or pad_w:
                frame = np.pad(frame, ((0, pad_h), (0, pad_w), (0, 0)), mode="edge")
            writer.send(np.ascontiguousarray(frame))
    finally:
        writer.close()
