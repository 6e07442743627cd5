"""Reports across training seeds, the data: the learned schedule against each cell's tuned
constant gains.

``build(sources)`` reads studies (their done trials) or training run folders — each source
once, each run once — and groups them into cells (runs that differ only by seed). Per cell,
from each trial's final evaluation (``metrics.json``: its episodes, and the reference's — the
tuned gains flown on the same seeds) it computes, over the (training seeds × episodes)
matrices:

- the learned return: mean and IQM, with a two-way bootstrap 95 % interval
  (``stats.two_way``: whole training seeds and whole evaluation episodes resampled);
- the tuned constant gains' return (the same for every seed: same seeds, same gains);
- the paired difference learned − tuned per episode, with the same interval; a cell names a
  winner only where that interval excludes 0, a cell of one training seed none at all, and a
  learned win with more collisions or incursions than the tuned law's past
  ``CONTACT_MARGIN`` none either;
- the median and IQM of the paired differences, and per side the episodes that ended with a
  drone stranded (not landed at ``t_max``): the tail beside the mean;
- the probability of improvement: the share of paired episodes the learned schedule wins
  (ties count ½), with its interval, inside [0, 1];
- arrival fraction, steps, collisions and incursions of both, with intervals inside their
  support;
- how many of its trials plateaued (``train.until: plateau``) and how many ran to the cap,
  whose verdict may still move with budget.

``flockctl.study.generalise`` adds other drone counts; ``flockctl.study.output`` writes the
tables, ``flockctl.plots.study`` the figures.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any

import numpy as np

from flockctl.config import ConfigError
from flockctl.learn.stopping import Stop, eval_curve
from flockctl.measure.stats import Summary, bootstrap, iqm_rows, same_law, share_two_way
from flockctl.runs import Run, RunError, Status, read_json
from flockctl.study.grid import SEED
from flockctl.study.plan import STUDY_FILE, Study


class Verdict(StrEnum):
    """Every verdict a report names, in one place (each reads as its text)."""

    LEARNED = "learned"
    """The learned schedule's paired difference over the tuned law lies above 0."""
    TUNED = "tuned"
    """… below 0."""
    TIE = "tie"
    """Its interval includes 0."""
    ONE_SEED = "one seed"
    """A cell of a single training seed: its interval holds no seed variance."""
    SAME = "same law"
    """Learned and tuned differ by rounding only (``stats.SAME_LAW``)."""
    NOT_CONVERGED = "tune not converged"
    """The constant tune did not converge (its ``search.json``): the lower yardstick may
    still rise, so no winner is named against it."""
    MORE_CONTACT = "more contact"
    """The learned schedule wins on return with collisions or incursions risen past
    ``CONTACT_MARGIN``."""
    NO_HEADROOM = "no headroom"
    """Between the yardsticks: the feedback law's gain over the constant is not shown."""
    BEATS_FEEDBACK = "learner beats the feedback law"
    """Between the yardsticks: learned − feedback lies above 0."""


ONE_SEED, SAME = Verdict.ONE_SEED, Verdict.SAME
NOT_CONVERGED, MORE_CONTACT = Verdict.NOT_CONVERGED, Verdict.MORE_CONTACT
CONTACT_MARGIN = (0.1, 0.10)
"""A learned win is named only while its mean collisions and incursions per episode stay
within the tuned law's + max(0.1, 10 % of it): a packed flock earns the flocking term."""
AIM_SHARE, AIM_ARRIVAL = 0.10, 0.95
"""The aim a cell meets: on every training seed the learned schedule beats the tuned law by
at least 10 % of the tuned return's magnitude (paired, over that seed's episodes), lands at
least 95 % of its drones, and its collisions and incursions stay within ``CONTACT_MARGIN``."""
EPISODE_METRICS = ("return", "arrival_fraction", "steps", "collisions", "incursions")
"""Per-episode metrics a report compares (one a run did not record summarises as empty)."""


