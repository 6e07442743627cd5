"""The `flockctl` command.

Each command group lives in its own file of this folder and exposes a `typer.Typer` named
`app` (with `name=` set); add the module to `_COMMANDS` to register it. Commands take the
`ConfArg`/`OverridesArg` parameters of `flockctl.cli._common` and load their config with
`load_or_exit(conf, overrides)`, which turns a bad config into `error: ...` and exit code 2.
Every help text carries an `Example:` line (tests/test_cli_config.py checks each command).
"""

from __future__ import annotations

import sys

import typer

from flockctl.cli import (
    baseline_cmd,
    config_cmd,
    eval_cmd,
    plot_cmd,
    replay_cmd,
    reward_cmd,
    train_cmd,
)
from flockctl.cli._common import EXIT_CONFIG
from flockctl.config import ConfigError

app = typer.Typer(
    name="flockctl",
    help="Learned gain scheduling for boids + potential-field UAV flocking: simulator, "
    "baselines, reward audit and RL training, driven by one typed config.\n\n"
    "Example: flockctl config show conf/smoke.yaml env.n_drones=3",
    no_args_is_help=True,
    pretty_exceptions_show_locals=False,
)

_COMMANDS = (config_cmd, reward_cmd, baseline_cmd)
"""Command-group modules, each with a Typer `app`."""

for _module in _COMMANDS:
    app.add_typer(_module.app)

_VERBS = (train_cmd, eval_cmd, plot_cmd, replay_cmd)
"""Single-command modules, each with a `NAME` and a `command` function."""

for _verb in _VERBS:
    app.command(_verb.NAME)(_verb.command)


def main() -> None:
    """Console entry point: run the app; a config error is one line on stderr, exit code 2."""
    try:
        app()
    except ConfigError as exc:
        typer.echo(f"error: {exc}", err=True)
        sys.exit(EXIT_CONFIG)


if __name__ == "__main__":
    main()
