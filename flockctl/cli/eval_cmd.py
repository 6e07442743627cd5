"""`flockctl eval`: measure a trained policy beside the constant-gains baseline, same seeds."""

from __future__ import annotations

from datetime import datetime
from pathlib import Path
from typing import Annotated

import typer

from flockctl.cli._common import OverridesArg, fail, load_or_exit
from flockctl.cli._report import console, evaluate_with_progress, metrics_table, paired_line
from flockctl.runs import RunError, latest_run, run_info, save_metrics

NAME = "eval"


def command(
    run: Annotated[
        Path | None,
        typer.Argument(help="Training run folder; default the newest one.", show_default=False),
    ] = None,
    overrides: OverridesArg = None,
    deterministic: Annotated[
        bool, typer.Option("--deterministic/--stochastic", help="Mean action, or sampled.")
    ] = True,
    episodes: Annotated[
        int | None, typer.Option("--episodes", help="Evaluation episodes (eval.episodes).")
    ] = None,
    checkpoint: Annotated[
        str, typer.Option("--checkpoint", help="best, final, or a checkpoint file.")
    ] = "best",
) -> None:
    """Evaluate a trained policy on the evaluation seeds, beside baseline.gains.

    Writes evals/<stamp>/metrics.json and episodes/*.mcap into the run folder. Overrides
    apply to the run's config: a shared policy runs at any N (env.n_drones=25).

    Example: flockctl eval runs/20261212-080000_default_train_s0 --deterministic env.n_drones=25
    """
    from flockctl.agents import CheckpointError, build_model, controller, load_weights
    from flockctl.envs.vec import make_vec_env
    from flockctl.evaluation import eval_seeds, reference

    if run is not None and "=" in str(run):  # `flockctl eval env.n_drones=25`: an override
        overrides, run = [str(run), *(overrides or [])], None
    try:
        run = latest_run(kinds=("train",)) if run is None else run
        run_info(run)
    except RunError as exc:
        raise fail(str(exc)) from None
    extra = [f"eval.episodes={episodes}"] if episodes is not None else []
    cfg, _ = load_or_exit(run / "config.yaml", [*(overrides or []), *extra])
    path = {"best": run / "best.zip", "final": run / "final.zip"}.get(checkpoint, Path(checkpoint))
    model = build_model(cfg, make_vec_env(cfg, n_flocks=1))
    try:
        load_weights(model, path)
    except CheckpointError as exc:
        raise fail(str(exc)) from None
    out = run / "evals" / datetime.now().strftime("%Y%m%d-%H%M%S")
    seeds = eval_seeds(cfg)
    agent = evaluate_with_progress(
        cfg, controller(model, cfg, deterministic), run, out / "episodes"
    )
    ref = reference(cfg, agent, cfg.baseline.gains)
    save_metrics(run, f"{cfg.experiment}/{cfg.agent.algo} {path.name}", agent, folder=out,
                 checkpoint=str(path), deterministic=deterministic, overrides=overrides or [],
                 reference=ref)  # fmt: skip
    console.print(metrics_table(
        f"{path.name} vs baseline.gains, seeds {seeds[0]}–{seeds[-1]}",
        [(f"agent ({'mean action' if deterministic else 'sampled'})", agent.aggregates),
         (f"baseline.gains {list(cfg.baseline.gains)}", ref["aggregates"])],
    ))  # fmt: skip
    typer.echo(paired_line("return − baseline.gains", ref["return_difference"]))
    typer.echo(f"metrics: {out / 'metrics.json'}")
