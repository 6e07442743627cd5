"""flockctl/measure/metrics.py: metrics on hand-made states (docs/model.md §7) and their
aggregation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flockctl.config import Config
from flockctl.measure.evaluation import constant, evaluate
from flockctl.measure.metrics import (
    EpisodeMetrics,
    aggregate,
    cohesion_radius,
    mean_flockmates,
    pair_stats,
    polarisation,
)
from flockctl.sim import FlockSim, SimParams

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


def test_polarisation_needs_two_airborne_drones() -> None:
    """One drone left in the air is aligned with itself: undefined, not 1."""
    vel = np.array([[[1.0, 0.0], [0.0, 1.0], [3.0, 4.0]]])
    assert math.isnan(polarisation(vel, np.array([[False, False, True]]))[0])
    assert math.isnan(polarisation(vel, np.zeros((1, 3), dtype=np.bool_))[0])


def test_episode_polarisation_leaves_out_a_lone_straggler() -> None:
    """Two drones land at once; the third flies on alone: its steps do not count."""
    cfg = Config.model_validate({"env": {"n_drones": 3, "t_max": 300, "perception_radius": 0}})
    p = np.array([[10.0, 50.0], [10.0, 52.0], [10.0, 90.0]])
    g = np.array([[30.0, 50.0], [30.0, 52.0], [95.0, 10.0]])
    sim = FlockSim(SimParams.from_config(cfg), batch=1)
    sim.reset([np.random.default_rng(0)], options={"positions": p, "destinations": g})
    acc = EpisodeMetrics(sim, cfg)
    acc.start()
    phis, pairs = [], 0
    live = np.ones(1, dtype=np.bool_)
    gains = np.broadcast_to(np.array(cfg.baseline.gains), (1, 3, 5))
    while live.any():
        sim.step(gains)
        acc.update(live)
        air = ~sim.landed
        if air.sum() >= 2:
            phis.append(polarisation(sim.velocities, air)[0])
            pairs += 1
        live &= ~(sim.terminated | sim.truncated)
    row = acc.rows([0])[0]
    assert row["arrival_fraction"] == 1.0
    assert 0 < pairs < row["steps"]  # the lone straggler flew steps that are left out
    assert row["polarisation"] == pytest.approx(np.mean(phis))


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


def test_episode_metrics_of_a_constant_gain_run() -> None:
    cfg = Config.model_validate({"env": {"n_drones": 3, "t_max": 400}})
    res = evaluate(cfg, constant(cfg.baseline.gains), [1, 2])
    row = res.rows[0]
    assert row["arrival_fraction"] == 1.0 and row["stragglers"] == 0
    assert row["steps"] == max(t for t in row["time_to_arrival"]) / cfg.env.dt
    # The path flown over the shortest path to the landing disc (trip − arrival radius).
    assert row["path_length_ratio"] >= 1.0
    assert 0.0 <= row["polarisation"] <= 1.0
    assert row["gain_mean_K_a"] == pytest.approx(5.0) and row["gain_std_K_a"] == pytest.approx(0)
    assert row["gain_at_limit_K_s"] == pytest.approx(1.0)  # K_s = 20 = the upper limit
    assert res.aggregates["return"].n == 2
    assert set(aggregate(res.rows)) == set(res.aggregates)


def test_path_length_ratio_of_a_straight_flight_is_one() -> None:
    """A lone drone flying straight to its destination: path = trip − arrival radius (the
    old definition, path / trip, gave 0.96 here)."""
    cfg = Config.model_validate({"env": {"n_drones": 1, "t_max": 400}})
    sim = FlockSim(SimParams.from_config(cfg), batch=1)
    p, g = np.array([[10.0, 10.0]]), np.array([[60.0, 10.0]])
    sim.reset([np.random.default_rng(0)], options={"positions": p, "destinations": g})
    acc = EpisodeMetrics(sim, cfg)
    acc.start()
    live = np.ones(1, dtype=np.bool_)
    while live.any():
        sim.step(np.array([[[5.0, 0.0, 0.0, 0.0, 0.0]]]))
        acc.update(live)
        live &= ~(sim.terminated | sim.truncated)
    row = acc.rows([0])[0]
    flown = 60.0 - 10.0 - np.linalg.norm(sim.positions[0, 0] - g[0])
    assert row["path_length_ratio"] == pytest.approx(flown / (50.0 - cfg.env.arrival_radius))
    assert 1.0 <= row["path_length_ratio"] < 1.0 + cfg.env.arrival_radius / 48


def test_the_compiled_step_metrics_follow_the_numpy_definitions() -> None:
    """flockctl/measure/kernels.py's kernel against polarisation, mean_flockmates and
    cohesion_radius here (the definitions), on random flocks with random landed drones."""
    from flockctl.measure import kernels as measure

    rng = np.random.default_rng(5)
    for n in (1, 2, 3, 9, 40):
        pos = rng.uniform(0, 100, (16, n, 2))
        vel = rng.normal(0, 3, (16, n, 2))
        landed = rng.random((16, n)) < 0.4
        counts = rng.integers(0, n, (16, n)).astype(np.float64)
        out = np.zeros((16, 3))
        for b in range(16):
            measure._step_metrics(pos[b], vel[b], landed[b], counts[b], out[b])
        air = ~landed
        np.testing.assert_allclose(out[:, 0], polarisation(vel, air), rtol=1e-12, equal_nan=True)
        np.testing.assert_allclose(out[:, 1], mean_flockmates(counts, air), rtol=1e-12)
        np.testing.assert_allclose(out[:, 2], cohesion_radius(pos, air), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("landing", [False, True])
def test_a_large_flocks_pair_metrics_on_the_grid_equal_the_flags(
    monkeypatch: pytest.MonkeyPatch, landing: bool
) -> None:
    """Past ``DENSE_MAX_DRONES`` the closest pair and the new collisions come from the grid
    and a sorted list of the pairs in contact instead of N² flags: the same numbers, step by
    step, on a flock that bunches up (many contacts, some kept, some new) and lands."""
    from flockctl.measure import kernels as M

    n, batch = 300, 2
    env = {"n_drones": n, "width": 180.0, "height": 180.0, "collision_radius": 1.5, "t_max": 80}
    if not landing:
        env["arrival_radius"] = 0.0
    cfg = Config.model_validate({"env": env})
    out = []
    for dense_max in (M.DENSE_MAX_DRONES, 0):
        monkeypatch.setattr(M, "DENSE_MAX_DRONES", dense_max)
        sim = FlockSim(SimParams.from_config(cfg), batch=batch)
        sim.reset([np.random.default_rng([5, b]) for b in range(batch)])
        acc = EpisodeMetrics(sim, cfg)
        assert acc._dense == (dense_max > 0)
        acc.start()
        steps = [dict(acc.last_step)]
        gains = np.tile([8.0, 0.0, 1.0, 3.0, 1.0], (batch, n, 1))  # no separation: contact
        for _ in range(60):
            sim.step(gains)
            acc.update(np.ones(batch, dtype=np.bool_))
            steps.append(dict(acc.last_step))
        out.append((steps, acc.rows(list(range(batch)))))
    (dense, dense_rows), (sparse, sparse_rows) = out
    for t, (a, b) in enumerate(zip(dense, sparse, strict=True)):
        for key in ("min_distance", "collisions"):
            np.testing.assert_array_equal(a[key], b[key], err_msg=f"step {t}: {key}")
    assert [r["collisions"] for r in dense_rows] == [r["collisions"] for r in sparse_rows]
    assert all(r["collisions"] > 20 for r in dense_rows)  # contacts came and went
    assert max(s["collisions"].max() for s in dense[1:]) > 0
