"""Metrics on hand-made states (SPEC §7) and their aggregation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flockctl.config import Config
from flockctl.evaluation import constant, evaluate
from flockctl.metrics import (
    aggregate,
    cohesion_radius,
    mean_flockmates,
    pair_stats,
    polarisation,
    summary,
)

AIR3 = np.ones((1, 3), dtype=np.bool_)


def test_polarisation_aligned_is_one_opposed_is_zero() -> None:
    aligned = np.array([[[1.0, 0.0], [2.0, 0.0], [0.5, 0.0]]])
    opposed = np.array([[[1.0, 0.0], [-1.0, 0.0], [0.0, 0.0]]])
    assert polarisation(aligned, AIR3)[0] == pytest.approx(1.0)
    assert polarisation(opposed, AIR3)[0] == pytest.approx(0.0)
    perpendicular = np.array([[[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]]])
    assert polarisation(perpendicular, AIR3)[0] == pytest.approx(math.sqrt(2) / 2)


def test_polarisation_ignores_landed_and_still_drones() -> None:
    vel = np.array([[[1.0, 0.0], [-1.0, 0.0], [0.0, 0.0]]])
    airborne = np.array([[True, False, True]])
    assert polarisation(vel, airborne)[0] == pytest.approx(1.0)
    assert polarisation(np.zeros((1, 3, 2)), AIR3)[0] == 0.0


def test_cohesion_radius_and_flockmates() -> None:
    pos = np.array([[[0.0, 0.0], [2.0, 0.0], [1.0, 3.0]]])  # centroid (1, 1)
    assert cohesion_radius(pos, AIR3)[0] == pytest.approx(2.0)
    only_two = np.array([[True, True, False]])
    assert cohesion_radius(pos, only_two)[0] == pytest.approx(1.0)
    counts = np.array([[2.0, 1.0, 0.0]])
    assert mean_flockmates(counts, AIR3)[0] == pytest.approx(1.0)
    assert mean_flockmates(counts, np.zeros((1, 3), dtype=np.bool_))[0] == 0.0


def test_pair_stats_min_distance_and_collision_events() -> None:
    close = np.zeros((1, 3, 3), dtype=np.bool_)
    pos = np.array([[[0.0, 0.0], [0.3, 0.4], [10.0, 0.0]]])  # pair (0, 1) at 0.5 m
    d, ev = pair_stats(pos, AIR3, 0.6, close)
    assert d[0] == pytest.approx(0.5) and ev[0] == 1
    d, ev = pair_stats(pos, AIR3, 0.6, close)  # still close: not a new collision
    assert ev[0] == 0
    far = pos.copy()
    far[0, 1] = [5.0, 0.0]
    pair_stats(far, AIR3, 0.6, close)
    _, ev = pair_stats(pos, AIR3, 0.6, close)  # separated, then close again: a new one
    assert ev[0] == 1
    one_airborne = np.array([[False, True, False]])
    d, ev = pair_stats(pos, one_airborne, 0.6, close)  # no airborne pair
    assert math.isinf(d[0]) and ev[0] == 0


def test_summary_student_t_interval() -> None:
    s = summary([1.0, 2.0, 3.0, 4.0])
    assert s["mean"] == pytest.approx(2.5)
    half = 3.182446305284263 * np.std([1, 2, 3, 4], ddof=1) / 2  # t_{0.975, 3}
    assert s["ci_low"] == pytest.approx(2.5 - half) and s["ci_high"] == pytest.approx(2.5 + half)
    assert s["iqm"] == pytest.approx(2.5)
    assert summary([7.0])["ci_low"] == 7.0
    assert summary([None, None])["n"] == 0  # e.g. no drone arrived: null, not NaN


def test_episode_metrics_of_a_constant_gain_run() -> None:
    cfg = Config.model_validate({"env": {"n_drones": 3, "t_max": 400}})
    res = evaluate(cfg, constant(cfg.baseline.gains), [1, 2])
    row = res.rows[0]
    assert row["arrival_fraction"] == 1.0 and row["stragglers"] == 0
    assert row["steps"] == max(t for t in row["time_to_arrival"]) / cfg.env.dt
    assert row["path_length_ratio"] >= 1.0 - 1e-9  # no path is shorter than the straight line
    assert 0.0 <= row["polarisation"] <= 1.0
    assert row["gain_mean_K_a"] == pytest.approx(5.0) and row["gain_std_K_a"] == pytest.approx(0)
    assert row["gain_at_limit_K_s"] == pytest.approx(1.0)  # K_s = 20 = the upper limit
    assert res.aggregates["return"]["n"] == 2
    assert set(aggregate(res.rows)) == set(res.aggregates)
