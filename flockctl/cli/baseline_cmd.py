"""`flockctl baseline ...`: constant gains, and the search for the best constant gains."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from flockctl.baselines.constant import constant_run, tuned_gains
from flockctl.baselines.tuner import (
    TuneResult,
    feedback_rounds,
    tune_rounds,
    tune_rounds_total,
    tune_run,
)
from flockctl.cli._common import (
    ConfArg,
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
    load,
)
from flockctl.cli._report import (
    emit_json,
    metrics_table,
    note,
    paired_line,
    progress_bar,
    show,
    summaries,
)
from flockctl.config import Config
from flockctl.preflight import new_run

app = typer.Typer(
    name="baseline",
    no_args_is_help=True,
    help="Static-gain baselines (the paper's 'no agent' run, and tuned constant gains).\n\n"
    "Example: flockctl baseline constant-gains --episodes 10",
)


@app.command("constant-gains")
def constant_gains(
    conf: ConfArg = None,
    overrides: OverridesArg = None,
    episodes: EpisodesOpt = None,
    gains: Annotated[
        str | None,
        typer.Option("--gains", help="K_a,K_s,K_al,K_c,K_d (sets baseline.gains)."),
    ] = None,
    as_json: JsonFlag = False,
    live: LiveOpt = None,
    live_rate: LiveRateOpt = None,
    live_flock: LiveFlockOpt = None,
    live_wait: LiveWaitFlag = False,
) -> None:
    """Fly one gain vector for every drone and step (paper §5.1) and measure it.

    Writes a run folder (config, run.json, metrics.json, episodes/*.mcap) and prints the
    metrics with 95 % bootstrap intervals over the evaluation seeds. Gains outside
    env.action.low/high are refused, not clipped. --live PORT shows one episode as it is
    flown, in Foxglove.

    Example: flockctl baseline constant-gains reward=paper --episodes 10 --gains 5,20,1,0.1,0.25
    """
    extra = episodes_override(episodes) + ([f"baseline.gains=[{gains}]"] if gains else [])
    with live_view(live, live_rate, live_flock, live_wait) as view:
        cfg, source = load(conf, [*(overrides or []), *extra])
        if view is not None:
            view.check({"eval.episodes": cfg.eval.episodes})
        run, warnings = new_run("constant-gains", cfg, source)
        observer = view.watch(cfg) if view is not None else None
        for w in warnings:
            note(f"warning: {w}")
        announce_compilation()
        with progress_bar("episodes", cfg.eval.episodes, quiet=as_json) as advance:
            result = constant_run(cfg, run, advance, observer)
    if as_json:
        emit_json(
            {
                "run": str(run),
                "gains": list(cfg.baseline.gains),
                "metrics": summaries(result.aggregates),
            }
        )
        return
    show(metrics_table(f"constant gains {list(cfg.baseline.gains)}", [("", result.aggregates)]))
    typer.echo(f"run folder: {run}")


@app.command("tune")
def tune(
    conf: ConfArg = None,
    overrides: OverridesArg = None,
    budget: Annotated[
        int | None, typer.Option("--budget", help="Candidates to evaluate (baseline.tune_budget).")
    ] = None,
    episodes: EpisodesOpt = None,
    law: Annotated[
        str | None,
        typer.Option("--law", help="constant | feedback (sets baseline.law)."),
    ] = None,
    start: Annotated[
        Path | None,
        typer.Option(
            "--start",
            help="With --law feedback: take the constant gains from this tune run of the "
            "same world instead of tuning them first.",
        ),
    ] = None,
    as_json: JsonFlag = False,
) -> None:
    """Search the gain box for the best constant gains, then evaluate the winner.

    CMA-ES (baseline.tuner=cmaes, restarted from a random point once a run converges) or
    the cross-entropy method (ce) on the tuning seeds (every round's candidates batched),
    then the winner and baseline.gains on the evaluation seeds. Saves best_gains.json,
    leaderboard.csv and metrics.json in a run folder.

    With --law feedback, the state-feedback law (docs/model.md §6.1) is tuned next, started
    at the tuned constant gains (or those of --start), and evaluated beside them:
    feedback.json and feedback_leaderboard.csv join the constant tune's files.

    Example: flockctl baseline tune --budget 512
    Example: flockctl baseline tune scenario=nofly --law feedback
    """
    extra = episodes_override(episodes)
    extra += [f"baseline.tune_budget={budget}"] if budget is not None else []
    extra += [f"baseline.law={law}"] if law is not None else []
    cfg, source = load(conf, [*(overrides or []), *extra])
    if start is not None:
        if cfg.baseline.law != "feedback":
            raise typer.BadParameter("--start serves --law feedback only", param_hint="--start")
        tuned_gains(start, cfg)  # a tune of this world, before the run folder exists
    run, warnings = new_run("tune", cfg, source)
    for w in warnings:
        note(f"warning: {w}")
    announce_compilation()
    rounds = tune_rounds_total(cfg, start is not None)
    if not as_json:
        note(search_plan(cfg, start is not None))
    with progress_bar("search rounds", rounds, quiet=as_json) as advance:
        out = tune_run(cfg, run, on_round=lambda k, _n, _best: advance(k), start=start)
    best = out.search.best
    if as_json:
        emit_json(
            {
                "run": str(run),
                "gains": list(best.gains),
                "tuning_return": best.mean_return,
                "search": out.search.summary(cfg.baseline.tune_patience),
                "metrics": summaries(out.winner.aggregates),
                "reference": out.reference.as_dict(),
                **(
                    {
                        "law": out.law.as_dict(),
                        "feedback_search": out.feedback.summary(cfg.baseline.feedback_patience),
                    }
                    if out.law is not None and out.feedback is not None
                    else {}
                ),
            }
        )
        return
    if out.law is not None and out.feedback is not None:
        show(
            metrics_table(
                "feedback law vs the tuned constant gains on the evaluation seeds",
                [
                    ("feedback law", out.winner.aggregates),
                    (
                        f"tuned {[round(g, 3) for g in best.gains]}",
                        out.reference.result.aggregates,
                    ),
                ],
            )
        )
        typer.echo(paired_line("feedback − tuned constant, return", out.reference.difference))
        typer.echo(search_line(out.feedback, cfg.baseline.feedback_patience, "feedback law"))
        typer.echo(f"run folder: {run}")
        return
    show(
        metrics_table(
            "tuned vs baseline.gains on the evaluation seeds",
            [
                (f"tuned {[round(g, 3) for g in best.gains]}", out.winner.aggregates),
                (f"baseline.gains {list(cfg.baseline.gains)}", out.reference.result.aggregates),
            ],
        )
    )
    typer.echo(paired_line("tuned − baseline.gains, return", out.reference.difference))
    typer.echo(search_line(out.search, cfg.baseline.tune_patience))
    typer.echo(f"run folder: {run}")


def search_plan(cfg: Config, adopted: bool) -> str:
    """What the search will do at most, said before it starts: rounds of how many
    candidates on how many seeds, a budget below one round rounded up to one."""
    b = cfg.baseline
    parts = []
    searches = [] if adopted else [("constant law", b.tune_budget, b.tune_population)]
    if b.law == "feedback":
        searches.append(("feedback law", b.feedback_budget, b.feedback_population))
    for what, budget, population in searches:
        rounds = feedback_rounds(cfg) if what == "feedback law" else tune_rounds(cfg)
        short = (
            f" (a budget of {budget} is less than a round: one round)"
            if budget < population
            else ""
        )
        parts.append(f"the {what} in up to {_plural(rounds, 'round')} of {population}{short}")
    seeds = _plural(b.tune_seeds, "tuning seed")
    return f"searching {', then '.join(parts)}; each candidate on {seeds}"


def _plural(n: int, word: str) -> str:
    return f"{n:,} {word}{'' if n == 1 else 's'}"


def search_line(search: TuneResult, patience: int, what: str = "") -> str:
    """How the search went, in one line: converged or still improving when it stopped."""
    rounds = len(search.history)
    gain = search.gain_over(patience)
    if search.tuner == "ce":
        how = "no convergence criterion (baseline.tuner=cmaes has one)"
    elif search.converged:
        runs = search.restarts + 1
        apart = f", ending {search.spread:.3g} apart" if search.spread is not None else ""
        how = f"converged ({_plural(runs, 'run')}{apart})"
    else:
        how = "did not converge: raise --budget"
    span = f"its last {patience} rounds" if rounds > patience else f"its {_plural(rounds, 'round')}"
    last = f"{span} gained {gain:+.3g}"
    head = f"search{f' ({what})' if what else ''}: {search.tuner}"
    return f"{head}, {_plural(rounds, 'round')}, {how}; {last}"


def register(parent: typer.Typer) -> None:
    """Add this command group to ``parent``."""
    parent.add_typer(app)
