"""Compiled accumulation of the episode metrics (``flockctl.measure.metrics``), over flocks
in parallel.

An evaluation steps B flocks and measures each after every step; done in numpy, the
measuring took half an evaluation's time, all on one thread, more than the simulator. These
kernels do the same work per flock, ``prange`` over the flocks. ``accumulate`` follows the
definitions of ``flockctl.measure.metrics`` (``polarisation``, ``mean_flockmates``,
``cohesion_radius`` there are the reference, and tests/test_metrics.py holds the two
together); ``pair_stats`` finds the closest pair and the new collisions.
"""

from __future__ import annotations

import math
from typing import Any

import numba as nb
import numpy as np

from flockctl.sim import kernels as K
from flockctl.sim.cells import build, row_run

__all__ = ["accumulate", "pair_stats", "pair_stats_sparse"]

# Columns of the per-flock term sums and of the step metrics written by ``accumulate``.
T_FLOCK, T_ENDPOINT, T_ARRIVAL, T_PENALTY, T_COLLISION = range(5)
S_POLARISATION, S_FLOCKMATES, S_COHESION = range(3)
# np.isclose's tolerances, for "a gain at its limit".
_RTOL, _ATOL = 1e-5, 1e-8


@nb.njit(inline="always", cache=True)
def _close_to(a: float, b: float) -> bool:
    return abs(a - b) <= _ATOL + _RTOL * abs(b)


@nb.njit(inline="always", cache=True)
def _step_metrics(
    pos: np.ndarray, vel: np.ndarray, landed: np.ndarray, counts: np.ndarray, out: np.ndarray
) -> None:
    """One flock's polarisation (NaN below two airborne drones), mean flockmates and cohesion
    radius over its airborne drones, into ``out`` (3,)."""
    n = pos.shape[0]
    n_air = 0
    sx = sy = speed = mates = cx = cy = 0.0
    for i in range(n):
        if landed[i]:
            continue
        n_air += 1
        sx += vel[i, 0]
        sy += vel[i, 1]
        speed += math.sqrt(vel[i, 0] * vel[i, 0] + vel[i, 1] * vel[i, 1])
        mates += counts[i]
        cx += pos[i, 0]
        cy += pos[i, 1]
    if n_air < 2:
        out[S_POLARISATION] = np.nan
    else:
        out[S_POLARISATION] = math.sqrt(sx * sx + sy * sy) / speed if speed > 0.0 else 0.0
    out[S_FLOCKMATES] = mates / n_air if n_air > 0 else 0.0
    cx /= max(n_air, 1)
    cy /= max(n_air, 1)
    radius = 0.0
    for i in range(n):
        if not landed[i]:
            radius = max(radius, math.sqrt((pos[i, 0] - cx) ** 2 + (pos[i, 1] - cy) ** 2))
    out[S_COHESION] = radius


# The argument groups of ``accumulate``, as the simulator's kernels take theirs
# (flockctl/sim/kernels.py, "the argument groups"): tuples of arrays read by constant index,
# never unpacked.
#
#   step   (pos, vel, landed, new_landed, t,     the simulator's state after the step and
#           reward, terms, penalty, u, gains,    what the step reported (FlockSim's arrays,
#           flockmates, avoidance)               read only)
#   box    (lo, hi)                              the gain box, (5,) each
#   sums   (ret, terms, steps, land_step, path,  the episode's sums, (B, …), added to
#           effort, metrics, air_steps,
#           flock_steps)
#   gains  (sum, squares, at_limit, count)       the applied gains' moments, (B, 5) and (B,)
#   world  (incursions, ever_inside, clearance)  obstacles: (B,), (B, N) bool, (B,)
#
# ``prev`` (B, N, 2) (the positions before the step, overwritten with those after) and
# ``last`` (B, 3) (the step metrics) travel alone.
A_POS, A_VEL, A_LANDED, A_NEW, A_T, A_REWARD, A_TERMS, A_PENALTY = range(8)
A_U, A_GAINS, A_MATES, A_AVO = range(8, 12)
B_LO, B_HI = range(2)
U_RET, U_TERMS, U_STEPS, U_LAND, U_PATH, U_EFFORT, U_METRICS, U_AIR, U_FLOCK = range(9)
G_SUM, G_SQ, G_LIMIT, G_COUNT = range(4)
X_INCURSIONS, X_INSIDE, X_CLEARANCE = range(3)


