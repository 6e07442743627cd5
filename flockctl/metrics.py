"""Flocking metrics (docs/model.md §7): per step, per episode, and aggregated over episodes.

Every metric is defined once here. Step metrics take batched state ``(B, N, …)`` and return
``(B,)``; ``EpisodeMetrics`` accumulates them over an episode batch; ``aggregate`` turns
per-episode rows into ``flockctl.stats.Summary`` s (mean, IQM, bootstrap 95 % interval).

Per-episode rows (T steps, N drones, A_t the drones airborne during step t):

- ``return`` = Σ_t team reward; ``return_flock`` = Σ_t mean_i r_f,i, ``return_endpoint`` =
  Σ_t mean_i r_e,i, ``return_penalty`` = Σ_t r_p(t), ``return_arrival`` = Σ_t mean_i arrival_i
  (under ``paper`` return = flock + endpoint − penalty + arrival; ``delivery`` weighs and
  offsets them and pays nothing on the ground).
- ``arrival_fraction`` = (1/N) Σ_i landed_i at the end; ``stragglers`` = N − Σ_i landed_i;
  ``steps`` = T; ``time_to_arrival`` per drone = landing step · dt (null if it never landed),
  ``time_to_arrival_mean`` over the landed ones.
- ``min_distance`` = min_t min_{i<j ∈ A_t} ||p_i − p_j||; ``collisions`` = number of times an
  airborne pair comes closer than ``env.collision_radius`` (a pair that stays close counts once).
- ``polarisation``: the step polarisation averaged over the steps with at least two airborne
  drones (null if there is none): with one drone left in the air φ is 1 by definition, and a
  late straggler would otherwise pull the episode towards 1.
- ``mean_flockmates``, ``cohesion_radius``: the step metrics below, averaged over steps.
- ``path_length_ratio`` = mean over landed drones of (Σ_t ||p_i(t) − p_i(t−1)||) /
  (||g_i − p_i(0)|| − arrival_radius): the path flown over the shortest path to the landing
  disc, so it is ≥ 1 (a drone lands as soon as it is within ``env.arrival_radius`` of its
  destination, so dividing by the full trip gave ratios below 1). Null if no drone landed or
  no landed drone started outside its landing disc.
- ``control_effort`` = (1/N) Σ_t Σ_i ||u_i||² dt, the mean per drone.
- ``gain_mean_K``, ``gain_std_K``, ``gain_at_limit_K``: mean, std and share at a limit of the
  applied gain K over airborne drone-steps.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numba as nb
import numpy as np

from flockctl.config import Config
from flockctl.sim import GAIN_NAMES, N_GAINS, FlockSim
from flockctl.sim import kernels as K
from flockctl.stats import CI_METHOD, Summary
from flockctl.types import BoolArray, FloatArray

__all__ = ["CI_METHOD", "EpisodeMetrics", "aggregate", "paired_difference"]

STEP_METRICS = ("polarisation", "mean_flockmates", "cohesion_radius", "min_distance", "collisions")


def polarisation(vel: FloatArray, airborne: BoolArray) -> FloatArray:
    """(B,) φ = ||Σ_i v_i|| / Σ_i ||v_i|| over airborne drones; 1 aligned, 0 opposed.

    NaN with fewer than two airborne drones (one drone is aligned with itself by definition,
    which says nothing about a flock); 0 when no airborne drone moves.
    """
    v = vel * airborne[..., None]
    speed = np.linalg.norm(v, axis=-1).sum(axis=-1)
    net = np.linalg.norm(v.sum(axis=-2), axis=-1)
    phi = np.divide(net, speed, out=np.zeros_like(net), where=speed > 0)
    return np.where(airborne.sum(axis=-1) >= 2, phi, np.nan)


def mean_flockmates(counts: FloatArray, airborne: BoolArray) -> FloatArray:
    """(B,) mean |F_i| over airborne drones (0 when none is airborne)."""
    n_air = airborne.sum(axis=-1)
    total = (counts * airborne).sum(axis=-1)
    return np.divide(total, n_air, out=np.zeros(total.shape), where=n_air > 0)


def cohesion_radius(pos: FloatArray, airborne: BoolArray) -> FloatArray:
    """(B,) max_i ||p_i − p_c|| over airborne drones, p_c their centroid (0 when none)."""
    n_air = airborne.sum(axis=-1)
    centroid = (pos * airborne[..., None]).sum(axis=-2) / np.maximum(n_air, 1)[:, None]
    dist = np.linalg.norm(pos - centroid[:, None, :], axis=-1)
    return np.where(airborne, dist, 0.0).max(axis=-1)


PAIR_STATS_MIN_PAIRS = 65536
"""B·N² (of a flock, N² for rows) below which ``pair_stats`` runs on one thread: ~1 ns a
pair, and a parallel call costs a few µs."""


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


class EpisodeMetrics:
    """Accumulates docs/model.md §7 metrics for a batch of episodes, one per flock of a
    ``FlockSim``.

    Call ``start`` after the reset, ``update`` after every step with the mask of flocks still
    running, and ``rows`` at the end. ``last_step`` holds the step metrics of the latest update.
    """

    def __init__(self, sim: FlockSim, cfg: Config) -> None:
        b, n = sim.batch, sim.n
        self.sim = sim
        self.cfg = cfg
        self._close = np.zeros((b, n, n), dtype=np.bool_)
        self.ret = np.zeros(b)
        self.terms = {k: np.zeros(b) for k in ("flock", "endpoint", "penalty", "arrival")}
        self.steps = np.zeros(b, dtype=np.int64)
        self.land_step = np.full((b, n), -1, dtype=np.int64)
        self.path = np.zeros((b, n))
        self.effort = np.zeros(b)
        self.min_distance = np.full(b, np.inf)
        self.collisions = np.zeros(b, dtype=np.int64)
        self.sums = {k: np.zeros(b) for k in ("polarisation", "mean_flockmates", "cohesion_radius")}
        self.n_air_steps = np.zeros(b)
        self.n_flock_steps = np.zeros(b)  # steps with >= 2 airborne drones (polarisation)
        self.gain_sum = np.zeros((b, N_GAINS))
        self.gain_sq = np.zeros((b, N_GAINS))
        self.gain_limit = np.zeros((b, N_GAINS))
        self.gain_count = np.zeros(b)
        self.start_pos = np.zeros((b, n, 2))
        self.last_step: dict[str, FloatArray] = {}

    def start(self) -> None:
        """Record the reset state (start positions, step-0 metrics)."""
        self.start_pos = self.sim.positions.copy()
        self._prev_pos = self.sim.positions.copy()
        self._step_metrics(np.ones(self.sim.batch, dtype=np.bool_), self.sim.flockmates)

    def _step_metrics(self, live: BoolArray, counts: FloatArray) -> dict[str, FloatArray]:
        s = self.sim
        air = ~s.landed
        d_min, events = pair_stats(s.positions, air, self.cfg.env.collision_radius, self._close)
        self.last_step = {
            "polarisation": polarisation(s.velocities, air),
            "mean_flockmates": mean_flockmates(counts, air),
            "cohesion_radius": cohesion_radius(s.positions, air),
            "min_distance": d_min,
            "collisions": events.astype(np.float64),
        }
        self.min_distance[live] = np.minimum(self.min_distance[live], d_min[live])
        self.collisions[live] += events[live]
        return self.last_step

    def update(self, live: BoolArray) -> None:
        """Add the step just taken for the flocks in ``live`` (B,)."""
        s = self.sim
        dt = self.cfg.env.dt
        was_air = ~s.landed | s.new_landed  # airborne during the step
        step = self._step_metrics(live, s.flockmates)
        self.ret[live] += s.reward[live]
        t = s.terms
        self.terms["flock"][live] += t[live, :, K.TERM_FLOCK].mean(axis=-1)
        self.terms["endpoint"][live] += t[live, :, K.TERM_ENDPOINT].mean(axis=-1)
        self.terms["arrival"][live] += t[live, :, K.TERM_ARRIVAL].mean(axis=-1)
        self.terms["penalty"][live] += s.penalty[live]
        self.steps[live] = s.t[live]
        newly = s.new_landed & live[:, None]
        self.land_step[newly] = np.broadcast_to(s.t[:, None], newly.shape)[newly]
        moved = np.linalg.norm(s.positions - self._prev_pos, axis=-1)
        self.path[live] += moved[live]
        self._prev_pos = s.positions.copy()
        self.effort[live] += (s.u[live] ** 2).sum(axis=(-1, -2)) * dt / s.n
        for k in ("mean_flockmates", "cohesion_radius"):
            self.sums[k][live] += step[k][live]
        phi = step["polarisation"]
        defined = live & np.isfinite(phi)
        self.sums["polarisation"][defined] += phi[defined]
        self.n_flock_steps[defined] += 1
        self.n_air_steps[live] += 1
        w = (was_air & live[:, None])[..., None]
        g = s.gains
        lo, hi = s.params.gain_low, s.params.gain_high
        self.gain_sum += (g * w).sum(axis=1)
        self.gain_sq += (g**2 * w).sum(axis=1)
        at_limit = (np.isclose(g, lo) | np.isclose(g, hi)) & w
        self.gain_limit += at_limit.sum(axis=1)
        self.gain_count += w[..., 0].sum(axis=1)

    def rows(self, seeds: Sequence[int]) -> list[dict[str, Any]]:
        """Per-episode metric rows (JSON-ready), in the order of ``seeds``."""
        s = self.sim
        dt = self.cfg.env.dt
        # Shortest path to the landing disc: the trip less the arrival radius.
        shortest = np.linalg.norm(s.destinations - self.start_pos, axis=-1)
        shortest -= self.cfg.env.arrival_radius
        out = []
        for b, seed in enumerate(seeds):
            landed = self.land_step[b] >= 0
            tta = [float(k * dt) if k >= 0 else None for k in self.land_step[b]]
            counted = landed & (shortest[b] > 1e-9)
            ratio = self.path[b][counted] / shortest[b][counted]
            k = max(self.n_air_steps[b], 1)
            cnt = max(self.gain_count[b], 1)
            mean_g = self.gain_sum[b] / cnt
            std_g = np.sqrt(np.maximum(self.gain_sq[b] / cnt - mean_g**2, 0.0))
            row: dict[str, Any] = {
                "seed": int(seed),
                "return": float(self.ret[b]),
                **{f"return_{name}": float(v[b]) for name, v in self.terms.items()},
                "arrival_fraction": float(landed.mean()),
                "steps": int(self.steps[b]),
                "stragglers": int((~landed).sum()),
                "time_to_arrival_mean": float(np.mean([x for x in tta if x is not None]))
                if landed.any()
                else None,
                "min_distance": float(self.min_distance[b])
                if np.isfinite(self.min_distance[b])
                else None,
                "collisions": int(self.collisions[b]),
                "polarisation": float(self.sums["polarisation"][b] / self.n_flock_steps[b])
                if self.n_flock_steps[b] > 0
                else None,
                "mean_flockmates": float(self.sums["mean_flockmates"][b] / k),
                "cohesion_radius": float(self.sums["cohesion_radius"][b] / k),
                "path_length_ratio": float(ratio.mean()) if ratio.size else None,
                "control_effort": float(self.effort[b]),
                "time_to_arrival": tta,
            }
            for i, name in enumerate(GAIN_NAMES):
                row[f"gain_mean_{name}"] = float(mean_g[i])
                row[f"gain_std_{name}"] = float(std_g[i])
                row[f"gain_at_limit_{name}"] = float(self.gain_limit[b, i] / cnt)
            out.append(row)
        return out


def aggregate(rows: Sequence[dict[str, Any]]) -> dict[str, Summary]:
    """``Summary`` of every scalar metric over the episode rows (seed excluded)."""
    keys = [k for k, v in rows[0].items() if k != "seed" and not isinstance(v, list)]
    return {k: Summary.of([r[k] for r in rows]) for k in keys}


def paired_difference(
    a: Sequence[dict[str, Any]], b: Sequence[dict[str, Any]], key: str = "return"
) -> Summary:
    """``Summary`` of the per-seed differences a − b of ``key``: the paired comparison.

    Both evaluations must have run on the same seeds, in the same order; pairing removes the
    scene-to-scene spread that dominates the unpaired intervals.
    """
    seeds_a, seeds_b = [r["seed"] for r in a], [r["seed"] for r in b]
    if seeds_a != seeds_b:
        raise ValueError("paired comparison needs the same seeds in the same order")
    pairs = [(ra[key], rb[key]) for ra, rb in zip(a, b, strict=True)]
    return Summary.of([x - y for x, y in pairs if x is not None and y is not None])