@dataclass(frozen=True)
class SeedRun:
    """One training seed of a cell: its run and its final evaluation, paired."""

    run: Run
    seed: int
    learned: dict[str, list[float]]
    """Per-episode values of ``EPISODE_METRICS``, in evaluation-seed order."""
    tuned: dict[str, list[float]]
    episodes: list[int]
    """The evaluation seeds."""
    gains: tuple[float, ...]
    source: str
    stop: Stop
    """How its training ended: plateaued, or at the cap ``train.total_timesteps``."""
    feedback: dict[str, list[float]] | None = None
    """Per-episode values of the cell's tuned feedback law on the same seeds, when its tune
    has one (docs/model.md §6.1)."""
    tune: dict[str, Any] = field(default_factory=dict)
    """The cell's tune's ``search.json`` (empty when it cannot be read): whether it
    converged, how far apart its restarts ended, and the feedback law's search."""


@dataclass
class CellReport:
    """Learned vs tuned in one cell, across training seeds."""

    name: str
    runs: list[SeedRun]
    learned: dict[str, Summary] = field(default_factory=dict)
    tuned: dict[str, Summary] = field(default_factory=dict)
    difference: Summary | None = None
    median_difference: float | None = None
    """Median of the paired differences over training seeds × episodes (the tail beside the
    mean: ``difference.iqm`` is the interquartile mean)."""
    improvement: Summary | None = None
    """Probability of improvement: share of paired episodes won (ties ½)."""
    stranded: dict[str, tuple[int, int]] = field(default_factory=dict)
    """Per side, (episodes with a drone not landed at t_max, episodes): the learned side over
    training seeds × episodes, the tuned side over its episodes (the same for every seed)."""
    reward: str = ""
    """The reward the cell trained under: preset, the flocking term's normaliser (and its
    cut, docs/model.md §3.1) and N, e.g. ``delivery, r_f over others, N = 9``."""
    feedback: dict[str, Summary] = field(default_factory=dict)
    """The tuned feedback law's metrics (empty when the cell's tune has none)."""
    headroom: Summary | None = None
    """Feedback law − tuned constant, paired per episode: what a schedule of the law's family
    gains here."""
    above_feedback: Summary | None = None
    """Learned − feedback law, paired (training seeds × episodes)."""
    share: tuple[float, float, float] | None = None
    """Where the headroom's interval lies above 0: (learned − tuned) / headroom and its
    two-way interval, the share of the headroom the learner takes."""

    @property
    def verdict(self) -> str:
        """Between the two yardsticks: ``no headroom`` (the feedback law's gain over the
        tuned constant has an interval that includes 0 or lies below), ``learner beats the
        feedback law``, or ``headroom: learner takes X %``; with the constant-law verdict's
        contact rule and seed count. Without a feedback law, the constant-law ``winner``."""
        return between_verdict(
            self.winner, self.headroom, self.above_feedback, self.share, self.contact_rose()
        )

    @property
    def tune_converged(self) -> bool | None:
        """Whether the cell's constant tune converged (None: its record says nothing)."""
        value = self.runs[0].tune.get("converged")
        return value if isinstance(value, bool) else None

    @property
    def at_cap(self) -> int:
        """Trials whose training ran to the cap instead of plateauing: the cell's verdict may
        still move with budget."""
        return sum(r.stop.ended == "cap" for r in self.runs)

    @property
    def winner(self) -> str:
        """``learned`` or ``tuned`` where the difference's interval excludes 0, else ``tie``;
        ``one seed`` for a cell of one training seed, whose interval holds the episodes'
        spread but not the seeds', so it cannot name a winner."""
        if len(self.runs) < 2:
            return ONE_SEED
        if self.tune_converged is False:
            return NOT_CONVERGED
        return paired_winner(self.difference, self.contact_rose)

    def aim(self) -> str:
        """``yes`` if the cell meets the aim (``AIM_SHARE``, ``AIM_ARRIVAL``, no more contact),
        else ``no:`` and the first condition that fails, with its worst seed."""
        if len(self.runs) < 2:
            return f"no: {ONE_SEED}"
        shares, arrivals = [], []
        for r in self.runs:
            tuned = float(np.nanmean(r.tuned["return"]))
            edge = float(np.nanmean(np.subtract(r.learned["return"], r.tuned["return"])))
            shares.append((edge / max(abs(tuned), 1e-12), r.seed))
            arrivals.append((float(np.nanmean(r.learned["arrival_fraction"])), r.seed))
        worst, seed = min(shares)
        if worst < AIM_SHARE:
            return f"no: {100 * worst:+.1f} % on seed {seed}"
        low, seed = min(arrivals)
        if low < AIM_ARRIVAL:
            return f"no: arrival {low:.2f} on seed {seed}"
        return f"no: {MORE_CONTACT}" if self.contact_rose() else "yes"

    def contact_rose(self) -> bool:
        """Whether the learned schedule's collisions or incursions per episode rose past
        ``CONTACT_MARGIN`` over the tuned law's."""
        return any(
            contact_rose(self.learned.get(key), self.tuned.get(key))
            for key in ("collisions", "incursions")
        )


