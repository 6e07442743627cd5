"""The `flockctl` command.

Each command (or command group) lives in its own file of this folder and adds itself to the
app with `register(app)`. Commands parse, call a library entry point and print. Every user
error is a `flockctl.errors.UserError` and every usage error typer's; `main` turns both into
one `error: <message>` line on stderr and exit code 2, here and nowhere else; an interrupted
run (Ctrl-C, SIGTERM) exits with 130, a full disk with 1. Every help text carries an
`Example:` line (tests/test_cli.py checks each command).
"""

from __future__ import annotations

import errno
import os
import sys
import warnings
from collections.abc import Sequence
from typing import Annotated

import typer

from flockctl import __version__
from flockctl.cli import (
    baseline_cmd,
    config_cmd,
    eval_cmd,
    plot_cmd,
    replay_cmd,
    report_cmd,
    reward_cmd,
    sweep_cmd,
    train_cmd,
)
from flockctl.errors import UserError
from flockctl.runs import Interrupted

EXIT_USER = 2
"""Exit code of a user error (bad config, run folder, checkpoint, …), as of a usage error."""
EXIT_FAILED = 1
"""Exit code of work that could not go on (a full disk)."""
DISK_ERRORS = (errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS)
"""Errors of the file system under a run, reported as one line: no space, over quota, a
file-size limit, read-only."""
EXIT_INTERRUPTED = 130
"""Exit code of a run stopped by Ctrl-C or SIGTERM (128 + SIGINT)."""

app = typer.Typer(
    name="flockctl",
    help="Learned gain scheduling for boids + potential-field UAV flocking: simulator, "
    "baselines, reward audit and RL training, driven by one typed config.\n\n"
    "Example: flockctl config show conf/smoke.yaml env.n_drones=3",
    no_args_is_help=True,
    rich_markup_mode=None,  # docstrings are hard-wrapped: join their single line breaks
    pretty_exceptions_show_locals=False,
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"flockctl {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[
        bool,
        typer.Option("--version", callback=_version, is_eager=True, help="Print the version."),
    ] = False,
) -> None:
    """Learned gain scheduling for boids + potential-field UAV flocking."""


for _module in (
    config_cmd,
    reward_cmd,
    baseline_cmd,
    train_cmd,
    sweep_cmd,
    eval_cmd,
    report_cmd,
    plot_cmd,
    replay_cmd,
):
    _module.register(app)


def _usage_errors() -> tuple[type[Exception], ...]:
    """The usage-error classes of the typer in use: click's ``ClickException`` in older
    releases, the copy of it that newer ones bundle (a ``typer.TyperException``)."""
    return tuple(k for k in typer.BadParameter.__mro__ if k.__name__ == "ClickException")


USAGE_ERRORS = _usage_errors()


def usage_line(exc: Exception) -> str:
    """A usage error as one line naming the problem and where to read the usage."""
    message = exc.format_message() if hasattr(exc, "format_message") else str(exc)
    message = " ".join(str(message).split())
    ctx = getattr(exc, "ctx", None)
    path = getattr(ctx, "command_path", None) or "flockctl"
    return f"error: {message} (see: {path} --help)"


def _one_line(message: Warning | str, category: type[Warning], *_: object, **__: object) -> str:
    return f"warning: {message}\n"


def main(argv: Sequence[str] | None = None) -> None:
    """Console entry point: run the app; every way of ending becomes its exit code."""
    warnings.formatwarning = _one_line  # library warnings as `warning: …` lines
    try:
        args = list(argv) if argv is not None else None
        code = app(args=args, prog_name="flockctl", standalone_mode=False)
        if code == EXIT_INTERRUPTED:  # typer turns a KeyboardInterrupt into a silent Exit(130)
            typer.echo("interrupted", err=True)
    except UserError as exc:
        typer.echo(f"error: {exc}", err=True)
        code = EXIT_USER
    except Interrupted as exc:
        typer.echo(f"{exc}", err=True)
        code = exc.exit_code
    except (KeyboardInterrupt, typer.Abort):
        typer.echo("interrupted", err=True)
        code = EXIT_INTERRUPTED
    except USAGE_ERRORS as exc:
        if type(exc).__name__ == "NoArgsIsHelpError":  # a bare group: its help, as asked
            exc.show()  # type: ignore[attr-defined]
        else:
            typer.echo(usage_line(exc), err=True)
        code = EXIT_USER
    except BrokenPipeError:
        # The reader of stdout went away (`flockctl … | head`): stop writing to it quietly.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        code = 141
    except OSError as exc:
        if exc.errno not in DISK_ERRORS:
            raise
        where = f" {exc.filename}" if exc.filename else ""
        typer.echo(f"error: cannot write{where}: {exc.strerror} (the work stopped there)", err=True)
        code = EXIT_FAILED
    sys.exit(code if isinstance(code, int) else 0)


if __name__ == "__main__":
    main()
