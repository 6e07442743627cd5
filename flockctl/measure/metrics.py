"""Flocking metrics (docs/model.md §7): per step, per episode, and aggregated over episodes.

Every metric is defined once here. Step metrics take batched state ``(B, N, …)`` and return
``(B,)``; ``EpisodeMetrics`` accumulates them over an episode batch; ``aggregate`` turns
per-episode rows into ``flockctl.measure.stats.Summary`` s (mean, IQM, bootstrap 95 % interval).

Per-episode rows (T steps, N drones, A_t the drones airborne during step t):

- ``return`` = Σ_t team reward; ``return_flock`` = Σ_t mean_i r_f,i, ``return_endpoint`` =
  Σ_t mean_i r_e,i, ``return_penalty`` = Σ_t r_p(t), ``return_arrival`` = Σ_t mean_i arrival_i,
  ``return_collision`` = Σ_t mean_i collision penalty paid (``delivery``'s
  ``reward.collision_penalty``, docs/model.md §3.2)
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
- ``incursions`` = airborne drone-steps spent inside an obstacle (docs/model.md §11.1),
  ``incursion_drones`` = drones ever inside one, ``min_clearance`` = min over steps and
  airborne drones of the distance to the nearest obstacle (0 inside; null without
  obstacles, and on a tiled map when no drone came within the obstacles' reach, past which
  the tiled field reads no distance: docs/model.md §2.8).
- ``control_effort`` = (1/N) Σ_t Σ_i ||u_i||² dt, the mean per drone.
- ``gain_mean_K``, ``gain_std_K``, ``gain_at_limit_K``: mean, std and share at a limit of the
  applied gain K over airborne drone-steps.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from flockctl.config import Config
from flockctl.measure import kernels as M
from flockctl.measure.stats import CI_METHOD, Summary
from flockctl.sim import GAIN_NAMES, N_GAINS, FlockSim
from flockctl.sim.cells import grid_ints
from flockctl.sim.core import OneThreadBelow
from flockctl.types import BoolArray, FloatArray, IntArray

__all__ = ["CI_METHOD", "EpisodeMetrics", "aggregate", "pair_stats", "paired_difference"]
pair_stats = M.pair_stats

ACCUMULATE_MIN_DRONES = 8192
"""B·N from which a step's metrics accumulate on numba's threads: a few flops per drone, so
below about a thousand flocks of 9 a second thread's wake-up costs more than its share
(benchmarks/busy.py: with sleeping workers an evaluation of 64 flocks ran at 0.73× of
one thread when the metrics woke the threads every step)."""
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


class EpisodeMetrics:
    """Accumulates docs/model.md §7 metrics for a batch of episodes, one per flock of a
    ``FlockSim``, in compiled kernels over the flocks (``flockctl.measure``).

    Call ``start`` after the reset, ``update`` after every step with the mask of flocks still
    running, and ``rows`` at the end. ``last_step`` holds the step metrics of the latest update.
    """

    def __init__(self, sim: FlockSim, cfg: Config) -> None:
        b, n = sim.batch, sim.n
        self.sim = sim
        self.cfg = cfg
        self._threads = OneThreadBelow(b * n, ACCUMULATE_MIN_DRONES)
        # Which pairs are in contact, for "a pair that stays close counts once": N² flags
        # per flock up to M.DENSE_MAX_DRONES, past it the sorted keys of the pairs in contact
        # (M.pair_stats_sparse), so memory stays O(N).
        self._dense = n <= M.DENSE_MAX_DRONES
        self._close = np.zeros((b, n, n) if self._dense else (1, 1, 1), dtype=np.bool_)
        if not self._dense:
            self._grid = np.zeros((b, grid_ints(n)), dtype=np.int64)
            self._xy = np.zeros((b, 2, n), dtype=np.float32)
            self._contacts = [np.zeros(0, dtype=np.int64) for _ in range(b)]
            self._room = np.zeros(max(64, n // 4), dtype=np.int64)
        self.ret = np.zeros(b)
        self.term_sums = np.zeros((b, 5))  # flock, endpoint, arrival, penalty, collision (T_*)
        self.steps = np.zeros(b, dtype=np.int64)
        self.land_step = np.full((b, n), -1, dtype=np.int64)
        self.path = np.zeros((b, n))
        self.effort = np.zeros(b)
        self.min_distance = np.full(b, np.inf)
        self.collisions = np.zeros(b, dtype=np.int64)
        self.sums = np.zeros((b, 3))  # polarisation, flockmates, cohesion (measure.S_*)
        self._last = np.zeros((b, 3))
        self.n_air_steps = np.zeros(b)
        self.n_flock_steps = np.zeros(b)  # steps with >= 2 airborne drones (polarisation)
        self.gain_sum = np.zeros((b, N_GAINS))
        self.gain_sq = np.zeros((b, N_GAINS))
        self.gain_limit = np.zeros((b, N_GAINS))
        self.gain_count = np.zeros(b)
        self.start_pos = np.zeros((b, n, 2))
        self._prev_pos = np.zeros((b, n, 2))
        self.incursions = np.zeros(b, dtype=np.int64)
        self.ever_inside = np.zeros((b, n), dtype=np.bool_)
        self.clearance = np.full(b, np.inf)
        self.last_step: dict[str, FloatArray] = {}
        # The kernel's argument groups (measure/kernels.py, "the argument groups"), built
        # once: every array in them is written in place, never replaced.
        self._state = (
            sim.positions, sim.velocities, sim.landed, sim.new_landed, sim.t, sim.reward,
            sim.terms, sim.penalty, sim.u, sim.gains,
        )  # fmt: skip
        self._steps: dict[int, tuple[Any, ...]] = {}  # the step group of each parity's fields
        self._box = (sim.params.gain_low, sim.params.gain_high)
        self._sums = (
            self.ret, self.term_sums, self.steps, self.land_step, self.path, self.effort,
            self.sums, self.n_air_steps, self.n_flock_steps,
        )  # fmt: skip
        self._gains = (self.gain_sum, self.gain_sq, self.gain_limit, self.gain_count)
        self._world = (self.incursions, self.ever_inside, self.clearance)

    def start(self) -> None:
        """Record the reset state (start positions, step-0 metrics)."""
        s = self.sim
        self.start_pos = s.positions.copy()
        self._prev_pos[...] = s.positions
        live = np.ones(s.batch, dtype=np.bool_)
        for b in range(s.batch):  # step 0: the step metrics only, no sums
            M._step_metrics(
                s.positions[b], s.velocities[b], s.landed[b], s.flockmates[b], self._last[b]
            )
        self._pairs(live)

    def _pairs(self, live: BoolArray) -> None:
        s = self.sim
        radius = self.cfg.env.collision_radius
        if self._dense:
            d_min, events = M.pair_stats(s.positions, ~s.landed, radius, self._close)
        else:
            d_min, events = self._sparse_pairs(radius)
        self.last_step = {
            "polarisation": self._last[:, M.S_POLARISATION].copy(),
            "mean_flockmates": self._last[:, M.S_FLOCKMATES].copy(),
            "cohesion_radius": self._last[:, M.S_COHESION].copy(),
            "min_distance": d_min,
            "collisions": events.astype(np.float64),
        }
        self.min_distance[live] = np.minimum(self.min_distance[live], d_min[live])
        self.collisions[live] += events[live]

    def _sparse_pairs(self, radius: float) -> tuple[FloatArray, IntArray]:
        """``pair_stats`` of a large flock per flock, on the grid (``M.pair_stats_sparse``)."""
        s = self.sim
        d_min = np.full(s.batch, np.inf)
        events = np.zeros(s.batch, dtype=np.int64)
        air = ~s.landed
        for b in range(s.batch):
            prev = self._contacts[b]
            while True:
                d, ev, now = M.pair_stats_sparse(
                    s.positions[b], air[b], radius, self._grid[b], self._xy[b], prev,
                    len(prev), self._room,
                )  # fmt: skip
                if now <= len(self._room):
                    break
                self._room = np.zeros(2 * now, dtype=np.int64)  # a packed flock: more room
            d_min[b], events[b] = d, ev
            self._contacts[b] = self._room[:now].copy()
        return d_min, events

    def update(self, live: BoolArray) -> None:
        """Add the step just taken for the flocks in ``live`` (B,)."""
        with self._threads:
            self._accumulate(live)
        self._pairs(live)

    def _step_group(self) -> tuple[Any, ...]:
        """The simulator's arrays of the kernel's ``step`` group: the flockmate counts and
        obstacles' field are those of the current state, one of two pairs the simulator
        alternates between (each group is built once, and holds its arrays)."""
        mates = self.sim.flockmates
        group = self._steps.get(id(mates))
        if group is None:
            group = self._steps[id(mates)] = (*self._state, mates, self.sim.avoidance)
        return group

    def _accumulate(self, live: BoolArray) -> None:
        M.accumulate(
            live, self._step_group(), self._box, self.cfg.env.dt, self._sums, self._gains,
            self._world, self._prev_pos, self._last,
        )  # fmt: skip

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
                "return_flock": float(self.term_sums[b, M.T_FLOCK]),
                "return_endpoint": float(self.term_sums[b, M.T_ENDPOINT]),
                "return_penalty": float(self.term_sums[b, M.T_PENALTY]),
                "return_arrival": float(self.term_sums[b, M.T_ARRIVAL]),
                "return_collision": float(self.term_sums[b, M.T_COLLISION]),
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
                "polarisation": float(self.sums[b, M.S_POLARISATION] / self.n_flock_steps[b])
                if self.n_flock_steps[b] > 0
                else None,
                "mean_flockmates": float(self.sums[b, M.S_FLOCKMATES] / k),
                "cohesion_radius": float(self.sums[b, M.S_COHESION] / k),
                "path_length_ratio": float(ratio.mean()) if ratio.size else None,
                "incursions": int(self.incursions[b]),
                "incursion_drones": int(self.ever_inside[b].sum()),
                "min_clearance": float(self.clearance[b])
                if np.isfinite(self.clearance[b])
                else None,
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
