"""`flockctl baseline ...`: constant gains, and the search for the best constant gains."""

from __future__ import annotations

from typing import Annotated

import typer

from flockctl.baseline import save_tune
from flockctl.baseline import tune as run_tune
from flockctl.cli._common import ConfArg, OverridesArg, load_or_exit
from flockctl.cli._report import (
    console,
    evaluate_with_progress,
    metrics_table,
    paired_line,
    progress_bar,
)
from flockctl.evaluation import constant, reference
from flockctl.runs import create_run, running, save_metrics

app = typer.Typer(
    name="baseline",
    no_args_is_help=True,
    help="Static-gain baselines (the paper's 'no agent' run, and tuned constant gains).\n\n"
    "Example: flockctl baseline constant-gains --episodes 10",
)

EpisodesOpt = Annotated[
    int | None, typer.Option("--episodes", help="Evaluation episodes (sets eval.episodes).")
]


@app.command("constant-gains")
def constant_gains(
    conf: ConfArg = None,
    overrides: OverridesArg = None,
    episodes: EpisodesOpt = None,
    gains: Annotated[
        str | None,
        typer.Option("--gains", help="K_a,K_s,K_al,K_c,K_d (sets baseline.gains)."),
    ] = None,
) -> None:
    """Fly one gain vector for every drone and step (paper §5.1) and measure it.

    Writes a run folder (config, run.json, metrics.json, episodes/*.mcap) and prints the
    metrics with 95 % confidence intervals over the evaluation seeds.

    Example: flockctl baseline constant-gains reward=paper --episodes 10 --gains 5,20,1,0.1,0.25
    """
    extra = [f"eval.episodes={episodes}"] if episodes is not None else []
    extra += [f"baseline.gains=[{gains}]"] if gains is not None else []
    cfg, source = load_or_exit(conf, [*(overrides or []), *extra])
    run = create_run("constant-gains", cfg, source)
    with running(run):
        result = evaluate_with_progress(cfg, constant(cfg.baseline.gains), run, run / "episodes")
        save_metrics(run, f"{cfg.experiment}/constant {list(cfg.baseline.gains)}", result,
                     gains=list(cfg.baseline.gains))  # fmt: skip
    console.print(
        metrics_table(f"constant gains {list(cfg.baseline.gains)}", [("", result.aggregates)])
    )
    typer.echo(f"run folder: {run}")


@app.command("tune")
def tune(
    conf: ConfArg = None,
    overrides: OverridesArg = None,
    budget: Annotated[
        int | None, typer.Option("--budget", help="Candidates to evaluate (baseline.tune_budget).")
    ] = None,
    episodes: EpisodesOpt = None,
) -> None:
    """Search the gain box for the best constant gains, then evaluate the winner.

    Cross-entropy search on the tuning seeds (every round's candidates batched together),
    then the winner and baseline.gains on the evaluation seeds. Saves best_gains.json,
    leaderboard.csv and metrics.json in a run folder.

    Example: flockctl baseline tune --budget 512
    """
    extra = [f"baseline.tune_budget={budget}"] if budget is not None else []
    extra += [f"eval.episodes={episodes}"] if episodes is not None else []
    cfg, source = load_or_exit(conf, [*(overrides or []), *extra])
    run = create_run("tune", cfg, source)
    with running(run):
        rounds = -(-cfg.baseline.tune_budget // cfg.baseline.tune_population)
        with progress_bar("search rounds", rounds) as advance:
            result = run_tune(cfg, lambda k, _n, _best: advance(k))
        best = result.best
        save_tune(result, run)
        won = evaluate_with_progress(cfg, constant(best.gains), run, run / "episodes", "winner")
        ref = reference(cfg, won, cfg.baseline.gains)
        save_metrics(run, f"{cfg.experiment}/tuned", won, gains=list(best.gains), reference=ref)
    console.print(metrics_table(
        "tuned vs baseline.gains on the evaluation seeds",
        [(f"tuned {[round(g, 3) for g in best.gains]}", won.aggregates),
         (f"baseline.gains {list(cfg.baseline.gains)}", ref["aggregates"])],
    ))  # fmt: skip
    typer.echo(paired_line("tuned − baseline.gains, return", ref["return_difference"]))
    typer.echo(f"run folder: {run}")
