"""`flockctl sweep`: a grid of training runs (seeds × worlds × N), in parallel."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from flockctl.cli._common import ConfArg, OverridesArg, announce_compilation, split_args
from flockctl.cli._report import StudyTable, note
from flockctl.runs import Status

NAME = "sweep"


def command(
    conf: ConfArg = None,
    overrides: OverridesArg = None,
    jobs: Annotated[
        int | None, typer.Option("--jobs", min=1, help="Workers (default: the number of cores).")
    ] = None,
    engine: Annotated[
        str, typer.Option("--engine", help="local (worker processes) or ray.")
    ] = "local",
    address: Annotated[
        str | None, typer.Option("--address", help="Ray cluster: auto, or ray://host:port.")
    ] = None,
    resume: Annotated[
        Path | None,
        typer.Option("--resume", help="Continue this study: re-run what is not done."),
    ] = None,
    cell: Annotated[
        list[str] | None,
        typer.Option("--cell", help="With --resume: re-run only this cell (repeat for more)."),
    ] = None,
    max_trials: Annotated[
        int, typer.Option("--max-trials", min=1, help="Refuse a grid of more trials than this.")
    ] = 1000,
) -> None:
    """Train every point of a grid of overrides, with a tuned baseline per cell.

    Overrides use Hydra's multirun grammar ('seed=range(5)' scenario=uniform,crossing
    env.n_drones=9,25); an experiment file may list them under `sweep:`. `seed` is the
    replicate axis, every other swept key makes a cell; each cell's constant gains are tuned
    once and every trial's final evaluation is paired with them. Writes
    runs/<stamp>_<experiment>_sweep/ (study.json, trials/, tunes/) before any trial starts.

    --resume STUDY re-runs the trials that are not done (from their checkpoints) and the tunes
    that are not done; overrides given with it apply to those trials (e.g. a larger
    train.total_timesteps); --cell NAME re-runs only that cell's, the name as study.json and
    the report give it (its swept keys in grid order, quoted when more than one:
    --cell 'scenario=crossing env.n_drones=25').

    Example: flockctl sweep conf/smoke.yaml 'seed=range(2)' --jobs 2
    """
    from flockctl.study import plan  # torch and SB3 load only for this command
    from flockctl.study.sweep import sweep

    if engine not in ("local", "ray"):
        raise typer.BadParameter(f"--engine must be local or ray, got {engine!r}")
    with StudyTable() as table:

        def begin(study: plan.Study, jobs: int) -> None:  # every check passed
            announce_compilation()  # once here, not in every worker
            table.begin(study, jobs)

        study = sweep(
            *split_args(conf, overrides),
            engine=engine,
            jobs=jobs,
            address=address,
            resume=resume,
            cells=cell or (),
            max_trials=max_trials,
            on_start=begin,
            on_update=table.update,
        )
    counts = plan.summary(study)
    typer.echo(", ".join(f"{v} {k}" for k, v in counts.items() if v))
    done_with = [(c.tune, c.notes) for c in study.cells if study.in_focus(c.name)]
    done_with += [(t.run, t.notes) for t in study.focused()]
    for where, notes in done_with:  # what happened on the way, as study.json records it
        for line in notes:
            note(f"note: {where}: {line}")
    if counts[Status.FAILED]:
        for t in study.focused():
            if t.status == Status.FAILED:
                note(f"trial {t.id} ({t.run}) failed: {t.error}")
        raise typer.Exit(1)


def register(parent: typer.Typer) -> None:
    """Add this command to ``parent``."""
    parent.command(NAME)(command)
