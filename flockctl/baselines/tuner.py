"""The search for the best constant gains (docs/model.md §6).

The fair question for a learned schedule is whether it beats the *best* static gains, not an
arbitrary vector. ``tune`` searches the 5-D gain box, every round's candidates scored on the
same tuning seeds (all candidates × seeds batched through one simulator), so the objective is
deterministic. Two searches (``baseline.tuner``):

- ``cmaes`` (default): CMA-ES from the ``cmaes`` package on the box scaled to [0, 1]^5, the
  first run started at ``baseline.gains``. A run has converged when its best gained less than
  ``tune_tolerance`` over ``tune_patience`` rounds, or CMA-ES's own criteria stop it; the
  budget left restarts it from a random point of the box. Measured against the cross-entropy
  method at equal budgets in ``benchmarks/tuner.py``.
- ``ce``: the cross-entropy method: a Gaussian refitted to each round's elite.

Round 1 always contains ``baseline.gains``, so the winner is never worse on the tuning seeds.
``TuneResult`` keeps the best-so-far after every round, so a tune says whether it converged
and how much its last rounds still gained.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from flockctl.baselines.constant import evaluate_gains
from flockctl.baselines.feedback import FeedbackLaw, per_flock_law, to_unit
from flockctl.config import Config
from flockctl.measure.evaluation import (
    Controller,
    EvalResult,
    Reference,
    evaluate,
    per_flock,
    reference,
    seeds_from,
)
from flockctl.runs import (
    Interrupted,
    read_json,
    running,
    save_metrics,
    write_json,
)
from flockctl.signals import StopRequest
from flockctl.sim import GAIN_NAMES, N_GAINS
from flockctl.types import FloatArray


@dataclass(frozen=True)
class Candidate:
    """One evaluated gain vector of the search."""

    round: int
    gains: tuple[float, ...]
    """The gains (a constant tune) or the law's parameters (a feedback tune)."""
    mean_return: float
    arrival: float

    def as_row(self, names: Sequence[str] = GAIN_NAMES) -> dict[str, float | int]:
        """A leaderboard row, the parameters named by ``names``."""
        return {
            "round": self.round,
            **dict(zip(names, self.gains, strict=True)),
            "mean_return": self.mean_return,
            "arrival_fraction": self.arrival,
        }


@dataclass(frozen=True)
class TuneResult:
    """Every candidate, best first, and how the search went."""

    leaderboard: list[Candidate]
    history: list[float] = field(default_factory=list)
    """Best mean return so far after each round."""
    restarts: int = 0
    """Runs of the search started after the first converged."""
    converged: bool = False
    """Whether the search converged (CMA-ES; the cross-entropy search has no criterion): the
    run that found the best stopped on its criterion, and ``baseline.tune_confirm`` runs
    after it stopped on theirs without beating it."""
    tuner: str = "ce"
    runs: list[tuple[float, bool, int]] = field(default_factory=list)
    """Each run of the search: its best mean return, whether it stopped on its criterion
    (else the budget cut it), its rounds."""
    interrupted: bool = False
    """Whether a signal ended the search after its last round (the board is what it had)."""

    @property
    def spread(self) -> float | None:
        """How far apart the runs that converged ended: the best of them less the worst
        (None with fewer than two)."""
        ends = [b for b, stopped, _ in self.runs if stopped]
        return max(ends) - min(ends) if len(ends) > 1 else None

    @property
    def best(self) -> Candidate:
        """The candidate with the highest mean return on the tuning seeds."""
        return self.leaderboard[0]

    def gain_over(self, rounds: int) -> float:
        """How much the best mean return rose over the last ``rounds`` rounds."""
        if not self.history:
            return 0.0
        return self.history[-1] - self.history[max(len(self.history) - 1 - rounds, 0)]

    def summary(self, patience: int) -> dict[str, object]:
        """How the search went, as ``search.json`` holds it."""
        return {
            "tuner": self.tuner,
            "rounds": len(self.history),
            "candidates": len(self.leaderboard),
            "restarts": self.restarts,
            "converged": self.converged,
            **({"interrupted": True} if self.interrupted else {}),
            "runs": [{"best": b, "converged": c, "rounds": r} for b, c, r in self.runs],
            "restart_spread": self.spread,
            f"gain_over_last_{patience}_rounds": self.gain_over(patience),
            "best_so_far": self.history,
        }


