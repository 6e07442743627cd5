"""Training curves: the paper's figure 19 and what it lacked (evaluation on fixed seeds).

``training_curves`` draws one run: every training episode's team return with its 5-episode
moving average (figure 19), the periodic deterministic evaluation's mean return with its 95 %
interval, and its arrival fraction. ``training_band`` draws several runs of one experiment
(seeds): the mean over runs of the evaluation return with a bootstrap 95 % band.
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from flockctl.measure.stats import CI_METHOD, bootstrap
from flockctl.plots._common import new_figure
from flockctl.types import FloatArray

MOVING = 5  # episodes in the moving average (the paper's figure 19)


def read_csv(path: Path) -> dict[str, FloatArray]:
    """A numeric CSV as columns (empty cells become NaN)."""
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return {}
    return {
        k: np.array([float(r[k]) if r[k] not in ("", None) else np.nan for r in rows])
        for k in rows[0]
    }


def moving_average(x: FloatArray, k: int = MOVING) -> FloatArray:
    """Mean of the last ``k`` values at each index (fewer at the start)."""
    c = np.cumsum(np.insert(np.asarray(x, dtype=np.float64), 0, 0.0))
    idx = np.arange(1, len(x) + 1)
    lo = np.maximum(idx - k, 0)
    return (c[idx] - c[lo]) / (idx - lo)


def training_curves(
    episodes: dict[str, FloatArray], evals: dict[str, FloatArray], label: str = ""
) -> Figure:
    """Figure: episode returns and moving average; eval return ± CI; eval arrival fraction."""
    fig = new_figure(9, 7)
    ax_ep, ax_ev, ax_arr = fig.subplots(3, 1, sharex=True)
    if episodes:
        t, r = episodes["timesteps"], episodes["return"]
        ax_ep.plot(t, r, ".", ms=2, alpha=0.35, color="tab:blue", label="episode return")
        ax_ep.plot(
            t, moving_average(r), color="tab:blue", lw=1.5, label=f"{MOVING}-episode moving average"
        )
        ax_ep.legend(loc="lower right", fontsize=8)
    else:
        ax_ep.text(0.5, 0.5, "no episodes.csv", ha="center", transform=ax_ep.transAxes)
    ax_ep.set_ylabel("training return")
    if evals:
        t = evals["timesteps"]
        ax_ev.plot(t, evals["return"], "o-", color="tab:green", ms=3, label="mean eval return")
        ax_ev.fill_between(
            t,
            evals["return_ci_low"],
            evals["return_ci_high"],
            alpha=0.2,
            color="tab:green",
            label="95 % CI",
        )
        best = int(np.nanargmax(evals["return"]))
        ax_ev.plot(
            t[best], evals["return"][best], "*", ms=12, color="gold", mec="k", label="best.zip"
        )
        ax_ev.legend(loc="lower right", fontsize=8)
        ax_arr.plot(t, evals["arrival_fraction"], "o-", color="tab:orange", ms=3)
    ax_ev.set_ylabel("eval return (deterministic)")
    ax_arr.set_ylabel("eval arrival fraction")
    ax_arr.set_ylim(-0.05, 1.05)
    ax_arr.set_xlabel("timesteps")
    fig.suptitle(f"training curves{': ' + label if label else ''}")
    return fig


def training_band(runs: Sequence[tuple[str, dict[str, FloatArray]]], label: str = "") -> Figure:
    """Figure: mean eval return over runs with a 95 % band, each run faint behind it.

    Runs are put on the first run's evaluation timesteps by linear interpolation.
    """
    fig = new_figure(9, 4.5)
    ax = fig.subplots()
    grid = runs[0][1]["timesteps"]
    curves = []
    for name, ev in runs:
        ax.plot(ev["timesteps"], ev["return"], lw=0.8, alpha=0.4, label=name)
        curves.append(np.interp(grid, ev["timesteps"], ev["return"]))
    y = np.vstack(curves)
    mean = y.mean(axis=0)
    n = y.shape[0]
    lo, hi = np.array([bootstrap(y[:, k]) for k in range(y.shape[1])]).T
    ax.plot(grid, mean, color="k", lw=2, label=f"mean of {n} runs")
    ax.fill_between(grid, lo, hi, color="k", alpha=0.15, label=f"95 % interval ({CI_METHOD})")
    ax.set_xlabel("timesteps")
    ax.set_ylabel("eval return (deterministic)")
    ax.legend(fontsize=8, loc="lower right")
    ax.set_title(f"evaluation return across runs{': ' + label if label else ''}")
    return fig
