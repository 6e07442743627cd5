"""A uniform grid over one flock: the flocking sum cut at a radius on it, and flockmates.

The flocking term of docs/model.md §3.1 sums ``exp(−k_f·d)`` over every other drone. Past
``R = ln(1/ε)/k_f`` a pair adds less than ε, so with ``reward.flock_tolerance = ε > 0`` the
sum keeps the pairs of the 3 × 3 block of grid cells (side ≥ R) around each drone: every pair
within R and some beyond, and drops only pairs farther than R. Each drone's r_f (the sum over
N − 1) then moves by less than ε times the share of drones dropped (docs/model.md §3.1,
"the flocking sum to a tolerance"), and the work is O(N·k) for the k drones of a block.

The grid is a counting sort of the drones by cell, rows of cells in order, so a block's
three runs of cells are three contiguous runs of sorted positions; they are copied once per
cell into one buffer, which the float32 pair loop of each of the cell's drones reads as it
reads all pairs (and LLVM vectorises it alike). Each drone's sum is its own loop in a fixed
order, so splitting the drones over threads gives the same numbers.

The same grid with cells of side ≥ r_p finds each drone's flockmates in its 3 × 3 block
(``guidance_grid``, ``env.neighbours``): O(N·k) at any N, where the sweep and prune of
``flockctl.sim.pairs`` scans a strip whose drones grow as sqrt(N) on a square map.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from flockctl.sim.pairs import (
    _ONE32,
    _ZERO32,
    COINCIDENT2,
    F32,
    FAST,
    exp32,
    finish_guidance,
    fma,
)

CELL_SLACK = 1.0 + 1e-4
"""Cells are this much wider than R, so float rounding of a cell index cannot put a pair
within R two cells apart."""


def cells_capacity(n: int) -> int:
    """Most cells a flock of ``n`` drones' grid may have (the grid widens its cells past R
    to stay within it): 2N + 16, so memory stays O(N) however far the drones spread."""
    return 2 * n + 16


def grid_ints(n: int) -> int:
    """Length of a flock's int64 grid buffer: keys (N), order (N), cell starts (cap + 1)."""
    return 2 * n + cells_capacity(n) + 1


@nb.njit(inline="always", cache=True)
def cell_of(fx: float, fy: float, nx: int, ny: int) -> tuple[int, int]:
    """The cell (column, row) of a point at ``(fx, fy)`` cell sides from the grid's origin,
    the edge cell for a point off the grid (NaN: cell 0)."""
    cx = min(int(fx), nx - 1) if fx >= 0.0 else 0
    cy = min(int(fy), ny - 1) if fy >= 0.0 else 0
    return cx, cy


@nb.njit(inline="always", cache=True)
def sort_by_key(keys: np.ndarray, cells: int, order: np.ndarray, starts: np.ndarray) -> None:
    """A counting sort of items by cell: ``keys[i]`` in ``[0, cells)`` is item i's cell;
    ``order`` receives the items in cell order (by item number within a cell) and
    ``starts[: cells + 1]`` where each cell's run starts, one past the last cell too."""
    starts[: cells + 1] = 0
    for i in range(keys.shape[0]):
        starts[keys[i] + 1] += 1
    for k in range(cells):
        starts[k + 1] += starts[k]
    # Place item i at the next free slot of its cell (the starts shift by one cell while
    # they count, and are back in place at the end).
    for i in range(keys.shape[0]):
        k = keys[i]
        a = starts[k]
        order[a] = i
        starts[k] = a + 1
    for k in range(cells, 0, -1):
        starts[k] = starts[k - 1]
    starts[0] = 0


