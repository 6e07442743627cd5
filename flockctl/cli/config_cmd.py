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
    """Print the resolved config as YAML, then the derived reward constants h, k_f, k_e, k_p
    (and the map and its tiles when env.density or env.tile sets them).

    Example: flockctl config show conf/paper.yaml env.n_drones=3 reward.k_f=0.3
    """
    cfg, source = load(conf, overrides)
    typer.echo(f"# experiment file: {display_path(source.config_file)}")
    if source.overrides:
        typer.echo(f"# overrides: {' '.join(source.overrides)}")
    typer.echo(to_yaml(cfg), nl=False)
    derived: dict[str, object] = dataclasses.asdict(reward_constants(cfg.env, cfg.reward))
    e = cfg.env
    if e.density is not None or e.tile is not None:  # the map and tiles of §2.8
        derived |= {"width": e.width, "height": e.height, "tiles": list(e.tiles),
                    "tile_size": list(e.tile_size)}  # fmt: skip
    typer.echo("# derived (docs/model.md §3.1, §2.8): computed from the config, not part of it")
    typer.echo(to_yaml({"derived": derived}), nl=False)


def register(parent: typer.Typer) -> None:
    """Add this command group to ``parent``."""
    parent.add_typer(app)
