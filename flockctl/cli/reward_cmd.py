"""`flockctl reward ...`: inspect what a reward config rewards."""

from __future__ import annotations

from dataclasses import asdict

import typer
from rich.table import Table

from flockctl import budget
from flockctl.baselines.audit import audit as run_audit
from flockctl.cli._common import ConfArg, JsonFlag, OverridesArg, announce_compilation, load
from flockctl.cli._report import emit_json, note, show
from flockctl.sim import scene

app = typer.Typer(
    name="reward",
    no_args_is_help=True,
    help="Inspect the configured reward.\n\nExample: flockctl reward audit reward=paper",
)


@app.command("audit")
def audit(conf: ConfArg = None, overrides: OverridesArg = None, as_json: JsonFlag = False) -> None:
    """Score scripted strategies (straight arrival, loiter then land late, never arrive).

    Every strategy flies the same seeds (audit.seed_offset + k for k < audit.episodes) under
    the configured reward; the table shows mean return ± std, arrival fraction and steps.
    Under reward=paper loitering beats straight arrival; under reward=delivery it does not.

    Example: flockctl reward audit reward=paper audit.episodes=20
    """
    cfg, _ = load(conf, overrides)
    warning = budget.check(cfg.env, cfg.audit.episodes, "episodes", cut=budget.cut_sum(cfg))
    if warning:
        note(f"warning: {warning}")
    scene.check(cfg.env, cfg.scenario)  # a world that cannot be sampled, before any episode
    announce_compilation()
    rows = run_audit(cfg)
    ranked = sorted(rows, key=lambda r: r.mean_return, reverse=True)
    if as_json:
        first = cfg.audit.seed_offset
        strategies = [{**asdict(r), "rank": ranked.index(r) + 1} for r in rows]
        emit_json(
            {
                "preset": cfg.reward.preset,
                "episodes": cfg.audit.episodes,
                "first_seed": first,
                "strategies": strategies,
            }
        )
        return
    table = Table(
        title=f"reward audit: preset {cfg.reward.preset}, {cfg.env.n_drones} drones, "
        f"{cfg.audit.episodes} seeds from {cfg.audit.seed_offset}"
    )
    for col in ("strategy", "return (mean ± std)", "arrival", "steps", "contacts", "paid", "rank"):
        table.add_column(col, justify="left" if col == "strategy" else "right", no_wrap=True)
    for r in rows:
        table.add_row(
            r.strategy,
            f"{r.mean_return:.1f} ± {r.std_return:.1f}",
            f"{r.arrival:.2f}",
            f"{r.steps:.0f}",
            f"{r.collisions:.1f}",
            f"{r.return_collision:.1f}",
            str(ranked.index(r) + 1),
        )
    show(table)


def register(parent: typer.Typer) -> None:
    """Add this command group to ``parent``."""
    parent.add_typer(app)