@nb.njit(inline="always", cache=True)
def _drones(
    b: int, step: Any, box: Any, dt: float, sums: Any, gains: Any, world: Any, prev: np.ndarray
) -> None:
    """Flock b's per-drone sums of the step: terms, effort, path, landing step, gains and
    obstacle incursions (the terms and effort as flock means)."""
    pos, u, terms = step[A_POS], step[A_U], step[A_TERMS]
    n = pos.shape[1]
    f = e = a = c = uu = 0.0
    for i in range(n):
        f += terms[b, i, K.TERM_FLOCK]
        c += terms[b, i, K.TERM_COLLISION]
        e += terms[b, i, K.TERM_ENDPOINT]
        a += terms[b, i, K.TERM_ARRIVAL]
        uu += u[b, i, 0] * u[b, i, 0] + u[b, i, 1] * u[b, i, 1]
        dx = pos[b, i, 0] - prev[b, i, 0]
        dy = pos[b, i, 1] - prev[b, i, 1]
        sums[U_PATH][b, i] += math.sqrt(dx * dx + dy * dy)
        prev[b, i, 0] = pos[b, i, 0]
        prev[b, i, 1] = pos[b, i, 1]
        if step[A_NEW][b, i]:
            sums[U_LAND][b, i] = step[A_T][b]
        if step[A_LANDED][b, i] and not step[A_NEW][b, i]:
            continue  # on the ground during the whole step: no gains applied
        avo = step[A_AVO]
        world[X_CLEARANCE][b] = min(world[X_CLEARANCE][b], avo[b, i, 2])
        if avo[b, i, 3] > 0.0:
            world[X_INCURSIONS][b] += 1
            world[X_INSIDE][b, i] = True
        gains[G_COUNT][b] += 1.0
        applied = step[A_GAINS]
        for k in range(applied.shape[2]):
            g = applied[b, i, k]
            gains[G_SUM][b, k] += g
            gains[G_SQ][b, k] += g * g
            if _close_to(g, box[B_LO][k]) or _close_to(g, box[B_HI][k]):
                gains[G_LIMIT][b, k] += 1.0
    t_sums = sums[U_TERMS]
    t_sums[b, T_FLOCK] += f / n
    t_sums[b, T_ENDPOINT] += e / n
    t_sums[b, T_ARRIVAL] += a / n
    t_sums[b, T_COLLISION] += c / n
    sums[U_EFFORT][b] += uu * dt / n


@nb.njit(parallel=True, cache=True)
def accumulate(
    live: np.ndarray,
    step: Any,
    box: Any,
    dt: float,
    sums: Any,
    gains: Any,
    world: Any,
    prev: np.ndarray,
    last: np.ndarray,
) -> None:
    """Add the step just taken of every flock in ``live`` (B,) to its episode's sums (the
    groups above); the step metrics of every flock go to ``last`` (B, 3); ``prev`` becomes
    the positions. The obstacles' field in ``step`` is the new state's
    (``flockctl.sim.world``): a drone airborne during the step and inside an obstacle after
    it is an incursion."""
    pos = step[A_POS]
    b_n, n = pos.shape[0], pos.shape[1]
    for b in nb.prange(b_n):
        _step_metrics(pos[b], step[A_VEL][b], step[A_LANDED][b], step[A_MATES][b], last[b])
        if not live[b]:
            for i in range(n):
                prev[b, i, 0] = pos[b, i, 0]
                prev[b, i, 1] = pos[b, i, 1]
            continue
        sums[U_RET][b] += step[A_REWARD][b]
        _drones(b, step, box, dt, sums, gains, world, prev)
        sums[U_TERMS][b, T_PENALTY] += step[A_PENALTY][b]
        sums[U_STEPS][b] = step[A_T][b]
        metrics = sums[U_METRICS]
        metrics[b, S_FLOCKMATES] += last[b, S_FLOCKMATES]
        metrics[b, S_COHESION] += last[b, S_COHESION]
        phi = last[b, S_POLARISATION]
        if not math.isnan(phi):
            metrics[b, S_POLARISATION] += phi
            sums[U_FLOCK][b] += 1.0
        sums[U_AIR][b] += 1.0


PAIR_STATS_MIN_PAIRS = 8192
"""B·N² (of a flock, N² for rows) below which ``pair_stats`` runs on one thread: ~1 ns a
pair, and a parallel call costs a few µs (the tuner's 512 flocks of 9 are 41,472 pairs)."""


