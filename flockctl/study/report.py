"""Reports across training seeds: the learned schedule against the cell's tuned constant gains.

``build(sources)`` reads studies (their done trials) or training run folders and groups them
into cells (runs that differ only by seed). Per cell, from each trial's final evaluation
(``metrics.json``: its episodes, and the reference's — the tuned gains flown on the same
seeds) it computes, over the (training seeds × episodes) matrices:

- the learned return: mean and IQM, with a two-way bootstrap 95 % interval
  (``stats.two_way``: whole training seeds and whole evaluation episodes resampled);
- the tuned constant gains' return (the same for every seed: same seeds, same gains);
- the paired difference learned − tuned per episode, with the same interval; a cell names a
  winner only where that interval excludes 0;
- the probability of improvement: the share of paired episodes the learned schedule wins
  (ties count ½), with its interval, inside [0, 1];
- arrival fraction, steps, collisions and incursions of both, with intervals inside their
  support.

``generalise(report, generalisation_worlds(report, ns))`` flies every shared policy at other
drone counts without retraining, beside constant gains re-tuned at each N (tunes cached per
world and N).
``write(report, out)`` writes ``report.md``, ``results.csv``, ``results.json`` and the
figures: learning curves per cell, paired differences per cell, return against N.
"""

from __future__ import annotations

import csv
import hashlib
import json
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from flockctl.config import Config, to_yaml
from flockctl.runs import RunError, Status, read_json, run_config, run_info, stamp, status
from flockctl.stats import CI_METHOD, Summary, bootstrap, iqm_rows
from flockctl.study.grid import SEED
from flockctl.study.plan import STUDY_FILE, Study

ONE_SEED = "one seed"
"""The verdict of a cell of a single training seed."""
EPISODE_METRICS = ("return", "arrival_fraction", "steps", "collisions", "incursions")
"""Per-episode metrics a report compares (one a run did not record summarises as empty)."""


@dataclass(frozen=True)
class SeedRun:
    """One training seed of a cell: its folder and its final evaluation, paired."""

    run: Path
    seed: int
    learned: dict[str, list[float]]
    """Per-episode values of ``EPISODE_METRICS``, in evaluation-seed order."""
    tuned: dict[str, list[float]]
    episodes: list[int]
    """The evaluation seeds."""
    gains: tuple[float, ...]
    source: str


@dataclass
class CellReport:
    """Learned vs tuned in one cell, across training seeds."""

    name: str
    runs: list[SeedRun]
    learned: dict[str, Summary] = field(default_factory=dict)
    tuned: dict[str, Summary] = field(default_factory=dict)
    difference: Summary | None = None
    improvement: Summary | None = None
    """Probability of improvement: share of paired episodes won (ties ½)."""

    @property
    def winner(self) -> str:
        """``learned`` or ``tuned`` where the difference's interval excludes 0, else ``tie``;
        ``one seed`` for a cell of one training seed, whose interval holds the episodes'
        spread but not the seeds', so it cannot name a winner."""
        d = self.difference
        if len(self.runs) < 2:
            return ONE_SEED
        if d is None or not d.excludes_zero or d.low is None:
            return "tie"
        return "learned" if d.low > 0 else "tuned"


@dataclass
class GeneralisationRow:
    """A cell's shared policies flown at N drones, beside gains re-tuned at that N."""

    cell: str
    n: int
    learned: Summary
    tuned: Summary
    difference: Summary
    tuned_gains: tuple[float, ...]

    @property
    def winner(self) -> str:
        """As for ``CellReport.winner``."""
        d = self.difference
        if not d.excludes_zero or d.low is None:
            return "tie"
        return "learned" if d.low > 0 else "tuned"


@dataclass
class Report:
    """Every cell of the sources, and the generalisation matrix if asked for."""

    sources: list[Path]
    cells: list[CellReport]
    generalisation: list[GeneralisationRow] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    """Runs left out (not done, no metrics), one line each."""


def _values(rows: Sequence[dict[str, Any]], key: str) -> list[float]:
    return [float("nan") if r.get(key) is None else float(r[key]) for r in rows]


