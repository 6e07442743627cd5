"""`flockctl train`: train an agent; Ctrl-C stops cleanly, `--resume RUN` continues."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from flockctl.cli._common import ConfArg, OverridesArg, fail, load_or_exit
from flockctl.cli._report import console, metrics_table
from flockctl.config import ConfigError, to_yaml
from flockctl.runs import RunError, create_run, run_info, set_status

NAME = "train"
EXIT_INTERRUPTED = 130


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
    from flockctl.training import preflight, train  # torch and SB3 load only for this command

    if resume is not None:
        if conf is not None and "=" not in conf:
            raise fail(f"--resume continues with the run's own config; drop CONF ({conf})")
        try:
            run_info(resume)
        except RunError as exc:
            raise fail(str(exc)) from None
        cfg, _ = load_or_exit(
            resume / "config.yaml", [*([conf] if conf else []), *(overrides or [])]
        )
    else:
        cfg, source = load_or_exit(conf, overrides)
    try:
        preflight(cfg)
    except ConfigError as exc:
        raise fail(str(exc)) from None
    if resume is not None:
        run = resume
        (run / "config.yaml").write_text(to_yaml(cfg))
        set_status(run, "running", resumed_with=list(overrides or []))
    else:
        run = create_run("train", cfg, source)
    typer.echo(f"run folder: {run}")
    try:
        outcome = train(cfg, run, resume=resume is not None)
    except BaseException as exc:
        set_status(run, "failed", error=f"{type(exc).__name__}: {exc}")
        raise
    set_status(run, "interrupted" if outcome.interrupted else "done", timesteps=outcome.timesteps)
    if outcome.interrupted:
        typer.echo(f"interrupted at {outcome.timesteps} timesteps; checkpoint saved. "
                   f"Continue with: flockctl train --resume {run}", err=True)  # fmt: skip
        raise typer.Exit(EXIT_INTERRUPTED)
    assert outcome.final is not None
    console.print(metrics_table(f"final policy, {cfg.eval.episodes} evaluation episodes",
                                [(cfg.experiment, outcome.final.aggregates)]))  # fmt: skip
