"""A study folder: the grid written down before any trial starts, and its state as it runs.

``runs/<stamp>_<experiment>_sweep/``:

- ``study.json`` — command, experiment file, base overrides, the grid (axes and values),
  engine, and ``cells`` (each with its ``tune`` run) and ``trials`` (``id``, ``overrides``,
  ``cell``, ``run`` relative to the study, ``status`` ∈ pending|running|done|failed|
  interrupted|stale, ``seconds``, ``error``), rewritten atomically as trials change state;
- ``trials/NNN_<cell>_s<seed>/`` — ordinary training run folders (``flockctl.preflight.new_run``);
- ``tunes/cNN_<cell>/`` — one ``baseline tune`` run per cell: the best constant gains of the
  cell's world, tuned on ``baseline.tune_seed_offset + k`` (30000…), apart from the
  evaluation seeds (10000…) and the seeds that select checkpoints (40000…).

Every trial's config is composed and checked (``flockctl.preflight``) before the folder is
made, so a bad grid fails with one line and leaves nothing behind.
"""

from __future__ import annotations

import re
import sys
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from datetime import datetime
from pathlib import Path

from flockctl.config import ConfigError, ConfigSource, compose, display_path
from flockctl.runs import (
    Run,
    RunError,
    Status,
    create_run,
    make_folder,
    read_json,
    runs_root,
    stamp,
    write_json,
)
from flockctl.study.grid import Point, axes, cell_name, expand, size

STUDY_FILE = "study.json"
MAX_TRIALS = 1000
"""Trials a grid may have unless ``--max-trials`` raises the limit."""
TRIAL_DISK_MB = 8.0
"""Disk one trial of the default budget takes (checkpoints, curves, episodes) [MB]: a run
folder of ``conf/default.yaml`` measured 6–8 MB."""


@dataclass
class Trial:
    """One training run of the grid."""

    id: int
    overrides: list[str]
    """Every override of the trial: the base ones, then its grid point."""
    cell: str
    run: str
    """Its run folder, relative to the study."""
    status: Status = Status.PENDING
    seconds: float | None = None
    error: str | None = None
    notes: list[str] = field(default_factory=list)
    """What happened to it on the way, in order: a worker lost and the trial resumed from
    its checkpoint elsewhere, say."""


@dataclass
class Cell:
    """The trials that differ only by seed, and the tune run of their world."""

    name: str
    overrides: list[str]
    tune: str
    """Its tune run folder, relative to the study."""
    status: Status = Status.PENDING
    seconds: float | None = None
    error: str | None = None
    notes: list[str] = field(default_factory=list)
    """As a trial's: a tune whose worker was lost is searched again from its start."""


@dataclass
class Study:
    """A study folder and what ``study.json`` holds."""

    path: Path
    experiment: str
    conf: str
    base: list[str]
    grid: dict[str, list[str]]
    engine: str
    command: list[str]
    cells: list[Cell] = field(default_factory=list)
    trials: list[Trial] = field(default_factory=list)
    created: str = ""
    focus: frozenset[str] | None = None
    """The cells a resume runs (``sweep --resume --cell``), None for all; not saved. Counts,
    ETA and the exit status speak of these cells only."""

    def save(self) -> None:
        """Rewrite ``study.json`` atomically."""
        data = {k: v for k, v in asdict(self).items() if k not in ("path", "focus")}
        write_json(self.path / STUDY_FILE, {"kind": "sweep", **data})

    @classmethod
    def load(cls, path: Path) -> Study:
        """Read a study folder; ``RunError`` if it is not one."""
        if not (path / STUDY_FILE).is_file():
            raise RunError(f"{path} is not a study folder (no {STUDY_FILE})")
        data = read_json(path / STUDY_FILE)
        try:
            cells = [Cell(**c) for c in data["cells"]]
            trials = [Trial(**t) for t in data["trials"]]
            study = cls(
                path,
                data["experiment"],
                data["conf"],
                list(data["base"]),
                dict(data["grid"]),
                data["engine"],
                list(data["command"]),
                cells,
                trials,
                data.get("created", ""),
            )
        except (KeyError, TypeError, AttributeError, ValueError) as exc:
            raise RunError(f"{path / STUDY_FILE} is malformed ({exc})") from None
        if not study.cells or not study.trials:
            raise RunError(f"{path / STUDY_FILE} lists no {'cells' if not cells else 'trials'}")
        names = {c.name for c in study.cells}
        items: list[Cell | Trial] = [*study.cells, *study.trials]
        for item in items:
            folder = item.tune if isinstance(item, Cell) else item.run
            _within(path, folder, STUDY_FILE)
            try:
                item.status = Status(item.status)
            except ValueError:
                raise RunError(f"{path / STUDY_FILE}: unknown status {item.status!r}") from None
            if isinstance(item, Trial) and item.cell not in names:
                raise RunError(f"{path / STUDY_FILE}: trial {item.id} names no cell of the study")
        return study

    def in_focus(self, cell: str) -> bool:
        """Whether the cell called ``cell`` is one this run of the study works on."""
        return self.focus is None or cell in self.focus

    def focused(self) -> list[Trial]:
        """The trials of the cells in focus (all of them without a focus)."""
        return [t for t in self.trials if self.in_focus(t.cell)]

    def cell(self, name: str) -> Cell:
        """The cell called ``name``."""
        return next(c for c in self.cells if c.name == name)

    def refresh(self) -> None:
        """Read every trial's and tune's status from its run folder (a worker that died
        leaves its run ``stale``; one that finished after the sweep died, ``done``)."""
        items: list[Cell | Trial] = [*self.cells, *self.trials]
        for item in items:
            folder = self.path / (item.tune if isinstance(item, Cell) else item.run)
            item.status = Run.open(folder).status