def above_zero(s: Summary | None) -> bool:
    """Whether ``s``'s interval lies above 0."""
    return s is not None and s.excludes_zero and s.low is not None and s.low > 0


def paired_winner(d: Summary | None, rose: Callable[[], bool]) -> str:
    """The winner a paired difference learned − tuned names: the same law, a tie, or
    learned (``more contact`` where ``rose()``) or tuned."""
    if same_law(d):
        return SAME
    if d is None or not d.excludes_zero or d.low is None:
        return Verdict.TIE
    if d.low > 0 and rose():
        return MORE_CONTACT
    return Verdict.LEARNED if d.low > 0 else Verdict.TUNED


def yardsticks(
    learned: np.ndarray, tuned: np.ndarray, feedback: np.ndarray
) -> tuple[Summary, Summary, tuple[float, float, float] | None]:
    """Between the two yardsticks, from returns paired per episode (``tuned`` and
    ``feedback`` broadcast to the (training seeds × episodes) ``learned``): the headroom
    feedback − constant, learned − feedback, and where the headroom lies above 0 the share
    of it the learner takes."""
    tuned, feedback = (
        np.broadcast_to(tuned, learned.shape),
        np.broadcast_to(feedback, learned.shape),
    )
    gap = feedback[0] - tuned[0]
    headroom = Summary.of(list(gap))
    share = share_two_way(learned - tuned, gap) if above_zero(headroom) else None
    return headroom, Summary.of_matrix(learned - feedback), share


def contact_rose(learned: Summary | None, tuned: Summary | None) -> bool:
    """Whether the learned side's mean contact count per episode rose past
    ``CONTACT_MARGIN`` over the tuned side's (False where either was not recorded)."""
    if learned is None or tuned is None or learned.mean is None or tuned.mean is None:
        return False
    floor, share = CONTACT_MARGIN
    return learned.mean > tuned.mean + max(floor, share * tuned.mean)


def between_verdict(
    winner: str,
    headroom: Summary | None,
    above: Summary | None,
    share: tuple[float, float, float] | None,
    rose: bool,
) -> str:
    """The verdict between the two yardsticks (``CellReport.verdict``): the constant-law
    ``winner`` where there is no feedback law or it names no comparison (one seed, a tune not
    converged, the same law); else ``learner beats the feedback law`` (``more contact`` where
    ``rose``), ``no headroom`` (``learned; no headroom shown`` where the learner still beats
    the constant law), or ``headroom: learner takes X %``."""
    if headroom is None or winner in (ONE_SEED, NOT_CONVERGED, SAME):
        return winner
    if above_zero(above):
        return MORE_CONTACT if rose else Verdict.BEATS_FEEDBACK
    if not above_zero(headroom) or share is None:
        # a learner that beats (or loses to) the constant law says so even where the
        # headroom's own interval cannot be told from 0 on these episodes
        shown = winner in (Verdict.LEARNED, Verdict.TUNED)
        return f"{winner}; no headroom shown" if shown else Verdict.NO_HEADROOM
    return f"headroom: learner takes {share[0]:.0%}"


