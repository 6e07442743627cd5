"""Terminal output shared by commands: metric tables, JSON documents and progress bars.

Results go to stdout, progress and notes to stderr. A table printed to a file or a pipe is
laid out at its natural width (rich would wrap it at 80 columns, splitting numbers), and
``--json`` replaces the tables by one JSON document with the same results.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from typing import Any

import numpy as np
import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TaskID,
    TextColumn,
    TimeElapsedColumn,
)
from rich.table import Table

from flockctl.measure.evaluation import EvalResult, Reference
from flockctl.measure.metrics import paired_difference
from flockctl.measure.stats import CI_METHOD, Summary, same_law, share_two_way
from flockctl.runs import Status

console = Console()
"""stdout: results."""
notes = Console(stderr=True)
"""stderr: progress bars and notes."""

SUMMARY_KEYS = (
    "return",
    "arrival_fraction",
    "steps",
    "stragglers",
    "time_to_arrival_mean",
    "collisions",
    "min_distance",
    "polarisation",
    "mean_flockmates",
    "cohesion_radius",
    "path_length_ratio",
    "control_effort",
)

JsonOpt = typer.Option("--json", help="Print the results as one JSON document instead.")


def _cell(stat: Summary) -> str:
    if not stat.n or stat.mean is None:
        return "—"
    return escape(f"{stat.mean:.4g}  [{stat.low:.4g}, {stat.high:.4g}]  iqm {stat.iqm:.4g}")


def metrics_table(
    title: str,
    columns: Sequence[tuple[str, Mapping[str, Summary]]],
    keys: Sequence[str] = SUMMARY_KEYS,
) -> Table:
    """Summaries of several evaluations side by side: mean [95 % interval] and IQM."""
    table = Table(title=escape(title), caption=escape(f"mean [{CI_METHOD}], IQM over episodes"))
    table.add_column("metric", no_wrap=True)
    for name, _ in columns:
        table.add_column(escape(name), justify="right", no_wrap=True)
    for key in keys:
        table.add_row(key, *(_cell(agg[key]) for _, agg in columns if key in agg))
    return table


def show(table: Table) -> None:
    """Print ``table`` to stdout; off a terminal at its natural width, so no cell wraps."""
    if console.is_terminal:
        console.print(table)
        return
    width = Console(width=10_000).measure(table).maximum
    Console(width=max(width, 40), soft_wrap=False).print(table)


def emit_json(document: Mapping[str, Any]) -> None:
    """Print one JSON document on stdout."""
    typer.echo(json.dumps(document, indent=2, allow_nan=False))


def summaries(aggregates: Mapping[str, Summary]) -> dict[str, dict[str, float | int | None]]:
    """Summaries in their JSON form."""
    return {k: v.as_dict() for k, v in aggregates.items()}


class Bar:
    """A progress bar on stderr that appears once ``start(total)`` (or the first update)
    is called, so that nothing is drawn before the work has passed its checks."""

    def __init__(self, what: str, quiet: bool) -> None:
        self.what, self.quiet = what, quiet
        self._bar: Progress | None = None
        self._task: TaskID | None = None

    def start(self, total: int | None = None) -> None:
        """Show the bar (idempotent)."""
        if self._bar is not None or self.quiet:
            return
        self._bar = Progress(
            TextColumn(self.what),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            console=notes,
        )
        self._bar.start()
        self._task = self._bar.add_task(self.what, total=total)

    def __call__(self, done: int) -> None:
        """``done`` items finished."""
        self.start()
        if self._bar is not None and self._task is not None:
            self._bar.update(self._task, completed=done)

    def stop(self) -> None:
        """Take the bar down."""
        if self._bar is not None:
            self._bar.stop()


@contextmanager
def progress_bar(what: str, total: int | None = None, quiet: bool = False) -> Iterator[Bar]:
    """A ``Bar`` for the block, shown at once when ``total`` is given (nothing if ``quiet``)."""
    bar = Bar(what, quiet)
    if total is not None:
        bar.start(total)
    try:
        yield bar
    finally:
        bar.stop()


def paired_line(what: str, diff: Summary) -> str:
    """One line for a paired difference: mean and 95 % interval, and whether it excludes 0."""
    if not diff.n or diff.mean is None or diff.low is None or diff.high is None:
        return f"{what}: no episodes"
    if same_law(diff):
        verdict = "the same law: the difference is float32 rounding"
    elif diff.excludes_zero:
        verdict = "better" if diff.low > 0 else "worse"
    else:
        verdict = "no significant difference: the interval includes 0"
    return f"{what}: {diff.mean:+.4g} [{diff.low:+.4g}, {diff.high:+.4g}] per seed ({verdict})"


def headroom_line(result: EvalResult, constant: Reference, feedback: Reference) -> str:
    """The headroom of a world (feedback law − tuned constant, paired on the same seeds) and,
    where its interval excludes 0, the share of it ``result`` takes:
    (learned − constant) / (feedback − constant), with its bootstrap interval."""
    head = paired_difference(feedback.result.rows, constant.result.rows)
    line = paired_line("headroom (feedback law − tuned constant)", head).replace(" per seed", "")
    if not (head.excludes_zero and head.low is not None and head.low > 0):
        return f"{line}: no headroom shown, so no share of it to take"
    rows = zip(result.rows, constant.result.rows, feedback.result.rows, strict=True)
    gains = [(r["return"] - c["return"], f["return"] - c["return"]) for r, c, f in rows]
    gained, room = np.asarray(gains).T
    share, low, high = share_two_way(gained[None, :], room)
    return f"{line}; the learner takes {share:.0%} [{low:.0%}, {high:.0%}] of it"


def note(message: str) -> None:
    """A one-line note on stderr (``warning: …`` and the like)."""
    typer.echo(message, err=True)


SHOWN = (
    Status.DONE,
    Status.RUNNING,
    Status.PENDING,
    Status.FAILED,
    Status.INTERRUPTED,
    Status.STALE,
)
"""The columns of a sweep's live table."""


