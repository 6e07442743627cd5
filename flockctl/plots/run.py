"""Every plot of a run folder: ``plot_runs([run, …])`` writes them into each ``run/plots/``.

A run folder holds ``config.yaml``, ``run.json``, ``metrics.json`` and ``episodes/*.mcap``
(docs/model.md §9). Each per-run plot is a ``RunPlot``: a file stem and a function of the loaded
``RunData``. A plot whose input is absent raises ``MissingData`` and is skipped with a
one-line warning. To add a plot (e.g. training curves), append a ``RunPlot`` to
``RUN_PLOTS`` (with ``when`` if it only fits some runs) and, for a new input, a loader
method to ``RunData`` that raises ``MissingData`` when the file is absent.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from matplotlib.figure import Figure

from flockctl.config import Config, ConfigError
from flockctl.io import EpisodeFileError, read_episode
from flockctl.plots._common import obstacles_of, save
from flockctl.plots.compare import compare_runs
from flockctl.plots.reward import penalty_curve, reward_field, scene_from_trace
from flockctl.plots.series import gains_over_time, metric_series
from flockctl.plots.training import read_csv, training_band, training_curves
from flockctl.plots.trajectories import trajectories
from flockctl.runs import Run, RunError, read_json
from flockctl.trace import EpisodeTrace
from flockctl.types import FloatArray

Warn = Callable[[str], None]
"""Receives one-line warnings about skipped plots."""


class MissingData(LookupError):
    """A plot's input is not in the run folder: the plot is skipped, the others are made."""


def warn_stderr(message: str) -> None:
    """Default ``Warn``: ``warning: <message>`` on stderr."""
    print(f"warning: {message}", file=sys.stderr)


@dataclass
class RunData:
    """One run folder's contents, episodes loaded on first use."""

    path: Path
    config: Config
    info: dict[str, Any]
    metrics: dict[str, Any] | None
    episode_files: list[Path]
    _trace: EpisodeTrace | MissingData | None = field(default=None, repr=False)

    @classmethod
    def load(cls, path: Path) -> RunData:
        """Read ``run.json``, ``config.yaml`` and (if present) ``metrics.json`` of ``path``.

        Raises ``RunError`` naming the file when the folder is not a readable run.
        """
        run = Run.open(path)
        try:
            config = run.config()
        except ConfigError as exc:
            raise RunError(f"{path / 'config.yaml'}: {exc}") from None
        metrics_file = path / "metrics.json"
        metrics = read_json(metrics_file) if metrics_file.is_file() else None
        episodes = sorted((path / "episodes").glob("*.mcap"))
        return cls(path, config, run.info.raw, metrics, episodes)

    @property
    def label(self) -> str:
        """``run.json``'s label, else ``metrics.json``'s, else the folder name."""
        return str(self.info.get("label") or (self.metrics or {}).get("label") or self.path.name)

    def trace(self) -> EpisodeTrace:
        """The first episode by file name; ``MissingData`` if there is none or it is unreadable.

        Read once: later calls return the trace, or raise the same ``MissingData`` again.
        """
        if self._trace is None:
            self._trace = self._read_first()
        if isinstance(self._trace, MissingData):
            raise self._trace
        return self._trace

    def training(self) -> tuple[dict[str, FloatArray], dict[str, FloatArray]]:
        """Columns of ``episodes.csv`` and ``evals.csv``; ``MissingData`` if both are absent."""
        files = [self.path / "episodes.csv", self.path / "evals.csv"]
        if not any(f.is_file() for f in files):
            raise MissingData(f"no episodes.csv or evals.csv in {self.path}")
        ep, ev = (read_csv(f) if f.is_file() else {} for f in files)
        return ep, ev

    def _read_first(self) -> EpisodeTrace | MissingData:
        if not self.episode_files:
            return MissingData(f"no episodes in {self.path / 'episodes'}")
        first = self.episode_files[0]
        try:
            trace = read_episode(first)
        except (EpisodeFileError, OSError) as exc:  # a broken file skips its plots only
            return MissingData(f"cannot read {first.name}: {exc}")
        if trace.n_steps < 2:
            return MissingData(f"{first.name} holds {trace.n_steps} step(s), nothing to plot")
        return trace


def _always(run: RunData) -> bool:
    return True


@dataclass(frozen=True)
class RunPlot:
    """A per-run plot: written to ``plots/<name>.png``.

    ``when`` says whether the plot belongs to a run at all (e.g. training curves only for
    ``run.info["kind"] == "train"``): if not it is skipped silently, whereas missing data
    of a run it belongs to (``MissingData``) is warned about.
    """

    name: str
    make: Callable[[RunData], Figure]
    about: str
    when: Callable[[RunData], bool] = _always