def score(cfg: Config, candidates: FloatArray, seeds: list[int]) -> tuple[FloatArray, FloatArray]:
    """(P,) mean return and arrival fraction of each candidate (P, 5) over ``seeds``.

    All P × S episodes run in one batch: flock ``p·S + s`` flies candidate p on seed s.
    """
    return _scored(cfg, per_flock(np.repeat(candidates, len(seeds), axis=0)), candidates, seeds)


def _scored(
    cfg: Config, fly: Controller, candidates: FloatArray, seeds: list[int]
) -> tuple[FloatArray, FloatArray]:
    """Mean return and arrival per candidate of ``fly``, which flies candidate p on flocks
    ``p·S … p·S + S − 1``."""
    p, s = candidates.shape[0], len(seeds)
    result = evaluate(cfg, fly, seeds * p)
    ret = np.array([r["return"] for r in result.rows]).reshape(p, s).mean(axis=1)
    arr = np.array([r["arrival_fraction"] for r in result.rows]).reshape(p, s).mean(axis=1)
    return ret, arr


def tune_rounds(cfg: Config) -> int:
    """How many rounds ``tune`` runs: the budget in rounds of the population, rounded up (the
    last round full under CMA-ES, cut to the budget under CE)."""
    return math.ceil(cfg.baseline.tune_budget / cfg.baseline.tune_population)


Scorer = Callable[[FloatArray], tuple[FloatArray, FloatArray]]
"""(P, 5) candidates → (P,) mean return and (P,) arrival fraction."""


def tune(
    cfg: Config,
    on_round: Callable[[int, int, Candidate], None] | None = None,
    scorer: Scorer | None = None,
    stop: Callable[[], bool] | None = None,
) -> TuneResult:
    """Search the gain box for the best constant gains under ``cfg`` (``baseline.tuner``).

    ``baseline.tune_budget`` candidates in rounds of ``baseline.tune_population`` (the last
    one full under CMA-ES, cut to the budget under CE), each scored on
    ``baseline.tune_seeds`` episodes (``scorer``, default the
    simulator on the tuning seeds); seeded by ``cfg.seed``. ``on_round(k, rounds, best)``
    reports progress.
    """
    board = _Board(cfg, scorer, stop)
    if cfg.baseline.tuner == "cmaes":
        return _cmaes(cfg, on_round, board)
    return _cross_entropy(cfg, on_round, board)


def feedback_rounds(cfg: Config) -> int:
    """Rounds of a feedback tune: ``baseline.feedback_budget`` in rounds of
    ``baseline.feedback_population``, rounded up."""
    b = cfg.baseline
    return math.ceil(b.feedback_budget / b.feedback_population)


