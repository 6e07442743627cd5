"""Shared figure plumbing: headless figures, saving, drone colours, the map rectangle.

Figures are bare ``matplotlib.figure.Figure`` objects, never pyplot figures: no global state,
no GUI backend, safe in tests, CI and worker processes. ``savefig`` renders them with Agg
(PNG, GIF frames) or the vector backends (.pdf, .svg) by file type.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import yaml
from matplotlib.axes import Axes
from matplotlib.collections import PatchCollection
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Rectangle
from pydantic import ValidationError

from flockctl.config import Config, EnvConfig
from flockctl.errors import UserError
from flockctl.palette import drone_colors as drone_colors  # shared with the Foxglove scene
from flockctl.sim.scene import fixed_obstacles
from flockctl.trace import EpisodeTrace
from flockctl.types import FloatArray

LANDED_GREY = (0.55, 0.55, 0.55, 1.0)
"""Colour of landed drones in the animation."""


def new_figure(width: float, height: float, square: bool = False) -> Figure:
    """A figure of ``width`` × ``height`` inches, laid out automatically.

    ``square`` is for equal-aspect map axes: the "compressed" layout accounts for the box
    that the aspect shrinks, where "constrained" would cut the labels and outer legend.
    """
    return Figure(figsize=(width, height), layout="compressed" if square else "constrained")


def save(fig: Figure, path: str | Path, dpi: int = 150) -> Path:
    """Write ``fig`` to ``path`` (format from the suffix), creating the folder; returns it.
    Drawn into a file beside it and renamed once whole, as an animation is
    (``animate.render_animation``): an interrupt leaves the figures finished before it,
    never half of one, and a link at ``path`` is replaced, not followed."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    partial = out.with_name(f".{out.stem}.partial{out.suffix}")
    try:
        fig.savefig(partial, dpi=dpi, format=out.suffix.removeprefix(".") or None)
        os.replace(partial, out)
    finally:
        partial.unlink(missing_ok=True)
    return out


def rgba(colors: FloatArray, alpha: float | None = None) -> list[tuple[float, float, float, float]]:
    """(n, 4) RGBA rows as the colour tuples matplotlib's typed API takes; ``alpha`` replaces
    the opacity."""
    return [(r, g, b, a if alpha is None else alpha) for r, g, b, a in colors.tolist()]


def draw_map(ax: Axes, env: EnvConfig) -> None:
    """The map rectangle (sampling area and reward scale, not a wall: docs/model.md §2)."""
    ax.add_patch(
        Rectangle(
            (0.0, 0.0),
            env.width,
            env.height,
            fill=False,
            edgecolor="0.3",
            linewidth=1.0,
            linestyle="--",
            label="map",
            zorder=0.5,
        )
    )


def obstacles_of(trace: EpisodeTrace | None, cfg: Config) -> FloatArray:
    """(K, 5) obstacles of an episode (its MCAP metadata), else the config's fixed ones."""
    if trace is not None and "obstacles" in trace.metadata:
        rows = np.asarray(json.loads(trace.metadata["obstacles"]), dtype=np.float64)
        return rows.reshape(-1, 5)
    try:
        return fixed_obstacles(cfg.env, cfg.scenario)
    except UserError:
        return np.zeros((0, 5))


MANY_OBSTACLES = 64
"""Past this many obstacles (a swarm's no-fly circles, drawn per tile) they are one
collection without hatching: 4,444 hatched patches made the replay of a 10⁴-drone nofly
episode take 4 min, one collection 45 s."""


def draw_obstacles(ax: Axes, rows: FloatArray) -> None:
    """Obstacles as hatched grey shapes: circles (no-fly zones) and boxes (blocks), labelled
    "obstacles" for the legend; past ``MANY_OBSTACLES`` plain grey shapes in one collection."""
    face, edge = (0.45, 0.45, 0.5, 0.35), (0.3, 0.3, 0.35, 0.9)
    shapes = [Circle((a, b), c) if kind == 0.0 else Rectangle((a, b), c - a, d - b)
              for kind, a, b, c, d in np.asarray(rows, dtype=np.float64).tolist()]  # fmt: skip
    if len(shapes) > MANY_OBSTACLES:
        ax.add_collection(
            PatchCollection(shapes, facecolor=face, edgecolor=edge, linewidth=0.5, zorder=1)
        )
        return
    for k, patch in enumerate(shapes):
        label = "obstacles" if k == 0 else None
        patch.set(facecolor=face, edgecolor=edge, hatch="//", linewidth=1.0, zorder=1, label=label)
        ax.add_patch(patch)


def fit_view(ax: Axes, env: EnvConfig, positions: FloatArray, pad: float = 0.04) -> None:
    """Equal-aspect limits covering the map and every position (drones may leave the map)."""
    pts = positions.reshape(-1, 2)
    pts = pts[np.isfinite(pts).all(axis=1)]
    lo = np.minimum([0.0, 0.0], pts.min(axis=0)) if pts.size else np.zeros(2)
    hi = np.maximum([env.width, env.height], pts.max(axis=0)) if pts.size else np.ones(2)
    margin = pad * float(np.max(hi - lo))
    ax.set_xlim(lo[0] - margin, hi[0] + margin)
    ax.set_ylim(lo[1] - margin, hi[1] + margin)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


def landing_steps(trace: EpisodeTrace) -> np.ndarray:
    """(N,) index of the first recorded step at which each drone is landed, −1 if never."""
    landed = np.asarray(trace.landed, dtype=bool)
    return np.where(landed.any(axis=0), landed.argmax(axis=0), -1)


def outcome(trace: EpisodeTrace) -> str:
    """``"9/9 landed (100 %), 241 steps"`` for titles."""
    landed = np.asarray(trace.landed[-1], dtype=bool)
    n = landed.size
    frac = 100.0 * landed.sum() / max(n, 1)
    steps = int(trace.step[-1])
    cut = "" if trace.complete else ", file cut short"
    return f"{int(landed.sum())}/{n} landed ({frac:.0f} %), {steps} steps{cut}"


def time_axis(trace: EpisodeTrace) -> FloatArray:
    """(T,) simulation time [s] of each recorded step."""
    return np.asarray(trace.time, dtype=np.float64)


def trace_config(trace: EpisodeTrace) -> Config | None:
    """The config recorded in the trace's metadata (YAML under ``config``), if it parses."""
    text = trace.metadata.get("config")
    if not isinstance(text, str):
        return None
    try:
        return Config.model_validate(yaml.safe_load(text))
    except (yaml.YAMLError, ValidationError):
        return None
