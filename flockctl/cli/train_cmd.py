"""`flockctl train`: train an agent; Ctrl-C stops cleanly, `--resume RUN` continues."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from flockctl.cli._common import ConfArg, OverridesArg, announce_compilation, load, split_args
from flockctl.cli._report import console, metrics_table, note, paired_line, show
from flockctl.config import ConfigError

NAME = "train"


def command(
    conf: ConfArg = None,
    overrides: OverridesArg = None,
    resume: Annotated[
        Path | None,
        typer.Option("--resume", help="Continue this run folder from its newest checkpoint."),
    ] = None,
) -> None:
    """Train an SB3 agent that sets every drone's five gains each step.

    Writes runs/<stamp>_<experiment>_train_s<seed>/ before training starts, then training
    curves, periodic evaluations (best.zip), checkpoints, final.zip and a final evaluation.
    Ctrl-C or SIGTERM saves a checkpoint and exits with code 130; --resume continues it
    (overrides then apply to the run's own config, e.g. a larger train.total_timesteps).

    Example: flockctl train conf/shared.yaml train.total_timesteps=2000000
    """
    from flockctl.learn import training  # torch and SB3 load only for this command

    if resume is not None:
        conf_arg, items = split_args(conf, overrides)
        if conf_arg is not None:
            raise ConfigError(f"--resume continues with the run's own config; drop CONF ({conf})")
        outcome = training.resume(resume, items, on_ready=lambda p: _started(p.run.path, p.steps))
    else:
        cfg, source = load(conf, overrides)
        for warning in training.preflight(cfg):
            note(f"warning: {warning}")
        run = training.new_run(cfg, source)
        _started(run, None)
        outcome = training.start(cfg, run)
    console.print(f"done: {outcome.stop.describe()}")
    chosen, ref = f"{outcome.config.train.final_checkpoint}.zip", outcome.reference
    columns = [(chosen, outcome.final.aggregates), (ref.source, ref.result.aggregates)]
    show(metrics_table(f"{chosen}, {len(outcome.final.rows)} evaluation episodes", columns))
    typer.echo(paired_line(f"return − {ref.source}", ref.difference))


def _started(run: Path, steps: int | None) -> None:
    """Say where the run is, at once (flushed), before training starts."""
    where = f" (resuming at {steps:,} timesteps)" if steps is not None else ""
    typer.echo(f"run folder: {run}{where}")
    announce_compilation()


def register(parent: typer.Typer) -> None:
    """Add this command to ``parent``."""
    parent.command(NAME)(command)