@nb.njit(inline="always", cache=True)
def _pair_row(
    pos: np.ndarray, airborne: np.ndarray, r2: float, close: np.ndarray, i: int
) -> tuple[float, int]:
    """Row i of one flock's pairs (i, j > i): the minimum squared distance among airborne
    pairs and the new close pairs; updates ``close[i]``."""
    best = np.inf
    events = 0
    for j in range(i + 1, pos.shape[0]):
        if not (airborne[i] and airborne[j]):
            close[i, j] = False
            continue
        dx = pos[i, 0] - pos[j, 0]
        dy = pos[i, 1] - pos[j, 1]
        d2 = dx * dx + dy * dy
        best = min(best, d2)
        now = d2 < r2
        if now and not close[i, j]:
            events += 1
        close[i, j] = now
    return best, events


@nb.njit(inline="always", cache=True)
def _pair_flock(
    pos: np.ndarray, airborne: np.ndarray, r2: float, close: np.ndarray
) -> tuple[float, int]:
    """One flock's ``pair_stats``, row by row on one thread."""
    best = np.inf
    count = 0
    for i in range(pos.shape[0]):
        row_best, row_events = _pair_row(pos, airborne, r2, close, i)
        best = min(best, row_best)
        count += row_events
    return math.sqrt(best), count


@nb.njit(parallel=True, cache=True)
def _pair_stats_flocks(
    pos: np.ndarray,
    airborne: np.ndarray,
    r2: float,
    close: np.ndarray,
    d_min: np.ndarray,
    events: np.ndarray,
) -> None:
    """``pair_stats`` with its flocks split over threads."""
    for b in nb.prange(pos.shape[0]):
        d_min[b], events[b] = _pair_flock(pos[b], airborne[b], r2, close[b])