@dataclass
class GeneralisationRow:
    """A cell's shared policies flown at N drones, beside gains re-tuned at that N."""

    cell: str
    n: int
    learned: Summary
    tuned: Summary
    difference: Summary
    tuned_gains: tuple[float, ...]
    transferred: Summary | None = None
    """The cell's gains tuned at its own N, flown at this N (the re-tune's starting point)."""
    arrival: tuple[float, float] = (math.nan, math.nan)
    """Mean share of drones landed by t_max: learned, tuned at N."""
    stranded: tuple[float, float] = (math.nan, math.nan)
    """Share of episodes with a drone not landed at t_max: learned, tuned at N."""
    seconds: float = math.nan
    """Wall time of this row: the tunes at N and every evaluation [s]."""
    contact: dict[str, tuple[Summary, Summary]] = field(default_factory=dict)
    """Collisions and incursions per episode: (learned, tuned at N)."""
    tune_converged: bool | None = None
    """Whether the constant tune at N converged (None: its record says nothing)."""
    feedback: Summary | None = None
    """The feedback law tuned at N, its return (None where the cell has no feedback law)."""
    headroom: Summary | None = None
    """Feedback − constant at N, paired per episode."""
    above_feedback: Summary | None = None
    """Learned − feedback at N, paired (training seeds × episodes)."""
    share: tuple[float, float, float] | None = None
    """Where the headroom lies above 0, the share of it the learner takes, with its
    two-way interval."""

    def contact_rose(self) -> bool:
        """As for ``CellReport.contact_rose``."""
        return any(contact_rose(*pair) for pair in self.contact.values())

    @property
    def winner(self) -> str:
        """As for ``CellReport.winner`` (the row's own tune at N, its own contact)."""
        if self.tune_converged is False:
            return NOT_CONVERGED
        return paired_winner(self.difference, self.contact_rose)

    @property
    def verdict(self) -> str:
        """As for ``CellReport.verdict``."""
        return between_verdict(
            self.winner, self.headroom, self.above_feedback, self.share, self.contact_rose()
        )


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


def seed_run(run: Run) -> SeedRun:
    """A finished training run's final evaluation and its reference, paired by seed."""
    metrics_file = run.path / "metrics.json"
    if not metrics_file.is_file():
        raise RunError(f"{run.path} has no metrics.json (not finished?)")
    m = read_json(metrics_file)
    try:
        ref = m.get("reference") or {}
        learned, tuned = m.get("episodes", []), ref.get("episodes", [])
        if not learned or [r["seed"] for r in learned] != [r["seed"] for r in tuned]:
            raise RunError(f"{metrics_file} holds no paired reference episodes")
        return SeedRun(
            run=run,
            seed=run.info.seed,
            learned={k: _values(learned, k) for k in EPISODE_METRICS},
            tuned={k: _values(tuned, k) for k in EPISODE_METRICS},
            episodes=[int(r["seed"]) for r in learned],
            gains=tuple(float(g) for g in ref.get("gains", ())),
            source=str(ref.get("source", "")),
            stop=Stop.read(m.get("stop"), int(m.get("timesteps", 0))),
            feedback=_feedback_values(m, learned),
            tune=search_of(str(ref.get("source", ""))),
        )
    except (AttributeError, KeyError, TypeError, ValueError) as exc:
        raise RunError(f"{metrics_file} is malformed ({type(exc).__name__}: {exc})") from None


