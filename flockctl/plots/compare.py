"""Runs side by side: each metric's mean with its 95 % confidence interval (docs/model.md §7)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from flockctl.plots._common import new_figure

COMPARE_KEYS = ("return", "arrival_fraction", "steps", "collisions", "polarisation")
"""Default metrics of ``compare_runs``."""

LABELS = {
    "return": "return [-]",
    "arrival_fraction": "arrival fraction [-]",
    "steps": "steps to end [steps]",
    "collisions": "collisions [-]",
    "polarisation": "mean polarisation φ [-]",
}


def compare_runs(
    metrics_list: Sequence[tuple[str, Mapping[str, Any]]],
    keys: Sequence[str] = COMPARE_KEYS,
) -> Figure:
    """One panel per metric, one point per run: mean with its CI from ``aggregates``.

    ``metrics_list`` holds (label, metrics.json content) pairs. Each episode's value is
    drawn faintly behind the mean; a run without a metric (or with a null mean) is left out
    of that panel and says so on the axis.
    """
    if not metrics_list:
        raise ValueError("compare_runs needs at least one (label, metrics) pair")
    labels = [label for label, _ in metrics_list]
    ci = next((str(m.get("ci")) for _, m in metrics_list if m.get("ci")), "95 % CI")
    ncols = min(len(keys), 3)
    nrows = -(-len(keys) // ncols)
    fig = new_figure(max(3.2 * ncols, 0.9 * len(labels) * ncols), 3.0 * nrows + 0.6)
    axes = np.atleast_1d(fig.subplots(nrows, ncols, squeeze=False)).ravel()
    for ax in axes[len(keys) :]:
        ax.remove()
    for ax, key in zip(axes, keys, strict=False):
        _panel(ax, key, labels, [m for _, m in metrics_list])
    fig.suptitle(f"Runs compared: mean and {ci} confidence interval (dots: episodes)")
    return fig


def _panel(ax: Axes, key: str, labels: list[str], metrics: list[Mapping[str, Any]]) -> None:
    """Mean ± CI of ``key`` for every run that has it."""
    x = np.arange(len(labels))
    missing = []
    for i, m in enumerate(metrics):
        agg = m.get("aggregates", {}).get(key) or {}
        mean = agg.get("mean")
        if mean is None:
            missing.append(labels[i])
            continue
        values = [e[key] for e in m.get("episodes", []) if e.get(key) is not None]
        if values:
            jitter = np.linspace(-0.12, 0.12, len(values)) if len(values) > 1 else [0.0]
            ax.scatter(i + np.asarray(jitter), values, s=10, color=f"C{i % 10}", alpha=0.3)
        lo = mean if agg.get("ci_low") is None else agg["ci_low"]
        hi = mean if agg.get("ci_high") is None else agg["ci_high"]
        ax.errorbar(
            i,
            mean,
            yerr=[[mean - lo], [hi - mean]],
            fmt="o",
            color=f"C{i % 10}",
            ecolor="black",
            capsize=5,
            ms=7,
            zorder=3,
        )
    ax.set_xticks(x, labels, rotation=20 if max(map(len, labels)) > 8 else 0, fontsize=8)
    ax.set_xlim(-0.6, len(labels) - 0.4)
    ax.set_title(LABELS.get(key, key), fontsize=10)
    ax.grid(axis="y", alpha=0.3)
    if missing:
        ax.text(
            0.5,
            0.02,
            "no data: " + ", ".join(missing),
            transform=ax.transAxes,
            ha="center",
            va="bottom",
            fontsize=7,
            color="0.4",
        )
