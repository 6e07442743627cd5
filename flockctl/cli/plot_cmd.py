"""`flockctl plot`: every figure of one or more run folders, headless."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from flockctl.cli._report import note
from flockctl.runs import Run, latest_run

NAME = "plot"


def command(
    runs: Annotated[
        list[Path] | None,
        typer.Argument(help="Run folders; default the newest run.", show_default=False),
    ] = None,
) -> None:
    """Write PNGs into each run's (or study's) plots/ and print their paths.

    Trajectories (paper figs. 18/20), reward field (fig. 16), penalty (fig. 17), gains and
    step metrics of the first episode; training curves (fig. 19) for training runs; with
    several runs a comparison of their metrics with 95 % intervals (and an evaluation band
    for several training runs) in the first run's plots/. A study folder gets the figures of
    its report: learning curves per cell and the paired differences.

    Example: flockctl plot runs/20261212-0800_default_train_s0 runs/20261212-0810_default_tune_s0
    """
    from flockctl.plots import plot_runs  # matplotlib loads only for this command

    folders = list(runs) if runs else [latest_run()]
    written = plot_runs(folders, warn=lambda msg: note(f"warning: {msg}"))
    for folder in (f for f in folders if (f / "run.json").is_file()):
        if (now := Run.open(folder).status).unfinished:
            note(f"note: {folder} is {now}: its figures show it as it stands")
    for path in written:
        typer.echo(str(path))


def register(parent: typer.Typer) -> None:
    """Add this command to ``parent``."""
    parent.command(NAME)(command)
