"""Independent numpy implementations of the model, docs/model.md §2–4, used as oracles.

Nothing here calls a compiled kernel: each oracle is written from the model's equations so the
tests can hold the simulator to it. The last section has the small scene-construction helpers
the test modules share (``make_cfg``, ``make_sim``, ``pose``, ``zero_gains``).

Imported by the test modules as ``from reference import ...`` (pytest puts ``tests/`` on
``sys.path``; ``tests`` is not a package).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from flockctl.config import Config
from flockctl.sim import FlockSim, SimParams
from flockctl.sim.layout import SCALES, ObsColumn

RTOL_F32 = 1e-5
"""Relative tolerance of the float32 pairwise flocking pass (``r_f``), accurate to ~1e-6."""
H_DEFAULT = math.hypot(100.0, 100.0)
"""Diagonal h of the default 100 × 100 m map."""
LN20 = math.log(1.0 / 0.05)
"""ln(1 / r_t) for the default r_t = 0.05 of the reward constants (§3.1)."""


# --------------------------------------------------------------------------------------------
# guidance and flockmates (§2.2–2.3)


def ref_guidance(
    p: np.ndarray, v: np.ndarray, g: np.ndarray, landed: np.ndarray, r_p: float
) -> tuple[np.ndarray, np.ndarray]:
    """Brute-force (N, 5, 2) guidance and (N,) flockmate counts of §2.2–2.3."""
    n = p.shape[0]
    out = np.zeros((n, 5, 2))
    cnt = np.zeros(n)
    for i in range(n):
        mates = [
            j for j in range(n) if j != i and not landed[j] and np.linalg.norm(p[j] - p[i]) <= r_p
        ]
        to_goal = g[i] - p[i]
        dist = np.linalg.norm(to_goal)
        out[i, 0] = to_goal / dist if dist > 0 else 0.0
        if mates:
            for j in mates:
                away = p[i] - p[j]
                d2 = away @ away
                if d2 > 0:
                    out[i, 1] += away / d2
            out[i, 2] = v[mates].mean(axis=0) - v[i]
            out[i, 3] = np.vstack([p[mates], p[i : i + 1]]).mean(axis=0) - p[i]
        out[i, 4] = v[i]
        cnt[i] = len(mates)
    return out, cnt


def flockmate_counts(p: np.ndarray, landed: np.ndarray, r_p: float) -> np.ndarray:
    """|F_i| by brute force (§2.2)."""
    d = np.linalg.norm(p[:, None] - p[None], axis=-1)
    mate = (d <= r_p) & ~landed[None, :]
    np.fill_diagonal(mate, False)
    return mate.sum(axis=1)


# --------------------------------------------------------------------------------------------
# control (§2.4)


def control_law(gains: np.ndarray, guidance: np.ndarray, a_max: float) -> np.ndarray:
    """u = K_a V_E + K_s V_S + K_al V_Al + K_c V_C − K_d V_d, saturated to a_max."""
    sign = np.array([1, 1, 1, 1, -1.0])
    u = np.einsum("nk,nkd->nd", gains * sign, guidance)
    norm = np.linalg.norm(u, axis=1, keepdims=True)
    return np.where(norm > a_max, u * a_max / np.maximum(norm, 1e-300), u)


# --------------------------------------------------------------------------------------------
# reward (§3)


def hand_terms(
    p: np.ndarray, g: np.ndarray, k_f: float, k_e: float
) -> tuple[np.ndarray, np.ndarray]:
    """(N,) flocking reward r_f (normalised by N − 1) and endpoint reward r_e of §3.1."""
    n = p.shape[0]
    d = np.linalg.norm(p[:, None] - p[None], axis=-1)
    e = np.exp(-k_f * d)
    r_f = (e.sum(axis=1) - 1.0) / (n - 1) if n > 1 else np.zeros(n)
    r_e = np.exp(-k_e * np.linalg.norm(p - g, axis=1))
    return r_f, r_e


# --------------------------------------------------------------------------------------------
# reset (§2.6)


def pairwise_min(x: np.ndarray) -> float:
    """Smallest distance between two of the (N, 2) points ``x``."""
    d = np.linalg.norm(x[:, None] - x[None], axis=-1)
    return float(d[np.triu_indices(len(x), 1)].min())


# --------------------------------------------------------------------------------------------
# observation (§4.1)

OBS_P = np.array([(0.0, 0.0), (3.0, 4.0), (40.0, 0.0)])
"""Positions of the hand-computed observation scene (two mates and a loner)."""
OBS_V = np.array([(1.0, 0.0), (0.0, 2.0), (-1.0, -1.0)])
"""Velocities of the observation scene."""
OBS_G = np.array([(0.0, 50.0), (6.0, 8.0), (40.0, -30.0)])
"""Destinations of the observation scene."""


def hand_obs_rows() -> np.ndarray:
    """(N, 5, 2) guidance of the OBS scene, by hand (test_guidance_two_mates_and_a_loner)."""
    return np.array(
        [
            [(0, 1), (-0.12, -0.16), (-1, 2), (1.5, 2), (1, 0)],
            [(0.6, 0.8), (0.12, 0.16), (1, -2), (-1.5, -2), (0, 2)],
            [(0, -1), (0, 0), (0, 0), (0, 0), (-1, -1)],
        ]
    )


# The guidance vectors in the order of the (N, 5, 2) guidance array (§2.3).
_GUIDANCE_INDEX = {"V_E": 0, "V_S": 1, "V_Al": 2, "V_C": 3, "V_d": 4}
_AXIS_INDEX = {"x": 0, "y": 1}


def scale_factors(params: SimParams) -> dict[str, float]:
    """Factor of each scale name of ``layout.SCALES`` under ``params`` (the base columns all 1
    when raw; the §11 features keep theirs)."""
    base = params.obs_scales() if params.env.obs.normalize else (1.0,) * 6
    return dict(zip(SCALES, (1.0, *base, *params.feature_scales()), strict=True))


def raw_quantity(
    name: str,
    positions: np.ndarray,
    velocities: np.ndarray,
    destinations: np.ndarray,
    guidance: np.ndarray,
    flockmates: np.ndarray,
    avoidance: np.ndarray | None = None,
    wind: np.ndarray | None = None,
    stall: np.ndarray | None = None,
) -> np.ndarray:
    """(N,) unscaled value of the observation column called ``name`` (``V_C.y``, ``|F|``, …);
    ``avoidance`` (N, 8), ``wind`` (6,) and ``stall`` (N, 2) as ``FlockSim`` holds them, for
    the §11 features and the stall count."""
    if name == "|F|":
        return np.asarray(flockmates, dtype=float)
    if name == "stall":
        return np.asarray(stall, dtype=float)[:, 1]
    if name == "d_near":
        return np.asarray(avoidance, dtype=float)[:, 2]
    if name.startswith("beam."):
        ray = ("+x", "+y", "-x", "-y").index(name.split(".", 1)[1])
        return np.asarray(avoidance, dtype=float)[:, 4 + ray]
    quantity, axis_name = name.rsplit(".", 1)
    axis = _AXIS_INDEX[axis_name]
    if quantity in _GUIDANCE_INDEX:
        return guidance[:, _GUIDANCE_INDEX[quantity], axis]
    if quantity == "V_O":
        return np.asarray(avoidance, dtype=float)[:, axis]
    if quantity == "w":
        return np.full(positions.shape[0], float(np.asarray(wind)[2 + axis]))
    state = {
        "v": velocities,
        "p": positions,
        "g": destinations,
        "(g-p)": destinations - positions,
    }
    return state[quantity][:, axis]


def observation(
    columns: Sequence[ObsColumn],
    scales: Mapping[str, float],
    positions: np.ndarray,
    velocities: np.ndarray,
    destinations: np.ndarray,
    guidance: np.ndarray,
    flockmates: np.ndarray,
    avoidance: np.ndarray | None = None,
    wind: np.ndarray | None = None,
    stall: np.ndarray | None = None,
) -> np.ndarray:
    """(N, D) float64 observation built column by column from the table ``columns``; a
    ``fraction`` column is capped at 1."""
    p, v, g = (np.asarray(a, dtype=float) for a in (positions, velocities, destinations))
    gv = np.asarray(guidance, dtype=float)
    cols = []
    for c in columns:
        x = raw_quantity(c.name, p, v, g, gv, np.asarray(flockmates), avoidance, wind, stall)
        x = x * scales[c.scale]
        cols.append(np.minimum(x, 1.0) if c.bound == "fraction" else x)
    return np.stack(cols, axis=1)


# --------------------------------------------------------------------------------------------
# shared helpers: building and posing small simulators


def make_cfg(
    n: int,
    env: dict[str, Any] | None = None,
    reward: dict[str, Any] | None = None,
    scenario: dict[str, Any] | None = None,
) -> Config:
    """A validated config of ``n`` drones with the given section overrides."""
    return Config.model_validate(
        {
            "env": {"n_drones": n, **(env or {})},
            "reward": reward or {},
            "scenario": scenario or {},
        }
    )


def make_sim(n: int, **sections: dict[str, Any]) -> FlockSim:
    """A one-flock ``FlockSim`` of ``n`` drones (sections as in ``make_cfg``)."""
    cfg = make_cfg(n, **sections)
    return FlockSim(SimParams.from_config(cfg), batch=1)


def pose(sim: FlockSim, p: Any, g: Any, v: Any = None) -> None:
    """Reset ``sim`` to positions ``p``, destinations ``g`` and velocities ``v`` (default 0)."""
    p = np.asarray(p, dtype=float)
    v = np.zeros_like(p) if v is None else np.asarray(v, dtype=float)
    sim.reset(
        [np.random.default_rng(0)],
        options={"positions": p, "velocities": v, "destinations": np.asarray(g, dtype=float)},
    )


def zero_gains(sim: FlockSim) -> np.ndarray:
    """(1, N, 5) all-zero gains for ``sim``."""
    return np.zeros((1, sim.n, 5))
