"""Constants derived from the config (docs/model.md §3.1); computed on use, never written back."""

from __future__ import annotations

import math
from dataclasses import dataclass

from flockctl.config.schema import EnvConfig, EvalConfig, RewardConfig


@dataclass(frozen=True)
class RewardConstants:
    """Reward constants of one world."""

    h: float
    """Diagonal of the map, or of one tile when it is tiled [m]."""
    k_f: float
    """Flocking decay constant [1/m]."""
    k_e: float
    """Endpoint decay constant [1/m]."""
    k_p: float
    """Penalty growth rate [1/step]: r_p(t) = a·exp(k_p·t) reaches 2 at t = t_max."""


def reward_constants(env: EnvConfig, reward: RewardConfig) -> RewardConstants:
    """h, k_f, k_e, k_p of docs/model.md §3.1; an explicit `reward.k_f`/`reward.k_e` wins."""
    h = env.diagonal  # the map's diagonal, or one tile's (docs/model.md §2.8)
    # k = ln(1/r_t)/ρ: the exponential term falls to r_t at the reference distance ρ. The
    # paper's k = ln(r_t)/ρ has the wrong sign (docs/model.md §3.1).
    decay = math.log(1.0 / reward.r_t)
    k_f = reward.k_f if reward.k_f is not None else decay / (reward.flock_frac * h)
    k_e = reward.k_e if reward.k_e is not None else decay / (reward.endpoint_frac * h)
    k_p = math.log(2.0 / reward.a) / env.t_max
    return RewardConstants(h=h, k_f=k_f, k_e=k_e, k_p=k_p)


SWARM_ABOVE = 256
"""A flock of more drones than this is a swarm: ``eval.record_layout=auto`` records it in the
swarm layout (the full one writes ~500 B and spends ~0.2 ms of JSON per drone-step: 173 MB
and 15 steps/s for an episode of 1,000 drones), and the plots draw it as points."""
SWARM_FRAMES_EVERY = 100
"""Steps between frames of the swarm layout when ``eval.record_every`` is null: an episode of
10⁴ drones then stays near 100 MB (docs/model.md §8)."""


def recording_layout(ev: EvalConfig, n_drones: int) -> tuple[str, int]:
    """The MCAP layout and the steps between frames that ``ev`` gives a flock of ``n_drones``."""
    layout = ev.record_layout
    if layout == "auto":
        layout = "swarm" if n_drones > SWARM_ABOVE else "full"
    every = ev.record_every or (SWARM_FRAMES_EVERY if layout == "swarm" else 1)
    return layout, every