def seed_run(run: Path) -> SeedRun:
    """A finished training run's final evaluation and its reference, paired by seed."""
    metrics_file = run / "metrics.json"
    if not metrics_file.is_file():
        raise RunError(f"{run} has no metrics.json (not finished?)")
    m = read_json(metrics_file)
    try:
        ref = m.get("reference") or {}
        learned, tuned = m.get("episodes", []), ref.get("episodes", [])
        if not learned or [r["seed"] for r in learned] != [r["seed"] for r in tuned]:
            raise RunError(f"{metrics_file} holds no paired reference episodes")
        return SeedRun(
            run=run,
            seed=int(run_info(run).get("seed", 0)),
            learned={k: _values(learned, k) for k in EPISODE_METRICS},
            tuned={k: _values(tuned, k) for k in EPISODE_METRICS},
            episodes=[int(r["seed"]) for r in learned],
            gains=tuple(float(g) for g in ref.get("gains", ())),
            source=str(ref.get("source", "")),
        )
    except (AttributeError, KeyError, TypeError, ValueError) as exc:
        raise RunError(f"{metrics_file} is malformed ({type(exc).__name__}: {exc})") from None


def _cell_of_run(run: Path) -> tuple[str, str]:
    """(key, label) of a run given on its own: runs whose resolved configs differ only by the
    seed share a key; the label is the experiment and the overrides but the seed."""
    info = run_info(run)
    cfg = run_config(run).model_dump(mode="json")
    cfg.pop(SEED, None)
    key = hashlib.sha256(json.dumps(cfg, sort_keys=True).encode()).hexdigest()[:8]
    rest = [o for o in info.get("overrides", []) if not o.startswith(f"{SEED}=")]
    return key, " ".join([str(info.get("experiment", "")), *rest]).strip()


def _study_label(study: Study, experiments: Sequence[str]) -> str:
    """A study's name among several: its experiment, or its folder where two studies share one
    (cells of different studies are never merged: each was paired with its own tuned gains)."""
    return study.experiment if experiments.count(study.experiment) == 1 else study.path.name


def gather(sources: Sequence[Path]) -> tuple[dict[str, list[Path]], list[str]]:
    """Runs by cell, from studies (done trials) and training run folders; and what was left
    out, one line each."""
    cells: dict[str, list[Path]] = {}
    skipped: list[str] = []
    loose: dict[str, tuple[str, list[Path]]] = {}
    sources = list({src.resolve(): src for src in sources}.values())  # each source once
    studies = {src: Study.load(src) for src in sources if (src / STUDY_FILE).is_file()}
    in_studies = {(s.path / t.run).resolve() for s in studies.values() for t in s.trials}
    sources = [s for s in sources if s in studies or s.resolve() not in in_studies]
    experiments = [s.experiment for s in studies.values()]
    for src in sources:
        if src in studies:
            study = studies[src]
            study.refresh()
            prefix = _study_label(study, experiments) if len(studies) > 1 else ""
            for t in study.trials:
                if t.status == Status.DONE:
                    name = f"{prefix}: {t.cell}" if prefix and t.cell != "all" else prefix or t.cell
                    cells.setdefault(name, []).append(study.path / t.run)
                else:
                    skipped.append(f"{study.path / t.run}: {t.status}")
        else:
            info = run_info(src)
            if info.get("kind") != "train":
                raise RunError(f"{src} is a {info.get('kind')} run, not a training run or study")
            if status(src) != Status.DONE:
                skipped.append(f"{src}: {status(src)}")
                continue
            key, label = _cell_of_run(src)
            loose.setdefault(key, (label, []))[1].append(src)
    labels = [label for label, _ in loose.values()]
    for key, (label, runs) in loose.items():
        name = f"{label} [{key}]" if labels.count(label) > 1 else label
        cells.setdefault(name, []).extend(runs)
    seen: set[Path] = set()  # a run given loose and inside a study given too counts once
    unique: dict[str, list[Path]] = {}
    for name, runs in cells.items():
        for run in runs:
            if run.resolve() not in seen:
                seen.add(run.resolve())
                unique.setdefault(name, []).append(run)
    return unique, skipped


def _matrix(runs: Sequence[SeedRun], side: str, key: str) -> np.ndarray:
    return np.array([getattr(r, side)[key] for r in runs], dtype=np.float64)


