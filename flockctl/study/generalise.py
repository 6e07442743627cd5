"""A report's shared policies flown at other drone counts, without retraining, beside
constant gains re-tuned at each N (tunes cached per world and N).

``generalise(report, generalisation_worlds(report, ns), cache)``: the worlds are composed and
checked (memory, a world that can be sampled) before the first tune starts.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from flockctl.baselines.task import Law
from flockctl.config import Config
from flockctl.measure.stats import Summary
from flockctl.runs import Run
from flockctl.study.gather import CellReport, GeneralisationRow, Report, search_of, yardsticks


def cached_tune(cfg: Config, cache: Path, law: Law = "constant") -> Path:
    """The folder of ``cfg``'s task's ``law`` tune (``flockctl.baselines.task``), tuned once
    and kept in ``cache``: a feedback tune holds the constant law it started from too."""
    from flockctl.baselines.task import cached_tune as tuned_once

    return tuned_once(cfg, law, root=cache)


def generalisation_worlds(
    report: Report, ns: Sequence[int], overrides: Sequence[str] = ()
) -> dict[str, list[Config]]:
    """Each shared-policy cell's config at every N of ``ns``, with ``overrides`` (a smaller
    tune or fewer episodes where N is large, e.g. ``baseline.tune_budget=32``) applied,
    checked (composes, fits in memory, the world can be sampled) before anything is tuned
    or flown."""
    from flockctl.learn.policy import load_policy
    from flockctl.preflight import preflight

    worlds: dict[str, list[Config]] = {}
    if not ns:
        return worlds
    for cell in report.cells:
        first = cell.runs[0].run
        if first.config().env.control != "shared":
            report.skipped.append(f"cell {cell.name}: central control, not flown at other N")
            continue
        worlds[cell.name] = [first.config([f"env.n_drones={n}", *overrides]) for n in ns]
        for k, cfg_n in enumerate(worlds[cell.name]):
            preflight(cfg_n, "tune")
            # every policy loads there (an --eval-set may change its layout): each at the
            # first N, the first at every N, before anything is tuned
            for run in cell.runs if k == 0 else cell.runs[:1]:
                load_policy(*_flown(run.run, cfg_n.env.n_drones, overrides))
    return worlds


def _flown(run: Run, n: int, overrides: Sequence[str]) -> tuple[Config, Path]:
    """A trial's own config at ``n`` drones with the report's ``overrides``, and the
    checkpoint its final evaluation flew."""
    cfg = run.config([f"env.n_drones={n}", *overrides])
    return cfg, run.path / f"{cfg.train.final_checkpoint}.zip"


def _warm_start(cfg: Config, gains: Sequence[float]) -> Config:
    """``cfg`` whose tune starts from ``gains`` (round 1 holds them: never worse on the
    tuning seeds than the gains tuned at the cell's own N)."""
    baseline = cfg.baseline.model_copy(update={"gains": tuple(float(g) for g in gains)})
    return cfg.model_copy(update={"baseline": baseline})


def _tail(rows: Sequence[dict[str, float]]) -> tuple[float, float]:
    """Mean share of drones landed, and share of episodes that stranded a drone."""
    arrived = [float(r["arrival_fraction"]) for r in rows]
    return float(np.mean(arrived)), float(np.mean([a < 1.0 for a in arrived]))


def _law_at_n(cell: CellReport, world: Config) -> Law:
    """The tune a cell's row at another N needs: the feedback law's too where the cell was
    compared with one and the world (with the report's ``--eval-set``) still asks for it."""
    return (
        "feedback" if cell.headroom is not None and world.baseline.law == "feedback" else "constant"
    )


def _converged(folder: Path) -> bool | None:
    """Whether the constant tune in ``folder`` converged, from its ``search.json``."""
    value = search_of(str(folder)).get("converged")
    return value if isinstance(value, bool) else None


def generalise(
    report: Report,
    worlds: dict[str, list[Config]],
    cache: Path,
    progress: Callable[[str], None] | None = None,
    overrides: Sequence[str] = (),
) -> Report:
    """Fly every shared policy of the report in its cell's ``worlds`` (its config at other
    N with ``overrides``, from ``generalisation_worlds``; no retraining), beside constant
    gains re-tuned at that N (the search started from the cell's own tuned gains, which are
    flown there too), on the evaluation seeds; fills ``report.generalisation``. A cell
    compared with a feedback law gets one tuned at each N too (from that N's constant tune),
    and its headroom and the learner's share of it. Cells of central policies are left out
    (their network is sized for one N)."""
    import torch

    from flockctl.baselines.constant import tuned_gains
    from flockctl.baselines.feedback import tuned_law
    from flockctl.learn.agents import controller
    from flockctl.learn.policy import load_policy
    from flockctl.measure.evaluation import constant, eval_seeds, evaluate

    for cell in report.cells:
        if cell.name not in worlds:
            continue  # generalisation_worlds said why
        own = cell.runs[0].gains
        for world in worlds[cell.name]:
            start = time.perf_counter()
            cfg_n = _warm_start(world, own)
            n = cfg_n.env.n_drones
            if progress is not None:
                progress(f"{cell.name}: N = {n}")
            folder = cached_tune(cfg_n, cache, _law_at_n(cell, world))
            gains = tuned_gains(folder, cfg_n)[0]
            found = tuned_law(folder, cfg_n)
            seeds = eval_seeds(cfg_n)
            tuned_rows = evaluate(cfg_n, constant(gains), seeds).rows
            moved = [r["return"] for r in evaluate(cfg_n, constant(own), seeds).rows]
            tuned = [r["return"] for r in tuned_rows]
            learned, learned_rows = [], []
            for seed_run_ in cell.runs:
                cfg, model = load_policy(*_flown(seed_run_.run, n, overrides))
                torch.manual_seed(cfg.eval.seed_offset)  # sampled actions: eval's draws
                act = controller(model, cfg, cfg.eval.deterministic)
                rows = evaluate(cfg, act, seeds).rows
                learned.append([r["return"] for r in rows])
                learned_rows += rows
            m, t = np.array(learned), np.array(tuned)
            l_arr, l_str = _tail(learned_rows)
            t_arr, t_str = _tail(tuned_rows)
            row = GeneralisationRow(
                cell.name,
                n,
                Summary.of_matrix(m),
                Summary.of(list(t)),
                Summary.of_matrix(m - t[None, :]),
                gains,
                transferred=Summary.of(moved),
                arrival=(l_arr, t_arr),
                stranded=(l_str, t_str),
                contact={
                    key: (
                        Summary.of_matrix(
                            np.array([r[key] for r in learned_rows]).reshape(m.shape)
                        ),
                        Summary.of([r[key] for r in tuned_rows]),
                    )
                    for key in ("collisions", "incursions")
                    if all(key in r for r in learned_rows + tuned_rows)
                },
                tune_converged=_converged(folder),
            )
            if found is not None:
                law, _ = found
                f = np.array(
                    [r["return"] for r in evaluate(cfg_n, law.controller(cfg_n), seeds).rows]
                )
                row.feedback = Summary.of(list(f))
                row.headroom, row.above_feedback, row.share = yardsticks(m, t, f)
            row.seconds = time.perf_counter() - start
            report.generalisation.append(row)
    return report
