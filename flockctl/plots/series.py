"""Time series of one episode: the gains each drone applied and the step metrics."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from flockctl.config import GAIN_NAMES, Config
from flockctl.config.derived import SWARM_ABOVE
from flockctl.plots._common import drone_colors, new_figure, outcome, rgba, time_axis
from flockctl.trace import EpisodeTrace
from flockctl.types import FloatArray

GAIN_LABELS = {
    "K_a": "$K_a$ attraction",
    "K_s": "$K_s$ separation",
    "K_al": "$K_{al}$ alignment",
    "K_c": "$K_c$ cohesion",
    "K_d": "$K_d$ damping",
}

METRIC_LABELS: dict[str, str] = {
    "polarisation": "polarisation φ [-]",
    "mean_flockmates": "mean flockmates |F_i| [-]",
    "cohesion_radius": "cohesion radius [m]",
    "min_distance": "min. pair distance [m]",
    "collisions": "collisions so far [-]",
}
"""Step metrics (flockctl.measure.metrics.STEP_METRICS) with axis labels, in panel order."""


def gains_over_time(trace: EpisodeTrace, cfg: Config | None = None) -> Figure:
    """One panel per gain (K_a … K_d), one line per drone over time [s] (above
    ``SWARM_ABOVE`` drones the median and the 5–95 % and 25–75 % bands over airborne drones).

    Step 0 (the reset, no control) is left out, and a drone's line ends where it landed: its
    gains are ignored from then on (docs/model.md §2.5). With ``cfg`` the limits
    ``env.action.low/high`` are dashed and the region outside them shaded (see ``_limits``
    for the view). Each panel's title gives the mean and range over drones and steps.

    In a world with obstacles or wind (docs/model.md §11) a last panel shows what a schedule
    answers: each drone's avoidance magnitude ``|V_O|`` of the same pre-step state as its
    gains, and the wind ``w(t)``, so that a gain rising near an obstacle or in a gust shows.
    """
    gains = np.asarray(trace.gains, dtype=np.float64)[1:].copy()  # (T−1, N, 5)
    landed_before = _landed_before(trace)  # pre-step state of the frames' steps 1..
    gains[landed_before] = np.nan
    t = time_axis(trace)[1:]
    n = gains.shape[1]
    colors = drone_colors(n)
    avoid = np.linalg.norm(
        np.asarray(trace.arrays.get("obstacle_vector", np.zeros((1, n, 2))), dtype=np.float64),
        axis=-1,
    )[1:]
    wind = np.asarray(trace.arrays.get("wind", np.zeros((1, 2))), dtype=np.float64)[1:]
    context = bool(np.any(avoid > 0) or np.any(wind != 0))
    rows = len(GAIN_NAMES) + context
    fig = new_figure(8.0, 9.0 + 1.8 * context)
    axes = fig.subplots(rows, 1, sharex=True)
    alpha = 1.0 if n <= 20 else 0.4
    if context:
        _context(axes[-1], t, np.where(landed_before, np.nan, avoid), wind, colors, alpha)
    for k, (ax, name) in enumerate(zip(axes, GAIN_NAMES, strict=False)):
        if n > SWARM_ABOVE:
            _bands(ax, t, gains[:, :, k])
        else:
            ax.set_prop_cycle(color=colors)
            ax.plot(t, gains[:, :, k], lw=1.2, alpha=alpha)
        if cfg is not None:
            _limits(ax, cfg.env.action.low[k], cfg.env.action.high[k], gains[:, :, k])
        ax.set_ylabel(GAIN_LABELS[name], fontsize=9)
        _range_note(ax, gains[:, :, k])
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    if n <= 12:
        handles = [Line2D([], [], color=c, label=f"drone {i}") for i, c in enumerate(rgba(colors))]
        fig.legend(handles=handles, loc="outside right upper", fontsize=8, frameon=False)
    fig.suptitle(f"Applied gains per drone: {outcome(trace)}", fontsize=11)
    return fig


def _landed_before(trace: EpisodeTrace) -> np.ndarray:
    """(T−1, N): which drones were landed before the step of each frame after the first —
    the previous frame's state, or the track's when frames are every few steps."""
    track = trace.track
    if track is None:
        return np.asarray(trace.landed, dtype=bool)[:-1]
    at = np.searchsorted(track.step, np.asarray(trace.step)[1:] - 1)
    return np.asarray(track.landed, dtype=bool)[np.clip(at, 0, len(track.step) - 1)]


def _bands(ax: Axes, t: FloatArray, values: FloatArray) -> None:
    """A swarm's gain over time: the median over airborne drones, with the 5–95 % and
    25–75 % bands (one line per drone would be thousands)."""
    air = np.isfinite(values).any(axis=1)
    if not air.any():
        return
    q = np.nanpercentile(values[air], [5, 25, 50, 75, 95], axis=1)
    ax.fill_between(t[air], q[0], q[4], color="tab:blue", alpha=0.15, lw=0, label="5–95 %")
    ax.fill_between(t[air], q[1], q[3], color="tab:blue", alpha=0.3, lw=0, label="25–75 %")
    ax.plot(t[air], q[2], color="tab:blue", lw=1.2, label="median")
    ax.legend(loc="upper left", fontsize=7, frameon=False, ncols=3)


def _context(
    ax: Axes, t: FloatArray, avoid: FloatArray, wind: FloatArray, colors: FloatArray, alpha: float
) -> None:
    """The last panel of ``gains_over_time``: ``|V_O|`` per drone, the wind on a twin axis."""
    if np.any(np.nan_to_num(avoid) > 0):
        ax.set_prop_cycle(color=colors)
        ax.plot(t, avoid, lw=1.0, alpha=alpha)
        ax.set_ylabel("$|V_O|$ avoidance\n[1/m]", fontsize=9)
    if np.any(wind != 0):
        w = ax.twinx() if np.any(np.nan_to_num(avoid) > 0) else ax
        w.plot(t, wind[: t.size, 0], color="k", lw=1.0, label="wind x")
        w.plot(t, wind[: t.size, 1], color="k", lw=1.0, ls=":", label="wind y")
        w.set_ylabel("wind [m/s²]", fontsize=9)
        w.legend(loc="upper right", fontsize=7, frameon=False)
    ax.grid(alpha=0.3)


def _range_note(ax: Axes, values: FloatArray) -> None:
    """Mean and range over drones and airborne steps, readable where lines overlap."""
    if np.isfinite(values).any():
        lo, hi, mean = np.nanmin(values), np.nanmax(values), np.nanmean(values)
        text = f"mean {mean:.3g}, range [{lo:.3g}, {hi:.3g}]"
        ax.set_title(text, loc="right", fontsize=8, pad=2)  # above the panel: hides no data


def _limits(ax: Axes, lo: float, hi: float, values: FloatArray) -> None:
    """Dashed gain limits, shaded outside; the view fits the data and takes in a limit the
    data comes near (within 15 % of the range), so small gains (K_c ≈ 0.1 of 20) stay legible."""
    span = max(hi - lo, 1e-9)
    for v in (lo, hi):
        ax.axhline(v, color="0.35", ls="--", lw=0.9)
    ax.axhspan(lo - span, lo, color="0.5", alpha=0.15, lw=0)
    ax.axhspan(hi, hi + span, color="0.5", alpha=0.15, lw=0)
    finite = values[np.isfinite(values)]
    d_lo, d_hi = (float(finite.min()), float(finite.max())) if finite.size else (lo, hi)
    v_lo = min(lo, d_lo) if d_lo - lo < 0.15 * span else d_lo
    v_hi = max(hi, d_hi) if hi - d_hi < 0.15 * span else d_hi
    least = 0.05 * span  # a near-constant gain gets a band, not a blown-up line
    if v_hi - v_lo < least:
        if v_lo <= lo:
            v_hi = v_lo + least
        elif v_hi >= hi:
            v_lo = v_hi - least
        else:
            mid = 0.5 * (v_lo + v_hi)
            v_lo, v_hi = mid - 0.5 * least, mid + 0.5 * least
    pad = 0.06 * (v_hi - v_lo)
    ax.set_ylim(v_lo - pad, v_hi + pad)


def metric_series(trace: EpisodeTrace, cfg: Config | None = None) -> Figure:
    """Small multiples over time [s]: the recorded step metrics, team reward, cumulative return.

    Panels follow ``METRIC_LABELS`` for the metrics the trace holds, then any other recorded
    metric, then the team reward per step and the cumulative return (both from step 1). With
    ``cfg``, the collision radius is marked on the minimum-distance panel.
    """
    t = time_axis(trace)
    names = [m for m in METRIC_LABELS if m in trace.metrics]
    names += sorted(set(trace.metrics) - set(METRIC_LABELS))
    reward = np.asarray(trace.reward, dtype=np.float64)
    panels: list[tuple[str, FloatArray, FloatArray]] = [
        (METRIC_LABELS.get(m, m), t, _finite(trace.metrics[m])) for m in names
    ]
    if "collisions" in names:  # recorded per step as new events; the running count reads better
        i = names.index("collisions")
        panels[i] = (panels[i][0], t, np.cumsum(np.nan_to_num(panels[i][2])))
    panels += [
        ("team reward per step [-]", t[1:], reward[1:]),
        ("cumulative return [-]", t[1:], np.cumsum(reward[1:])),
    ]
    fig, axes = _grid(len(panels))
    for ax, (label, x, y) in zip(axes, panels, strict=False):
        ax.plot(x, y, color="C0", lw=1.3)
        ax.set_title(label, fontsize=9)
        ax.grid(alpha=0.3)
        ax.set_xlabel("time [s]", fontsize=8)
    if cfg is not None and "min_distance" in names:
        ax = axes[names.index("min_distance")]
        ax.axhline(cfg.env.collision_radius, color="C3", ls="--", lw=1, label="collision radius")
        ax.legend(fontsize=7)
    fig.suptitle(f"Step metrics: {outcome(trace)}", fontsize=11)
    return fig


def _finite(values: Sequence[float] | FloatArray) -> FloatArray:
    """Values as floats with ±inf (e.g. no pair airborne) shown as gaps."""
    y = np.asarray(values, dtype=np.float64).copy()
    y[~np.isfinite(y)] = np.nan
    return y


def _grid(count: int, max_cols: int = 4) -> tuple[Figure, list[Axes]]:
    """A figure with ``count`` panels in as few rows of at most ``max_cols`` as fit, the
    columns then balanced (7 panels: 4 + 3); unused cells removed."""
    nrows = max(1, -(-count // max_cols))
    ncols = max(1, -(-count // nrows))
    fig = new_figure(3.6 * ncols, 2.6 * nrows + 0.4)
    grid = np.atleast_1d(fig.subplots(nrows, ncols, squeeze=False)).ravel()
    for ax in grid[count:]:
        ax.remove()
    return fig, list(grid[:count])
