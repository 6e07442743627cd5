"""The search for the best constant gains (docs/model.md §6).

The fair question for a learned schedule is whether it beats the *best* static gains, not an
arbitrary vector: ``tune`` searches the 5-D gain box with the cross-entropy method — each round
samples a population from a Gaussian, evaluates every candidate on the same tuning seeds with
all candidates × seeds batched through one simulator, and refits the Gaussian to the elite.
Round 1 always contains ``baseline.gains``, so the winner is never worse on the tuning seeds.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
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
    """Every candidate, best first, and the winner."""

    leaderboard: list[Candidate]

    @property
    def best(self) -> Candidate:
        """The candidate with the highest mean return on the tuning seeds."""
        return self.leaderboard[0]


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
    """How many rounds ``tune`` runs: the budget in rounds of the population, the last one
    full."""
    return math.ceil(cfg.baseline.tune_budget / cfg.baseline.tune_population)


def tune(cfg: Config, on_round: Callable[[int, int, Candidate], None] | None = None) -> TuneResult:
    """Cross-entropy search of the gain box for the best constant gains under ``cfg``.

    ``baseline.tune_budget`` candidates in rounds of ``baseline.tune_population``, each scored
    on ``baseline.tune_seeds`` episodes; seeded by ``cfg.seed``. ``on_round(k, rounds, best)``
    reports progress.
    """
    b = cfg.baseline
    lo = np.asarray(cfg.env.action.low, dtype=np.float64)
    hi = np.asarray(cfg.env.action.high, dtype=np.float64)
    rng = np.random.default_rng(cfg.seed)
    seeds = seeds_from(b.tune_seed_offset, b.tune_seeds)
    rounds = tune_rounds(cfg)
    n_elite = max(2, round(b.tune_elite_frac * b.tune_population))
    mean = np.clip(np.asarray(b.gains, dtype=np.float64), lo, hi)
    std = (hi - lo) / 4
    floor = (hi - lo) / 100  # keep exploring a little in every direction
    board: list[Candidate] = []
    for k in range(rounds):
        size = min(b.tune_population, b.tune_budget - k * b.tune_population)
        cand = np.clip(mean + std * rng.standard_normal((size, N_GAINS)), lo, hi)
        if k == 0:
            cand[0] = mean
        ret, arr = score(cfg, cand, seeds)
        board += [
            Candidate(k, tuple(map(float, c)), float(r), float(a))
            for c, r, a in zip(cand, ret, arr, strict=True)
        ]
        elite = cand[np.argsort(-ret)[:n_elite]]
        mean, std = elite.mean(axis=0), np.maximum(elite.std(axis=0), floor)
        if on_round is not None:
            on_round(k + 1, rounds, max(board, key=lambda c: c.mean_return))
    board.sort(key=lambda c: c.mean_return, reverse=True)
    return TuneResult(board)


def save_tune(result: TuneResult, run: Path) -> None:
    """``leaderboard.csv`` (every candidate, best first) and ``best_gains.json`` in ``run``."""
    rows = [c.as_row() for c in result.leaderboard]
    header = list(rows[0])
    lines = [",".join(header)] + [",".join(f"{r[h]:.6g}" for h in header) for r in rows]
    (run / "leaderboard.csv").write_text("\n".join(lines) + "\n")
    best = result.best
    write_json(run / "best_gains.json", {"gains": list(best.gains), **best.as_row()})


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
        save_tune(search, run)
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
