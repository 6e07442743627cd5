"""Figures of flockctl (the paper's figures 16–20 and more), headless, one function each.

Every plot function takes data objects (an ``EpisodeTrace``, a ``Config``, metrics dicts)
and returns a ``matplotlib.figure.Figure`` on an Agg canvas; ``save(fig, path)`` writes it.
``plot_runs`` draws a whole run folder; ``render_animation`` replays an episode.
"""

from flockctl.plots._common import drone_colors, save
from flockctl.plots.animate import AnimationError, check_output, frame_steps, render_animation
from flockctl.plots.compare import COMPARE_KEYS, compare_runs
from flockctl.plots.reward import (
    default_scene,
    field_values,
    penalty_curve,
    reward_field,
    scene_from_trace,
)
from flockctl.plots.run import RUN_PLOTS, MissingData, RunData, RunPlot, plot_runs
from flockctl.plots.series import gains_over_time, metric_series
from flockctl.plots.trajectories import trajectories

__all__ = [
    "COMPARE_KEYS",
    "RUN_PLOTS",
    "AnimationError",
    "MissingData",
    "RunData",
    "RunPlot",
    "check_output",
    "compare_runs",
    "default_scene",
    "drone_colors",
    "field_values",
    "frame_steps",
    "gains_over_time",
    "metric_series",
    "penalty_curve",
    "plot_runs",
    "render_animation",
    "reward_field",
    "save",
    "scene_from_trace",
    "trajectories",
]
