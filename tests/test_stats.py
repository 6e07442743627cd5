"""flockctl/measure/stats.py: bootstrap intervals stay inside their metric's support."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from flockctl.measure.stats import Summary, bootstrap, iqm_rows, two_way


def test_summary_of_values() -> None:
    s = Summary.of([1.0, 2.0, 3.0, 4.0])
    assert s.mean == pytest.approx(2.5) and s.iqm == pytest.approx(2.5) and s.n == 4
    assert s.std == pytest.approx(np.std([1, 2, 3, 4], ddof=1))
    assert s.low is not None and s.high is not None and 1.0 <= s.low < 2.5 < s.high <= 4.0
    assert Summary.of([7.0]) == Summary(7.0, 7.0, 0.0, 7.0, 7.0, 1)
    assert Summary.of([None, None]).n == 0  # e.g. no drone arrived: null, not NaN
    assert Summary.from_dict(s.as_dict()) == s


def test_intervals_of_the_reported_defects_stay_in_their_support() -> None:
    """collisions 0.2 [−0.10, 0.50] and arrival 0.056 [−0.65, 0.76] under Student-t."""
    collisions = Summary.of([0, 0, 1, 0, 0, 0, 0, 1, 0, 0])
    assert collisions.low is not None and collisions.low >= 0.0
    arrival = Summary.of([0.0] * 17 + [1.0])
    assert arrival.low is not None and arrival.high is not None
    assert 0.0 <= arrival.low <= arrival.high <= 1.0


@given(st.lists(st.floats(0, 1), min_size=2, max_size=30))
def test_a_fraction_interval_stays_in_zero_one(values: list[float]) -> None:
    lo, hi = bootstrap(np.array(values))
    assert min(values) - 1e-12 <= lo <= hi <= max(values) + 1e-12


def test_same_values_same_interval() -> None:
    x = np.random.default_rng(3).normal(size=20)
    assert bootstrap(x) == bootstrap(x.copy())


def test_interval_covers_the_mean_of_a_known_distribution() -> None:
    """Over 200 samples of 40 normal values, the 95 % interval covers 0 about 95 % of times."""
    rng = np.random.default_rng(1)
    hits = sum(
        lo <= 0.0 <= hi for lo, hi in (bootstrap(rng.normal(size=40), seed=k) for k in range(200))
    )
    assert 0.88 <= hits / 200 <= 0.99


def test_iqm_is_the_mean_of_the_middle_half() -> None:
    x = np.array([[0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 100.0]])
    assert iqm_rows(x)[0] == pytest.approx(np.mean([2.0, 3.0, 4.0, 5.0]))
    assert iqm_rows(np.array([[1.0, 2.0, 9.0]]))[0] == pytest.approx(4.0)  # n < 4: the mean


def test_two_way_draws_whole_training_seeds() -> None:
    """Two seeds, one scoring 10 on every episode and one 0: a seed effect shared by all
    episodes. Drawing whole seeds, a resample holds both, one or the other, so the interval
    spans [0, 10]; drawing seeds afresh per episode would average it away (about ±1.4)."""
    m = np.array([[10.0] * 50, [0.0] * 50])
    assert two_way(m) == pytest.approx((0.0, 10.0))
    assert two_way(np.full((3, 4), 7.0)) == pytest.approx((7.0, 7.0))
    frac = np.random.default_rng(1).random((5, 10)) > 0.7
    lo, hi = two_way(frac.astype(float))
    assert 0.0 <= lo <= frac.mean() <= hi <= 1.0


def test_a_paired_line_calls_float32_rounding_the_same_law_not_better() -> None:
    from flockctl.cli._report import paired_line

    rounding = Summary(2.5e-7, 2.5e-7, 1e-7, 1.7e-7, 3.3e-7, 10)
    assert "the same law" in paired_line("return", rounding)
    assert "(better)" in paired_line("return", Summary(2.0, 2.0, 1.0, 0.5, 3.5, 10))
    assert "includes 0" in paired_line("return", Summary(0.1, 0.1, 1.0, -0.5, 0.7, 10))
