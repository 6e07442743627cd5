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
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from flockctl.baselines.constant import evaluate_gains
from flockctl.config import Config
from flockctl.measure.evaluation import (
    EvalResult,
    Reference,
    evaluate,
    per_flock,
    reference,
    seeds_from,
)
from flockctl.runs import (
    running,
    save_metrics,
    write_json,
)
from flockctl.sim import GAIN_NAMES, N_GAINS
from flockctl.types import FloatArray


@dataclass(frozen=True)
class Candidate:
    """One evaluated gain vector of the search."""

    round: int
    gains: tuple[float, ...]
    mean_return: float
    arrival: float

    def as_row(self) -> dict[str, float | int]:
        """A leaderboard row."""
        return {
            "round": self.round,
            **dict(zip(GAIN_NAMES, self.gains, strict=True)),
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
    """Whether the run that found the best candidate stopped on its convergence criterion
    (CMA-ES; the cross-entropy search has none)."""
    tuner: str = "ce"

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
            f"gain_over_last_{patience}_rounds": self.gain_over(patience),
            "best_so_far": self.history,
        }


def score(cfg: Config, candidates: FloatArray, seeds: list[int]) -> tuple[FloatArray, FloatArray]:
    """(P,) mean return and arrival fraction of each candidate (P, 5) over ``seeds``.

    All P × S episodes run in one batch: flock ``p·S + s`` flies candidate p on seed s.
    """
    p, s = candidates.shape[0], len(seeds)
    result = evaluate(cfg, per_flock(np.repeat(candidates, s, axis=0)), seeds * p)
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
) -> TuneResult:
    """Search the gain box for the best constant gains under ``cfg`` (``baseline.tuner``).

    ``baseline.tune_budget`` candidates in rounds of ``baseline.tune_population`` (the last
    one full under CMA-ES, cut to the budget under CE), each scored on
    ``baseline.tune_seeds`` episodes (``scorer``, default the
    simulator on the tuning seeds); seeded by ``cfg.seed``. ``on_round(k, rounds, best)``
    reports progress.
    """
    search = _cmaes if cfg.baseline.tuner == "cmaes" else _cross_entropy
    return search(cfg, on_round, _Board(cfg, scorer))


class _Board:
    """The candidates scored so far, and the best-so-far after each round."""

    def __init__(self, cfg: Config, scorer: Scorer | None = None) -> None:
        b = cfg.baseline
        seeds = seeds_from(b.tune_seed_offset, b.tune_seeds)
        self.scorer = scorer or (lambda cand: score(cfg, cand, seeds))
        self.candidates: list[Candidate] = []
        self.history: list[float] = []
        self._best: Candidate | None = None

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


def _cmaes(
    cfg: Config, on_round: Callable[[int, int, Candidate], None] | None, board: _Board
) -> TuneResult:
    """CMA-ES on the box scaled to [0, 1]^5, restarted while budget is left (see above)."""
    from cmaes import CMA

    b = cfg.baseline
    lo, hi = _box(cfg)
    span = np.maximum(hi - lo, 1e-12)
    rng = np.random.default_rng(cfg.seed)
    rounds = tune_rounds(cfg)
    start = (np.clip(np.asarray(b.gains, dtype=np.float64), lo, hi) - lo) / span
    k, runs = 0, 0
    run_of_round: list[int] = []  # which run each round belongs to
    stopped: list[bool] = []  # whether each run stopped on its criterion
    while k < rounds:
        opt = CMA(
            mean=start,
            sigma=0.25,
            seed=int(rng.integers(2**31)),
            population_size=b.tune_population,
        )
        runs += 1
        stopped.append(False)
        run_best, stale, spread = -np.inf, 0, 1.0
        while k < rounds:
            xs = np.array([opt.ask() for _ in range(opt.population_size)])
            if k == 0:
                xs[0] = start  # baseline.gains in round 1
            # Good gains sit on the box's edges (K_c = 0): a sample outside flies its nearest
            # point of the box and is told that point's return less the squared distance
            # (scaled to the spread of returns this run has seen, so the pull back does not
            # fade as the population closes in), rather than being redrawn until inside,
            # which kept CMA-ES off the edges (at 256 candidates, -245 against CE's -90).
            inside = np.clip(xs, 0.0, 1.0)
            ret = board.score(k, lo + inside * span)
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
            if stale >= b.tune_patience or opt.should_stop():
                stopped[-1] = True
                break
        start = rng.uniform(0.0, 1.0, N_GAINS)  # the budget left: a fresh point of the box
    best_run = run_of_round[board.best().round]
    return TuneResult(board.ranked(), board.history, runs - 1, stopped[best_run], "cmaes")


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
    return TuneResult(board.ranked(), board.history, tuner="ce")


def save_tune(result: TuneResult, run: Path, patience: int = 5) -> None:
    """``leaderboard.csv`` (every candidate, best first), ``best_gains.json`` and
    ``search.json`` (how the search went: rounds, restarts, convergence, the gain of its last
    ``patience`` rounds) in ``run``."""
    rows = [c.as_row() for c in result.leaderboard]
    header = list(rows[0])
    lines = [",".join(header)] + [",".join(f"{r[h]:.6g}" for h in header) for r in rows]
    (run / "leaderboard.csv").write_text("\n".join(lines) + "\n")
    best = result.best
    write_json(run / "best_gains.json", {"gains": list(best.gains), **best.as_row()})
    write_json(run / "search.json", result.summary(patience))


@dataclass(frozen=True)
class TuneOutcome:
    """A tune run: the search, its winner on the evaluation seeds, and ``baseline.gains``
    on the same seeds."""

    search: TuneResult
    winner: EvalResult
    reference: Reference


def tune_run(
    cfg: Config,
    run: Path,
    on_round: Callable[[int, int, Candidate], None] | None = None,
    on_episode: Callable[[int], None] | None = None,
) -> TuneOutcome:
    """Search the best constant gains on the tuning seeds, then evaluate the winner and
    ``baseline.gains`` on the evaluation seeds; files in ``run`` (``save_tune``)."""
    with running(run):
        search = tune(cfg, on_round)
        save_tune(search, run, cfg.baseline.tune_patience)
        won = evaluate_gains(cfg, search.best.gains, run, on_episode)
        ref = reference(cfg, won, cfg.baseline.gains)
        save_metrics(
            run,
            f"{cfg.experiment}/tuned",
            won,
            gains=list(search.best.gains),
            reference=ref.as_dict(),
        )
    return TuneOutcome(search, won, ref)