def _within(study: Path, folder: object, source: str) -> Path:
    """``study / folder`` for a folder named in ``source``, refused unless it is a relative
    path that stays inside the study (a hand-edited ``"run": "../victim"``)."""
    if not isinstance(folder, str) or not folder:
        raise RunError(f"{study / source} names a folder that is not a path: {folder!r}")
    rel = Path(folder)
    inside = not rel.is_absolute() and ".." not in rel.parts
    target = (study / rel).resolve()
    if not inside or not target.is_relative_to(study.resolve()) or target == study.resolve():
        raise RunError(f"{study / source} names {folder!r}, outside the study folder {study}")
    return study / rel


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9.]+", "-", text).strip("-")[:60] or "all"


def create(
    conf: str | None,
    overrides: Sequence[str],
    engine: str = "local",
    argv: Sequence[str] | None = None,
    root: Path | None = None,
    max_trials: int = MAX_TRIALS,
) -> Study:
    """Compose and check every trial of the grid, then write the study folder.

    The experiment file's ``sweep:`` strings come first, the command line's after them (a
    key given on both takes the command line's values). A grid of more than ``max_trials``
    trials is refused before anything is composed.
    """
    from flockctl.preflight import new_run, preflight

    base_cfg, source = compose(conf, [o for o in overrides if not _is_sweep(o)])
    raw = [*base_cfg.sweep, *overrides]
    grid = axes(raw)
    count = size(raw)
    if count > max_trials:
        raise RunError(
            f"the grid has {count:,} trials, more than the limit of {max_trials:,} "
            f"(about {count * TRIAL_DISK_MB / 1024:,.1f} GB of run folders at "
            f"~{TRIAL_DISK_MB:g} MB a trial): narrow it, or raise --max-trials"
        )
    points = expand(raw)
    if len(points) < 1:
        raise RunError("the sweep has no trials")
    configs = [compose(conf, p.overrides)[0] for p in points]
    for cfg in configs:
        preflight(cfg, "train")
        if cfg.agent.init_gains == "feedback" and cfg.baseline.law != "feedback":
            raise ConfigError(
                "agent.init_gains=feedback starts each trial at its cell's feedback law: "
                "set baseline.law=feedback so the cell's tune tunes one"
            )
    cells: dict[tuple[str, ...], Point] = {}
    for p in points:
        cells.setdefault(p.cell, p)
    root = runs_root() if root is None else root
    path = make_folder(root, f"{stamp()}_{base_cfg.experiment}_sweep")
    study = Study(
        path=path,
        experiment=base_cfg.experiment,
        conf=display_path(source.config_file),
        base=[a.override(a.values[0]) for a in grid if not a.swept],  # as the trials have them
        grid={a.key: list(a.values) for a in grid if a.swept},
        engine=engine,
        command=list(sys.argv if argv is None else argv),
        created=datetime.now().isoformat(timespec="seconds"),
    )
    for k, (key, p) in enumerate(cells.items()):
        cfg, src = compose(conf, [*p.overrides])
        name = cell_name(key)
        tune_run, _ = new_run(
            "tune", cfg, src, root=path / "tunes", name=f"c{k:02d}_{_slug(name)}", pending=True
        )
        study.cells.append(Cell(name, list(key), str(tune_run.relative_to(path))))
    for i, (p, cfg) in enumerate(zip(points, configs, strict=True)):
        name = cell_name(p.cell)
        folder = f"{i:03d}_{_slug(name)}_s{cfg.seed}"
        src = ConfigSource(source.config_dir, source.experiment, p.overrides)
        # checked above (preflight): the folder only
        run = create_run("train", cfg, src, root=path / "trials", name=folder, pending=True)
        study.trials.append(Trial(i, list(p.overrides), name, str(run.relative_to(path))))
    study.save()
    return study


def _is_sweep(raw: str) -> bool:
    return any(a.swept for a in axes([raw]))


def summary(study: Study) -> dict[Status, int]:
    """How many trials are in each status."""
    counts = dict.fromkeys(Status, 0)
    for t in study.focused():
        counts[t.status] = counts.get(t.status, 0) + 1
    return counts