def cell_report(name: str, runs: list[SeedRun]) -> CellReport:
    """The statistics of one cell (see the module docstring)."""
    episodes = {tuple(r.episodes) for r in runs}
    if len(episodes) != 1:
        raise RunError(f"cell {name!r}: its runs were evaluated on different seeds")
    rep = CellReport(name, sorted(runs, key=lambda r: r.seed))
    for key in EPISODE_METRICS:
        learned_k, tuned_k = _matrix(rep.runs, "learned", key), _matrix(rep.runs[:1], "tuned", key)
        recorded = np.isfinite(learned_k).all() and np.isfinite(tuned_k).all()
        rep.learned[key] = Summary.of_matrix(learned_k) if recorded else Summary.of([])
        rep.tuned[key] = Summary.of(list(tuned_k[0])) if recorded else Summary.of([])
    learned, tuned = _matrix(rep.runs, "learned", "return"), _matrix(rep.runs, "tuned", "return")
    rep.difference = Summary.of_matrix(learned - tuned)
    rep.improvement = Summary.of_matrix((learned > tuned) + 0.5 * (learned == tuned))
    return rep


def build(sources: Sequence[Path]) -> Report:
    """A report of every cell of ``sources`` (studies and training run folders)."""
    cells, skipped = gather(sources)
    if not cells:
        raise RunError("nothing to report: no finished training run in " +
                       ", ".join(str(s) for s in sources))  # fmt: skip
    reports = [cell_report(name, [seed_run(r) for r in runs]) for name, runs in cells.items()]
    return Report(list(sources), reports, skipped=skipped)


# --- generalisation to other N ------------------------------------------------------------


def _world_key(cfg: Config) -> str:
    """What a tune depends on: the world, the reward and the tuner's settings."""
    text = to_yaml({"env": cfg.env.model_dump(mode="json"),
                    "scenario": cfg.scenario.model_dump(mode="json"),
                    "reward": cfg.reward.model_dump(mode="json"),
                    "baseline": cfg.baseline.model_dump(mode="json")})  # fmt: skip
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def cached_tune(cfg: Config, cache: Path) -> tuple[float, ...]:
    """The best constant gains of ``cfg``'s world, tuned once and kept in ``cache``."""
    from flockctl.baseline import new_run, tune_run, tuned_gains

    folder = cache / f"n{cfg.env.n_drones}_{_world_key(cfg)}"
    if (folder / "best_gains.json").is_file() and status(folder) == Status.DONE:
        return tuned_gains(folder, cfg)[0]
    if folder.exists():  # an unfinished tune: start it again, its files set aside
        folder.rename(folder.with_name(f"{folder.name}.unfinished-{stamp()}"))
    cache.mkdir(parents=True, exist_ok=True)
    run, _ = new_run("tune", cfg, root=cache, name=folder.name)
    return tune_run(cfg, run).search.best.gains


def generalisation_worlds(report: Report, ns: Sequence[int]) -> dict[str, list[Config]]:
    """Each shared-policy cell's config at every N of ``ns``, checked (composes, fits in
    memory, the world can be sampled) before anything is tuned or flown."""
    from flockctl.baseline import preflight

    worlds: dict[str, list[Config]] = {}
    if not ns:
        return worlds
    for cell in report.cells:
        if run_config(cell.runs[0].run).env.control != "shared":
            continue
        worlds[cell.name] = [run_config(cell.runs[0].run, [f"env.n_drones={n}"]) for n in ns]
        for cfg_n in worlds[cell.name]:
            preflight(cfg_n, "tune")
    return worlds


def generalise(
    report: Report, worlds: dict[str, list[Config]], cache: Path,
    progress: Callable[[str], None] | None = None,
) -> Report:  # fmt: skip
    """Fly every shared policy of the report in its cell's ``worlds`` (its config at other
    N, from ``generalisation_worlds``; no retraining), beside constant gains re-tuned at
    that N, on the evaluation seeds; fills ``report.generalisation``. Cells of central
    policies are left out (their network is sized for one N)."""
    from flockctl.envs.vec import make_vec_env
    from flockctl.evaluation import constant, eval_seeds, evaluate
    from flockctl.learn.agents import build_model, controller, load_weights

    for cell in report.cells:
        if cell.name not in worlds:
            report.skipped.append(f"cell {cell.name}: central control, not flown at other N")
            continue
        for cfg_n in worlds[cell.name]:
            n = cfg_n.env.n_drones
            if progress is not None:
                progress(f"{cell.name}: N = {n}")
            gains = cached_tune(cfg_n, cache)
            seeds = eval_seeds(cfg_n)
            tuned = [r["return"] for r in evaluate(cfg_n, constant(gains), seeds).rows]
            learned = []
            for seed_run_ in cell.runs:
                cfg = run_config(seed_run_.run, [f"env.n_drones={n}"])
                weights = seed_run_.run / f"{cfg.train.final_checkpoint}.zip"
                model = build_model(cfg, make_vec_env(cfg, n_flocks=1))
                load_weights(model, weights, cfg)
                rows = evaluate(cfg, controller(model, cfg), seeds).rows
                learned.append([r["return"] for r in rows])
            m, t = np.array(learned), np.array(tuned)
            report.generalisation.append(GeneralisationRow(
                cell.name, n, Summary.of_matrix(m), Summary.of(list(t)),
                Summary.of_matrix(m - t[None, :]), gains))  # fmt: skip
    return report