def _trajectories(run: RunData) -> Figure:
    trace = run.trace()
    return trajectories(trace, run.config, label=f"{run.label}, seed {_seed(run, trace)}")


def _seed(run: RunData, trace: EpisodeTrace) -> str:
    """The episode's seed from its metadata, else the run's."""
    return str(trace.metadata.get("seed", run.info.get("seed", "?")))


def _reward_field(run: RunData) -> Figure:
    """The field of drone 0 at the start of the first episode, or of the default scene."""
    try:
        trace = run.trace()
    except MissingData:
        return reward_field(run.config, label=f"{run.label}, default scene (no episode)")
    others, dest = scene_from_trace(trace)
    label = f"{run.label}: drone 0 at the start of seed {_seed(run, trace)}"
    return reward_field(
        run.config, others, dest, label=label, obstacles=obstacles_of(trace, run.config)
    )


def _is_training(run: RunData) -> bool:
    return run.info.get("kind") == "train"


def _training(run: RunData) -> Figure:
    return training_curves(*run.training(), label=run.label)


RUN_PLOTS: tuple[RunPlot, ...] = (
    RunPlot("training", _training, "training curves (paper fig. 19) and evals", _is_training),
    RunPlot("trajectories", _trajectories, "paths of the first episode (paper figs. 18, 20)"),
    RunPlot("reward_field", _reward_field, "step reward over the map (paper fig. 16)"),
    RunPlot("penalty", lambda r: penalty_curve(r.config), "time penalty r_p(t) (paper fig. 17)"),
    RunPlot("gains", lambda r: gains_over_time(r.trace(), r.config), "gains per drone"),
    RunPlot("metrics", lambda r: metric_series(r.trace(), r.config), "step metrics"),
)
"""Per-run plots, in the order they are written."""


def plot_run(run: RunData, warn: Warn = warn_stderr) -> list[Path]:
    """Write every ``RUN_PLOTS`` entry of ``run`` whose data exists; returns the files."""
    out = run.path / "plots"
    written = []
    for plot in RUN_PLOTS:
        if not plot.when(run):
            continue
        try:
            fig = plot.make(run)
        except MissingData as exc:
            warn(f"{run.path.name}: skipped {plot.name}.png: {exc}")
            continue
        written.append(save(fig, out / f"{plot.name}.png"))
    return written


def _labels(runs: Sequence[RunData]) -> list[str]:
    """Run labels, made unique with the folder name where two runs share one."""
    labels = [r.label for r in runs]
    return [
        f"{lab} ({r.path.name})" if labels.count(lab) > 1 else lab
        for lab, r in zip(labels, runs, strict=True)
    ]


def plot_comparison(runs: Sequence[RunData], out: Path, warn: Warn = warn_stderr) -> Path | None:
    """``compare_runs`` of the runs that have ``metrics.json``, saved to ``out``."""
    have = [r for r in runs if r.metrics is not None]
    for r in runs:
        if r.metrics is None:
            warn(f"{r.path.name}: no metrics.json, left out of the comparison")
    if len(have) < 2:
        warn(f"skipped {out.name}: fewer than two runs have metrics.json")
        return None
    metrics = [m for m in (r.metrics for r in have) if m is not None]
    return save(compare_runs(list(zip(_labels(have), metrics, strict=True))), out)


def plot_runs(run_dirs: Sequence[Path], warn: Warn | None = None) -> list[Path]:
    """Plots of every run into its ``plots/``; with several runs also ``compare.png`` in the
    first one given. Returns the files written. Every folder is read before anything is
    drawn, so a bad folder (``RunError``) stops the command before it writes a file. A study
    folder gets its report's figures (learning curves, paired differences) in its ``plots/``."""
    say = warn or warn_stderr
    from flockctl.study.plan import STUDY_FILE  # a study folder draws its report's figures

    studies = [Path(p) for p in run_dirs if (Path(p) / STUDY_FILE).is_file()]
    runs = [RunData.load(Path(p)) for p in run_dirs if Path(p) not in studies]
    written: list[Path] = []
    for study in studies:
        from flockctl.plots.study import study_figures
        from flockctl.study.gather import build

        written += study_figures(build([study]), study / "plots")
    for run in runs:
        written += plot_run(run, say)
    if len(runs) > 1:
        path = plot_comparison(runs, runs[0].path / "plots" / "compare.png", say)
        written += [path] if path is not None else []
        trained = [r for r in runs if _is_training(r) and (r.path / "evals.csv").is_file()]
        if len(trained) > 1:
            curves = [(r.path.name, r.training()[1]) for r in trained]
            fig = training_band(curves, label=", ".join(sorted({r.label for r in trained})))
            written.append(save(fig, runs[0].path / "plots" / "training_band.png"))
    return written
