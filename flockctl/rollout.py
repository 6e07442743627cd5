"""Run a controller on a batch of seeded episodes through the batched simulator.

A controller maps the simulator's state to gains ``(B, N, 5)`` in gain units. Episodes run
together, one flock each; a flock that has ended keeps being stepped with the others (cheap,
its drones are landed or it is past its limit) but its rewards no longer count.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from flockctl.config import Config
from flockctl.sim import FlockSim, SimParams
from flockctl.types import FloatArray

Controller = Callable[[FlockSim], FloatArray]
"""State → gains ``(B, N, 5)``; may keep its own per-episode state."""


@dataclass(frozen=True)
class Episode:
    """Outcome of one episode."""

    seed: int
    ret: float  # undiscounted team return
    steps: int  # steps to termination or truncation
    arrived: float  # fraction of drones landed at the end


def seeds_from(offset: int, count: int) -> list[int]:
    """The documented seed list ``offset, offset + 1, …, offset + count − 1``."""
    return list(range(offset, offset + count))


def rollout(cfg: Config, controller: Controller, seeds: Sequence[int]) -> list[Episode]:
    """Run one episode per seed, all flocks batched, until every episode has ended."""
    sim = FlockSim(SimParams.from_config(cfg), batch=len(seeds), scenario=cfg.scenario)
    sim.reset([np.random.default_rng(s) for s in seeds])
    live = np.ones(len(seeds), dtype=np.bool_)
    ret = np.zeros(len(seeds))
    steps = np.zeros(len(seeds), dtype=np.int64)
    arrived = np.zeros(len(seeds))
    while live.any():
        sim.step(controller(sim))
        ret[live] += sim.reward[live]
        ended = live & (sim.terminated | sim.truncated)
        steps[ended] = sim.t[ended]
        arrived[ended] = sim.landed[ended].mean(axis=1)
        live &= ~ended
    return [
        Episode(seed=s, ret=float(r), steps=int(k), arrived=float(a))
        for s, r, k, a in zip(seeds, ret, steps, arrived, strict=True)
    ]
