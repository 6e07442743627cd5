"""Helpers shared by every command: the `[CONF] [KEY=VALUE]...` arguments and config loading."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Annotated

import typer

from flockctl.config import Config, ConfigError, ConfigSource, compose

EXIT_CONFIG = 2
"""Exit code of a bad config or override, as of a command-line usage error."""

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
        "env.action.low=[0,0,0,0,1].",
        show_default=False,
    ),
]
"""Remaining positionals: config overrides."""


def split_args(conf: str | None, overrides: Sequence[str] | None) -> tuple[str | None, list[str]]:
    """(CONF, overrides), moving a first positional that is an override into the overrides."""
    items = list(overrides or ())
    if conf is not None and ("=" in conf or conf.startswith(("~", "+"))):
        return None, [conf, *items]
    return conf, items


def fail(message: str) -> typer.Exit:
    """Print `error: <message>` on stderr and return the Exit (code 2) to raise."""
    typer.echo(f"error: {message}", err=True)
    return typer.Exit(EXIT_CONFIG)


def load_or_exit(
    conf: str | Path | None, overrides: Sequence[str] | None = None
) -> tuple[Config, ConfigSource]:
    """Compose and validate the config, or print the one-line error and exit with code 2.

    A `conf` that looks like an override (`key=value`) is taken as the first override.
    """
    conf_str, items = split_args(str(conf) if conf is not None else None, overrides)
    try:
        return compose(conf_str, items)
    except ConfigError as exc:
        raise fail(str(exc)) from None