def tune_feedback(
    cfg: Config,
    gains: Sequence[float],
    on_round: Callable[[int, int, Candidate], None] | None = None,
    scorer: Scorer | None = None,
    stop: Callable[[], bool] | None = None,
    sigma: float | None = None,
    constant_scale: float = 1.0,
) -> TuneResult:
    """Search the state-feedback law (``flockctl.baselines.feedback``) with CMA-ES, started
    at constant ``gains`` with weights 0: the first candidate *is* that constant law, so the
    winner is never worse on the tuning seeds. Later runs (the budget left once one converged)
    start there again with a fresh seed. ``scorer`` maps (P, 5 + 5F) laws to returns
    (default the simulator on the tuning seeds, candidates × seeds batched). ``sigma`` is the
    first step (default ``FEEDBACK_SIGMA``), ``constant_scale`` the constant part's share of
    it (``benchmarks/feedback_search.py`` tries both)."""
    start = FeedbackLaw.start(cfg, gains).vector
    b = cfg.baseline
    seeds = seeds_from(b.tune_seed_offset, b.tune_seeds)

    def fly(laws: FloatArray) -> tuple[FloatArray, FloatArray]:
        return _scored(cfg, per_flock_law(cfg, np.repeat(laws, len(seeds), axis=0)), laws, seeds)

    scale = np.ones(len(start))
    scale[:N_GAINS] = constant_scale
    space = Space(
        start,
        N_GAINS,
        lambda x: x,
        lambda _rng: start,
        sigma=FEEDBACK_SIGMA if sigma is None else sigma,
        scale=None if constant_scale == 1.0 else scale,
    )
    board = _Board(cfg, scorer or fly, stop)
    out = _cmaes(
        cfg,
        on_round,
        board,
        space,
        feedback_rounds(cfg),
        b.feedback_population,
        b.feedback_patience,
    )
    return replace(out, tuner="cmaes-feedback")


FEEDBACK_SIGMA = 0.1
"""CMA-ES's first step for the feedback law, in box units per unit of a feature: a tenth of
the box, so the first rounds stay near the constant law they start from."""


class _Board:
    """The candidates scored so far, and the best-so-far after each round."""

    def __init__(
        self, cfg: Config, scorer: Scorer | None = None, stop: Callable[[], bool] | None = None
    ) -> None:
        b = cfg.baseline
        seeds = seeds_from(b.tune_seed_offset, b.tune_seeds)
        self.scorer = scorer or (lambda cand: score(cfg, cand, seeds))
        self.candidates: list[Candidate] = []
        self.history: list[float] = []
        self._best: Candidate | None = None
        self.stop = stop or (lambda: False)
        """Asked after every round: True ends the search there (a signal arrived)."""

    def score(self, k: int, cand: FloatArray) -> FloatArray:
        """Score round k's candidates; returns their mean returns."""
        ret, arr = self.scorer(cand)
        scored = [
            Candidate(k, tuple(map(float, c)), float(r), float(a))
            for c, r, a in zip(cand, ret, arr, strict=True)
        ]
        self.candidates += scored
        self._best = max([*([self._best] if self._best else []), *scored], key=_return)
        self.history.append(self._best.mean_return)
        return ret

    def best(self) -> Candidate:
        assert self._best is not None, "no round scored yet"
        return self._best

    def ranked(self) -> list[Candidate]:
        return sorted(self.candidates, key=_return, reverse=True)


def _return(c: Candidate) -> float:
    return c.mean_return


def _box(cfg: Config) -> tuple[FloatArray, FloatArray]:
    lo = np.asarray(cfg.env.action.low, dtype=np.float64)
    hi = np.asarray(cfg.env.action.high, dtype=np.float64)
    return lo, hi


@dataclass(frozen=True)
class Space:
    """What CMA-ES searches: vectors of ``dim`` numbers, the first ``bounded`` of them kept in
    [0, 1], the first run started at ``start``; ``decode`` turns a vector into what the
    scorer flies, ``restart`` gives a later run its starting point."""

    start: FloatArray
    bounded: int
    decode: Callable[[FloatArray], FloatArray]
    restart: Callable[[np.random.Generator], FloatArray]
    sigma: float = 0.25
    scale: FloatArray | None = None
    """Each coordinate's first step relative to ``sigma`` (None: all alike)."""


def gain_space(cfg: Config) -> Space:
    """The 5-D gain box scaled to [0, 1]^5, started at ``baseline.gains``, restarted at a
    uniform point of the box."""
    lo, hi = _box(cfg)
    span = np.maximum(hi - lo, 1e-12)
    return Space(
        to_unit(cfg.baseline.gains, cfg),
        N_GAINS,
        lambda x: lo + x * span,
        lambda rng: rng.uniform(0.0, 1.0, N_GAINS),
    )