@nb.njit(parallel=True, cache=True)
def _pair_stats_rows(
    pos: np.ndarray,
    airborne: np.ndarray,
    r2: float,
    close: np.ndarray,
    row_best: np.ndarray,
    row_events: np.ndarray,
) -> tuple[float, int]:
    """One flock's ``pair_stats`` with its rows split over threads, partial results per row
    reduced afterwards. Row i has N − 1 − i pairs, so rows k and N − 1 − k go together and
    every iteration has N − 1 (an even split of plain rows gives one thread 3/4 of the work)."""
    n = pos.shape[0]
    for k in nb.prange((n + 1) // 2):
        row_best[k], row_events[k] = _pair_row(pos, airborne, r2, close, k)
        m = n - 1 - k
        if m != k:
            row_best[m], row_events[m] = _pair_row(pos, airborne, r2, close, m)
    best = np.inf
    count = 0
    for i in range(n):
        best = min(best, row_best[i])
        count += row_events[i]
    return math.sqrt(best), count


@nb.njit(cache=True)
def pair_stats(
    pos: np.ndarray, airborne: np.ndarray, radius: float, close: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(B,) minimum pairwise distance among airborne drones (inf with fewer than two) and
    (B,) new collisions: airborne pairs closer than ``radius`` now and not at the last call.

    ``close`` (B, N, N) remembers which pairs were close, so a pair that stays close counts
    once; it is updated in place (pairs with a landed drone are cleared). On numba's threads,
    over flocks, or over the rows of each flock when flocks are fewer than threads.
    """
    b_n, n = pos.shape[0], pos.shape[1]
    d_min = np.full(b_n, np.inf)
    events = np.zeros(b_n, dtype=np.int64)
    r2 = radius * radius
    # A minimum and a count come out the same on any split, so unlike the simulator's
    # kernels this may choose by the thread count: rows when flocks are fewer than threads.
    threads = K.num_threads()
    if threads > 1 and b_n * n * n >= PAIR_STATS_MIN_PAIRS and b_n >= threads:
        _pair_stats_flocks(pos, airborne, r2, close, d_min, events)
    elif threads > 1 and n * n >= PAIR_STATS_MIN_PAIRS:
        row_best = np.empty(n)
        row_events = np.empty(n, dtype=np.int64)
        for b in range(b_n):
            d_min[b], events[b] = _pair_stats_rows(
                pos[b], airborne[b], r2, close[b], row_best, row_events
            )
    else:
        for b in range(b_n):
            d_min[b], events[b] = _pair_flock(pos[b], airborne[b], r2, close[b])
    return d_min, events


# --------------------------------------------------------------------------------------------
# The pair metrics of a large flock, on a grid (O(N) time and memory)
#
# ``pair_stats`` keeps one flag per pair: N² bytes a flock, 10 GB at N = 10⁵. Past
# ``DENSE_MAX_DRONES`` the metrics keep instead the sorted list of the pairs in contact (key
# i·N + j, i < j) and find pairs on the grid of ``flockctl.sim.cells``: the contacts within
# the 3 × 3 block of cells of side ≥ the contact radius, the closest pair within a block of
# cells of about the mean spacing (widened until the closest pair found is within a cell
# side, which makes it the closest of all). The arithmetic is ``_pair_row``'s, so both give
# the same numbers (tests/test_metrics.py).

DENSE_MAX_DRONES = 1024
"""N up to which a flock's pair metrics keep the N² flags (1 MB at 1,024)."""


@nb.njit(cache=True)
def _block_pairs(
    pos: np.ndarray,
    airborne: np.ndarray,
    side: float,
    grid: np.ndarray,
    xs: np.ndarray,
    ys: np.ndarray,
    r2: float,
    keys: np.ndarray,
) -> tuple[float, int]:
    """On a grid of cells of side ≥ ``side``: the least squared distance among airborne
    pairs of neighbouring cells, and the airborne pairs closer than sqrt(r2) (every one, if
    r2 ≤ side²) written to ``keys`` as i·N + j (i < j) while there is room; returns (least
    d², number of contacts, which may exceed ``keys``' length)."""
    n = pos.shape[0]
    nx, ny = build(pos, side, grid, xs, ys)
    order = grid[n : 2 * n]
    starts = grid[2 * n :]
    best = np.inf
    found = 0
    for a in range(n):
        i = order[a]
        if not airborne[i]:
            continue
        k = grid[i]
        cx = k % nx
        cy = k // nx
        for row in range(max(cy - 1, 0), min(cy + 2, ny)):
            first, last = row_run(starts, nx, cx, row)
            for c in range(first, last):
                j = order[c]
                if j <= i or not airborne[j]:
                    continue  # each pair once, from its lower drone
                dx = pos[i, 0] - pos[j, 0]
                dy = pos[i, 1] - pos[j, 1]
                d2 = dx * dx + dy * dy
                best = min(best, d2)
                if d2 < r2:
                    if found < keys.shape[0]:
                        keys[found] = i * n + j
                    found += 1
    return best, found


@nb.njit(cache=True)
def pair_stats_sparse(
    pos: np.ndarray,
    airborne: np.ndarray,
    radius: float,
    grid: np.ndarray,
    xy: np.ndarray,
    prev: np.ndarray,
    prev_n: int,
    cur: np.ndarray,
) -> tuple[float, int, int]:
    """One flock's ``pair_stats`` without the N² flags: (closest airborne pair's distance,
    new collisions, contacts now).

    ``prev[:prev_n]`` are the sorted keys of the pairs in contact at the last call; this
    call's go to ``cur`` (sorted). When they do not fit (``contacts now`` > ``len(cur)``)
    nothing is counted: the caller grows ``cur`` and calls again with the same ``prev``.
    ``grid`` (``cells.grid_ints(N)``) and ``xy`` (2, N) are scratch.
    """
    n = pos.shape[0]
    air = 0
    x0, x1, y0, y1 = np.inf, -np.inf, np.inf, -np.inf
    for i in range(n):
        if airborne[i]:
            air += 1
            x0, x1 = min(x0, pos[i, 0]), max(x1, pos[i, 0])
            y0, y1 = min(y0, pos[i, 1]), max(y1, pos[i, 1])
    if air < 2:
        return np.inf, 0, 0
    r2 = radius * radius
    # Contacts: cells of side ≥ the contact radius hold every pair in contact in a block.
    spacing = math.sqrt(max((x1 - x0) * (y1 - y0), 1e-12) / air)
    side = max(radius, spacing, 1e-9)
    best, found = _block_pairs(pos, airborne, side, grid, xy[0], xy[1], r2, cur)
    if found > cur.shape[0]:
        return np.inf, 0, found
    # The closest pair: exact once it lies within a cell side (a closer pair is in a block).
    span = max(x1 - x0, y1 - y0)
    while not best <= side * side and side < 2.0 * span + 1.0:
        side *= 4.0
        best, _ = _block_pairs(pos, airborne, side, grid, xy[0], xy[1], -1.0, cur)
    keys = np.sort(cur[:found])
    cur[:found] = keys
    events = 0  # contacts now that were not at the last call: a merge of two sorted lists
    p = 0
    for q in range(found):
        while p < prev_n and prev[p] < keys[q]:
            p += 1
        if p >= prev_n or prev[p] != keys[q]:
            events += 1
    return math.sqrt(best), events, found
