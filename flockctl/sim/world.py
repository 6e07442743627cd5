"""Obstacles and wind of one flock (N, …): the avoidance field and the gusts (docs/model.md §11).

Obstacles are rows ``[kind, a, b, c, d]`` of a flock's ``(M, 5)`` array, the first
``n_obst`` of them used: a circle (kind 0) ``[0, x, y, r, 0]``, a box (kind 1)
``[1, x0, y0, x1, y1]``. ``avoidance`` writes, per drone, ``[V_O,x, V_O,y, d_near, inside,
beam+x, beam+y, beam−x, beam−y]`` into an ``(N, 8)`` array: the avoidance vector of §11.1,
the distance to the nearest obstacle (inf without one), 1.0 where the drone is inside (or
on) some obstacle and, with the beams on, the distance to the first obstacle along each
axis ray (inf if none; 0 inside). With no obstacle nothing here runs, so the obstacle-free
world is §2 exactly.

The gusts are an Ornstein–Uhlenbeck process per flock (§11.2) whose standard normal draws
are taken from the episode's generator at reset; ``gust_step`` advances it one step.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from flockctl.sim.cells import cell_of, row_run, sort_by_key
from flockctl.sim.pairs import FAST

CIRCLE, BOX = 0.0, 1.0
"""Obstacle kinds (column ``KIND`` of an obstacle row)."""
KIND = 0
"""Column of an obstacle row that holds its kind."""
CX, CY, CR = 1, 2, 3
"""Columns of a circle's centre and radius."""
X0, Y0, X1, Y1 = 1, 2, 3, 4
"""Columns of a box's lower-left and upper-right corners."""
N_OBST_COLS = 5
"""Columns of an obstacle row."""
AVO_X, AVO_Y, AVO_NEAR, AVO_INSIDE, AVO_BEAM = range(5)
"""Columns of the per-drone avoidance array; the four beams (+x, +y, −x, −y) from AVO_BEAM."""
N_BEAMS = 4
N_AVO = AVO_BEAM + N_BEAMS


@nb.njit(inline="always", fastmath=FAST, cache=True)
def nearest(row: np.ndarray, px: float, py: float) -> tuple[float, float, float]:
    """(d, n_x, n_y) of a point and one obstacle: the distance to its nearest point q and
    the unit vector from q to the point; inside or on the obstacle d = 0 and n is the
    outward normal of the nearest boundary (circle: from the centre, (1, 0) at the centre;
    box: the nearest face, the first of −x, +x, −y, +y on ties)."""
    if row[KIND] == CIRCLE:
        dx = px - row[CX]
        dy = py - row[CY]
        rr = math.sqrt(dx * dx + dy * dy)
        if rr == 0.0:
            return 0.0, 1.0, 0.0
        d = rr - row[CR]
        return (d if d > 0.0 else 0.0), dx / rr, dy / rr
    qx = min(max(px, row[X0]), row[X1])
    qy = min(max(py, row[Y0]), row[Y1])
    dx = px - qx
    dy = py - qy
    dd = math.sqrt(dx * dx + dy * dy)
    if dd > 0.0:
        return dd, dx / dd, dy / dd
    # Inside or on the boundary: the face with the least depth, in the order −x, +x, −y, +y.
    best, nx, ny = px - row[X0], -1.0, 0.0
    if row[X1] - px < best:
        best, nx, ny = row[X1] - px, 1.0, 0.0
    if py - row[Y0] < best:
        best, nx, ny = py - row[Y0], 0.0, -1.0
    if row[Y1] - py < best:
        nx, ny = 0.0, 1.0
    return 0.0, nx, ny


@nb.njit(inline="always", fastmath=FAST, cache=True)
def _ray(
    lo: float, hi: float, across: float, a_lo: float, a_hi: float, at: float
) -> tuple[float, float]:
    """Distances along the +axis and −axis rays from ``at`` to a slab ``[lo, hi]`` that the
    ray meets when ``across`` lies in ``[a_lo, a_hi]`` (inf where it does not; 0 inside)."""
    if across < a_lo or across > a_hi:
        return np.inf, np.inf
    plus = max(lo - at, 0.0) if at <= hi else np.inf
    minus = max(at - hi, 0.0) if at >= lo else np.inf
    return plus, minus


