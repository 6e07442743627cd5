"""Replay an episode as a GIF or MP4: drones, velocity arrows, destinations, fading trails."""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np
from matplotlib.animation import FFMpegWriter, FuncAnimation, MovieWriter, PillowWriter
from matplotlib.artist import Artist
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure

from flockctl.config import Config
from flockctl.errors import UserError
from flockctl.plots._common import (
    LANDED_GREY,
    draw_map,
    draw_obstacles,
    drone_colors,
    fit_view,
    new_figure,
    obstacles_of,
    rgba,
    trace_config,
)
from flockctl.plots.swarm import SwarmScene, as_swarm
from flockctl.trace import EpisodeTrace
from flockctl.types import FloatArray

MAX_FRAMES = 300
"""Longer episodes are subsampled to at most this many frames (plus the last step)."""
TRAIL_S = 4.0
"""Length of the fading trail behind each drone [s of simulation time]."""
ARROW_S = 1.0
"""A velocity arrow spans the distance flown in this time [s]: 10 m/s draws a 10 m arrow."""


class AnimationError(UserError, RuntimeError):
    """The animation cannot be written (unknown format, missing encoder)."""


def frame_steps(n_steps: int, max_frames: int = MAX_FRAMES) -> list[int]:
    """Recorded step indices to draw: every ``stride``-th, always ending on the last step."""
    stride = max(1, math.ceil(n_steps / max(max_frames, 1)))
    steps = list(range(0, n_steps, stride))
    if steps[-1] != n_steps - 1:
        steps.append(n_steps - 1)
    return steps


def animation_steps(trace: EpisodeTrace, max_frames: int = MAX_FRAMES) -> list[int]:
    """The step indices an animation of ``trace`` draws: of its frames, or of its track for
    a swarm (``flockctl.plots.swarm``)."""
    n = trace.motion().step.shape[0] if as_swarm(trace) else trace.n_steps
    return frame_steps(n, max_frames)


def _writer(out: Path, fps: int) -> MovieWriter | PillowWriter:
    """PillowWriter for .gif, FFMpegWriter for .mp4, a clear error otherwise."""
    suffix = out.suffix.lower()
    if suffix == ".gif":
        return PillowWriter(fps=fps)
    if suffix == ".mp4":
        if not FFMpegWriter.isAvailable():
            raise AnimationError(
                f"cannot write {out.name}: ffmpeg not found on PATH; install ffmpeg or "
                f"render a GIF instead ({out.with_suffix('.gif').name})"
            )
        return FFMpegWriter(fps=fps)  # h264, yuv420p: plays in browsers and players
    raise AnimationError(f"cannot write {out.name}: use a .gif or .mp4 file name")


def check_output(out: Path, fps: int = 20) -> MovieWriter | PillowWriter:
    """The writer for ``out``, once its format is known and ``out`` can be written (its
    folder made): checked before any frame is drawn. Raises ``AnimationError``."""
    writer = _writer(out, fps)
    if out.is_dir():
        raise AnimationError(f"cannot write {out}: it is a folder")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise AnimationError(f"cannot write {out}: {exc.strerror or exc}") from None
    if not os.access(out if out.exists() else out.parent, os.W_OK):
        raise AnimationError(f"cannot write {out}: permission denied")
    existed = out.exists()
    try:  # what the writer will do, tried now: a folder like /proc accepts no new file
        with open(out, "ab"):
            pass
    except OSError as exc:
        raise AnimationError(f"cannot write {out}: {exc.strerror or exc}") from None
    if not existed:
        out.unlink(missing_ok=True)
    return writer