def _cmaes(
    cfg: Config,
    on_round: Callable[[int, int, Candidate], None] | None,
    board: _Board,
    space: Space | None = None,
    rounds: int | None = None,
    population: int | None = None,
    patience: int | None = None,
) -> TuneResult:
    """CMA-ES on ``space`` (default the gain box), restarted while budget is left (see
    above)."""
    from cmaes import CMA

    b = cfg.baseline
    space = space or gain_space(cfg)
    rng = np.random.default_rng(cfg.seed)
    rounds = tune_rounds(cfg) if rounds is None else rounds
    population = population or b.tune_population
    patience = patience or b.tune_patience
    start = space.start
    k, runs = 0, 0
    run_of_round: list[int] = []  # which run each round belongs to
    stopped: list[bool] = []  # whether each run stopped on its criterion
    ends: list[tuple[float, bool, int]] = []
    n = space.bounded
    converged = False
    while k < rounds:
        opt = CMA(
            mean=start.copy(),
            sigma=space.sigma,
            seed=int(rng.integers(2**31)),
            population_size=population,
            cov=None if space.scale is None else np.diag(space.scale**2),
        )
        runs += 1
        stopped.append(False)
        run_best, stale, spread, first = -np.inf, 0, 1.0, k
        while k < rounds:
            xs = np.array([opt.ask() for _ in range(opt.population_size)])
            if k == 0:
                xs[0] = start  # the search's first candidate is its start
            # Good gains sit on the box's edges (K_c = 0): a sample outside flies its nearest
            # point of the box and is told that point's return less the squared distance
            # (scaled to the spread of returns this run has seen, so the pull back does not
            # fade as the population closes in), rather than being redrawn until inside,
            # which kept CMA-ES off the edges (at 256 candidates, -245 against CE's -90).
            inside = xs.copy()
            inside[:, :n] = np.clip(xs[:, :n], 0.0, 1.0)
            ret = board.score(k, space.decode(inside))
            spread = max(spread, float(np.ptp(ret)))
            outside = ((xs - inside) ** 2).sum(axis=1)
            opt.tell(
                [(x, -float(r) + spread * o) for x, r, o in zip(xs, ret, outside, strict=True)]
            )
            run_of_round.append(runs - 1)
            k += 1
            if on_round is not None:
                on_round(k, rounds, board.best())
            if ret.max() > run_best + b.tune_tolerance:
                run_best, stale = float(ret.max()), 0
            else:
                stale += 1
            if board.stop():
                break
            if stale >= patience or opt.should_stop():
                stopped[-1] = True
                break
        ends.append((run_best, stopped[-1], k - first))
        if board.stop():
            return TuneResult(
                board.ranked(), board.history, runs - 1, False, "cmaes", ends, interrupted=True
            )
        best_run = run_of_round[board.best().round]
        confirmed = sum(stopped[best_run + 1 :])
        if stopped[best_run] and confirmed >= b.tune_confirm:
            converged = True
            break
        start = space.restart(rng)
    return TuneResult(board.ranked(), board.history, runs - 1, converged, "cmaes", ends)


def _cross_entropy(
    cfg: Config, on_round: Callable[[int, int, Candidate], None] | None, board: _Board
) -> TuneResult:
    """The cross-entropy method: each round samples a Gaussian refitted to the last elite."""
    b = cfg.baseline
    lo, hi = _box(cfg)
    rng = np.random.default_rng(cfg.seed)
    rounds = tune_rounds(cfg)
    n_elite = max(2, round(b.tune_elite_frac * b.tune_population))
    mean = np.clip(np.asarray(b.gains, dtype=np.float64), lo, hi)
    std = (hi - lo) / 4
    floor = (hi - lo) / 100  # keep exploring a little in every direction
    for k in range(rounds):
        size = min(b.tune_population, b.tune_budget - k * b.tune_population)
        cand = np.clip(mean + std * rng.standard_normal((size, N_GAINS)), lo, hi)
        if k == 0:
            cand[0] = mean
        ret = board.score(k, cand)
        elite = cand[np.argsort(-ret)[:n_elite]]
        mean, std = elite.mean(axis=0), np.maximum(elite.std(axis=0), floor)
        if on_round is not None:
            on_round(k + 1, rounds, board.best())
        if board.stop():
            return TuneResult(board.ranked(), board.history, tuner="ce", interrupted=True)
    return TuneResult(board.ranked(), board.history, tuner="ce")


