"""`flockctl eval`: measure a trained policy beside the constant-gains baseline, same seeds."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from flockctl.cli._common import (
    EpisodesOpt,
    JsonFlag,
    LiveFlockOpt,
    LiveOpt,
    LiveRateOpt,
    LiveWaitFlag,
    OverridesArg,
    announce_compilation,
    episodes_override,
    live_view,
    split_args,
)
from flockctl.cli._report import (
    emit_json,
    headroom_line,
    metrics_table,
    note,
    paired_line,
    progress_bar,
    show,
    summaries,
)

NAME = "eval"


def command(
    run: Annotated[
        Path | None,
        typer.Argument(help="Training run folder; default the newest one.", show_default=False),
    ] = None,
    overrides: OverridesArg = None,
    deterministic: Annotated[
        bool | None,
        typer.Option(
            "--deterministic/--stochastic",
            help="Mean action, or sampled (default eval.deterministic).",
        ),
    ] = None,
    episodes: EpisodesOpt = None,
    checkpoint: Annotated[
        str, typer.Option("--checkpoint", help="best, final, or a checkpoint file.")
    ] = "best",
    against: Annotated[
        Path | None,
        typer.Option(
            "--against",
            help="A tune run (or its best_gains.json) to compare with (default: the tune the "
            "run trained against, else this task's cached tune).",
        ),
    ] = None,
    untuned: Annotated[
        bool,
        typer.Option("--untuned", help="Compare with baseline.gains only: no tune."),
    ] = False,
    as_json: JsonFlag = False,
    live: LiveOpt = None,
    live_rate: LiveRateOpt = None,
    live_flock: LiveFlockOpt = None,
    live_wait: LiveWaitFlag = False,
) -> None:
    """Evaluate a trained policy on the evaluation seeds, beside the tuned constant law of
    its task on the same seeds (the tune it trained against, else the task's tune, made once
    and cached under runs/tunes/; --against TUNE_RUN names another), its feedback law when the
    tune has one (with the headroom), baseline.gains, and the same policy flown the other way
    (sampled beside the mean action).

    Writes evals/<stamp>/metrics.json and episodes/*.mcap into the run folder. Overrides
    apply to the run's config, group swaps too: a shared policy runs at any N
    (env.n_drones=25) and in another scenario (scenario=corridor). --live PORT shows one
    episode of the policy as it is flown, in Foxglove.

    Example: flockctl eval runs/20261212-080000_default_train_s0 --deterministic env.n_drones=25
    """
    from flockctl.learn.policy import evaluate_run  # torch and SB3 load only for this command

    run_arg, given = split_args(str(run) if run is not None else None, overrides)
    run = Path(run_arg) if run_arg is not None else None  # `flockctl eval env.n_drones=25`
    items = [*given, *episodes_override(episodes)]

    def started(episodes: int) -> None:
        announce_compilation()
        bar.start(episodes)

    if against is not None and untuned:
        raise typer.BadParameter("--untuned compares with baseline.gains: drop --against")
    with (
        live_view(live, live_rate, live_flock, live_wait) as view,
        progress_bar("episodes", quiet=as_json) as bar,
    ):
        ev = evaluate_run(
            run, items, checkpoint, deterministic, on_start=started, on_episode=bar,
            against=against, on_warning=lambda w: note(f"warning: {w}"),
            tuned=not untuned, on_tune=_tuning, live=view,
        )  # fmt: skip
    if ev.status.unfinished:
        note(f"note: {ev.run} is {ev.status}; evaluated {ev.checkpoint.name} as it stands")
    diff = ev.reference.difference
    if as_json:
        emit_json(
            {
                "run": str(ev.run),
                "status": ev.status,
                "checkpoint": str(ev.checkpoint),
                "deterministic": ev.deterministic,
                "metrics": summaries(ev.result.aggregates),
                "reference": ev.reference.as_dict(),
                **({"feedback": ev.feedback.as_dict()} if ev.feedback is not None else {}),
                "other": {
                    "deterministic": not ev.deterministic,
                    "metrics": summaries(ev.other.aggregates),
                },
                "folder": str(ev.folder),
            }
        )
        return
    seeds = [r["seed"] for r in ev.result.rows]
    what = "baseline.gains" if ev.baseline is None else "tuned"
    gains = [round(g, 3) for g in ev.reference.gains]
    title = f"{ev.checkpoint.name} vs {what} gains, seeds {seeds[0]}–{seeds[-1]}"
    if ev.baseline is not None:
        title += f" (the tuned constant law of {ev.reference.source})"
    show(
        metrics_table(
            title,
            [
                (
                    f"agent ({'mean action' if ev.deterministic else 'sampled'})",
                    ev.result.aggregates,
                ),
                (f"{what} {gains}", ev.reference.result.aggregates),
                *(
                    [("feedback law (tuned)", ev.feedback.result.aggregates)]
                    if ev.feedback is not None
                    else []
                ),
                *(
                    [
                        (
                            f"baseline.gains {list(ev.config.baseline.gains)}",
                            ev.baseline.result.aggregates,
                        )
                    ]
                    if ev.baseline is not None
                    else []
                ),
                (
                    f"agent ({'sampled' if ev.deterministic else 'mean action'}, not compared)",
                    ev.other.aggregates,
                ),
            ],
        )
    )
    typer.echo(paired_line(f"return − {what}", diff))
    if ev.feedback is not None:
        typer.echo(paired_line("return − feedback law", ev.feedback.difference))
        typer.echo(headroom_line(ev.result, ev.reference, ev.feedback))
    if ev.baseline is not None:
        typer.echo(paired_line("return − baseline.gains", ev.baseline.difference))
    typer.echo(f"metrics: {ev.folder / 'metrics.json'}")


def _tuning(folder: Path) -> None:
    note(f"tuning this task's yardstick once, kept for later runs: {folder}")


def register(parent: typer.Typer) -> None:
    """Add this command to ``parent``."""
    parent.command(NAME)(command)