class _Scene:
    """The artists of one animation and how each frame updates them."""

    def __init__(self, fig: Figure, trace: EpisodeTrace, cfg: Config) -> None:
        self.pos = np.asarray(trace.positions, dtype=np.float64)
        self.vel = np.asarray(trace.velocities, dtype=np.float64)
        self.landed = np.asarray(trace.landed, dtype=bool)
        self.time = np.asarray(trace.time, dtype=np.float64)
        self.step = np.asarray(trace.step)
        n = self.pos.shape[1]
        self.colors = drone_colors(n)
        dt = float(np.median(np.diff(self.time))) if self.time.size > 1 else cfg.env.dt
        self.trail = max(1, round(TRAIL_S / max(dt, 1e-9)))
        ax = fig.subplots()
        draw_map(ax, cfg.env)
        draw_obstacles(ax, obstacles_of(trace, cfg))
        dest = np.asarray(trace.destinations[0])
        ax.scatter(dest[:, 0], dest[:, 1], s=60, marker="x", c=self.colors, linewidths=2, zorder=2)
        self.trails = LineCollection([], linewidths=1.5, zorder=2)
        ax.add_collection(self.trails)
        p0 = self.pos[0]
        self.dots = ax.scatter(
            p0[:, 0], p0[:, 1], s=45, c=self.colors, edgecolors="black", linewidths=0.5, zorder=4
        )
        self.arrows = ax.quiver(
            p0[:, 0],
            p0[:, 1],
            self.vel[0, :, 0],
            self.vel[0, :, 1],
            angles="xy",
            scale_units="xy",
            scale=1.0 / ARROW_S,
            width=0.004,
            minlength=0.0,
            color=rgba(self.colors),
            zorder=3,
        )
        self.text = ax.set_title("", fontsize=10, family="monospace")  # step, time, landed
        self.wind = np.asarray(trace.wind, dtype=np.float64)  # (T, 2), zeros when calm
        self.windy = bool(np.abs(self.wind).max() > 0)
        # The wind (uniform over the map) as one arrow in the corner, 5 m per m/s².
        self.wind_arrow = ax.quiver(
            [0.08 * cfg.env.width],
            [0.92 * cfg.env.height],
            [0.0],
            [0.0],
            angles="xy",
            scale_units="xy",
            scale=0.2,
            color="tab:cyan",
            width=0.008,
            zorder=5,
            visible=self.windy,
        )
        fit_view(ax, cfg.env, self.pos)
        fig.suptitle(f"Episode replay, N = {n} (arrows: velocity × {ARROW_S:g} s)", fontsize=10)

    def draw(self, k: int) -> list[Artist]:
        """Move every artist to recorded step index ``k``."""
        p, landed = self.pos[k], self.landed[k]
        faces = np.where(landed[:, None], LANDED_GREY, self.colors)
        self.dots.set_offsets(p)
        self.dots.set_facecolor(rgba(faces))
        self.arrows.set_offsets(p)
        v = np.where(landed[:, None], 0.0, self.vel[k])
        self.arrows.set_UVC(v[:, 0], v[:, 1])
        segs, cols = self._trail_segments(k)
        self.trails.set_segments(list(segs))
        self.trails.set_colors(rgba(cols))
        n_landed = int(landed.sum())
        w = self.wind[k]
        wind = f"   wind ({w[0]:+.1f}, {w[1]:+.1f}) m/s²" if self.windy else ""
        self.text.set_text(
            f"step {int(self.step[k]):4d}   t = {self.time[k]:6.1f} s   "
            f"landed {n_landed}/{landed.size}{wind}"
        )
        self.wind_arrow.set_UVC([w[0]], [w[1]])
        return [self.dots, self.arrows, self.trails, self.text, self.wind_arrow]

    def _trail_segments(self, k: int) -> tuple[FloatArray, FloatArray]:
        """Segments of the last ``trail`` steps of every drone, older ones more transparent."""
        lo = max(0, k - self.trail)
        path = self.pos[lo : k + 1]  # (L, N, 2)
        if path.shape[0] < 2:
            return np.zeros((0, 2, 2)), np.zeros((0, 4))
        segs = np.stack([path[:-1], path[1:]], axis=2)  # (L−1, N, 2, 2)
        age = np.linspace(0.1, 0.9, segs.shape[0])[:, None]  # oldest faintest
        cols = np.broadcast_to(self.colors, (segs.shape[0], *self.colors.shape)).copy()
        cols[..., 3] = np.broadcast_to(age, cols.shape[:2])
        return segs.reshape(-1, 2, 2), cols.reshape(-1, 4)


def render_animation(
    trace: EpisodeTrace,
    out: Path,
    fps: int = 20,
    progress: Callable[[int, int], None] | None = None,
    cfg: Config | None = None,
    max_frames: int = MAX_FRAMES,
    dpi: int = 100,
) -> Path:
    """Write ``trace`` as an animation to ``out`` (.gif via Pillow, .mp4 via ffmpeg).

    At most ``max_frames`` frames (every ``stride``-th step, see ``frame_steps``); a swarm
    is drawn as points (``flockctl.plots.swarm``).
    ``progress(done, total)`` is called after each frame. The map comes from ``cfg``, else
    from the config in the trace's metadata, else the defaults. Raises ``AnimationError``
    for an unknown suffix or when ffmpeg is missing for .mp4.
    """
    out = Path(out)
    writer = check_output(out, fps)
    if trace.n_steps < 1:
        raise AnimationError("the episode holds no recorded step to draw")
    cfg = cfg or trace_config(trace) or Config()
    fig = new_figure(6.4, 6.4, square=True)
    scene = SwarmScene(fig, trace, cfg) if as_swarm(trace) else _Scene(fig, trace, cfg)
    scene.draw(0)
    fig.draw_without_rendering()  # lay out once, then freeze: frames only move artists
    fig.set_layout_engine("none")
    steps = animation_steps(trace, max_frames)
    anim = FuncAnimation(
        fig,
        scene.draw,
        frames=steps,
        init_func=lambda: scene.draw(0),
        blit=False,
        cache_frame_data=False,
        repeat=False,
    )
    callback = None if progress is None else (lambda i, n: progress(i + 1, n))
    # Drawn into a file beside ``out`` and renamed once whole: an interrupted or failed
    # render leaves neither a half animation nor a damaged earlier one.
    partial = out.with_name(f".{out.stem}.partial{out.suffix}")
    try:
        anim.save(str(partial), writer=writer, dpi=dpi, progress_callback=callback)
        os.replace(partial, out)
    finally:
        partial.unlink(missing_ok=True)
    return out
