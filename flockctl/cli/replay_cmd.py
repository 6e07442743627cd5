"""`flockctl replay`: an MCAP episode as an animation (GIF or MP4), headless."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from flockctl.cli._report import progress_bar

NAME = "replay"


def command(
    episode: Annotated[Path, typer.Argument(help="An episode file (.mcap).", show_default=False)],
    out: Annotated[
        Path | None, typer.Option("--out", help="Output .gif or .mp4; default beside the file.")
    ] = None,
    fps: Annotated[int, typer.Option("--fps", min=1, max=120, help="Frames per second.")] = 20,
) -> None:
    """Render a recorded episode as an animation: drones, velocities, destinations, trails.

    Example: flockctl replay runs/20261212-0800_default_train_s0/episodes/seed_010000.mcap
    """
    from flockctl.io import read_episode
    from flockctl.plots import check_output, render_animation
    from flockctl.plots.animate import animation_steps

    target = episode.with_suffix(".gif") if out is None else out
    trace = read_episode(episode)
    check_output(target, fps)  # before the progress bar and the frames
    with progress_bar("frames", len(animation_steps(trace))) as advance:
        render_animation(trace, target, fps=fps, progress=lambda done, _total: advance(done))
    typer.echo(str(target))


def register(parent: typer.Typer) -> None:
    """Add this command to ``parent``."""
    parent.command(NAME)(command)
