"""`flockctl train`: train an agent; Ctrl-C stops cleanly, `--resume RUN` continues."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from flockctl.cli._common import (
    ConfArg,
    LiveFlockOpt,
    LiveOpt,
    LiveRateOpt,
    LiveWaitFlag,
    OverridesArg,
    announce_compilation,
    live_view,
    load,
    split_args,
)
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
            "feedback law when it has one); agent.init_gains=reference/feedback start there. "
            "Default: this task's tune, made once and cached under runs/tunes/.",
        ),
    ] = None,
    untuned: Annotated[
        bool,
        typer.Option("--untuned", help="Compare with (and start from) baseline.gains: no tune."),
    ] = False,
    live: LiveOpt = None,
    live_rate: LiveRateOpt = None,
    live_flock: LiveFlockOpt = None,
    live_wait: LiveWaitFlag = False,
    live_rollouts: Annotated[
        bool,
        typer.Option(
            "--live-rollouts", help="With --live: show a flock of the rollouts too, as it learns."
        ),
    ] = False,
) -> None:
    """Train an SB3 agent that sets every drone's five gains each step.

    Writes runs/<stamp>_<experiment>_train_s<seed>/ before training starts, then training
    curves, periodic evaluations (best.zip), checkpoints, final.zip and a final evaluation.
    Ctrl-C or SIGTERM saves a checkpoint and exits with code 130; --resume continues it
    (overrides then apply to the run's own config, e.g. a larger train.total_timesteps).
    The yardstick is the task's tuned law: --against TUNE, else the task's tune, made once
    (a few minutes) and cached under runs/tunes/ for every later run of the task.
    --live PORT shows the periodic and final evaluations in Foxglove as they are flown
    (--live-rollouts: the training rollouts too).

    Example: flockctl train conf/shared.yaml train.total_timesteps=2000000
    Example: flockctl train conf/shared.yaml scenario=nofly agent.init_gains=feedback \
        --against runs/<stamp>_default_tune_s0
    """
    from flockctl.learn import training  # torch and SB3 load only for this command
    from flockctl.preflight import preflight

    flags = {"--live-rollouts": live_rollouts}
    with live_view(live, live_rate, live_flock, live_wait, flags) as view:
        if resume is not None:
            conf_arg, items = split_args(conf, overrides)
            if conf_arg is not None:
                raise ConfigError(
                    f"--resume continues with the run's own config; drop CONF ({conf})"
                )
            outcome = training.resume(
                resume, items, on_ready=lambda p: _started(p.run.path, p.steps),
                against=against, live=view, rollouts=live_rollouts,
            )  # fmt: skip
        else:
            cfg, source = load(conf, overrides)
            for warning in preflight(cfg, "train"):
                note(f"warning: {warning}")
            if view is not None:  # before the tune: a flock outside a batch is refused first
                view.check(training.live_batches(cfg, live_rollouts))
            if against is not None and untuned:
                raise typer.BadParameter("--untuned compares with baseline.gains: drop --against")
            if untuned:
                training.start_law(cfg, None)  # agent.init_gains=feedback needs a tune
            if against is None and not untuned:
                from flockctl.learn.policy import task_tune

                against = task_tune(cfg, lambda f: note(f"tuning this task's yardstick once: {f}"))
            if against is not None:
                training.check_against(cfg, against)
            if view is not None:
                view.ready(cfg)  # said where to connect, after every check
            run = training.new_run(cfg, source)
            _started(run, None)
            outcome = training.start(cfg, run, against, view, live_rollouts)
    console.print(f"done: {outcome.stop.describe()}")
    chosen, ref = f"{outcome.config.train.final_checkpoint}.zip", outcome.reference
    tuned = outcome.baseline is not None
    label = f"tuned {[round(g, 3) for g in ref.gains]}" if tuned else ref.source
    columns = [(chosen, outcome.final.aggregates), (label, ref.result.aggregates)]
    if outcome.feedback is not None:
        columns.append(("feedback law (tuned)", outcome.feedback.result.aggregates))
    if outcome.baseline is not None:
        gains = list(outcome.config.baseline.gains)
        columns.append((f"baseline.gains {gains}", outcome.baseline.result.aggregates))
    title = f"{chosen}, {len(outcome.final.rows)} evaluation episodes"
    if tuned:
        title += f", vs the tuned constant law of {ref.source}"
    show(metrics_table(title, columns))
    typer.echo(paired_line(f"return − {'tuned' if tuned else ref.source}", ref.difference))
    if outcome.feedback is not None:
        typer.echo(paired_line("return − feedback law", outcome.feedback.difference))
        typer.echo(headroom_line(outcome.final, ref, outcome.feedback))
    if outcome.baseline is not None:
        typer.echo(paired_line("return − baseline.gains", outcome.baseline.difference))


def _started(run: Path, steps: int | None) -> None:
    """Say where the run is, at once (flushed), before training starts."""
    where = f" (resuming at {steps:,} timesteps)" if steps is not None else ""
    typer.echo(f"run folder: {run}{where}")
    announce_compilation()


def register(parent: typer.Typer) -> None:
    """Add this command to ``parent``."""
    parent.command(NAME)(command)
