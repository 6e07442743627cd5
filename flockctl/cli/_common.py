"""Arguments shared by every command: `[CONF] [KEY=VALUE]...`, and config loading."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Annotated

import typer

from flockctl.config import Config, ConfigSource, compose

ConfArg = Annotated[
    str | None,
    typer.Argument(
        metavar="CONF",
        help="Experiment YAML file, or a config folder (its default.yaml); "
        "default conf/default.yaml.",
        show_default=False,
    ),
]
"""First positional of every command that takes a config."""

OverridesArg = Annotated[
    list[str] | None,
    typer.Argument(
        metavar="KEY=VALUE",
        help="Hydra overrides, e.g. env.n_drones=3 reward=paper env.v_max=null "
        "baseline.gains=[5,20,1,0.1,0.25].",
        show_default=False,
    ),
]
"""Remaining positionals: config overrides."""

EpisodesOpt = Annotated[
    int | None, typer.Option("--episodes", help="Evaluation episodes (sets eval.episodes).")
]
JsonFlag = Annotated[
    bool, typer.Option("--json", help="Print the results as one JSON document instead.")
]


def split_args(conf: str | None, overrides: Sequence[str] | None) -> tuple[str | None, list[str]]:
    """(CONF, overrides), moving a first positional that is an override into the overrides."""
    items = list(overrides or ())
    if conf is not None and ("=" in conf or conf.startswith(("~", "+"))):
        return None, [conf, *items]
    return conf, items


def load(
    conf: str | Path | None, overrides: Sequence[str] | None = None
) -> tuple[Config, ConfigSource]:
    """Compose and validate the config (a ``ConfigError`` is turned into exit 2 by ``main``).

    A `conf` that looks like an override (`key=value`) is taken as the first override.
    """
    return compose(*split_args(str(conf) if conf is not None else None, overrides))


def announce_compilation() -> None:
    """When the simulator's kernels are not in numba's cache (the first run after an install
    or an update), say so on stderr and compile them in two processes (``flockctl.warm``)."""
    from flockctl.sim.core import compiled
    from flockctl.warm import warm

    if not compiled():
        typer.echo(
            "compiling the simulator (first run after an install or an update, about a minute)…",
            err=True,
        )
        warm(quiet=True)


def episodes_override(episodes: int | None) -> list[str]:
    """``--episodes K`` as the override it stands for."""
    return [f"eval.episodes={episodes}"] if episodes is not None else []