@nb.njit(inline="always", fastmath=FAST, cache=True)
def beams(row: np.ndarray, px: float, py: float) -> tuple[float, float, float, float]:
    """Distances from (px, py) to one obstacle along +x, +y, −x, −y (inf if the ray misses
    it, 0 inside). A box is the slab of its faces; a circle's chord at the ray's offset."""
    if row[KIND] == CIRCLE:
        cx, cy, r = row[CX], row[CY], row[CR]
        hy = py - cy
        sx = math.sqrt(max(r * r - hy * hy, 0.0))
        hx = px - cx
        sy = math.sqrt(max(r * r - hx * hx, 0.0))
        px_, mx = _ray(cx - sx, cx + sx, hy, -r, r, px)
        py_, my = _ray(cy - sy, cy + sy, hx, -r, r, py)
        return px_, py_, mx, my
    px_, mx = _ray(row[X0], row[X1], py, row[Y0], row[Y1], px)
    py_, my = _ray(row[Y0], row[Y1], px, row[X0], row[X1], py)
    return px_, py_, mx, my


@nb.njit(inline="always", fastmath=FAST, cache=True)
def avoidance(
    pos: np.ndarray,
    dest: np.ndarray,
    landed: np.ndarray,
    obst: np.ndarray,
    n_obst: int,
    r_o: float,
    circulation: float,
    d_min: float,
    out: np.ndarray,
    with_beams: bool,
) -> None:
    """(N, 4) ``V_O = Σ_{o: d < r_o} (1/max(d, d_min) − 1/r_o)(n + c·t)``, the nearest
    distance and the inside flag of every drone (docs/model.md §11.1).

    ``t = (−n_y, n_x)``, negated when it points away from the destination (``t·(g − p) <
    0``), so the field turns a drone round an obstacle on its destination's side. Landed
    drones get no field (their distance and inside flag are still written). ``with_beams``
    also writes the four axis rays' first-obstacle distances (``beams``).
    """
    inv_r = 1.0 / r_o
    for i in range(pos.shape[0]):
        px, py = pos[i, 0], pos[i, 1]
        gx, gy = dest[i, 0] - px, dest[i, 1] - py
        f = NO_FIELD
        for k in range(n_obst):
            f = _feel(obst[k], px, py, gx, gy, not landed[i], r_o, inv_r, circulation, d_min,
                      with_beams, f)  # fmt: skip
        _write_field(out, i, f, with_beams)


NO_FIELD = (0.0, 0.0, np.inf, 0.0, np.inf, np.inf, np.inf, np.inf)
"""A drone's running field before any obstacle: (V_O x, y, nearest, inside, four beams)."""


@nb.njit(inline="always", fastmath=FAST, cache=True)
def _feel(
    ob: np.ndarray,
    px: float,
    py: float,
    gx: float,
    gy: float,
    airborne: bool,
    r_o: float,
    inv_r: float,
    circulation: float,
    d_min: float,
    with_beams: bool,
    f: tuple[float, float, float, float, float, float, float, float],
) -> tuple[float, float, float, float, float, float, float, float]:
    """The running field ``f`` of a drone at (px, py), ``(gx, gy)`` from its destination,
    with obstacle row ``ob`` added (docs/model.md §11.1)."""
    vx, vy, near, inside, b0, b1, b2, b3 = f
    if with_beams:
        r0, r1, r2, r3 = beams(ob, px, py)
        b0, b1, b2, b3 = min(b0, r0), min(b1, r1), min(b2, r2), min(b3, r3)
    d, nx, ny = nearest(ob, px, py)
    near = min(near, d)
    if d == 0.0:
        inside = 1.0
    if d < r_o and airborne:
        m = 1.0 / max(d, d_min) - inv_r
        tx, ty = -ny, nx
        if tx * gx + ty * gy < 0.0:
            tx, ty = -tx, -ty
        vx += m * (nx + circulation * tx)
        vy += m * (ny + circulation * ty)
    return vx, vy, near, inside, b0, b1, b2, b3


@nb.njit(inline="always", cache=True)
def _write_field(
    out: np.ndarray,
    i: int,
    f: tuple[float, float, float, float, float, float, float, float],
    with_beams: bool,
) -> None:
    """Drone i's row of the avoidance array from its field ``f``."""
    out[i, AVO_X] = f[0]
    out[i, AVO_Y] = f[1]
    out[i, AVO_NEAR] = f[2]
    out[i, AVO_INSIDE] = f[3]
    if with_beams:
        out[i, AVO_BEAM] = f[4]
        out[i, AVO_BEAM + 1] = f[5]
        out[i, AVO_BEAM + 2] = f[6]
        out[i, AVO_BEAM + 3] = f[7]


