"""`flockctl config ...`: inspect the composed config."""

from __future__ import annotations

import dataclasses

import typer

from flockctl.cli._common import ConfArg, OverridesArg, load
from flockctl.config import display_path, reward_constants, to_yaml

app = typer.Typer(
    name="config",
    no_args_is_help=True,
    help="Inspect the composed, validated config.\n\n"
    "Example: flockctl config show conf/paper.yaml env.n_drones=3",
)


@app.command("show")
def show(conf: ConfArg = None, overrides: OverridesArg = None) -> None:
    """Print the resolved config as YAML, then the derived reward constants h, k_f, k_e, k_p.

    Example: flockctl config show conf/paper.yaml env.n_drones=3 reward.k_f=0.3
    """
    cfg, source = load(conf, overrides)
    typer.echo(f"# experiment file: {display_path(source.config_file)}")
    if source.overrides:
        typer.echo(f"# overrides: {' '.join(source.overrides)}")
    typer.echo(to_yaml(cfg), nl=False)
    derived = dataclasses.asdict(reward_constants(cfg.env, cfg.reward))
    typer.echo("# derived (docs/model.md §3.1): computed from the config, not part of it")
    typer.echo(to_yaml({"derived": derived}), nl=False)


def register(parent: typer.Typer) -> None:
    """Add this command group to ``parent``."""
    parent.add_typer(app)