def search_of(source: str) -> dict[str, Any]:
    """The ``search.json`` beside a tune's ``best_gains.json`` (empty if none is readable)."""
    if not source:
        return {}
    folder = Path(source)
    folder = folder if folder.is_dir() else folder.parent
    try:
        data = read_json(folder / "search.json")
    except RunError:
        return {}
    return data if isinstance(data, dict) else {}


def _feedback_values(
    metrics: dict[str, Any], learned: Sequence[dict[str, Any]]
) -> dict[str, list[float]] | None:
    """The feedback law's per-episode values in ``metrics.json`` (None without one); its
    seeds must be the learned run's."""
    above = metrics.get("feedback")
    if not isinstance(above, dict):
        return None
    rows = above.get("episodes", [])
    if [r["seed"] for r in rows] != [r["seed"] for r in learned]:
        raise RunError("its feedback law was not flown on the evaluation seeds")
    return {k: _values(rows, k) for k in EPISODE_METRICS}


def _cell_of_run(handle: Run) -> tuple[str, str]:
    """(key, label) of a run given on its own: runs whose resolved configs differ only by the
    seed share a key; the label is the experiment and the overrides but the seed."""
    cfg = handle.config().model_dump(mode="json")
    cfg.pop(SEED, None)
    key = hashlib.sha256(json.dumps(cfg, sort_keys=True).encode()).hexdigest()[:8]
    rest = [o for o in handle.info.overrides if not o.startswith(f"{SEED}=")]
    return key, " ".join([handle.info.experiment, *rest]).strip()


def _study_label(study: Study, experiments: Sequence[str]) -> str:
    """A study's name among several: its experiment, or its folder where two studies share one
    (cells of different studies are never merged: each was paired with its own tuned gains)."""
    return study.experiment if experiments.count(study.experiment) == 1 else study.path.name


def gather(sources: Sequence[Path]) -> tuple[dict[str, list[Run]], list[str]]:
    """Runs by cell, from studies (done trials) and training run folders; and what was left
    out, one line each."""
    cells: dict[str, list[Run]] = {}
    skipped: list[str] = []
    loose: dict[str, tuple[str, list[Run]]] = {}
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
                    cells.setdefault(name, []).append(Run.open(study.path / t.run))
                else:
                    skipped.append(f"{study.path / t.run}: {t.status}")
        else:
            loose_run = Run.open(src)
            if loose_run.info.kind != "train":
                raise RunError(f"{src} is a {loose_run.info.kind} run, not a training run or study")
            if (now := loose_run.status) != Status.DONE:
                skipped.append(f"{src}: {now}")
                continue
            key, label = _cell_of_run(loose_run)
            loose.setdefault(key, (label, []))[1].append(loose_run)
    labels = [label for label, _ in loose.values()]
    for key, (label, runs) in loose.items():
        name = f"{label} [{key}]" if labels.count(label) > 1 else label
        cells.setdefault(name, []).extend(runs)
    seen: set[Path] = set()  # a run given loose and inside a study given too counts once
    unique: dict[str, list[Run]] = {}
    for name, runs in cells.items():
        for run in runs:
            if run.path.resolve() not in seen:
                seen.add(run.path.resolve())
                unique.setdefault(name, []).append(run)
    return unique, skipped


def _matrix(runs: Sequence[SeedRun], side: str, key: str) -> np.ndarray:
    return np.array([getattr(r, side)[key] for r in runs], dtype=np.float64)


