"""Statistics over episodes and seeds: means, IQMs and bootstrap intervals that respect support.

Every interval flockctl prints is a percentile bootstrap of the statistic: resample the values
with replacement, recompute, take the 2.5th and 97.5th percentiles. A percentile interval of a
mean lies between the smallest and the largest value, so it never leaves the support of its
metric — a fraction stays in [0, 1], a count stays >= 0 — which a Student-t interval of
``collisions 0.2`` or ``arrival 0.056`` does not (it gave [−0.10, 0.50] and [−0.65, 0.76]).
The resampling generator has a fixed seed, so the same values always give the same interval.
With very few values (n < 10) the interval is narrow and its coverage below 95 %: read it as
a description of the values, not as an estimate.

``two_way`` bootstraps a (training seeds × evaluation episodes) matrix, drawing whole seeds
and whole episodes (docs/model.md §7): the spread across seeds and across scenes both enter
the interval.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from flockctl.types import FloatArray

RESAMPLES = 10_000
"""Bootstrap resamples per interval."""
LEVEL = 0.95
"""Coverage aimed at by every interval."""
CI_METHOD = f"percentile bootstrap {LEVEL:.0%} ({RESAMPLES:,} resamples)"
"""How every interval is computed, as the output states it."""

Statistic = Callable[[FloatArray], FloatArray]
"""Values (R, n) → one statistic per row (R,)."""


def mean_rows(x: FloatArray) -> FloatArray:
    """Row means of (R, n)."""
    return np.asarray(x.mean(axis=-1))


def iqm_rows(x: FloatArray) -> FloatArray:
    """Row interquartile means of (R, n): the mean of the middle 50 % (25 % cut each side).

    With n < 4 nothing is cut (the IQM is the mean), as ``scipy.stats.trim_mean`` does.
    """
    n = x.shape[-1]
    cut = int(0.25 * n) if n >= 4 else 0
    s = np.sort(x, axis=-1)
    return np.asarray(s[..., cut : n - cut].mean(axis=-1))


def _percentiles(stats: FloatArray) -> tuple[float, float]:
    tail = 100 * (1 - LEVEL) / 2
    lo, hi = np.percentile(stats, [tail, 100 - tail])
    return float(lo), float(hi)


def bootstrap(
    x: FloatArray, statistic: Statistic = mean_rows, seed: int = 0
) -> tuple[float, float]:
    """Percentile bootstrap interval of ``statistic`` over the values ``x`` (n,)."""
    x = np.asarray(x, dtype=np.float64)
    if x.size == 1:
        v = float(statistic(x[None])[0])
        return v, v
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, x.size, size=(RESAMPLES, x.size))
    return _percentiles(statistic(x[idx]))


def two_way(
    matrix: FloatArray, statistic: Statistic = mean_rows, seed: int = 0
) -> tuple[float, float]:
    """Percentile bootstrap of ``statistic`` over a (training seeds × evaluation episodes)
    matrix, resampling both: each resample draws whole training seeds (rows) and whole
    episodes (columns) with replacement, and takes the statistic over the resampled matrix.

    A training seed's policy is good or bad on every episode alike, so its rows are drawn
    whole (drawing seeds afresh for every episode would average that effect away and give an
    interval far too narrow); the episodes are a sample of the world's scenes, so they are
    drawn too. The interval is then about a new training seed flying new scenes.
    """
    m = np.asarray(matrix, dtype=np.float64)
    runs, tasks = m.shape
    rng = np.random.default_rng(seed)
    rows = rng.integers(0, runs, size=(RESAMPLES, runs))
    cols = rng.integers(0, tasks, size=(RESAMPLES, tasks))
    resampled = m[rows[:, :, None], cols[:, None, :]]  # (R, runs, tasks)
    return _percentiles(statistic(resampled.reshape(RESAMPLES, runs * tasks)))


def share_two_way(
    gained: FloatArray, headroom: FloatArray, seed: int = 0
) -> tuple[float, float, float]:
    """mean(gained) / mean(headroom) for a (training seeds × episodes) matrix ``gained`` and
    the per-episode ``headroom`` (episodes,) on the same episodes, with the two-way interval
    of ``two_way``: whole seeds and whole episodes resampled, the episodes drawn alike for
    both."""
    m = np.asarray(gained, dtype=np.float64)
    h = np.asarray(headroom, dtype=np.float64)
    value = float(m.mean() / h.mean())
    runs, tasks = m.shape
    rng = np.random.default_rng(seed)
    rows = rng.integers(0, runs, size=(RESAMPLES, runs))
    cols = rng.integers(0, tasks, size=(RESAMPLES, tasks))
    num = m[rows[:, :, None], cols[:, None, :]].mean(axis=(1, 2))
    with np.errstate(divide="ignore", invalid="ignore"):
        ratios = num / h[cols].mean(axis=1)
    low, high = _percentiles(ratios[np.isfinite(ratios)])
    return value, low, high


SAME_LAW = 1e-3
"""|paired difference of return| below which two controllers fly the same law (both ends of
its interval): a policy at its start is the constant law in float32 actions, 1e-7 to 1e-3 of
return apart, which is rounding, not a winner. ``eval``, reports and the N matrix share it."""


def same_law(difference: Summary | None) -> bool:
    """Whether a paired difference's interval lies within ``SAME_LAW`` of 0."""
    d = difference
    return bool(
        d is not None and d.low is not None and d.high is not None
        and max(abs(d.low), abs(d.high)) < SAME_LAW
    )  # fmt: skip


