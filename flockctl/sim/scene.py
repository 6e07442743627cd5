"""Starting scenes: rejection sampling of starts, destinations and obstacles, and posed scenes
(docs/model.md §2.6, §11.1).

A scene is the drones' starts, velocities and destinations and the world's obstacles, rows
``[kind, a, b, c, d]`` of ``flockctl.sim.world`` (circles ``[0, x, y, r, 0]``, boxes
``[1, x0, y0, x1, y1]``): the fixed ``scenario.circles`` and ``scenario.boxes`` of any
scenario, the city's blocks, and the no-fly circles drawn per episode after the starts and
destinations. Starts and destinations keep ``scenario.clearance`` from every obstacle (the
no-fly circles are drawn to keep it). Without obstacles no draw changes: the world of §2.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from typing import Any, assert_never

import numba as nb
import numpy as np

from flockctl.config import EnvConfig, ScenarioConfig
from flockctl.config.schema import (
    CityScenario,
    CorridorScenario,
    CrossingScenario,
    NoflyScenario,
    UniformScenario,
)
from flockctl.errors import UserError
from flockctl.sim.world import BOX, CIRCLE, N_OBST_COLS, distances, distances_tiled
from flockctl.types import BoolArray, FloatArray, IntArray

MAX_ROUNDS = 1000  # redraw rounds before a scene is declared infeasible
SCENE_ATTEMPTS = 5  # fresh starts tried when no destinations fit the drawn ones
RANDOM_COVER = 0.45
"""The share of a box that discs of diameter ``env.min_separation`` round the drones can
cover before ``_place``'s rejection sampling stops finding room in ``MAX_ROUNDS`` rounds:
measured at 200, 2,000 and 20,000 drones, every draw at 40 % succeeded and every draw at
45 % failed (the densest packing covers 90.7 %). ``packing_problem`` refuses more than this
at once, rather than after minutes of redraws."""
CROWD = 50  # drones in a box below which only the packing bound itself is applied


class SceneError(UserError, ValueError):
    """A scene cannot be sampled under the constraints, or a posed scene is malformed."""


@nb.njit(cache=True)
def _conflicts(pts: np.ndarray, min_sep: float) -> np.ndarray:
    """(N,) marks the later drone of every pair closer than ``min_sep`` (sweep over sorted x)."""
    n = pts.shape[0]
    order = np.argsort(pts[:, 0])
    out = np.zeros(n, dtype=np.bool_)
    s2 = min_sep * min_sep
    for a in range(n):
        i = order[a]
        for c in range(a + 1, n):
            j = order[c]
            dx = pts[j, 0] - pts[i, 0]
            if dx >= min_sep:
                break
            dy = pts[j, 1] - pts[i, 1]
            if dx * dx + dy * dy < s2:
                out[max(i, j)] = True
    return out


def city_blocks(env: EnvConfig, scenario: CityScenario) -> FloatArray:
    """(nx·ny·T, 5) the city's equal blocks, filling each of the map's T tiles (the map when
    untiled) inside ``env.margin`` with streets ``scenario.street`` wide between them: tile
    by tile in row order, each tile's blocks in row order, so an untiled map has the blocks
    it always had. A block lies inside its tile, where the tiled obstacle field looks for
    it by its centre (docs/model.md §2.8)."""
    nx, ny = scenario.blocks
    m, st = env.margin, scenario.street
    w, h = env.tile_size
    bw = (w - 2 * m - (nx - 1) * st) / nx
    bh = (h - 2 * m - (ny - 1) * st) / ny
    if bw <= 0 or bh <= 0:
        where = "each tile" if env.tiles != (1, 1) else "the map"
        raise SceneError(
            f"scenario.blocks={list(scenario.blocks)} with scenario.street={st:g} m do not fit "
            f"{where} inside env.margin ({w:g} × {h:g} m, margin {m:g} m)"
        )
    rows = [[BOX, m + k * (bw + st), m + j * (bh + st), m + k * (bw + st) + bw,
             m + j * (bh + st) + bh] for j in range(ny) for k in range(nx)]  # fmt: skip
    one = np.array(rows, dtype=np.float64).reshape(-1, N_OBST_COLS)
    tx, ty = env.tiles
    if tx * ty == 1:
        return one
    t = np.arange(tx * ty)
    shift = np.zeros((tx * ty, 1, N_OBST_COLS))
    shift[:, 0, 1] = shift[:, 0, 3] = (t % tx) * w  # x0, x1
    shift[:, 0, 2] = shift[:, 0, 4] = (t // tx) * h  # y0, y1
    return (one[None] + shift).reshape(-1, N_OBST_COLS)


def obstacle_grid(env: EnvConfig, scenario: ScenarioConfig) -> tuple[int, int, float, float]:
    """(cells across, cells up, cell width, cell height) of the grid the tiled obstacle field
    sorts a map's obstacles on (``world.avoidance_tiled``): the map's tiles, or on a tiled
    city each tile cut into one cell per block where every block lies inside its cell far
    enough that a drone within ``env.obstacle_reach`` of a block is in its cell or a
    neighbour (reach + the blocks' spill ≤ a cell's side, the field's condition): a drone
    in a street then checks the blocks of the cells beside it, not every block of its tile.
    The field is the same on either grid (docs/model.md §2.8)."""
    (tx, ty), (w, h) = env.tiles, env.tile_size
    if (tx, ty) == (1, 1) or not isinstance(scenario, CityScenario):
        return tx, ty, w, h
    bx, by = scenario.blocks
    one = city_blocks(env.model_copy(update={"width": w, "height": h, "tile": None}), scenario)
    cw, ch = w / bx, h / by
    centre = (one[:, [1, 2]] + one[:, [3, 4]]) / 2
    cell = np.floor(centre / [cw, ch])
    lo, hi = cell * [cw, ch], (cell + 1) * [cw, ch]
    spill = max(float(np.max(lo - one[:, [1, 2]])), float(np.max(one[:, [3, 4]] - hi)))
    if env.obstacle_reach + spill > min(cw, ch):
        return tx, ty, w, h
    return tx * bx, ty * by, cw, ch


def fixed_obstacles(env: EnvConfig, scenario: ScenarioConfig) -> FloatArray:
    """(K, 5) the obstacles every episode of ``scenario`` has: its fixed circles and boxes,
    and the city's blocks."""
    rows = [[CIRCLE, x, y, r, 0.0] for x, y, r in scenario.circles]
    rows += [[BOX, x0, y0, x1, y1] for x0, y0, x1, y1 in scenario.boxes]
    out = np.array(rows, dtype=np.float64).reshape(-1, N_OBST_COLS)
    match scenario:
        case CityScenario():
            return np.vstack([out, city_blocks(env, scenario)])
        case UniformScenario() | CrossingScenario() | CorridorScenario() | NoflyScenario():
            return out
        case _:
            assert_never(scenario)


def max_obstacles(scenario: ScenarioConfig, env: EnvConfig) -> int:
    """The most obstacles an episode of ``scenario`` can have on ``env``'s map (the no-fly
    circles are drawn per tile)."""
    nx, ny = env.tiles
    fixed = len(scenario.circles) + len(scenario.boxes)
    match scenario:
        case NoflyScenario():
            return fixed + scenario.count * nx * ny
        case CityScenario():
            return fixed + scenario.blocks[0] * scenario.blocks[1] * nx * ny
        case UniformScenario() | CrossingScenario() | CorridorScenario():
            return fixed
        case _:
            assert_never(scenario)


def drone_tiles(env: EnvConfig) -> IntArray:
    """(N,) the tile each drone flies in: drone i in tile i mod T, tiles numbered row by row
    from the origin (all 0 when untiled; docs/model.md §2.8)."""
    nx, ny = env.tiles
    return np.arange(env.n_drones) % (nx * ny)


def regions(env: EnvConfig, scenario: ScenarioConfig) -> tuple[FloatArray, FloatArray]:
    """(N, 2, 2) start and destination boxes ``[[x_lo, y_lo], [x_hi, y_hi]]`` per drone.

    ``uniform``: the map shrunk by ``margin`` for both. ``crossing``: even drones fly from a
    band on the left to one on the right, odd drones from the bottom to the top, so two groups
    cross. ``corridor``: every drone starts in one small box on the left and ends in one on
    the right, the route where flocking pays. Band and box sides are ``spread`` of the map.
    On a tiled map (``env.tile``) the regions are one tile's, moved to the drone's tile
    (``drone_tiles``).
    """
    n, m = env.n_drones, env.margin
    w, h = env.tile_size
    full = np.array([[m, m], [w - m, h - m]])
    start = np.repeat(full[None], n, axis=0)
    dest = start.copy()
    match scenario:
        case CrossingScenario(spread=s):
            even, odd = slice(0, None, 2), slice(1, None, 2)
            start[even, 1, 0] = m + s * (w - 2 * m)
            dest[even, 0, 0] = w - m - s * (w - 2 * m)
            start[odd, 1, 1] = m + s * (h - 2 * m)
            dest[odd, 0, 1] = h - m - s * (h - 2 * m)
        case CorridorScenario(spread=s):
            y_lo, y_hi = h / 2 - s * (h - 2 * m) / 2, h / 2 + s * (h - 2 * m) / 2
            start[:] = [[m, y_lo], [m + s * (w - 2 * m), y_hi]]
            dest[:] = [[w - m - s * (w - 2 * m), y_lo], [w - m, y_hi]]
        case UniformScenario() | NoflyScenario() | CityScenario():
            pass  # the whole map, less the margin
        case _:
            assert_never(scenario)
    nx, ny = env.tiles
    if nx * ny > 1:
        tile = drone_tiles(env)
        offset = np.stack([(tile % nx) * w, (tile // nx) * h], axis=1)[:, None, :]
        start += offset
        dest += offset
    return start, dest


def _draw(rng: np.random.Generator, box: FloatArray, which: BoolArray, out: FloatArray) -> None:
    """Redraw ``out[which]`` uniformly inside each drone's box."""
    k = int(which.sum())
    lo, hi = box[which, 0], box[which, 1]
    out[which] = lo + rng.random((k, 2)) * (hi - lo)


def _place(
    rng: np.random.Generator,
    box: FloatArray,
    min_sep: float,
    what: str,
    anchor: FloatArray | None = None,
    min_trip: float = 0.0,
    obstacles: FloatArray | None = None,
    clearance: float = 0.0,
    env: EnvConfig | None = None,
) -> FloatArray:
    """Points in ``box`` pairwise ≥ ``min_sep`` apart, ≥ ``min_trip`` from ``anchor`` and ≥
    ``clearance`` from every obstacle (on ``env``'s tiles, those of the tiles around a
    point: ``distances_tiled``). A point's clearance is measured once per draw of it."""
    n = box.shape[0]
    pts = np.empty((n, 2))
    bad = np.ones(n, dtype=np.bool_)
    near = np.zeros(n, dtype=np.bool_)  # closer than the clearance to an obstacle, as drawn
    for _ in range(MAX_ROUNDS):
        _draw(rng, box, bad, pts)
        if obstacles is not None and len(obstacles):
            near[bad] = _distances(pts[bad], obstacles, env) < clearance
        bad = _conflicts(pts, min_sep) | near
        if anchor is not None:
            bad |= np.hypot(*(pts - anchor).T) < min_trip
        if not bad.any():
            return pts
    raise SceneError(
        f"could not place {n} {what} after {MAX_ROUNDS} rounds of rejection sampling "
        f"(env.min_separation={min_sep:g}, min trip {min_trip:g} m, obstacle clearance "
        f"{clearance:g} m): lower env.n_drones, env.min_separation, env.min_trip or "
        "scenario.clearance, or enlarge the map"
    )


def _distances(points: FloatArray, obstacles: FloatArray, env: EnvConfig | None) -> FloatArray:
    """Each point's distance to the nearest obstacle, on ``env``'s tiles when it has them."""
    if env is None or env.tiles == (1, 1):
        return distances(points, obstacles)
    (tx, ty), (w, h) = env.tiles, env.tile_size
    return distances_tiled(points, obstacles, w, h, tx, ty)


def nofly_circles(
    rng: np.random.Generator, env: EnvConfig, scenario: NoflyScenario, points: FloatArray
) -> FloatArray:
    """(count · T, 5) random no-fly circles, ``count`` in each of the map's T tiles (one
    tile when untiled): centres uniform in the tile inside ``env.margin``, radii uniform in
    ``scenario.radius``, each ``scenario.clearance`` from every point (row r of ``points``
    is drone r mod N's start or destination) of its own and the neighbouring tiles, the
    only ones a circle can reach (docs/model.md §2.8). Drawn tile by tile in row order, so
    an untiled map draws what it always drew."""
    m = env.margin
    nx, ny = env.tiles
    w, h = env.tile_size
    lo, hi = scenario.radius
    span = np.array([w, h]) - 2 * m
    tile_of = drone_tiles(env)[np.arange(len(points)) % env.n_drones]
    by_tile = np.argsort(tile_of, kind="stable")
    bounds = np.searchsorted(tile_of[by_tile], np.arange(nx * ny + 1))
    out = np.zeros((scenario.count * nx * ny, N_OBST_COLS))
    k = 0
    for t in range(nx * ny):
        tx, ty = t % nx, t // nx
        block = [
            by_tile[bounds[v * nx + u] : bounds[v * nx + u + 1]]
            for v in range(max(ty - 1, 0), min(ty + 2, ny))
            for u in range(max(tx - 1, 0), min(tx + 2, nx))
        ]
        around = points[np.concatenate(block)]
        origin = np.array([tx * w, ty * h]) + m
        for c in range(scenario.count):
            for _ in range(MAX_ROUNDS):
                x, y = origin + rng.random(2) * span
                r = lo + rng.random() * (hi - lo)
                if np.hypot(around[:, 0] - x, around[:, 1] - y).min() >= r + scenario.clearance:
                    out[k] = (CIRCLE, x, y, r, 0.0)
                    k += 1
                    break
            else:
                where = f" of tile {t}" if nx * ny > 1 else ""
                raise SceneError(
                    f"could not place no-fly circle {c + 1} of {scenario.count}{where} after "
                    f"{MAX_ROUNDS} tries (radius {lo:g}–{hi:g} m, clearance "
                    f"{scenario.clearance:g} m): lower scenario.count, scenario.radius or "
                    "scenario.clearance"
                )
    return out


def _posed(options: Mapping[str, Any], key: str, n: int) -> FloatArray | None:
    """``options[key]`` as a finite (N, 2) float array, or None when absent."""
    if options.get(key) is None:
        return None
    arr = np.array(options[key], dtype=np.float64)
    if arr.shape != (n, 2):
        raise SceneError(f"reset option '{key}' must have shape ({n}, 2), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise SceneError(f"reset option '{key}' contains non-finite values")
    return arr


POSE_KEYS = ("positions", "velocities", "destinations")


def packing_problem(env: EnvConfig, scenario: ScenarioConfig) -> str | None:
    """Why the drones' starts (or destinations) cannot be drawn ``env.min_separation`` apart
    in their boxes (``regions``), from the boxes' sizes alone, or None. Two bounds, per box
    shared by several drones: Oler's inequality, N ≤ (2/√3)·A/s² + P/(2s) + 1 for points s
    apart in a convex region of area A and perimeter P (no arrangement fits more), and, for
    ``CROWD`` drones or more, ``RANDOM_COVER`` (random placement finds no room beyond it)."""
    sep = env.min_separation
    if sep <= 0:
        return None
    for which, boxes in zip(("starts", "destinations"), regions(env, scenario), strict=True):
        shapes, counts = _shared(boxes.reshape(len(boxes), 4))
        w, h = shapes[:, 2] - shapes[:, 0], shapes[:, 3] - shapes[:, 1]
        most = 2 / np.sqrt(3) * w * h / sep**2 + (w + h) / sep + 1
        cover = counts * np.pi * sep**2 / 4 / ((w + sep) * (h + sep))
        crowded = (counts >= CROWD) & (cover > RANDOM_COVER)
        for k in np.flatnonzero((counts > most) | crowded)[:1]:
            room = f"{counts[k]:,} {which} {sep:g} m apart in a {w[k]:.3g} m × {h[k]:.3g} m box"
            if counts[k] > most[k]:
                return f"{room} can never fit (at most {int(most[k]):,} do)" + _PACKING_FIX
            return (
                f"{room} would cover {cover[k]:.0%} of it, beyond the {RANDOM_COVER:.0%} "
                "random placement reaches" + _PACKING_FIX
            )
    return None


_PACKING_FIX = ": lower env.n_drones or env.min_separation, or enlarge the map"


def _shared(rows: FloatArray) -> tuple[FloatArray, IntArray]:
    """The distinct rows of ``rows`` and how many times each occurs (a lexicographic sort:
    ``np.unique(axis=0)`` takes ten times as long on 10⁶ rows)."""
    order = np.lexsort(rows.T[::-1])
    ordered = rows[order]
    first = np.flatnonzero(np.r_[True, np.any(ordered[1:] != ordered[:-1], axis=1)])
    return ordered[first], np.diff(np.r_[first, len(rows)])


LONG_DRAW = 200_000
"""Drones from which ``check`` says on stderr that it is drawing a scene first: a scene of 10⁶
swarm drones took 11 s here (``DRAW_SECONDS`` a drone)."""
DRAW_SECONDS = 1.1e-5


def check(env: EnvConfig, scenario: ScenarioConfig) -> None:
    """Refuse (``SceneError``) before any work and before a run folder is made a world that
    cannot be sampled: first by the packing bound of ``packing_problem``, then by drawing one
    scene (seed 0) — blocks that do not fit, circles with no room."""
    problem = packing_problem(env, scenario)
    if problem is not None:
        raise SceneError(problem)
    if env.n_drones >= LONG_DRAW:
        warnings.warn(
            f"drawing one scene of {env.n_drones:,} drones to check the world (about "
            f"{env.n_drones * DRAW_SECONDS:.0f} s)",
            stacklevel=2,
        )
    make_scene(np.random.default_rng(0), env, scenario, env.diagonal)


def make_scene(
    rng: np.random.Generator,
    env: EnvConfig,
    scenario: ScenarioConfig,
    h: float,
    options: Mapping[str, Any] | None = None,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """(N, 2) positions, velocities, destinations — posed by ``options`` where given, else
    sampled — and the episode's (K, 5) obstacles.

    A posed scene is taken as it is (no constraint is enforced on what the caller chose, a
    drone may start inside an obstacle); whatever it leaves out is sampled, destinations
    still respecting the trip length and the clearance.
    """
    fixed = fixed_obstacles(env, scenario)
    pos, vel, dest = _drones(rng, env, scenario, h, options or {}, fixed)
    if isinstance(scenario, NoflyScenario) and scenario.count:
        fixed = np.vstack([fixed, nofly_circles(rng, env, scenario, np.vstack([pos, dest]))])
    return pos, vel, dest, fixed


def _drones(
    rng: np.random.Generator,
    env: EnvConfig,
    scenario: ScenarioConfig,
    h: float,
    options: Mapping[str, Any],
    obstacles: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Starts, velocities and destinations of ``make_scene``."""
    unknown = set(options) - set(POSE_KEYS)
    if unknown:
        raise SceneError(
            f"unknown reset option(s) {sorted(unknown)}; allowed: {', '.join(POSE_KEYS)}"
        )
    n = env.n_drones
    posed_pos, vel, posed_dest = (_posed(options, k, n) for k in POSE_KEYS)
    start_box, dest_box = regions(env, scenario)
    # A sampled start may leave no room for a long enough trip: then draw the starts again.
    for attempt in range(1 if posed_pos is not None else SCENE_ATTEMPTS):
        pos = posed_pos
        if pos is None:
            pos = _place(rng, start_box, env.min_separation, "starts", obstacles=obstacles,
                         clearance=scenario.clearance, env=env)  # fmt: skip
        if posed_dest is not None:
            return pos, np.zeros((n, 2)) if vel is None else vel, posed_dest
        try:
            dest = _place(rng, dest_box, env.min_separation, "destinations", pos,
                          env.min_trip * h, obstacles, scenario.clearance, env)  # fmt: skip
        except SceneError:
            if attempt == SCENE_ATTEMPTS - 1 or posed_pos is not None:
                raise
            continue
        return pos, np.zeros((n, 2)) if vel is None else vel, dest
    raise AssertionError("unreachable")
