"""Terminal output shared by commands: metric tables and progress bars (rich)."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from flockctl.config import Config
from flockctl.evaluation import Controller, EvalResult, eval_seeds, evaluate
from flockctl.metrics import CI_METHOD
from flockctl.runs import mcap_metadata

console = Console()

SUMMARY_KEYS = ("return", "arrival_fraction", "steps", "stragglers", "time_to_arrival_mean",
                "collisions", "min_distance", "polarisation", "mean_flockmates",
                "cohesion_radius", "path_length_ratio", "control_effort")  # fmt: skip


def _cell(stat: dict[str, Any]) -> str:
    if not stat.get("n"):
        return "—"
    return escape(
        f"{stat['mean']:.4g}  [{stat['ci_low']:.4g}, {stat['ci_high']:.4g}]  iqm {stat['iqm']:.4g}"
    )


def metrics_table(
    title: str, columns: Sequence[tuple[str, dict[str, dict[str, Any]]]],
    keys: Sequence[str] = SUMMARY_KEYS,
) -> Table:  # fmt: skip
    """Aggregates of several evaluations side by side: mean [95 % CI] and IQM per metric."""
    table = Table(title=escape(title), caption=escape(f"mean [{CI_METHOD} CI], IQM over episodes"))
    table.add_column("metric")
    for name, _ in columns:
        table.add_column(escape(name), justify="right")
    for key in keys:
        table.add_row(key, *(_cell(agg[key]) for _, agg in columns if key in agg))
    return table


@contextmanager
def progress_bar(what: str, total: int) -> Iterator[Any]:
    """A progress bar; yields ``advance_to(k)`` for ``k`` items done."""
    with Progress(
        TextColumn(what), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
        console=console, transient=False,
    ) as bar:  # fmt: skip
        task = bar.add_task(what, total=total)

        def advance_to(k: int) -> None:
            bar.update(task, completed=k)

        yield advance_to


def paired_line(what: str, diff: dict[str, Any]) -> str:
    """One line for a paired difference: mean and 95 % CI, and whether the CI excludes 0."""
    if not diff.get("n"):
        return f"{what}: no episodes"
    lo, hi = diff["ci_low"], diff["ci_high"]
    verdict = "better" if lo > 0 else "worse" if hi < 0 else "no significant difference"
    return f"{what}: {diff['mean']:+.4g} [{lo:+.4g}, {hi:+.4g}] per seed ({verdict})"


def evaluate_with_progress(
    cfg: Config, controller: Controller, run: Path, record_dir: Path | None, what: str = "episodes"
) -> EvalResult:
    """``evaluate`` on the evaluation seeds with a progress bar, episodes recorded (when
    ``eval.record_mcap``) into ``record_dir`` with the run's MCAP metadata."""
    seeds = eval_seeds(cfg)
    record = record_dir if cfg.eval.record_mcap else None
    with progress_bar(what, len(seeds)) as advance:
        return evaluate(cfg, controller, seeds, record_dir=record,
                        metadata=mcap_metadata(run, cfg), on_episode_end=advance)  # fmt: skip
