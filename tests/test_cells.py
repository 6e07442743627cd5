"""flockctl/sim/cells.py: the grid over a flock and the flocking sum cut to a tolerance.

The cut sum is held to the all-pairs sum within the bound of docs/model.md §3.1 (each drone's
r_f moves by less than ε) on random, clustered and coincident layouts up to N = 2,000, and
split over threads it is the serial sum bit for bit.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from reference import make_sim

from flockctl.sim import kernels as K
from flockctl.sim import pairs
from flockctl.sim.cells import build, flock_sums_cut, flock_sums_cut_split, grid_ints
from flockctl.sim.params import FLOCK_CUT, cut_radius

K_F = 0.106  # 1/m, the default world's


def layout(kind: str, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 2) positions at the default density (9 drones per 100 m × 100 m)."""
    side = 100.0 * math.sqrt(n / 9)
    if kind == "random":
        return rng.uniform(0, side, (n, 2))
    if kind == "clustered":  # a few tight flocks and a sprinkling of loners
        centres = rng.uniform(0, side, (5, 2))
        p = centres[rng.integers(0, 5, n)] + rng.normal(0, 3.0, (n, 2))
        p[: n // 10] = rng.uniform(0, side, (n // 10, 2))
        return p
    p = rng.uniform(0, side, (n, 2))  # coincident: many drones on the very same points
    p[: n // 2] = p[0]
    p[n // 2 : n // 2 + 10] = p[1]
    return p


def all_pairs(p: np.ndarray) -> np.ndarray:
    out = np.zeros(len(p), dtype=np.float32)
    xy = p.astype(np.float32)
    pairs.flock_sums_all(xy[:, 0].copy(), xy[:, 1].copy(), K_F, out)
    return out.astype(float)


def cut(p: np.ndarray, radius: float, parts: int = 0) -> np.ndarray:
    """The cut sums, serial (``parts`` 0) or split into ``parts`` runs of drones."""
    n = len(p)
    out = np.full(n, np.nan, dtype=np.float32)
    grid = np.zeros(grid_ints(n), dtype=np.int64)
    xy32 = np.zeros((2, n), dtype=np.float32)
    if parts:
        flock_sums_cut_split(p, K_F, radius, grid, xy32, out, parts)
    else:
        flock_sums_cut(p, K_F, radius, grid, xy32, out)
    return out.astype(float)


@pytest.mark.parametrize("kind", ["random", "clustered", "coincident"])
@pytest.mark.parametrize("n", [2, 50, 2000])
@pytest.mark.parametrize("eps", [1e-3, 1e-6])
def test_the_cut_sum_is_within_the_tolerance_of_all_pairs(kind: str, n: int, eps: float) -> None:
    p = layout(kind, n, np.random.default_rng([n, len(kind)]))
    radius = cut_radius(eps, K_F)
    full, near = all_pairs(p), cut(p, radius)
    # r_f = sum / (N - 1): the bound is ε, beside float32 rounding of sums of up to N terms
    gap = np.abs(near - full) / (n - 1)
    rounding = 2e-6 * np.maximum(full, 1.0) / (n - 1)
    assert (gap <= eps + rounding).all(), float(gap.max())
    d = np.sqrt(((p[:, None] - p[None]) ** 2).sum(-1))
    far = (d > radius).sum(1) / (n - 1)  # the share of drones the cut may drop
    assert (gap <= eps * far + rounding).all()


def test_split_over_threads_is_the_serial_sum_bit_for_bit() -> None:
    """Any cut of the sorted drones into runs (cells cut between two runs among them) gives
    the serial sums, on one thread and on two."""
    import numba

    p = layout("clustered", 1500, np.random.default_rng(3))
    radius = cut_radius(1e-6, K_F)
    serial = cut(p, radius)
    before = numba.get_num_threads()
    try:
        for threads, parts in ((1, 1), (1, 7), (2, 2), (2, 64)):
            numba.set_num_threads(threads)
            np.testing.assert_array_equal(cut(p, radius, parts), serial)
    finally:
        numba.set_num_threads(before)


def test_the_grid_sorts_every_drone_into_its_cell() -> None:
    rng = np.random.default_rng(5)
    n = 700
    p = rng.uniform(-300, 900, (n, 2))
    grid = np.zeros(grid_ints(n), dtype=np.int64)
    xs, ys = np.zeros(n, np.float32), np.zeros(n, np.float32)
    nx, ny = build(p, 50.0, grid, xs, ys)
    keys, order, starts = grid[:n], grid[n : 2 * n], grid[2 * n : 2 * n + nx * ny + 1]
    assert sorted(order) == list(range(n))
    assert starts[0] == 0 and starts[-1] == n and (np.diff(starts) >= 0).all()
    for k in range(nx * ny):
        members = order[starts[k] : starts[k + 1]]
        assert (keys[members] == k).all() and (np.diff(members) > 0).all()
    np.testing.assert_array_equal(xs, p[order, 0].astype(np.float32))
    side = 50.0 * 1.0001
    assert nx == int((p[:, 0].max() - p[:, 0].min()) / side) + 1


def test_a_flock_spread_far_widens_its_cells_and_a_diverged_one_is_one_cell() -> None:
    n = 100
    p = np.zeros((n, 2))
    p[0] = (1e9, -1e9)  # one drone far away: a grid of 130 m cells would need 6e13 cells
    grid = np.zeros(grid_ints(n), dtype=np.int64)
    xs, ys = np.zeros(n, np.float32), np.zeros(n, np.float32)
    nx, ny = build(p, 130.0, grid, xs, ys)
    assert nx * ny <= grid_ints(n) - 2 * n - 1
    np.testing.assert_allclose(cut(p, 130.0), all_pairs(p), atol=1e-6)  # both: 99 at 0 m
    p[1] = (np.nan, np.inf)
    nx, ny = build(p, 130.0, grid, xs, ys)
    assert (nx, ny) == (1, 1)


def test_the_reward_with_a_tolerance_moves_each_r_f_by_less_than_it() -> None:
    """The fused step with reward.flock_tolerance: its r_f within ε of the all-pairs one, the
    grid only allocated when cutting (flockmates by sweep), 0 leaving the parameter vector as
    it was."""
    n, eps = 400, 1e-4
    side = 100.0 * math.sqrt(n / 9)
    env = {"width": side, "height": side, "neighbours": "sweep"}
    rewards = []
    for tol in (0.0, eps):
        sim = make_sim(n, env=env, reward={"flock_tolerance": tol, "k_f": K_F})
        sim.reset([np.random.default_rng(11)])
        g = np.random.default_rng(12).uniform(sim.params.gain_low, sim.params.gain_high, (1, n, 5))
        for _ in range(5):
            sim.step(g)
        rewards.append(sim.terms[0, :, K.TERM_FLOCK].copy())
        assert (sim._grid.shape[1] > 1) == (tol > 0)
        assert sim._prm[FLOCK_CUT] == pytest.approx(cut_radius(tol, K_F))
    gap = np.abs(rewards[1] - rewards[0])
    assert gap.max() <= eps + 1e-7 and gap.max() > 0


# --- flockmates on the grid (env.neighbours) -----------------------------------------------


def _guidance(
    p: np.ndarray, landed: np.ndarray, how: str, threads: int = 1, parts: int = 1
) -> tuple:
    """(guidance, counts, Σ exp over flockmates, contacts) by sweep or on the grid (split
    into ``parts`` runs of drones on ``threads`` threads)."""
    import numba

    from flockctl.sim.cells import guidance_grid, guidance_grid_split

    n = len(p)
    rng = np.random.default_rng(5)
    vel, dest = rng.normal(0, 3, (n, 2)), rng.uniform(0, 300, (n, 2))
    out_v, cnt, rfm, con = np.zeros((n, 5, 2)), np.zeros(n), np.zeros(n), np.zeros(n)
    r_p, rc2 = 25.0, 0.5**2
    if how == "sweep":
        order = np.arange(n, dtype=np.int64)
        pairs.guidance(p, vel, dest, landed, r_p, K_F, True, order, out_v, cnt, rfm, rc2, con)
    else:
        grid, xy32 = np.zeros(grid_ints(n), dtype=np.int64), np.zeros((2, n), dtype=np.float32)
        args = (p, vel, dest, landed, r_p, K_F, True, grid, xy32, out_v, cnt, rfm, rc2, con)
        before = numba.get_num_threads()
        numba.set_num_threads(threads)
        try:
            if how == "grid":
                guidance_grid(*args)
            else:
                guidance_grid_split(*args, parts)
        finally:
            numba.set_num_threads(before)
    return out_v, cnt, rfm, con


@pytest.mark.parametrize("kind", ["random", "clustered", "coincident"])
def test_grid_flockmates_are_the_sweeps(kind: str) -> None:
    """The grid finds every drone's flockmates as the sweep does (the same counts and
    contacts, landed drones left out), its sums equal to float rounding; split over threads
    it is the serial grid bit for bit."""
    rng = np.random.default_rng(11)
    p = layout(kind, 1_500, rng)
    landed = rng.random(len(p)) < 0.2
    sweep = _guidance(p, landed, "sweep")
    grid = _guidance(p, landed, "grid")
    np.testing.assert_array_equal(grid[1], sweep[1])  # flockmate counts
    np.testing.assert_array_equal(grid[3], sweep[3])  # contacts
    if kind != "random":  # the layouts hold crowds and contacts to find
        assert sweep[1].max() > 2 and sweep[3].sum() > 0
    scale = np.abs(sweep[0]).max(axis=0, keepdims=True) + 1e-300
    np.testing.assert_allclose(grid[0] / scale, sweep[0] / scale, rtol=0, atol=1e-12)
    np.testing.assert_allclose(grid[2], sweep[2], rtol=1e-12, atol=1e-15)
    for threads, parts in ((1, 1), (1, 5), (2, 2), (2, 64)):
        split = _guidance(p, landed, "split", threads, parts)
        for a, b in zip(split, grid, strict=True):
            np.testing.assert_array_equal(a, b)


def test_a_sim_on_the_grid_flies_as_on_the_sweep() -> None:
    """``env.neighbours=grid`` against ``sweep``: 40 steps of 400 drones stay together to
    float rounding (the sums' order is all that differs), and auto takes the grid past
    256 drones only."""
    from flockctl.config import Config
    from flockctl.sim import FlockSim, SimParams

    def fly(how: str) -> np.ndarray:
        env = {"n_drones": 400, "width": 667, "height": 667, "neighbours": how}
        sim = FlockSim(SimParams.from_config(Config.model_validate({"env": env})))
        sim.reset([np.random.default_rng(2)])
        gains = np.tile(np.array([5.0, 20.0, 1.0, 0.1, 0.25]), (1, 400, 1))
        for _ in range(40):
            sim.step(gains)
        return sim.positions[0].copy()

    np.testing.assert_allclose(fly("grid"), fly("sweep"), rtol=0, atol=1e-7)
    small = SimParams.from_config(Config.model_validate({"env": {"n_drones": 256}}))
    big = SimParams.from_config(
        Config.model_validate({"env": {"n_drones": 257, "width": 600, "height": 600}})
    )
    assert not small.grid_guidance and big.grid_guidance