def _write_board(path: Path, rows: list[dict[str, float | int]]) -> None:
    """A leaderboard: one CSV row per candidate, in the order given."""
    header = list(rows[0])
    lines = [",".join(header)] + [",".join(f"{r[h]:.6g}" for h in header) for r in rows]
    path.write_text("\n".join(lines) + "\n")


def save_tune(result: TuneResult, run: Path, cfg: Config) -> None:
    """``leaderboard.csv`` (every candidate, best first), ``best_gains.json`` (with the world
    it was tuned in, ``constant.world_of``) and ``search.json`` (how the search went:
    rounds, restarts, convergence, the gain of its last ``baseline.tune_patience`` rounds)
    in ``run``."""
    from flockctl.baselines.constant import world_of

    _write_board(run / "leaderboard.csv", [c.as_row() for c in result.leaderboard])
    best = result.best
    row = {"gains": list(best.gains), **best.as_row(), "world": world_of(cfg)}
    write_json(run / "best_gains.json", row)
    write_json(run / "search.json", result.summary(cfg.baseline.tune_patience))


def feedback_names(cfg: Config) -> tuple[str, ...]:
    """The leaderboard's names of a law's parameters: ``c.K_a`` …, then ``w.K_a.distance`` …"""
    from flockctl.baselines.feedback import features_of
    from flockctl.sim import SimParams

    feats = features_of(SimParams.from_config(cfg))
    return (*(f"c.{g}" for g in GAIN_NAMES), *(f"w.{g}.{f}" for g in GAIN_NAMES for f in feats))


def save_feedback(
    result: TuneResult, cfg: Config, run: Path, start: dict[str, object]
) -> FeedbackLaw:
    """``feedback_leaderboard.csv`` (every law, best first), ``feedback.json`` (the winner,
    its tuning return and where it started: ``start``) and the search under ``search.json``'s
    ``feedback``; returns the winner."""
    names = feedback_names(cfg)
    _write_board(run / "feedback_leaderboard.csv", [c.as_row(names) for c in result.leaderboard])
    law = FeedbackLaw.from_vector(cfg, result.best.gains)
    write_json(
        run / "feedback.json",
        {
            **law.as_dict(),
            "mean_return": result.best.mean_return,
            "arrival_fraction": result.best.arrival,
            "start": start,
        },
    )
    searched = read_json(run / "search.json")
    summary = searched if isinstance(searched, dict) else {}
    write_json(
        run / "search.json",
        {**summary, "feedback": result.summary(cfg.baseline.feedback_patience)},
    )
    return law


@dataclass(frozen=True)
class TuneOutcome:
    """A tune run: the search, its winner on the evaluation seeds, and ``baseline.gains``
    on the same seeds."""

    search: TuneResult
    """The constant tune (``search.best.gains``), this run's or the one it started from."""
    winner: EvalResult
    """The constant winner, or under ``baseline.law=feedback`` the feedback law."""
    reference: Reference
    """``baseline.gains`` on the same seeds, or under ``feedback`` the tuned constant."""
    feedback: TuneResult | None = None
    law: FeedbackLaw | None = None


def tune_rounds_total(cfg: Config, started: bool = False) -> int:
    """Rounds a tune run searches: the constant tune's (none when ``started`` from another
    tune), then under ``baseline.law=feedback`` the feedback law's."""
    constant_rounds = 0 if started else tune_rounds(cfg)
    return constant_rounds + (feedback_rounds(cfg) if cfg.baseline.law == "feedback" else 0)


