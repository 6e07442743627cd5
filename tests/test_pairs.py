"""Tests of flockctl/sim/pairs.py: flockmates and guidance vectors, flocking sums, exp32.

Scenes of two or three drones are small enough that every number below can be worked out on
paper; ``pairs.guidance`` is called directly where that isolates it (it also keeps the drones
sorted by x for its sweep), and through ``FlockSim`` where the step's bookkeeping matters
(perception boundary, landing). The float32 pairwise flocking pass is accurate to ~1e-6
relative, hence ``RTOL_F32`` = 1e-5.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from reference import RTOL_F32, make_sim, pose, ref_guidance, zero_gains

from flockctl.sim import pairs

# --------------------------------------------------------------------------------------------
# helpers


def run_guidance(
    p: Any, v: Any, g: Any, landed: Any = None, r_p: float = 25.0
) -> tuple[np.ndarray, np.ndarray]:
    """The guidance kernel on one flock: (N, 5, 2) vectors and (N,) flockmate counts."""
    p = np.asarray(p, dtype=float)
    n = p.shape[0]
    v = np.asarray(v, dtype=float)
    g = np.asarray(g, dtype=float)
    landed = np.zeros(n, dtype=np.bool_) if landed is None else np.asarray(landed, np.bool_)
    out_v = np.full((n, 5, 2), np.nan)
    cnt = np.full(n, np.nan)
    rfm = np.full(n, np.nan)
    order = np.arange(n, dtype=np.int64)
    pairs.guidance(p, v, g, landed, r_p, 0.1, False, order, out_v, cnt, rfm, -1.0, np.zeros(n))
    return out_v, cnt


# --------------------------------------------------------------------------------------------
# guidance (docs/model.md §2.2-2.3)


def test_guidance_two_mates_and_a_loner() -> None:
    p = [(0, 0), (3, 4), (40, 0)]
    v = [(1, 0), (0, 2), (-1, -1)]
    g = [(0, 50), (6, 8), (40, -30)]
    out, cnt = run_guidance(p, v, g)
    np.testing.assert_array_equal(cnt, [1, 1, 0])
    # V_E: unit vectors to the destinations
    np.testing.assert_allclose(out[:, 0], [(0, 1), (0.6, 0.8), (0, -1)], atol=1e-15)
    # V_S = (p_i - p_j) / d^2, magnitude 1/d = 0.2
    np.testing.assert_allclose(out[:, 1], [(-0.12, -0.16), (0.12, 0.16), (0, 0)], atol=1e-15)
    assert np.linalg.norm(out[0, 1]) == pytest.approx(1 / 5)
    # V_Al = mean of mates' velocities - own
    np.testing.assert_allclose(out[:, 2], [(-1, 2), (1, -2), (0, 0)], atol=1e-15)
    # V_C = mean over mates and self - own
    np.testing.assert_allclose(out[:, 3], [(1.5, 2), (-1.5, -2), (0, 0)], atol=1e-15)
    # V_d = v
    np.testing.assert_allclose(out[:, 4], v, atol=0)


def test_guidance_three_mutual_mates() -> None:
    p = [(0, 0), (4, 0), (0, 2)]
    v = [(0, 0), (2, 0), (0, 4)]
    g = [(50, 50)] * 3
    out, cnt = run_guidance(p, v, g)
    np.testing.assert_array_equal(cnt, [2, 2, 2])
    np.testing.assert_allclose(out[:, 1], [(-0.25, -0.5), (0.45, -0.1), (-0.2, 0.6)], atol=1e-15)
    np.testing.assert_allclose(out[:, 2], [(1, 2), (-2, 2), (1, -4)], atol=1e-15)
    np.testing.assert_allclose(
        out[:, 3], [(4 / 3, 2 / 3), (-8 / 3, 2 / 3), (4 / 3, -4 / 3)], atol=1e-14
    )


def test_guidance_zero_without_flockmates() -> None:
    p = [(0, 0), (30, 0), (0, 30)]
    v = [(1, 2), (3, 4), (5, 6)]
    out, cnt = run_guidance(p, v, [(10, 10)] * 3)
    np.testing.assert_array_equal(cnt, 0)
    np.testing.assert_array_equal(out[:, 1:4], 0.0)
    np.testing.assert_array_equal(out[:, 4], v)


def test_guidance_matches_brute_force_on_random_flocks() -> None:
    rng = np.random.default_rng(1)
    for n in (2, 5, 40):
        p = rng.uniform(0, 60, (n, 2))
        v = rng.uniform(-5, 5, (n, 2))
        g = rng.uniform(0, 60, (n, 2))
        landed = rng.random(n) < 0.2
        out, cnt = run_guidance(p, v, g, landed)
        ref, ref_cnt = ref_guidance(p, v, g, landed, 25.0)
        np.testing.assert_array_equal(cnt, ref_cnt)
        np.testing.assert_allclose(out, ref, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize(
    ("p1", "mates"),
    [
        ((15.0, 20.0), 1),  # d = 25 exactly
        ((15.0, 20.000001), 0),  # a hair beyond r_p
        ((25.0, 0.0), 1),  # d = 25 along the sweep axis
        ((25.000001, 0.0), 0),
        ((-25.0, 0.0), 1),  # other order along x
        ((0.0, -25.0), 1),
    ],
)
def test_perception_radius_boundary(p1: tuple[float, float], mates: int) -> None:
    out, cnt = run_guidance([(0, 0), p1], [(0, 0), (1, 1)], [(50, 50)] * 2)
    np.testing.assert_array_equal(cnt, [mates, mates])
    if mates:
        d = math.hypot(*p1)
        assert np.linalg.norm(out[0, 1]) == pytest.approx(1 / d)
    else:
        np.testing.assert_array_equal(out[:, 1:4], 0.0)


def test_perception_boundary_in_sim() -> None:
    sim = make_sim(3)
    pose(sim, [(10, 10), (25, 30), (10, 35.0001)], [(90, 90)] * 3)
    # d01 = 25 (mates), d02 = 25.0001 (not), d12 = hypot(15, 5) (mates)
    np.testing.assert_array_equal(sim.flockmates[0], [1, 2, 1])


def test_landed_drones_are_not_flockmates() -> None:
    p = [(0, 0), (1, 0), (2, 0)]
    v = [(1, 0), (7, 7), (0, 1)]
    out, cnt = run_guidance(p, v, [(50, 50)] * 3, landed=[False, True, False])
    # F_0 = {2}, F_1 = {0, 2} (its own flag does not matter), F_2 = {0}
    np.testing.assert_array_equal(cnt, [1, 2, 1])
    np.testing.assert_allclose(out[0, 1], (-0.5, 0))  # only drone 2: (p0 − p2)/d² at d = 2
    np.testing.assert_allclose(out[0, 2], (-1, 1))  # v_2 - v_0, drone 1 ignored
    np.testing.assert_allclose(out[0, 3], (1, 0))  # mean(p0, p2) - p0
    np.testing.assert_allclose(out[2, 2], (1, -1))


def test_landed_drone_leaves_the_flock_in_sim() -> None:
    sim = make_sim(3)
    # drone 0 starts on its destination: lands on the first step
    pose(sim, [(10, 10), (12, 10), (10, 13)], [(10, 10), (90, 90), (90, 10)])
    np.testing.assert_array_equal(sim.flockmates[0], [2, 2, 2])
    sim.step(zero_gains(sim))
    assert sim.landed[0].tolist() == [True, False, False]
    np.testing.assert_array_equal(sim.flockmates[0], [2, 1, 1])
    np.testing.assert_allclose(sim.guidance[0, 1, 1], (2, -3) / np.float64(13))
    # this step's control came from the pre-step state, where drone 0 was airborne
    np.testing.assert_array_equal(sim.flockmates_prev[0], [2, 2, 2])


def test_coincident_drones_are_finite_mates_without_separation() -> None:
    p = [(5, 5), (5, 5), (8, 9)]
    v = [(1, 0), (0, 1), (0, 0)]
    out, cnt = run_guidance(p, v, [(50, 50)] * 3)
    assert np.isfinite(out).all()
    np.testing.assert_array_equal(cnt, [2, 2, 2])
    np.testing.assert_allclose(out[0, 1], (-3 / 25, -4 / 25))  # only drone 2 separates
    np.testing.assert_allclose(out[1, 1], (-3 / 25, -4 / 25))
    np.testing.assert_allclose(out[2, 1], 2 * np.array([3, 4]) / 25)
    np.testing.assert_allclose(out[0, 3], (1, 4 / 3))

    out, cnt = run_guidance([(5, 5), (5, 5)], [(1, 0), (0, 1)], [(5, 5), (9, 9)])
    assert np.isfinite(out).all()
    np.testing.assert_array_equal(cnt, [1, 1])
    np.testing.assert_array_equal(out[:, 1], 0.0)
    np.testing.assert_array_equal(out[:, 3], 0.0)
    np.testing.assert_array_equal(out[0, 0], 0.0)  # at its destination: V_E = 0, no NaN


def test_coincident_drones_in_sim_stay_finite() -> None:
    sim = make_sim(2)
    pose(sim, [(20, 20), (20, 20)], [(80, 80), (80, 20)])
    sim.step(np.full((1, 2, 5), 20.0))
    assert np.isfinite(sim.positions).all() and np.isfinite(sim.obs).all()
    assert np.isfinite(sim.terms).all()


def test_guidance_split_equals_the_sweep_for_any_split() -> None:
    """``guidance_split`` cuts the sweep into runs of sorted positions, one per thread; every
    drone still gets the very additions of the whole sweep, so the numbers are equal exactly,
    whatever the number of parts (here more parts than threads; landed, coincident drones
    and clusters included)."""
    rng = np.random.default_rng(5)
    n = 301
    p = rng.uniform(0, 60, (n, 2))
    p[:40] = rng.normal(30, 2, (40, 2))  # a dense cluster: runs of very unequal work
    p[50] = p[51]  # coincident pair
    v = rng.normal(0, 3, (n, 2))
    g = rng.uniform(0, 60, (n, 2))
    landed = rng.random(n) < 0.1
    for by_mates in (False, True):
        outs = []
        for parts in (0, 1, 2, 3, 7, 64, n):
            out_v = np.full((n, 5, 2), np.nan)
            cnt = np.full(n, np.nan)
            rfm = np.full(n, np.nan)
            con = np.full(n, np.nan)
            order = np.arange(n, dtype=np.int64)[::-1].copy()
            args = (p, v, g, landed, 6.0, 0.1, by_mates, order, out_v, cnt, rfm, 1.0, con)
            if parts:
                pairs.guidance_split(*args, parts)
            else:
                pairs.guidance(*args)
            outs.append((out_v, cnt, rfm, con, order))
        for got in outs[1:]:
            for a, b in zip(outs[0], got, strict=True):
                np.testing.assert_array_equal(a, b)
    assert outs[0][1].max() > 5  # the cluster has many mates


@pytest.mark.parametrize("parts", [0, 3])  # serial, split over runs of positions
def test_the_sweep_counts_contacts_as_every_pair_would(parts: int) -> None:
    """Contacts (airborne pairs closer than r_c, docs/model.md §3.2) from the neighbour sweep
    equal a count over all pairs: a dense cluster, a coincident pair, landed drones."""
    rng = np.random.default_rng(7)
    n = 400
    p = rng.uniform(0, 40, (n, 2))
    p[:60] = rng.normal(20, 0.4, (60, 2))
    p[70] = p[71]
    landed = rng.random(n) < 0.2
    rc = 0.5
    d2 = ((p[:, None] - p[None]) ** 2).sum(-1)
    air = ~landed
    want = ((d2 < rc * rc) & air[None] & air[:, None] & ~np.eye(n, dtype=bool)).sum(1)
    want = np.where(air, want, 0)
    con = np.full(n, np.nan)
    v, g = np.zeros((n, 2)), rng.uniform(0, 40, (n, 2))
    args = (p, v, g, landed, 5.0, 0.1, False, np.arange(n, dtype=np.int64), np.zeros((n, 5, 2)),
            np.zeros(n), np.zeros(n), rc * rc, con)  # fmt: skip
    if parts:
        pairs.guidance_split(*args, parts)
    else:
        pairs.guidance(*args)
    np.testing.assert_array_equal(np.where(air, con, 0), want)
    assert want.max() > 3


def test_flock_sums_split_equals_the_serial_sums() -> None:
    rng = np.random.default_rng(4)
    for n in (1, 2, 17, 333):
        p = rng.uniform(0, 100, (n, 2)).astype(np.float32)
        serial = np.full(n, np.nan)
        split = np.full(n, np.nan)
        pairs.flock_sums_all(p[:, 0].copy(), p[:, 1].copy(), 0.1, serial)
        pairs.flock_sums_all_split(p[:, 0].copy(), p[:, 1].copy(), 0.1, split)
        np.testing.assert_array_equal(serial, split)


# --------------------------------------------------------------------------------------------
# flocking sums and exp32 (docs/model.md §3.1)


def test_flock_sums_all_matches_float64() -> None:
    rng = np.random.default_rng(3)
    for n in (2, 3, 17, 200):
        p = rng.uniform(0, 100, (n, 2))
        out = np.full(n, np.nan)
        pairs.flock_sums_all(p[:, 0].astype(np.float32), p[:, 1].astype(np.float32), 0.1, out)
        d = np.linalg.norm(p[:, None] - p[None], axis=-1)
        ref = np.exp(-0.1 * d).sum(axis=1) - 1.0
        np.testing.assert_allclose(out, ref, rtol=RTOL_F32, atol=1e-6)


def test_exp32_relative_error() -> None:
    """Documented in ``pairs.exp32``: relative error < 6e-6 on [-20, 0], absolute < 4e-6."""
    xs = np.linspace(-20.0, 0.0, 20001).astype(np.float32)
    got = np.array([pairs.exp32(x) for x in xs])
    ref = np.array([math.exp(float(x)) for x in xs])
    rel = np.abs(got / ref - 1.0)
    assert rel.max() < 6e-6, f"max relative error {rel.max():.3g} at x = {xs[rel.argmax()]}"
    assert np.abs(got - ref).max() < 4e-6


def test_exp32_float64_argument_and_tail() -> None:
    xs = np.linspace(-20.0, 0.0, 2001)
    got = np.array([pairs.exp32(float(x)) for x in xs])
    ref = np.array([math.exp(x) for x in xs])
    assert np.max(np.abs(got / ref - 1.0)) < 1e-6
    assert pairs.exp32(np.float32(0.0)) == 1.0
    tail = np.linspace(-200.0, -20.0, 1001).astype(np.float32)
    got = np.array([pairs.exp32(x) for x in tail])
    ref = np.array([math.exp(float(x)) for x in tail])
    assert np.max(np.abs(got - ref)) < 1e-9
    assert (got >= 0).all()
