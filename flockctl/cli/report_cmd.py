"""`flockctl report`: learned vs tuned across training seeds, per cell of studies or runs."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from flockctl.cli._report import note

NAME = "report"


def command(
    sources: Annotated[
        list[Path], typer.Argument(help="Study folders and/or training run folders.")
    ],
    eval_n: Annotated[
        str | None,
        typer.Option("--eval-n", help="Fly the shared policies at these N too, e.g. 3,5,9,25,50."),
    ] = None,
    eval_set: Annotated[
        list[str] | None,
        typer.Option(
            "--eval-set",
            help="An override for the flights at other N (repeat), e.g. a tune that fits "
            "there: baseline.tune_budget=32.",
        ),
    ] = None,
    out: Annotated[
        Path | None,
        typer.Option("--out", help="Output folder (default: the first study's report/)."),
    ] = None,
) -> None:
    """Per cell: learned return across seeds, tuned gains, the paired difference, winner.

    Intervals are two-way bootstraps over training seeds and evaluation episodes (whole seeds
    and whole episodes resampled); a cell names a winner only where the difference's
    interval excludes 0. Writes
    report.md, results.csv, results.json and figures (curves, differences, generalisation).

    At each N of --eval-n the constant gains are tuned again, starting from the cell's own
    tuned gains (flown there too, the "transferred" column); --eval-set sets what a large N
    needs (a smaller tune, fewer episodes).

    Example: flockctl report runs/20261213-0900_study_sweep --eval-n 3,5,9,25,50
    """
    from flockctl.plots.study import study_figures  # torch and SB3 load only for this command
    from flockctl.runs import locked
    from flockctl.study import gather, generalise, output

    ns = _ns(eval_n)
    overrides = list(eval_set or [])
    if overrides and not ns:
        raise typer.BadParameter("--eval-set applies to the flights of --eval-n: give --eval-n")
    for o in overrides:
        if o.split("=", 1)[0].lstrip("+~") == "env.n_drones":
            raise typer.BadParameter(f"--eval-set {o} would replace --eval-n's drone counts")
    report = gather.build(sources)  # every check before the output folder exists
    worlds = generalise.generalisation_worlds(report, ns, overrides)
    target = output.output_folder(sources, out)
    with locked(target, "report"):  # two reports to one folder: the second is refused
        if worlds:
            report = generalise.generalise(
                report, worlds, target / "tunes", progress=note, overrides=overrides
            )
        for path in [*output.write(report, target), *study_figures(report, target)]:
            typer.echo(str(path))
    for line in report.skipped:
        note(f"left out: {line}")


def _ns(text: str | None) -> list[int]:
    if not text:
        return []
    try:
        ns = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise typer.BadParameter(f"--eval-n takes drone counts like 3,5,9, got {text!r}") from None
    if not ns or min(ns) < 1:
        raise typer.BadParameter(f"--eval-n takes drone counts >= 1, got {text!r}")
    twice = sorted({n for n in ns if ns.count(n) > 1})
    if twice:
        raise typer.BadParameter(f"--eval-n names N = {twice[0]} twice, in {text!r}")
    return ns


def register(parent: typer.Typer) -> None:
    """Add this command to ``parent``."""
    parent.command(NAME)(command)