@nb.njit(inline="always", fastmath=FAST, cache=True)
def build(
    pos: np.ndarray, radius: float, grid: np.ndarray, xs: np.ndarray, ys: np.ndarray
) -> tuple[int, int]:
    """Sort a flock's drones (``pos`` (N, 2)) into square cells of side ≥ ``radius``; returns
    the grid's (columns, rows).

    ``grid`` (``grid_ints(N)``) receives each drone's cell (``[0, N)``), the drones in cell
    order (``[N, 2N)``, by drone number within a cell) and where each cell's run starts
    (``[2N, …)``, one past the last cell too); ``xs``, ``ys`` (N,) float32 the positions in
    that order.
    """
    n = pos.shape[0]
    cap = grid.shape[0] - 2 * n - 1
    x0 = x1 = pos[0, 0]
    y0 = y1 = pos[0, 1]
    for i in range(1, n):
        x0 = min(x0, pos[i, 0])
        x1 = max(x1, pos[i, 0])
        y0 = min(y0, pos[i, 1])
        y1 = max(y1, pos[i, 1])
    side = radius * CELL_SLACK
    w = x1 - x0
    h = y1 - y0
    if w < 1e300 and h < 1e300:  # not inf nor NaN (math.isfinite folds to true under FAST)
        fx, fy = w / side, h / side
        while (fx + 1.0) * (fy + 1.0) > cap:  # spread far: wider cells (still ≥ R), O(N) memory
            side *= 2.0
            fx, fy = w / side, h / side
        nx, ny = int(fx) + 1, int(fy) + 1
        inv = 1.0 / side
    else:  # a diverged state (the step reports it): one cell, every pair
        nx, ny = 1, 1
        inv = 0.0
    keys = grid[:n]
    order = grid[n : 2 * n]
    for i in range(n):
        cx, cy = cell_of((pos[i, 0] - x0) * inv, (pos[i, 1] - y0) * inv, nx, ny)
        keys[i] = cy * nx + cx
    sort_by_key(keys, nx * ny, order, grid[2 * n :])
    for a in range(n):
        i = order[a]
        xs[a] = pos[i, 0]
        ys[a] = pos[i, 1]
    return nx, ny


@nb.njit(inline="always", cache=True)
def row_run(starts: np.ndarray, nx: int, cx: int, row: int) -> tuple[int, int]:
    """[first, last) sorted positions of the cells ``cx − 1 … cx + 1`` of grid row ``row``
    (those inside the grid): one row of a cell's 3 × 3 block, a contiguous run since cells are
    numbered row by row."""
    return starts[row * nx + max(cx - 1, 0)], starts[row * nx + min(cx + 1, nx - 1) + 1]


PAD = 16
"""A block's buffer is padded to a multiple of this with far-away drones (a pair adding
``exp32(−87)`` ≈ 1.6e-38, nothing beside the drone's own term 1), so the pair loop runs whole
vectors and never its scalar remainder: 1.4–1.7× the speed of summing the block's three runs
in place (the cut sum alone, one thread, N = 1,000 and 10⁴)."""

_FAR32 = F32(1e18)


@nb.njit(inline="always", cache=True)
def _block_size(starts: np.ndarray, nx: int, ny: int, k: int) -> int:
    """Drones in the 3 × 3 block of cells around cell k."""
    cx = k % nx
    cy = k // nx
    m = 0
    for row in range(max(cy - 1, 0), min(cy + 2, ny)):
        first, last = row_run(starts, nx, cx, row)
        m += last - first
    return m


@nb.njit(inline="always", fastmath=FAST, cache=True)
def _buffer_sum(
    xi: np.float32, yi: np.float32, bx: np.ndarray, by: np.ndarray, kf: np.float32
) -> np.float32:
    """``Σ exp(−k_f·d)`` from (xi, yi) over a block's buffer. The buffer is a slice indexed
    from 0: indexed from a start read off the grid instead, numba checks every index for a
    negative wrap and the loop does not vectorise (8× slower on one cell of 1,000 drones)."""
    s = _ZERO32
    for j in range(bx.shape[0]):
        dx = xi - bx[j]
        dy = yi - by[j]
        s += exp32(-kf * math.sqrt(dx * dx + dy * dy))
    return s


