"""Pictures of a swarm: the trajectory figure and the replay's frames for thousands of drones.

Above ``SWARM_ABOVE`` drones, or for a file recorded in the swarm layout (docs/model.md §8),
a drone is a point, not a marker with a label: the figure shades where the swarm flew (a
2-D histogram of every position of the episode), draws the paths of a fixed sample of drones
in their colours, and marks the drones still airborne at the end; the replay moves the points
(landed ones grey) with the sample's trails. The cost of a frame is one scatter of N points.
"""

from __future__ import annotations

import numpy as np
from matplotlib.artist import Artist
from matplotlib.collections import LineCollection
from matplotlib.colors import LogNorm
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from flockctl.config import Config
from flockctl.config.derived import SWARM_ABOVE
from flockctl.plots._common import (
    LANDED_GREY,
    draw_map,
    draw_obstacles,
    drone_colors,
    fit_view,
    new_figure,
    obstacles_of,
    outcome,
    rgba,
)
from flockctl.trace import EpisodeTrace, Track

SAMPLE = 60
"""Drones whose paths (figure) and trails (replay) are drawn."""
AIRBORNE = (0.84, 0.15, 0.16, 1.0)
"""Colour of a drone still airborne: at the end (figure), in flight (replay)."""
FLYING = (0.12, 0.47, 0.71, 1.0)
BINS = 200
TRAIL_STEPS = 40


def as_swarm(trace: EpisodeTrace) -> bool:
    """Whether ``trace`` is drawn as a swarm."""
    return trace.track is not None or int(trace.positions.shape[1]) > SWARM_ABOVE


def sample(n: int, k: int = SAMPLE) -> np.ndarray:
    """``k`` drone indices spread evenly over 0..n−1 (the same for a given n)."""
    return np.unique(np.linspace(0, n - 1, min(k, n)).round().astype(int))


def swarm_trajectories(trace: EpisodeTrace, cfg: Config, label: str | None = None) -> Figure:
    """Where a swarm flew: position density over the episode, sampled paths, stragglers."""
    track = trace.motion()
    pos = np.asarray(track.positions, dtype=np.float64)
    n_steps, n = pos.shape[:2]
    fig = new_figure(8.0, 6.5, square=True)
    ax = fig.subplots()
    draw_map(ax, cfg.env)
    draw_obstacles(ax, obstacles_of(trace, cfg))
    every = max(1, n_steps * n // 4_000_000)  # at most ~4M points in the histogram
    pts = pos[::every].reshape(-1, 2)
    pts = pts[np.isfinite(pts).all(axis=1)]
    if pts.size:
        ax.hist2d(pts[:, 0], pts[:, 1], bins=BINS, cmap="Greys", norm=LogNorm(), zorder=1)
    pick = sample(n)
    colors = drone_colors(n)[pick]
    ax.add_collection(
        LineCollection(list(pos[:, pick].transpose(1, 0, 2)), colors=rgba(colors), lw=1.0, zorder=3)
    )
    ax.scatter(pos[0, pick, 0], pos[0, pick, 1], s=14, facecolors="white",
               edgecolors=rgba(colors), zorder=4)  # fmt: skip
    air = ~np.asarray(track.landed[-1], dtype=bool)
    ax.scatter(pos[-1, air, 0], pos[-1, air, 1], s=4, c=[AIRBORNE], zorder=5)
    fit_view(ax, cfg.env, pos[[0, -1]])
    handles = [
        Line2D([], [], color="0.35", lw=6, alpha=0.5, label="positions over the episode"),
        Line2D([], [], color="0.2", lw=1, label=f"paths of {len(pick)} drones"),
        Line2D([], [], color=AIRBORNE, ls="none", marker="o", ms=3, label="airborne at end"),
        Line2D([], [], color="0.3", linestyle="--", lw=1, label="map"),
    ]
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8,
              frameon=False)  # fmt: skip
    head = f"{label}\n" if label else ""
    ax.set_title(f"{head}Swarm of {n:,}: {outcome(trace)}", fontsize=10)
    return fig


class SwarmScene:
    """The replay of a swarm: points, the sample's trails, landed drones grey."""

    def __init__(self, fig: Figure, trace: EpisodeTrace, cfg: Config) -> None:
        self.track: Track = trace.motion()
        self.pos = np.asarray(self.track.positions, dtype=np.float64)
        self.dt = cfg.env.dt
        n = self.pos.shape[1]
        self.pick = sample(n)
        self.colors = drone_colors(n)[self.pick]
        ax = fig.subplots()
        draw_map(ax, cfg.env)
        draw_obstacles(ax, obstacles_of(trace, cfg))
        size = max(1.0, min(20.0, 4000.0 / n))
        self.dots = ax.scatter(self.pos[0, :, 0], self.pos[0, :, 1], s=size, linewidths=0,
                               c=[FLYING], zorder=3)  # fmt: skip
        self.trails = LineCollection([], linewidths=1.2, colors=rgba(self.colors), zorder=4)
        ax.add_collection(self.trails)
        self.text = ax.set_title("", fontsize=10, family="monospace")
        fit_view(ax, cfg.env, self.pos[[0, -1]])
        fig.suptitle(f"Swarm replay, N = {n:,} (trails: {len(self.pick)} drones)", fontsize=10)

    @property
    def n_steps(self) -> int:
        return int(self.pos.shape[0])

    def draw(self, k: int) -> list[Artist]:
        """Move the points to step index ``k`` of the track."""
        landed = np.asarray(self.track.landed[k], dtype=bool)
        self.dots.set_offsets(self.pos[k])
        self.dots.set_facecolor(rgba(np.where(landed[:, None], LANDED_GREY, FLYING)))
        lo = max(0, k - TRAIL_STEPS)
        self.trails.set_segments(list(self.pos[lo : k + 1, self.pick].transpose(1, 0, 2)))
        step, down = int(self.track.step[k]), int(landed.sum())
        self.text.set_text(
            f"step {step:4d}   t = {step * self.dt:6.1f} s   landed {down:,}/{landed.size:,}"
        )
        return [self.dots, self.trails, self.text]