def tune_run(
    cfg: Config,
    run: Path,
    on_round: Callable[[int, int, Candidate], None] | None = None,
    on_episode: Callable[[int], None] | None = None,
    start: Path | None = None,
) -> TuneOutcome:
    """Search the best constant gains on the tuning seeds (or take them from the tune run
    ``start``), then under ``baseline.law=feedback`` the feedback law from them; evaluate the
    winner on the evaluation seeds beside ``baseline.gains`` (constant) or the tuned constant
    (feedback); files in ``run`` (``save_tune``, ``save_feedback``)."""
    total = tune_rounds_total(cfg, start is not None)
    with running(run) as handle, StopRequest() as signal_, signal_.soft():

        def halt(stage: str) -> None:  # a signal arrived: what is saved stays, then exit 130
            if signal_.requested:
                raise Interrupted(
                    f"interrupted {stage}; the search so far is in {run} (leaderboard.csv, "
                    "best_gains.json, search.json)"
                )

        if start is None:
            search = tune(
                cfg, on_round and (lambda k, _n, c: on_round(k, total, c)), stop=_asked(signal_)
            )
            save_tune(search, run, cfg)
            halt(f"after {len(search.history)} rounds")
        else:
            search = _adopt(cfg, start, run)
        if cfg.baseline.law == "constant":
            won = evaluate_gains(cfg, search.best.gains, handle, on_episode)
            ref = reference(cfg, won, cfg.baseline.gains)
            halt("while evaluating the winner")
            save_metrics(
                handle,
                f"{cfg.experiment}/tuned",
                won,
                gains=list(search.best.gains),
                reference=ref.as_dict(),
            )
            return TuneOutcome(search, won, ref)
        done = len(search.history) if start is None else 0
        gains = search.best.gains
        fb = tune_feedback(
            cfg,
            gains,
            on_round and (lambda k, _n, c: on_round(done + k, total, c)),
            stop=_asked(signal_),
        )
        origin = str(start) if start is not None else "this run's constant tune"
        law = save_feedback(
            fb,
            cfg,
            run,
            {"gains": list(gains), "source": origin, "mean_return": search.best.mean_return},
        )
        halt(f"after {len(fb.history)} rounds of the feedback law (feedback_leaderboard.csv)")
        won = evaluate_gains(cfg, gains, handle, on_episode, law.controller(cfg))
        ref = reference(cfg, won, gains, f"tuned constant ({origin})")
        base = reference(cfg, won, cfg.baseline.gains)
        halt("while evaluating the feedback law")
        save_metrics(
            handle,
            f"{cfg.experiment}/feedback",
            won,
            gains=list(gains),
            law=law.as_dict(),
            reference=ref.as_dict(),
            baseline_reference=base.as_dict(),
        )
    return TuneOutcome(search, won, ref, fb, law)


def _asked(request: StopRequest) -> Callable[[], bool]:
    return lambda: request.requested


def _adopt(cfg: Config, start: Path, run: Path) -> TuneResult:
    """The constant tune of run ``start`` (checked to be of this world), its
    ``best_gains.json`` and ``search.json`` copied into ``run`` so the run stands alone."""
    from flockctl.baselines.constant import tuned_gains

    gains, source = tuned_gains(start, cfg)
    folder = start if start.is_dir() else start.parent
    best = read_json(folder / "best_gains.json")
    write_json(
        run / "best_gains.json", {**(best if isinstance(best, dict) else {}), "from": source}
    )
    searched = folder / "search.json"
    summary = read_json(searched) if searched.is_file() else {}
    summary = (
        {k: v for k, v in summary.items() if k != "feedback"} if isinstance(summary, dict) else {}
    )
    write_json(run / "search.json", {**summary, "constant_from": source})
    ret = float(best.get("mean_return", float("nan"))) if isinstance(best, dict) else float("nan")
    history = [float(h) for h in summary.get("best_so_far", [])] if summary else []
    cand = Candidate(0, gains, ret, float("nan"))
    return TuneResult(
        [cand], history, int(summary.get("restarts", 0)), bool(summary.get("converged")), "cmaes"
    )