@nb.njit(inline="always", fastmath=FAST, cache=True)
def _sums_run(
    a0: int,
    a1: int,
    grid: np.ndarray,
    xs: np.ndarray,
    ys: np.ndarray,
    kf: np.float32,
    nx: int,
    ny: int,
    out: np.ndarray,
) -> None:
    """The cut sums of the drones at sorted positions ``[a0, a1)``, cell by cell: a cell's
    3 × 3 block is copied once into a buffer (padded to ``PAD``), and each of its drones
    sums over that, itself included and taken off afterwards (its term is exactly 1, as in
    ``pairs._flock_sum``). A drone's sum is the same loop over the same buffer wherever the
    run starts, so any split of the drones gives the same numbers.

    The loop over drones lives here rather than in the caller: numba's ``inline="always"`` of
    a per-drone body into a loop compiled it 2× slower than the same loop written out."""
    if a0 >= a1:
        return
    n = xs.shape[0]
    keys = grid[:n]
    order = grid[n : 2 * n]
    starts = grid[2 * n :]
    m_max = 0
    a = a0
    while a < a1:  # one buffer, as long as the run's largest block
        k = keys[order[a]]
        m_max = max(m_max, _block_size(starts, nx, ny, k))
        a = starts[k + 1]
    bx = np.empty(m_max + PAD, dtype=F32)
    by = np.empty(m_max + PAD, dtype=F32)
    a = a0
    while a < a1:
        k = keys[order[a]]
        cx = k % nx
        cy = k // nx
        m = 0
        for row in range(max(cy - 1, 0), min(cy + 2, ny)):
            first, last = row_run(starts, nx, cx, row)
            for b in range(first, last):
                bx[m] = xs[b]
                by[m] = ys[b]
                m += 1
        while m % PAD != 0:
            bx[m] = _FAR32
            by[m] = _FAR32
            m += 1
        b1 = min(starts[k + 1], a1)
        for c in range(a, b1):
            out[order[c]] = _buffer_sum(xs[c], ys[c], bx[:m], by[:m], kf) - _ONE32
        a = b1


@nb.njit(fastmath=FAST, cache=True)
def flock_sums_cut(
    pos: np.ndarray,
    k_f: float,
    radius: float,
    grid: np.ndarray,
    xy32: np.ndarray,
    out: np.ndarray,
) -> None:
    """(N,) ``out[i] = Σ exp(−k_f·||p_i − p_j||)`` over the other drones of i's 3 × 3 block
    of cells of side ≥ ``radius``: every drone within ``radius`` of i is there, so the pairs
    left out are farther, each adding less than ``exp(−k_f·radius)``. ``grid``
    (``grid_ints(N)``) and ``xy32`` (2, N) are the flock's buffers."""
    n = pos.shape[0]
    if n == 0:
        return
    nx, ny = build(pos, radius, grid, xy32[0], xy32[1])
    _sums_run(0, n, grid, xy32[0], xy32[1], F32(k_f), nx, ny, out)