@nb.njit(cache=True)
def tiled_ints(n_obstacles: int, tiles: int) -> int:
    """Length of the int64 buffer ``avoidance_tiled`` sorts a flock's obstacles in: keys and
    order (one each per obstacle) and each tile's start (one past the last tile too)."""
    return 2 * n_obstacles + tiles + 1


@nb.njit(inline="always", fastmath=FAST, cache=True)
def _farther(ob: np.ndarray, px: float, py: float, reach: float) -> bool:
    """Whether obstacle ``ob`` is at least ``reach`` from (px, py): a circle by its centre's
    distance, a box by the distance to its rectangle (0 inside)."""
    if ob[KIND] == CIRCLE:
        ox, oy, far = px - ob[CX], py - ob[CY], ob[CR] + reach
        return ox * ox + oy * oy >= far * far
    dx = max(ob[X0] - px, 0.0, px - ob[X1])
    dy = max(ob[Y0] - py, 0.0, py - ob[Y1])
    return dx * dx + dy * dy >= reach * reach


@nb.njit(inline="always", cache=True)
def _sort_by_tile(
    obst: np.ndarray,
    n_obst: int,
    tile_w: float,
    tile_h: float,
    tiles_x: int,
    tiles_y: int,
    buf: np.ndarray,
) -> float:
    """The first ``n_obst`` obstacles by the tile of their anchor, their centre (a box's
    midpoint, which lies inside its tile however its edges round), into ``buf`` (keys,
    order, starts: ``tiled_ints``);
    returns how far the farthest reaches out of its anchor's tile [m] (a circle's bounding
    square, a box's corners), negative when every obstacle keeps that far inside its tile
    (the city's blocks: −``env.margin``; −inf without obstacles)."""
    keys = buf[:n_obst]
    spill = -np.inf
    for k in range(n_obst):
        ob = obst[k]
        if ob[KIND] == CIRCLE:
            x0, y0, x1, y1 = ob[CX] - ob[CR], ob[CY] - ob[CR], ob[CX] + ob[CR], ob[CY] + ob[CR]
        else:
            x0, y0, x1, y1 = ob[X0], ob[Y0], ob[X1], ob[Y1]
        cx, cy = cell_of(0.5 * (x0 + x1) / tile_w, 0.5 * (y0 + y1) / tile_h, tiles_x, tiles_y)
        keys[k] = cy * tiles_x + cx
        spill = max(spill, cx * tile_w - x0, x1 - (cx + 1) * tile_w)
        spill = max(spill, cy * tile_h - y0, y1 - (cy + 1) * tile_h)
    sort_by_key(keys, tiles_x * tiles_y, buf[n_obst : 2 * n_obst], buf[2 * n_obst :])
    return spill


