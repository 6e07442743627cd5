"""Starting scenes: rejection sampling of starts and destinations, and posed scenes (docs/model.md
§2.6)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numba as nb
import numpy as np

from flockctl.config import EnvConfig, ScenarioConfig
from flockctl.errors import UserError
from flockctl.types import BoolArray, FloatArray

MAX_ROUNDS = 1000  # redraw rounds before a scene is declared infeasible
SCENE_ATTEMPTS = 5  # fresh starts tried when no destinations fit the drawn ones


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


def regions(env: EnvConfig, scenario: ScenarioConfig) -> tuple[FloatArray, FloatArray]:
    """(N, 2, 2) start and destination boxes ``[[x_lo, y_lo], [x_hi, y_hi]]`` per drone.

    ``uniform``: the map shrunk by ``margin`` for both. ``crossing``: even drones fly from a
    band on the left to one on the right, odd drones from the bottom to the top, so two groups
    cross. ``corridor``: every drone starts in one small box on the left and ends in one on
    the right, the route where flocking pays. Band and box sides are ``spread`` of the map.
    """
    n, m, w, h, s = env.n_drones, env.margin, env.width, env.height, scenario.spread
    full = np.array([[m, m], [w - m, h - m]])
    start = np.repeat(full[None], n, axis=0)
    dest = start.copy()
    if scenario.name == "crossing":
        even, odd = slice(0, None, 2), slice(1, None, 2)
        start[even, 1, 0] = m + s * (w - 2 * m)
        dest[even, 0, 0] = w - m - s * (w - 2 * m)
        start[odd, 1, 1] = m + s * (h - 2 * m)
        dest[odd, 0, 1] = h - m - s * (h - 2 * m)
    elif scenario.name == "corridor":
        y_lo, y_hi = h / 2 - s * (h - 2 * m) / 2, h / 2 + s * (h - 2 * m) / 2
        start[:] = [[m, y_lo], [m + s * (w - 2 * m), y_hi]]
        dest[:] = [[w - m - s * (w - 2 * m), y_lo], [w - m, y_hi]]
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
) -> FloatArray:
    """Points in ``box`` pairwise ≥ ``min_sep`` apart and ≥ ``min_trip`` from ``anchor``."""
    n = box.shape[0]
    pts = np.empty((n, 2))
    bad = np.ones(n, dtype=np.bool_)
    for _ in range(MAX_ROUNDS):
        _draw(rng, box, bad, pts)
        bad = _conflicts(pts, min_sep)
        if anchor is not None:
            bad |= np.hypot(*(pts - anchor).T) < min_trip
        if not bad.any():
            return pts
    raise SceneError(
        f"could not place {n} {what} after {MAX_ROUNDS} rounds of rejection sampling "
        f"(env.min_separation={min_sep:g}, min trip {min_trip:g} m): lower env.n_drones, "
        "env.min_separation or env.min_trip, or enlarge the map"
    )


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


def make_scene(
    rng: np.random.Generator,
    env: EnvConfig,
    scenario: ScenarioConfig,
    h: float,
    options: Mapping[str, Any] | None = None,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(N, 2) positions, velocities, destinations: posed by ``options`` where given, else sampled.

    A posed scene is taken as it is (no constraint is enforced on what the caller chose);
    whatever it leaves out is sampled, destinations still respecting the trip length.
    """
    options = options or {}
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
            pos = _place(rng, start_box, env.min_separation, "starts")
        if posed_dest is not None:
            return pos, np.zeros((n, 2)) if vel is None else vel, posed_dest
        try:
            dest = _place(rng, dest_box, env.min_separation, "destinations", pos, env.min_trip * h)
        except SceneError:
            if attempt == SCENE_ATTEMPTS - 1 or posed_pos is not None:
                raise
            continue
        return pos, np.zeros((n, 2)) if vel is None else vel, dest
    raise AssertionError("unreachable")
