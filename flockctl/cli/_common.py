"""Arguments shared by every command: `[CONF] [KEY=VALUE]...`, and config loading."""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from flockctl.config import Config, ConfigSource, compose
from flockctl.errors import UserError

if TYPE_CHECKING:
    from flockctl.io.live import LiveView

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
LiveOpt = Annotated[
    str | None,
    typer.Option(
        "--live",
        metavar="[HOST:]PORT",
        help="Serve a live Foxglove view on ws://HOST:PORT (HOST default 127.0.0.1; port 0: "
        "any free port, printed): the episode files' channels, one flock shown.",
        show_default=False,
    ),
]
LiveRateOpt = Annotated[
    float | None,
    typer.Option(
        "--live-rate",
        metavar="HZ",
        help="With --live: at most HZ frames a second of wall time, the steps between "
        "skipped (default 30).",
        show_default=False,
    ),
]
LiveFlockOpt = Annotated[
    int | None,
    typer.Option(
        "--live-flock",
        metavar="K",
        min=0,
        help="With --live: the flock of each batch shown (default 0: the first seed's).",
        show_default=False,
    ),
]
LiveWaitFlag = Annotated[
    bool,
    typer.Option(
        "--live-wait", help="With --live: wait for a viewer to subscribe before the run starts."
    ),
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


@contextmanager
def live_view(
    address: str | None,
    rate: float | None,
    flock: int | None,
    wait: bool,
    flags: Mapping[str, bool] | None = None,
) -> Iterator[LiveView | None]:
    """The live view ``--live`` asks for, bound (a bad address or a port in use is a
    ``UserError`` before any work), announced on stderr once its channels are advertised,
    stopped after the block; None without ``--live``, whose companion options (``flags``:
    more of them, by name) are then refused."""
    if address is None:
        given = [("--live-rate", rate is not None), ("--live-flock", flock is not None)]
        given += [("--live-wait", wait), *(flags or {}).items()]
        for name, used in given:
            if used:
                raise UserError(f"{name} serves the live view: add --live [HOST:]PORT")
        yield None
        return
    from flockctl.io.live import DEFAULT_RATE, LiveView  # foxglove's server: only when asked

    def announce(view: LiveView) -> None:  # once every check passed, before the run
        then = "; the run waits for a viewer" if wait else ""
        where = f"{view.url} (Foxglove: Open connection → Foxglove WebSocket)"
        typer.echo(f"live view: {where}{then}", err=True)

    rate = DEFAULT_RATE if rate is None else rate
    with LiveView(address, rate=rate, flock=flock or 0, wait=wait, announce=announce) as view:
        yield view