@nb.njit(parallel=True, fastmath=FAST, cache=True)
def flock_sums_cut_split(
    pos: np.ndarray,
    k_f: float,
    radius: float,
    grid: np.ndarray,
    xy32: np.ndarray,
    out: np.ndarray,
    parts: int,
) -> None:
    """``flock_sums_cut`` with the sorted drones cut into ``parts`` runs, one per thread (one
    large flock): the grid is built serially (O(N)), each drone's sum is the same loop, hence
    the same sum for any ``parts``. (One run per thread: a cell cut between two runs copies
    its block twice, and 64 runs cost N = 1,000 30 % more on one thread.)"""
    n = pos.shape[0]
    if n == 0:
        return
    nx, ny = build(pos, radius, grid, xy32[0], xy32[1])
    kf = F32(k_f)
    chunks = max(min(n, parts), 1)
    for p in nb.prange(chunks):
        q = np.int64(p)  # prange's index is unsigned, and uint64 · int64 is a float in numba
        _sums_run(q * n // chunks, (q + 1) * n // chunks, grid, xy32[0], xy32[1], kf, nx, ny, out)


# --------------------------------------------------------------------------------------------
# flockmates and guidance on the grid (docs/model.md §2.2–2.3)


@nb.njit(inline="always", fastmath=FAST, cache=True)
def _gather_run(
    a0: int,
    a1: int,
    pos: np.ndarray,
    vel: np.ndarray,
    dest: np.ndarray,
    landed: np.ndarray,
    rp2: float,
    k_f: float,
    by_mates: bool,
    grid: np.ndarray,
    nx: int,
    ny: int,
    out_v: np.ndarray,
    out_cnt: np.ndarray,
    out_rfm: np.ndarray,
    rc2: float,
    out_con: np.ndarray,
) -> None:
    """Guidance of the drones at sorted positions ``[a0, a1)``, each from the airborne drones
    of its 3 × 3 block of cells (side ≥ r_p) within r_p: its flockmates, summed in cell order,
    the same for any split of the drones. Writes those drones only. (The loop over drones is
    here, not in the callers: see ``_sums_run``.)"""
    n = pos.shape[0]
    keys = grid[:n]
    order = grid[n : 2 * n]
    starts = grid[2 * n :]
    for a in range(a0, a1):
        i = order[a]
        k = keys[i]
        cx = k % nx
        cy = k // nx
        xi = pos[i, 0]
        yi = pos[i, 1]
        air_i = not landed[i]
        c = sx = sy = alx = aly = cox = coy = rfm = con = 0.0
        for row in range(max(cy - 1, 0), min(cy + 2, ny)):
            first, last = row_run(starts, nx, cx, row)
            for b in range(first, last):
                j = order[b]
                if j == i or landed[j]:
                    continue
                dx = pos[j, 0] - xi
                dy = pos[j, 1] - yi
                d2 = fma(dy, dy, dx * dx)
                if d2 > rp2:
                    continue
                inv = 1.0 / d2 if d2 > COINCIDENT2 else 0.0
                c += 1.0
                sx = fma(-dx, inv, sx)  # V_S −= (p_j − p_i)/d²
                sy = fma(-dy, inv, sy)
                alx += vel[j, 0]
                aly += vel[j, 1]
                cox += pos[j, 0]
                coy += pos[j, 1]
                if by_mates:
                    rfm += math.exp(-k_f * math.sqrt(d2))
                if air_i and d2 < rc2:
                    con += 1.0
        out_rfm[i] = rfm
        if rc2 >= 0.0:
            out_con[i] = con
        finish_guidance(i, pos, vel, dest, c, sx, sy, alx, aly, cox, coy, out_v, out_cnt)


@nb.njit(fastmath=FAST, cache=True)
def guidance_grid(
    pos: np.ndarray,
    vel: np.ndarray,
    dest: np.ndarray,
    landed: np.ndarray,
    r_p: float,
    k_f: float,
    by_mates: bool,
    grid: np.ndarray,
    xy32: np.ndarray,
    out_v: np.ndarray,
    out_cnt: np.ndarray,
    out_rfm: np.ndarray,
    rc2: float,
    out_con: np.ndarray,
) -> None:
    """``pairs.guidance`` with the flockmates found on a grid of cells of side ≥ r_p instead
    of by sweep and prune: O(N·k) for the k drones of a 3 × 3 block at any N, where the
    sweep's strip grows as sqrt(N) on a square map. The same sets of flockmates, sums in
    another order (equal to float rounding). ``grid`` and ``xy32`` are the flock's grid
    buffers (the cut flocking sum builds its own grid in them afterwards); r_p > 0.

    Compiled once, not inlined into the step: only flocks past 256 drones take it, where a
    call costs nothing beside the work, and inlined into the fused step its loop ran at half
    the speed it has on its own."""
    n = pos.shape[0]
    if n == 0:
        return
    nx, ny = build(pos, r_p, grid, xy32[0], xy32[1])
    _gather_run(0, n, pos, vel, dest, landed, r_p * r_p, k_f, by_mates, grid, nx, ny,
                out_v, out_cnt, out_rfm, rc2, out_con)  # fmt: skip


@nb.njit(parallel=True, fastmath=FAST, cache=True)
def guidance_grid_split(
    pos: np.ndarray,
    vel: np.ndarray,
    dest: np.ndarray,
    landed: np.ndarray,
    r_p: float,
    k_f: float,
    by_mates: bool,
    grid: np.ndarray,
    xy32: np.ndarray,
    out_v: np.ndarray,
    out_cnt: np.ndarray,
    out_rfm: np.ndarray,
    rc2: float,
    out_con: np.ndarray,
    parts: int,
) -> None:
    """``guidance_grid`` with the sorted drones cut into ``parts`` runs, one per thread (one
    large flock): each drone's sums are its own loop, so the numbers do not depend on the
    split."""
    n = pos.shape[0]
    if n == 0:
        return
    nx, ny = build(pos, r_p, grid, xy32[0], xy32[1])
    rp2 = r_p * r_p
    chunks = max(min(n, parts), 1)
    for p in nb.prange(chunks):
        q = np.int64(p)
        _gather_run(q * n // chunks, (q + 1) * n // chunks, pos, vel, dest, landed, rp2, k_f,
                    by_mates, grid, nx, ny, out_v, out_cnt, out_rfm, rc2, out_con)  # fmt: skip
