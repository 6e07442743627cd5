"""Layouts as data (docs/model.md §2.3, §4.1): gains, guidance vectors and observation columns.

One table per layout; sizes, bounds, names in logs and checkpoints, and the observation
table of ``FlockEnv``'s docstring are derived from them. The compiled writer
(``kernels.observe``) is written out by hand for speed; ``tests/test_observation.py`` checks
it against ``observation_columns`` column by column.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flockctl.config import EnvConfig
from flockctl.config.schema import GAIN_NAMES
from flockctl.types import Float32Array

N_GAINS = len(GAIN_NAMES)
"""Gains per drone: K_a, K_s, K_al, K_c, K_d."""
K_A, K_S, K_AL, K_C, K_D = range(N_GAINS)
"""Index of each gain in a gain vector (and of the guidance vector it weighs)."""
GUIDANCE_NAMES = ("V_E", "V_S", "V_Al", "V_C", "V_d")
"""The guidance vectors, in gain order: gain k weighs vector k (K_d with a minus sign)."""
assert len(GUIDANCE_NAMES) == N_GAINS

# Normalising scales of a column (the factors of ``SimParams.obs_scales``; 1 when raw).
SCALES = (
    "one", "velocity", "cohesion", "x", "y", "diagonal", "count", "range", "beam", "wind", "window"
)  # fmt: skip
# Bounds of a column: a unit vector, unbounded (1/d, positions), the velocity difference of
# alignment (|v_j − v_i| ≤ 2 v_max), the cohesion vector (inside r_p), a speed, a count.
BOUNDS = ("unit", "free", "alignment", "cohesion", "speed", "count", "fraction")


@dataclass(frozen=True)
class ObsColumn:
    """One number of a drone's observation."""

    name: str
    """``<quantity>.<axis>`` or ``|F|``, as logs and checkpoints name it."""
    scale: str
    """Normalising scale, one of ``SCALES``."""
    bound: str
    """Bound kind, one of ``BOUNDS``."""
    meaning: str
    """One line for the docs."""


def _axis(axis: str, frame: str) -> list[ObsColumn]:
    place = "x" if axis == "x" else "y"
    cols = [
        ObsColumn(f"V_E.{axis}", "one", "unit", "unit vector to the destination"),
        ObsColumn(f"V_S.{axis}", "one", "free", "separation, Σ 1/d away from mates [1/m]"),
        ObsColumn(f"V_Al.{axis}", "velocity", "alignment", "alignment, mates' mean v − v"),
        ObsColumn(f"V_C.{axis}", "cohesion", "cohesion", "cohesion, centroid − p"),
        ObsColumn(f"v.{axis}", "velocity", "speed", "own velocity"),
    ]
    if frame == "paper":
        cols += [
            ObsColumn(f"p.{axis}", place, "free", "own position"),
            ObsColumn(f"g.{axis}", place, "free", "own destination"),
        ]
    else:
        cols.append(ObsColumn(f"(g-p).{axis}", "diagonal", "free", "destination − position"))
    return cols


OBSTACLE_COLUMNS = (
    ObsColumn("V_O.x", "one", "free", "obstacle avoidance field, §11.1 [1/m]"),
    ObsColumn("V_O.y", "one", "free", "obstacle avoidance field, §11.1 [1/m]"),
    ObsColumn("d_near", "range", "fraction", "nearest obstacle distance / r_o, 1 if none"),
)
"""Appended with ``env.obs.obstacles`` (docs/model.md §11.1)."""
BEAM_COLUMNS = tuple(
    ObsColumn(
        f"beam.{ray}", "beam", "fraction", f"first obstacle along {ray} / beam_range, 1 if none"
    )
    for ray in ("+x", "+y", "-x", "-y")
)
"""Appended with ``env.obs.beams`` (docs/model.md §11.1)."""
WIND_COLUMNS = (
    ObsColumn("w.x", "wind", "free", "wind acceleration w(t) / a_max"),
    ObsColumn("w.y", "wind", "free", "wind acceleration w(t) / a_max"),
)
"""Appended with ``env.obs.wind`` (docs/model.md §11.2)."""
STALL_COLUMNS = (
    ObsColumn("stall", "window", "fraction", "steps since the last progress / stall_window, ≤ 1"),
)
"""Appended with ``env.obs.stall`` (docs/model.md §4.1)."""


def observation_columns(
    frame: str,
    obstacles: bool = False,
    wind: bool = False,
    beams: bool = False,
    stall: bool = False,
) -> tuple[ObsColumn, ...]:
    """The per-drone observation of ``frame`` (``paper``: 15 numbers, ``relative``: 13),
    then the obstacle features (3), the beams (4), the wind (2) and the stall (1) when on."""
    count = ObsColumn("|F|", "count", "count", "number of flockmates")
    return (*_axis("x", frame), *_axis("y", frame), count,
            *(OBSTACLE_COLUMNS if obstacles else ()), *(BEAM_COLUMNS if beams else ()),
            *(WIND_COLUMNS if wind else ()), *(STALL_COLUMNS if stall else ()))  # fmt: skip


def layout_name(
    frame: str,
    obstacles: bool = False,
    wind: bool = False,
    beams: bool = False,
    stall: bool = False,
) -> str:
    """A short name of the layout, as checkpoints record it: ``paper-15``, ``relative-13``,
    ``paper-15+obstacles``, ``paper-15+obstacles+beams+wind+stall``."""
    base = f"{frame}-{len(observation_columns(frame))}"
    extras = (("+obstacles", obstacles), ("+beams", beams), ("+wind", wind), ("+stall", stall))
    return base + "".join(name for name, on in extras if on)


def observation_bounds(
    env: EnvConfig, n_drones: int, obstacles: bool = False
) -> tuple[Float32Array, Float32Array]:
    """(D,) per-column bounds of one drone's observation under ``env`` (``obstacles``: the
    obstacle features are on, ``env.obs.obstacles`` resolved).

    Unbounded columns (1/d separation, positions that may leave the map) get the largest
    float32: an infinite bound makes gymnasium's checker warn.
    """
    inf = float(np.finfo(np.float32).max)
    norm = env.obs.normalize
    v_lim = (1.0 if norm else env.v_max) if env.v_max is not None else inf
    c_lim = 1.0 if norm and env.perception_radius > 0 else env.perception_radius
    # The count is scaled by a tile's share of the drones less one (N − 1 untiled, where the
    # bound is 1): on a tiled map a drone may see more flockmates than that.
    count_lim = float(n_drones - 1)
    if norm and env.tiles != (1, 1):
        count_lim = max(1.0, count_lim / max(env.tile_share - 1, 1e-12))
    elif norm:
        count_lim = 1.0
    limit = {
        "unit": 1.0,
        "free": inf,
        "alignment": min(2 * v_lim, inf),
        "cohesion": c_lim,
        "speed": v_lim,
        "count": count_lim,
        "fraction": 1.0,
    }
    o = env.obs
    cols = observation_columns(o.frame, obstacles, o.wind, o.beams, o.stall)
    hi = np.array([limit[c.bound] for c in cols], dtype=np.float32)
    lo = np.where([c.bound in ("count", "fraction") for c in cols], 0.0, -hi).astype(np.float32)
    return lo, hi


def describe(frame: str, indent: str = "", obstacles: bool = False, wind: bool = False) -> str:
    """The layout as a plain-text table (one line per column, each with ``indent``)."""
    cols = observation_columns(frame, obstacles, wind)
    rows = [
        f"{indent}{i:>2}  {c.name:<9} {c.meaning} (scale: {c.scale})" for i, c in enumerate(cols)
    ]
    return "\n".join(rows)