class StudyTable:
    """A live table of a sweep on stderr: trials done/running/pending/failed and the ETA.

    ``begin(study, jobs)`` names the study folder and starts it; on a terminal it redraws in
    place, otherwise it prints a line whenever the counts change. Nothing is shown before
    ``begin``, so an error found before the study exists prints nothing else.
    """

    def __init__(self) -> None:
        self.study: Any = None
        self.jobs = 1
        self._live: Any = None
        self._last = ""

    def _render(self) -> Table:
        from flockctl.study.engines import eta
        from flockctl.study.plan import summary

        counts = summary(self.study)
        left = eta(self.study, self.jobs)
        table = Table(title=escape(f"sweep {self.study.path.name}"), show_edge=False)
        for key in SHOWN:
            table.add_column(key, justify="right", no_wrap=True)
        table.add_column("tunes done", justify="right", no_wrap=True)
        table.add_column("ETA", justify="right", no_wrap=True)
        tunes = sum(c.status == Status.DONE for c in self.study.cells)
        when = "—" if left is None else f"{left / 60:.1f} min"
        table.add_row(*(str(counts[k]) for k in SHOWN), f"{tunes}/{len(self.study.cells)}", when)
        return table

    def __enter__(self) -> StudyTable:
        return self

    def begin(self, study: Any, jobs: int) -> None:
        """Name the study folder on stdout and start showing its state."""
        self.study, self.jobs = study, jobs
        typer.echo(f"study folder: {study.path}")
        if notes.is_terminal:
            from rich.live import Live

            self._live = Live(self._render(), console=notes, refresh_per_second=2)
            self._live.__enter__()

    def update(self, study: Any) -> None:
        """Show the study's current state."""
        self.study = study
        if self._live is not None:
            self._live.update(self._render())
            return
        from flockctl.study.engines import eta
        from flockctl.study.plan import summary

        line = ", ".join(f"{v} {k}" for k, v in summary(study).items() if v)
        if line != self._last:
            self._last = line
            left = eta(study, self.jobs)
            when = "" if left is None else f" (ETA {left / 60:.1f} min)"
            typer.echo(f"trials: {line}{when}", err=True)

    def __exit__(self, *exc: object) -> None:
        if self._live is not None:
            self._live.__exit__(None, None, None)
