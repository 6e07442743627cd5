"""Figures of a study report: learning curves per cell (IQM and band across seeds), the
paired difference per cell with its interval, and return against N (generalisation)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.figure import Figure

from flockctl.measure.stats import CI_METHOD
from flockctl.plots._common import new_figure, save

if TYPE_CHECKING:
    from flockctl.study.gather import Report


def learning_curves(report: Report) -> Figure:
    """One panel per cell: the IQM across training seeds of the periodic evaluation return,
    a 95 % band across seeds, and each seed faint behind it."""
    from flockctl.study.gather import curve_band, curves

    n = len(report.cells)
    fig = new_figure(5 * min(n, 3), 3.6 * -(-n // 3))
    axes = np.atleast_1d(fig.subplots(-(-n // 3), min(n, 3), squeeze=False)).ravel()
    for ax, cell in zip(axes, report.cells, strict=False):
        for r in cell.runs:
            t, y = curves(r.run.path)
            ax.plot(t, y, lw=0.7, alpha=0.35, color="C0")
        t, iqm, lo, hi = curve_band(cell.runs)
        if t.size:
            ax.plot(t, iqm, color="C0", lw=2, label=f"IQM of {len(cell.runs)} seeds")
            ax.fill_between(t, lo, hi, color="C0", alpha=0.2, label="95 % interval")
        tuned = cell.tuned["return"].mean
        if tuned is not None:
            ax.axhline(tuned, color="C3", ls="--", lw=1.2, label="tuned constant gains")
        ax.set_title(cell.name, fontsize=9)
        ax.set_xlabel("timesteps")
        ax.set_ylabel("periodic eval return")
        ax.legend(fontsize=7, loc="lower right")
    for ax in axes[n:]:
        ax.set_visible(False)
    fig.suptitle("learning curves across training seeds (periodic evaluations, their seeds)")
    return fig


def differences(report: Report) -> Figure:
    """The paired difference learned − tuned per cell with its 95 % interval; 0 dashed."""
    cells = report.cells
    fig = new_figure(max(5.0, 1.2 * len(cells) + 2), 4)
    ax = fig.subplots()
    x = np.arange(len(cells))
    for k, c in enumerate(cells):
        d = c.difference
        if d is None or d.mean is None:
            continue
        color = {"learned": "C2", "tuned": "C3"}.get(c.winner, "0.4")
        ax.errorbar(
            [k],
            [d.mean],
            yerr=[[d.mean - (d.low or 0)], [(d.high or 0) - d.mean]],
            fmt="o",
            color=color,
            capsize=5,
        )
    ax.axhline(0.0, color="k", ls="--", lw=1)
    ax.set_xticks(x, [c.name for c in cells], rotation=20, ha="right", fontsize=8)
    ax.set_ylabel("learned − tuned return per episode")
    ax.set_title(
        f"paired difference learned − tuned, 95 % interval\n"
        f"two-way {CI_METHOD}\nover training seeds × evaluation episodes",
        fontsize=9,
    )
    return fig


def generalisation(report: Report) -> Figure:
    """Return against N per cell: learned (mean, interval) and re-tuned constant gains."""
    fig = new_figure(7, 4.5)
    ax = fig.subplots()
    for k, name in enumerate(dict.fromkeys(g.cell for g in report.generalisation)):
        rows = sorted((g for g in report.generalisation if g.cell == name), key=lambda g: g.n)
        n = np.array([g.n for g in rows])
        learned = np.array([g.learned.mean for g in rows], dtype=float)
        lo = np.array([g.learned.low for g in rows], dtype=float)
        hi = np.array([g.learned.high for g in rows], dtype=float)
        tuned = np.array([g.tuned.mean for g in rows], dtype=float)
        ax.plot(n, learned, "o-", color=f"C{k}", label=f"learned, {name}")
        ax.fill_between(n, lo, hi, color=f"C{k}", alpha=0.2)
        ax.plot(n, tuned, "s--", color=f"C{k}", alpha=0.8, label=f"tuned at N, {name}")
    ax.set_xscale("log")
    ax.set_xlabel("drones N")
    ax.set_ylabel("evaluation return")
    ax.legend(fontsize=7)
    ax.set_title(
        "shared policies at other N (no retraining) vs constant gains re-tuned at N", fontsize=9
    )
    return fig


def study_figures(report: Report, out: Path) -> list[Path]:
    """Write the report's figures into ``out``; returns the files."""
    written = [
        save(learning_curves(report), out / "curves.png"),
        save(differences(report), out / "differences.png"),
    ]
    if report.generalisation:
        written.append(save(generalisation(report), out / "generalisation.png"))
    return written