# --- output ---------------------------------------------------------------------------------


def _num(x: float | None, fmt: str = ".1f") -> str:
    return "—" if x is None else format(x, fmt)


def _ci(s: Summary | None, fmt: str = ".1f", signed: bool = False) -> str:
    if s is None or s.mean is None:
        return "—"
    f = ("+" if signed else "") + fmt
    return f"{format(s.mean, f)} [{format(s.low or 0.0, f)}, {format(s.high or 0.0, f)}]"


def _verdict(winner: str) -> str:
    if winner == ONE_SEED:
        return "none: one training seed (the interval holds no seed variance)"
    return "tie (interval includes 0)" if winner == "tie" else f"**{winner}**"


def markdown(report: Report) -> str:
    """``report.md``: tables a paper could paste."""
    lines = ["# Learned gain schedule vs tuned constant gains", "",
             f"Intervals: {CI_METHOD}; over training seeds × evaluation episodes a two-way "
             "bootstrap (whole seeds and whole episodes resampled), so an interval is about a "
             "new training seed flying new scenes. A cell names a winner only where the "
             "interval of the paired difference excludes 0.", "",
             "| cell | seeds | learned return (mean [95 % CI]) | IQM | tuned return | "
             "learned − tuned (paired) | P(learned > tuned) | winner | arrival (learned / tuned) "
             "| steps (learned / tuned) | collisions (learned / tuned) "
             "| incursions (learned / tuned) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for c in report.cells:
        lines.append(
            f"| {c.name} | {len(c.runs)} | {_ci(c.learned['return'])} | "
            f"{_num(c.learned['return'].iqm)} | {_ci(c.tuned['return'])} | "
            f"{_ci(c.difference, signed=True)} | {_ci(c.improvement, '.2f')} | "
            f"{_verdict(c.winner)} | "
            f"{_num(c.learned['arrival_fraction'].mean, '.2f')} / "
            f"{_num(c.tuned['arrival_fraction'].mean, '.2f')} | "
            f"{_num(c.learned['steps'].mean)} / {_num(c.tuned['steps'].mean)} | "
            f"{_num(c.learned['collisions'].mean, '.2f')} / "
            f"{_num(c.tuned['collisions'].mean, '.2f')} | "
            f"{_num(c.learned['incursions'].mean, '.2f')} / "
            f"{_num(c.tuned['incursions'].mean, '.2f')} |"
        )
    lines += ["", "Tuned constant gains per cell (K_a, K_s, K_al, K_c, K_d):", ""]
    for c in report.cells:
        r = c.runs[0]
        lines.append(f"- {c.name}: [{', '.join(f'{g:.3g}' for g in r.gains)}] "
                     f"({_relative(r.source, report.sources)})")  # fmt: skip
    if report.generalisation:
        lines += ["", "## Generalisation to other N (shared policies, no retraining)", "",
                  "| cell | N | learned return | tuned at N | learned − tuned | winner |",
                  "|---|---|---|---|---|---|"]  # fmt: skip
        for g in report.generalisation:
            lines.append(f"| {g.cell} | {g.n} | {_ci(g.learned)} | {_ci(g.tuned)} | "
                         f"{_ci(g.difference, signed=True)} | {_verdict(g.winner)} |")  # fmt: skip
    if report.skipped:
        lines += ["", "Left out:", "", *(f"- {s}" for s in report.skipped)]
    return "\n".join(lines) + "\n"


def _relative(path: str, sources: Sequence[Path]) -> str:
    """``path`` relative to the source folder it lies in, if any."""
    for src in sources:
        try:
            return str(Path(path).relative_to(src))
        except ValueError:
            continue
    return path


def rows(report: Report) -> list[dict[str, Any]]:
    """One row per cell, as ``results.csv`` holds them."""
    out = []
    for c in report.cells:
        row: dict[str, Any] = {"cell": c.name, "seeds": len(c.runs), "winner": c.winner}
        for side in ("learned", "tuned"):
            for key in EPISODE_METRICS:
                s = getattr(c, side)[key]
                row |= {f"{side}_{key}_{k}": v for k, v in s.as_dict().items() if k != "n"}
        for name, s in (("difference", c.difference), ("improvement", c.improvement)):
            row |= {f"{name}_{k}": v for k, v in (s.as_dict() if s else {}).items() if k != "n"}
        row["tuned_gains"] = " ".join(f"{g:.6g}" for g in c.runs[0].gains)
        out.append(row)
    return out


def as_json(report: Report) -> dict[str, Any]:
    """``results.json``."""
    return {
        "ci": CI_METHOD,
        "sources": [str(s) for s in report.sources],
        "cells": rows(report),
        "runs": {c.name: [str(r.run) for r in c.runs] for c in report.cells},
        "generalisation": [{**asdict(g), "winner": g.winner} for g in report.generalisation],
        "skipped": report.skipped,
    }


def curves(run: Path) -> tuple[np.ndarray, np.ndarray]:
    """(timesteps, mean return) of a run's periodic evaluations (``evals.csv``)."""
    f = run / "evals.csv"
    if not f.is_file():
        return np.zeros(0), np.zeros(0)
    with f.open(newline="") as fh:
        data = [(float(r["timesteps"]), float(r["return"])) for r in csv.DictReader(fh)]
    arr = np.array(data, dtype=np.float64).reshape(-1, 2)
    return arr[:, 0], arr[:, 1]


def curve_band(runs: Sequence[SeedRun]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(timesteps, IQM, low, high) across seeds at the evaluation times they share."""
    series = [curves(r.run) for r in runs]
    common = sorted(set.intersection(*(set(t.tolist()) for t, _ in series))) if series else []
    t = np.array(common)
    vals = np.array([[dict(zip(ts.tolist(), ys.tolist(), strict=True))[x] for x in common]
                     for ts, ys in series])  # fmt: skip
    if not common:
        return t, t, t, t
    iqm = iqm_rows(vals.T)
    band = [bootstrap(vals[:, k], iqm_rows) for k in range(len(common))]
    return t, iqm, np.array([b[0] for b in band]), np.array([b[1] for b in band])


def output_folder(sources: Sequence[Path], out: Path | None = None) -> Path:
    """Where a report of ``sources`` goes, made (and checked writable) now: ``out``, else
    the first study's ``report/``, else a new ``<stamp>_report`` folder under the runs root."""
    from flockctl.runs import make_folder, runs_root

    if out is None:
        study = next((s for s in sources if (s / STUDY_FILE).is_file()), None)
        if study is None:
            return make_folder(runs_root(), f"{stamp()}_report")
        out = study / "report"
    if out.exists() and not out.is_dir():
        raise RunError(f"--out {out} is a file, not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".writable"
        probe.touch()
        probe.unlink()
    except OSError as exc:
        raise RunError(f"cannot write the report to {out}: {exc.strerror or exc}") from None
    return out


def write(report: Report, out: Path) -> list[Path]:
    """Write ``report.md``, ``results.csv``, ``results.json`` and the figures into ``out``."""
    from flockctl.plots.study import study_figures

    out.mkdir(parents=True, exist_ok=True)
    (out / "report.md").write_text(markdown(report))
    table = rows(report)
    with (out / "results.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(table[0]))
        w.writeheader()
        w.writerows(table)
    if report.generalisation:
        with (out / "generalisation.csv").open("w", newline="") as f:
            gen = [{"cell": g.cell, "n": g.n, **{f"learned_{k}": v for k, v in
                    g.learned.as_dict().items()}, **{f"tuned_{k}": v for k, v in
                    g.tuned.as_dict().items()}, **{f"difference_{k}": v for k, v in
                    g.difference.as_dict().items()}, "winner": g.winner} for g in
                   report.generalisation]  # fmt: skip
            w = csv.DictWriter(f, fieldnames=list(gen[0]))
            w.writeheader()
            w.writerows(gen)
    (out / "results.json").write_text(json.dumps(as_json(report), indent=2, allow_nan=False))
    return [out / "report.md", out / "results.csv", out / "results.json",
            *study_figures(report, out)]  # fmt: skip
