"""Drone paths of one episode, the paper's figures 18 (constant gains) and 20 (trained agent)."""

from __future__ import annotations

import numpy as np
from matplotlib.axes import Axes
from matplotlib.collections import EllipseCollection, LineCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from flockctl.config import Config
from flockctl.plots._common import (
    draw_map,
    draw_obstacles,
    drone_colors,
    fit_view,
    landing_steps,
    new_figure,
    obstacles_of,
    outcome,
    rgba,
)
from flockctl.plots.swarm import as_swarm, swarm_trajectories
from flockctl.trace import EpisodeTrace
from flockctl.types import FloatArray

MAX_LABELLED = 12
"""Above this many drones the legend names the markers only, not every drone."""


def trajectories(
    trace: EpisodeTrace, cfg: Config, moment: int | None = None, label: str | None = None
) -> Figure:
    """Each drone's path in its own colour: start (o), destination (x), landing point (v).

    Drones still airborne at the end get a hollow square. Faint circles show the perception
    radius r_p around every airborne drone at recorded step index ``moment`` (default: the
    middle of the episode), with the drones' positions then as small dots. ``label`` (e.g.
    the run and seed) heads the title. A swarm is drawn as ``swarm_trajectories`` does.
    """
    if as_swarm(trace):
        return swarm_trajectories(trace, cfg, label)
    pos = np.asarray(trace.positions, dtype=np.float64)
    n_steps, n = pos.shape[:2]
    colors = drone_colors(n)
    fig = new_figure(8.0, 6.5, square=True)
    ax = fig.subplots()
    draw_map(ax, cfg.env)
    draw_obstacles(ax, obstacles_of(trace, cfg))
    paths = LineCollection(list(pos.transpose(1, 0, 2)), colors=rgba(colors), linewidths=1.4)
    ax.add_collection(paths)
    start, dest = pos[0], np.asarray(trace.destinations[0], dtype=np.float64)
    ax.scatter(
        start[:, 0],
        start[:, 1],
        s=36,
        marker="o",
        facecolors="white",
        edgecolors=rgba(colors),
        zorder=3,
    )
    ax.scatter(dest[:, 0], dest[:, 1], s=60, marker="x", c=colors, linewidths=2.0, zorder=3)
    land = landing_steps(trace)
    done = land >= 0
    if done.any():
        at = pos[land[done], np.flatnonzero(done)]
        ax.scatter(
            at[:, 0],
            at[:, 1],
            s=50,
            marker="v",
            c=colors[done],
            edgecolors="black",
            linewidths=0.6,
            zorder=4,
        )
    if (~done).any():
        end = pos[-1, ~done]
        ax.scatter(
            end[:, 0],
            end[:, 1],
            s=60,
            marker="s",
            facecolors="none",
            edgecolors=rgba(colors[~done]),
            linewidths=1.6,
            zorder=4,
        )
    k = n_steps // 2 if moment is None else moment
    _perception(ax, trace, k, cfg.env.perception_radius, colors)
    fit_view(ax, cfg.env, pos)
    _legend(ax, colors, cfg.env.perception_radius, float(trace.time[k]), bool((~done).any()))
    head = f"{label}\n" if label else ""
    ax.set_title(f"{head}Trajectories: {outcome(trace)}", fontsize=10)
    return fig


def _perception(ax: Axes, trace: EpisodeTrace, k: int, radius: float, colors: FloatArray) -> None:
    """Faint perception circles and position dots of the airborne drones at step index k."""
    air = ~np.asarray(trace.landed[k], dtype=bool)
    p = np.asarray(trace.positions[k], dtype=np.float64)[air]
    if radius > 0 and p.size:
        d = np.full(p.shape[0], 2.0 * radius)
        circles = EllipseCollection(
            d,
            d,
            np.zeros_like(d),
            units="xy",
            offsets=p,
            offset_transform=ax.transData,
            facecolors=rgba(colors[air], alpha=0.05),
            edgecolors=rgba(colors[air], alpha=0.35),
            linewidths=0.8,
            zorder=1,
        )
        ax.add_collection(circles, autolim=False)
    ax.scatter(p[:, 0], p[:, 1], s=14, c=colors[air], zorder=3)


def _proxy(label: str, marker: str = "o", face: str | None = None, size: float = 7.0) -> Line2D:
    """A legend entry for a marker drawn in several colours."""
    return Line2D(
        [],
        [],
        color="0.2",
        linestyle="none",
        marker=marker,
        markersize=size,
        markerfacecolor=face,
        markeredgewidth=1.5,
        label=label,
    )


def _legend(ax: Axes, colors: FloatArray, radius: float, t_k: float, show_stragglers: bool) -> None:
    """Marker legend (and one entry per drone for small flocks), outside the axes."""
    n = len(colors)
    handles: list[Line2D] = []
    if n <= MAX_LABELLED:
        handles += [
            Line2D([], [], color=c, lw=1.6, label=f"drone {i}") for i, c in enumerate(rgba(colors))
        ]
    handles += [_proxy("start", face="white"), _proxy("destination", "x"), _proxy("landed", "v")]
    if show_stragglers:
        handles.append(_proxy("airborne at end", "s", face="none"))
    handles += [
        _proxy(f"position at t = {t_k:.1f} s", size=5),
        _proxy(f"perception r_p = {radius:g} m", face="none", size=14),
        Line2D([], [], color="0.3", linestyle="--", lw=1, label="map"),
    ]
    ax.legend(
        handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False
    )
