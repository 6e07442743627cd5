"""`flockctl train`: train an agent; Ctrl-C stops cleanly, `--resume RUN` continues."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from flockctl.cli._common import ConfArg, OverridesArg, announce_compilation, load, split_args
from flockctl.cli._report import (
    console,
    headroom_line,
    metrics_table,
    note,
    paired_line,
    show,
)
from flockctl.config import ConfigError

NAME = "train"


def command(
    conf: ConfArg = None,
    overrides: OverridesArg = None,
    resume: Annotated[
        Path | None,
        typer.Option("--resume", help="Continue this run folder from its newest checkpoint."),
    ] = None,
    against: Annotated[
        Path | None,
        typer.Option(
            "--against",
            help="A tune run of the same world to compare with (its constant gains, and its "
            "feedback law when it has one); agent.init_gains=reference/feedback start there.",
        ),
    ] = None,
) -> None:
    """Train an SB3 agent that sets every drone's five gains each step.

    Writes runs/<stamp>_<experiment>_train_s<seed>/ before training starts, then training
    curves, periodic evaluations (best.zip), checkpoints, final.zip and a final evaluation.
    Ctrl-C or SIGTERM saves a checkpoint and exits with code 130; --resume continues it
    (overrides then apply to the run's own config, e.g. a larger train.total_timesteps).

    Example: flockctl train conf/shared.yaml train.total_timesteps=2000000
    Example: flockctl train conf/shared.yaml scenario=nofly agent.init_gains=feedback \
        --against runs/<stamp>_default_tune_s0
    """
    from flockctl.learn import training  # torch and SB3 load only for this command

    if resume is not None:
        conf_arg, items = split_args(conf, overrides)
        if conf_arg is not None:
            raise ConfigError(f"--resume continues with the run's own config; drop CONF ({conf})")
        outcome = training.resume(
            resume, items, on_ready=lambda p: _started(p.run.path, p.steps), against=against
        )
    else:
        cfg, source = load(conf, overrides)
        for warning in training.preflight(cfg):
            note(f"warning: {warning}")
        if against is not None:
            training.check_against(cfg, against)
        elif cfg.agent.init_gains == "feedback":
            training.start_law(cfg, None)  # says what is missing
        run = training.new_run(cfg, source)
        _started(run, None)
        outcome = training.start(cfg, run, against)
    console.print(f"done: {outcome.stop.describe()}")
    chosen, ref = f"{outcome.config.train.final_checkpoint}.zip", outcome.reference
    columns = [(chosen, outcome.final.aggregates), (ref.source, ref.result.aggregates)]
    show(metrics_table(f"{chosen}, {len(outcome.final.rows)} evaluation episodes", columns))
    typer.echo(paired_line(f"return − {ref.source}", ref.difference))
    if outcome.feedback is not None:
        typer.echo(paired_line("return − feedback law", outcome.feedback.difference))
        typer.echo(headroom_line(outcome.final, ref, outcome.feedback))


def _started(run: Path, steps: int | None) -> None:
    """Say where the run is, at once (flushed), before training starts."""
    where = f" (resuming at {steps:,} timesteps)" if steps is not None else ""
    typer.echo(f"run folder: {run}{where}")
    announce_compilation()


def register(parent: typer.Typer) -> None:
    """Add this command to ``parent``."""
    parent.command(NAME)(command)