@dataclass(frozen=True)
class Summary:
    """A metric over episodes (or seeds): mean, IQM, standard deviation, bootstrap interval.

    All None (``n = 0``) when there are no values, e.g. the arrival time when no drone landed.
    """

    mean: float | None
    iqm: float | None
    std: float | None
    low: float | None
    high: float | None
    n: int

    @classmethod
    def of(cls, values: Sequence[float | None]) -> Summary:
        """The summary of the values that are not None."""
        x = np.asarray([v for v in values if v is not None], dtype=np.float64)
        if x.size == 0:
            return cls(None, None, None, None, None, 0)
        low, high = bootstrap(x)
        std = float(x.std(ddof=1)) if x.size > 1 else 0.0
        return cls(float(x.mean()), float(iqm_rows(x[None])[0]), std, low, high, int(x.size))

    @classmethod
    def of_matrix(cls, matrix: FloatArray) -> Summary:
        """The summary of a (training seeds × episodes) matrix: mean and IQM over every
        entry, the standard deviation of the seeds' means, and the two-way interval."""
        m = np.asarray(matrix, dtype=np.float64)
        if m.size == 0:
            return cls(None, None, None, None, None, 0)
        low, high = two_way(m)
        flat = m.reshape(1, -1)
        seeds = m.mean(axis=1)
        std = float(seeds.std(ddof=1)) if seeds.size > 1 else 0.0
        return cls(float(flat.mean()), float(iqm_rows(flat)[0]), std, low, high, int(m.shape[0]))

    @property
    def excludes_zero(self) -> bool:
        """True when the interval lies strictly on one side of 0."""
        return self.low is not None and self.high is not None and (self.low > 0 or self.high < 0)

    def as_dict(self) -> dict[str, float | int | None]:
        """JSON form, as ``metrics.json`` stores it."""
        return {
            "mean": self.mean,
            "iqm": self.iqm,
            "std": self.std,
            "ci_low": self.low,
            "ci_high": self.high,
            "n": self.n,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Summary:
        """Inverse of ``as_dict``."""
        return cls(
            d.get("mean"),
            d.get("iqm"),
            d.get("std"),
            d.get("ci_low"),
            d.get("ci_high"),
            int(d.get("n") or 0),
        )


def finite_or_none(x: float) -> float | None:
    """``x`` as a float, None when it is not finite (JSON has no NaN)."""
    return float(x) if math.isfinite(x) else None