@nb.njit(fastmath=FAST, cache=True)
def avoidance_tiled(
    pos: np.ndarray,
    dest: np.ndarray,
    landed: np.ndarray,
    obst: np.ndarray,
    n_obst: int,
    r_o: float,
    circulation: float,
    d_min: float,
    out: np.ndarray,
    with_beams: bool,
    tile_w: float,
    tile_h: float,
    tiles_x: int,
    tiles_y: int,
    buf: np.ndarray,
    reach: float,
) -> None:
    """``avoidance`` on a tiled map (docs/model.md §2.8): the obstacles are sorted by the
    tile of their centre, and each drone
    visits those of the tiles around its own that an obstacle within ``reach`` can be
    anchored in, in tile order: its own, and of the 3 × 3 block the neighbours whose edge
    with it lies closer than ``reach`` plus the farthest any obstacle reaches out of its
    tile (``_sort_by_tile``). The cost is O(N) for a fixed number of obstacles per tile,
    and a drone in the middle of its tile visits that tile alone.

    Exact where it matters: a circle centred two tiles away is at least a tile's side minus
    its radius from the drone, and a box inside a tile two tiles away (the city's blocks lie
    inside their tiles) at least a tile's side, past ``reach`` (r_o, or the beams' range
    when larger; the config holds radius + reach within a tile's side), so the field, the
    inside flag and the beams' readings within their range are those of every obstacle. An
    obstacle of the block farther than ``reach`` is skipped (it adds nothing there): a
    circle on its centre's distance, a box on the distance to its rectangle. So the nearest
    distance is every obstacle's when it is within ``reach`` and inf otherwise, and a beam
    past its range reads inf (both read 1 in the observation). ``buf``
    (``tiled_ints(n_obst, tiles)``) is scratch; the field is summed in another order than
    ``avoidance`` sums it (equal to float rounding)."""
    order = buf[n_obst : 2 * n_obst]
    starts = buf[2 * n_obst :]
    near = reach + _sort_by_tile(obst, n_obst, tile_w, tile_h, tiles_x, tiles_y, buf)
    inv_r = 1.0 / r_o
    for i in range(pos.shape[0]):
        px, py = pos[i, 0], pos[i, 1]
        gx, gy = dest[i, 0] - px, dest[i, 1] - py
        f = NO_FIELD
        cx, cy = cell_of(px / tile_w, py / tile_h, tiles_x, tiles_y)
        x_lo = max(cx - 1, 0) if px - cx * tile_w < near else cx
        x_hi = min(cx + 1, tiles_x - 1) if (cx + 1) * tile_w - px < near else cx
        y_lo = max(cy - 1, 0) if py - cy * tile_h < near else cy
        y_hi = min(cy + 1, tiles_y - 1) if (cy + 1) * tile_h - py < near else cy
        for row in range(y_lo, y_hi + 1):
            first, last = starts[row * tiles_x + x_lo], starts[row * tiles_x + x_hi + 1]
            for a in range(first, last):
                ob = obst[order[a]]
                if _farther(ob, px, py, reach):
                    continue  # at least reach away: no field, not inside, past the beams
                f = _feel(ob, px, py, gx, gy, not landed[i], r_o, inv_r, circulation, d_min,
                          with_beams, f)  # fmt: skip
        _write_field(out, i, f, with_beams)


@nb.njit(inline="always", fastmath=FAST, cache=True)
def gust_step(gust: np.ndarray, xi: np.ndarray, dt: float, tau: float, sigma: float) -> None:
    """``g ← g (1 − dt/τ) + σ sqrt(2 dt/τ) ξ`` in place (an Ornstein–Uhlenbeck step)."""
    keep = 1.0 - dt / tau
    kick = sigma * math.sqrt(2.0 * dt / tau)
    gust[0] = gust[0] * keep + kick * xi[0]
    gust[1] = gust[1] * keep + kick * xi[1]


@nb.njit(cache=True)
def distances_tiled(
    points: np.ndarray, obst: np.ndarray, tile_w: float, tile_h: float, tiles_x: int, tiles_y: int
) -> np.ndarray:
    """``distances`` on a tiled map, from the obstacles of the 3 × 3 tiles around each
    point's (anchored as in ``avoidance_tiled``), inf where there is none: exact below a
    tile's side less the largest circle's radius (a box lies inside its tile), which is all
    a scene's clearance asks. O(K) for a fixed number of obstacles per tile."""
    m = obst.shape[0]
    buf = np.zeros(tiled_ints(m, tiles_x * tiles_y), dtype=np.int64)
    _sort_by_tile(obst, m, tile_w, tile_h, tiles_x, tiles_y, buf)
    order, starts = buf[m : 2 * m], buf[2 * m :]
    out = np.full(points.shape[0], np.inf)
    for i in range(points.shape[0]):
        px, py = points[i, 0], points[i, 1]
        cx, cy = cell_of(px / tile_w, py / tile_h, tiles_x, tiles_y)
        for row in range(max(cy - 1, 0), min(cy + 2, tiles_y)):
            first, last = row_run(starts, tiles_x, cx, row)
            for a in range(first, last):
                d, _, _ = nearest(obst[order[a]], px, py)
                out[i] = min(out[i], d)
    return out


@nb.njit(cache=True)
def distances(points: np.ndarray, obst: np.ndarray) -> np.ndarray:
    """(K,) each point's distance to the nearest of the obstacles ``obst`` (M, 5); 0 inside."""
    out = np.full(points.shape[0], np.inf)
    for i in range(points.shape[0]):
        for k in range(obst.shape[0]):
            d, _, _ = nearest(obst[k], points[i, 0], points[i, 1])
            out[i] = min(out[i], d)
    return out
