"""Control structures (docs/model.md §4.2) and multi-agent credit (docs/model.md §3.3), in one
place.

A structure says how B flocks of N drones become a learner's slots:

- ``central`` (the paper's): one slot per flock; it observes all N drones (``N·D`` numbers)
  and sets all ``N × 5`` gains; its reward is the team reward.
- ``shared`` (decentralised, shared parameters): one slot per drone of every flock
  (``B·N`` slots); each observes its own ``D`` numbers, sets its own 5 gains and is rewarded
  ``λ·r_i + (1 − λ)·mean_j r_j``.

The SB3 VecEnvs, the controller of a trained policy and the PettingZoo env all map through
these functions, so the mapping is written once.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from gymnasium import spaces

from flockctl.envs.wrappers import GainScale
from flockctl.sim import FlockSim, SimParams
from flockctl.sim.layout import N_GAINS, observation_bounds
from flockctl.types import Float32Array, FloatArray

Control = Literal["central", "shared"]


def slots_per_flock(control: Control, n_drones: int) -> int:
    """Learner slots per flock: 1 (central) or N (shared)."""
    return n_drones if control == "shared" else 1


def slot_spaces(params: SimParams, control: Control) -> tuple[spaces.Box, spaces.Box]:
    """A slot's observation space and its action space in ``[-1, 1]``."""
    n_drones = params.n_drones
    lo, hi = observation_bounds(params.env, n_drones, params.obstacle_features)
    if control == "shared":
        return spaces.Box(lo, hi, dtype=np.float32), spaces.Box(-1.0, 1.0, (N_GAINS,), np.float32)
    obs = spaces.Box(np.tile(lo, n_drones), np.tile(hi, n_drones), dtype=np.float32)
    return obs, spaces.Box(-1.0, 1.0, shape=(n_drones, N_GAINS), dtype=np.float32)


def slot_observations(sim: FlockSim, control: Control) -> Float32Array:
    """(slots, ·) observations: ``(B, N·D)`` central, ``(B·N, D)`` shared (a copy)."""
    rows = sim.batch * slots_per_flock(control, sim.n)
    return sim.obs.reshape(rows, -1).copy()


def slot_gains(actions: np.ndarray, sim: FlockSim, scale: GainScale) -> FloatArray:
    """(B, N, 5) gains from the slots' actions in ``[-1, 1]``, for either structure."""
    return scale(np.asarray(actions).reshape(sim.batch, sim.n, N_GAINS))


def credit(own: FloatArray, team: FloatArray, lam: float) -> FloatArray:
    """(…, N) per-drone rewards ``λ·own + (1 − λ)·team`` (``team`` (…,) broadcast over drones)."""
    return lam * own + (1.0 - lam) * np.asarray(team)[..., None]


def slot_rewards(sim: FlockSim, control: Control, lam: float) -> Float32Array:
    """(slots,) float32 rewards of the step just taken."""
    if control == "central":
        return sim.reward.astype(np.float32)
    return credit(sim.drone_rewards, sim.reward, lam).reshape(-1).astype(np.float32)
