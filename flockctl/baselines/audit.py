"""Reward audit: score scripted strategies under a reward config, side by side (docs/model.md §3.2).

A reward is only as good as the behaviour it ranks first. Scripted controllers fly the same
seeded scenes:

- ``straight``: the constant ``baseline.gains`` for every drone and step; lands early.
- ``loiter``: the same flight, but a drone that comes within ``audit.loiter_distance`` of its
  destination brakes (pure damping) and hovers there, airborne, until step
  ``audit.loiter_until``; then it flies in with the baseline gains and lands late.
- ``never``: pure damping from the start; the drones hover at their starts and never arrive.
- ``pack``: ``baseline.gains`` with K_s at its lower limit and K_c raised to
  ``audit.pack_cohesion``: nothing keeps the drones apart and cohesion pulls them together,
  so the flock flies packed, drones in contact; the flocking term ``exp(−k_f d)`` pays most
  at d = 0, and ``reward.collision_penalty`` can be seen to make contact cost more than it
  pays.
- ``through`` (worlds with obstacles only): ``baseline.gains`` with K_s = 0, so neither
  flockmates nor the obstacles' field push a drone aside: it flies straight through no-fly
  zones and blocks, and the incursion penalty can be seen to make going round them pay.

Under ``reward=paper`` loitering out-scores straight arrival (the paper's drone 3, which
"chooses to flock rather than arrive"); under ``reward=delivery`` straight arrival wins.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flockctl.config import Config
from flockctl.measure.evaluation import Controller, EvalResult, constant, evaluate, seeds_from
from flockctl.sim import FlockSim
from flockctl.sim.layout import K_C, K_D, K_S, N_GAINS
from flockctl.sim.params import has_obstacles
from flockctl.types import FloatArray

STRATEGIES = ("straight", "loiter", "never", "pack", "through")


def _brake(sim: FlockSim) -> FloatArray:
    """Pure damping at the largest K_d: decelerate and hover."""
    g = np.zeros(N_GAINS)
    g[K_D] = sim.params.gain_high[K_D]
    return g


def loiter(cfg: Config) -> Controller:
    """Fly with the baseline gains, hover near the destination until ``loiter_until``, land."""
    base = np.asarray(cfg.baseline.gains, dtype=np.float64)
    a_max = cfg.env.a_max if cfg.env.a_max is not None else np.inf

    def act(sim: FlockSim) -> FloatArray:
        gains = np.broadcast_to(base, (sim.batch, sim.n, N_GAINS)).copy()
        dist = np.linalg.norm(sim.destinations - sim.positions, axis=-1)
        speed2 = (sim.velocities**2).sum(axis=-1)
        # Brake early enough to stop at loiter_distance: stopping distance v²/(2 a_max).
        near = dist <= cfg.audit.loiter_distance + speed2 / (2 * a_max)
        hold = near & (sim.t < cfg.audit.loiter_until)[:, None]
        gains[hold] = _brake(sim)
        return gains

    return act


def never(sim: FlockSim) -> FloatArray:
    """Hover in place: pure damping for every drone."""
    return np.broadcast_to(_brake(sim), (sim.batch, sim.n, N_GAINS))


def controllers(cfg: Config) -> dict[str, Controller]:
    """The scripted strategies of the audit, by name (``through`` in worlds with obstacles)."""
    base = np.asarray(cfg.baseline.gains, dtype=np.float64)
    unseparated = base.copy()  # nothing keeps a drone apart: K_s at its lower limit
    unseparated[K_S] = cfg.env.action.low[K_S]
    pack = unseparated.copy()
    pack[K_C] = np.clip(cfg.audit.pack_cohesion, cfg.env.action.low[K_C], cfg.env.action.high[K_C])
    out = {
        "straight": constant(base),
        "loiter": loiter(cfg),
        "never": never,
        "pack": constant(pack),
    }
    if has_obstacles(cfg.scenario):
        out["through"] = constant(unseparated)
    return out


@dataclass(frozen=True)
class AuditRow:
    """Aggregate of one strategy over the audit seeds."""

    strategy: str
    mean_return: float
    std_return: float
    arrival: float  # mean fraction of drones landed at the end
    steps: float  # mean episode length
    collisions: float  # mean contacts per episode (pairs coming closer than collision_radius)
    return_collision: float  # mean collision penalty paid per episode (docs/model.md §3.2)

    @classmethod
    def of(cls, strategy: str, result: EvalResult) -> AuditRow:
        """A strategy's row from its evaluation."""
        return cls(
            strategy=strategy,
            mean_return=result.mean("return"),
            std_return=result.aggregates["return"].std or 0.0,
            arrival=result.mean("arrival_fraction"),
            steps=result.mean("steps"),
            collisions=result.mean("collisions"),
            return_collision=result.mean("return_collision"),
        )


def audit(cfg: Config) -> list[AuditRow]:
    """Score every strategy on seeds ``audit.seed_offset + k``, k < ``audit.episodes``."""
    seeds = seeds_from(cfg.audit.seed_offset, cfg.audit.episodes)
    return [AuditRow.of(name, evaluate(cfg, c, seeds)) for name, c in controllers(cfg).items()]