def cell_report(name: str, runs: list[SeedRun]) -> CellReport:
    """The statistics of one cell (see the module docstring)."""
    episodes = {tuple(r.episodes) for r in runs}
    if len(episodes) != 1:
        raise RunError(f"cell {name!r}: its runs were evaluated on different seeds")
    rep = CellReport(name, sorted(runs, key=lambda r: r.seed), reward=_reward_of(runs[0].run))
    for key in EPISODE_METRICS:
        learned_k, tuned_k = _matrix(rep.runs, "learned", key), _matrix(rep.runs[:1], "tuned", key)
        recorded = np.isfinite(learned_k).all() and np.isfinite(tuned_k).all()
        rep.learned[key] = Summary.of_matrix(learned_k) if recorded else Summary.of([])
        rep.tuned[key] = Summary.of(list(tuned_k[0])) if recorded else Summary.of([])
    learned, tuned = _matrix(rep.runs, "learned", "return"), _matrix(rep.runs, "tuned", "return")
    rep.difference = Summary.of_matrix(learned - tuned)
    rep.median_difference = float(np.median(learned - tuned))
    rep.improvement = Summary.of_matrix((learned > tuned) + 0.5 * (learned == tuned))
    for side, runs_ in (("learned", rep.runs), ("tuned", rep.runs[:1])):
        arrived = _matrix(runs_, side, "arrival_fraction")
        if np.isfinite(arrived).all():
            rep.stranded[side] = (int((arrived < 1.0).sum()), int(arrived.size))
    if all(r.feedback is not None for r in rep.runs):
        _between_yardsticks(rep, learned, tuned)
    return rep


def _between_yardsticks(rep: CellReport, learned: np.ndarray, tuned: np.ndarray) -> None:
    """The feedback law's columns of a cell: its metrics, the headroom over the tuned
    constant, learned − feedback, and the share of the headroom the learner takes."""
    first = rep.runs[0].feedback
    assert first is not None
    for key in EPISODE_METRICS:
        values = first[key]
        rep.feedback[key] = Summary.of(values) if np.isfinite(values).all() else Summary.of([])
    above = np.array([r.feedback["return"] for r in rep.runs if r.feedback], dtype=np.float64)
    rep.headroom, rep.above_feedback, rep.share = yardsticks(learned, tuned, above)


def _reward_of(run: Run) -> str:
    """``CellReport.reward`` of a run's saved config ("" if it has none)."""
    try:
        cfg = run.config()
    except (RunError, ConfigError):  # a folder made by hand, or its config edited since
        return ""
    r = cfg.reward
    norm = "others" if r.flock_norm == "others" else "flockmates"
    cut = f", cut to {r.flock_tolerance:g}" if r.flock_tolerance > 0 else ""
    return f"{r.preset}, r_f over {norm}{cut}, N = {cfg.env.n_drones}"


def build(sources: Sequence[Path]) -> Report:
    """A report of every cell of ``sources`` (studies and training run folders)."""
    cells, skipped = gather(sources)
    if not cells:
        raise RunError(
            "nothing to report: no finished training run in " + ", ".join(str(s) for s in sources)
        )
    reports = [cell_report(name, [seed_run(r) for r in runs]) for name, runs in cells.items()]
    return Report(list(sources), reports, skipped=skipped)


def curves(run: Path) -> tuple[np.ndarray, np.ndarray]:
    """(timesteps, mean return) of a run's periodic evaluations (``evals.csv``)."""
    arr = np.array(eval_curve(run), dtype=np.float64).reshape(-1, 2)
    return arr[:, 0], arr[:, 1]


def curve_band(runs: Sequence[SeedRun]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(timesteps, IQM, low, high) across seeds at the evaluation times they share."""
    series = [curves(r.run.path) for r in runs]
    common = sorted(set.intersection(*(set(t.tolist()) for t, _ in series))) if series else []
    t = np.array(common)
    vals = np.array(
        [[dict(zip(ts.tolist(), ys.tolist(), strict=True))[x] for x in common] for ts, ys in series]
    )
    if not common:
        return t, t, t, t
    iqm = iqm_rows(vals.T)
    band = [bootstrap(vals[:, k], iqm_rows) for k in range(len(common))]
    return t, iqm, np.array([b[0] for b in band]), np.array([b[1] for b in band])
