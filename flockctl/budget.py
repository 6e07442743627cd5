"""What a batch of flocks costs before it runs: memory and time per step, estimated.

The flocking reward sums over all pairs (N² exponentials per step) unless
``reward.flock_tolerance`` cuts it to each drone's neighbourhood (docs/model.md §3.1), and
the collision metric keeps one flag per pair up to ``measure.kernels.DENSE_MAX_DRONES``
drones (N² bytes per flock), a sorted list of the pairs in contact past it. ``check`` refuses
a batch whose memory exceeds what the machine has free, and returns a warning with the
estimated time when a step will be slow, so the user learns both before any work starts.

The constants are rounded up from ``benchmarks/sim_throughput.py`` on a 2-core machine
(one core): about 0.7 ns per pair per step for the reward's pair loop, about 1 ns more per
pair for the metrics of an evaluation, and about 0.2 µs per drone for the rest.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

from flockctl.config import Config, EnvConfig
from flockctl.errors import UserError

BYTES_PER_DRONE = 600
"""State and output buffers of ``FlockSim`` and ``EpisodeMetrics``, per drone [B]."""
SECONDS_PER_PAIR = 2e-9
"""Pair loops of a step (flocking reward, collision metric), per pair of drones [s]."""
SECONDS_PER_DRONE = 2e-7
"""Everything else in a step, per drone [s]."""
CUT_PAIRS_PER_DRONE = 300
"""Pairs a drone's cut flocking sum and grid metrics visit at the default density (a 3 × 3
block of 130 m cells holds ~140 drones) [-]."""
SLOW_EPISODE = 600.0
"""An episode estimated to take longer than this is warned about [s]."""


class BudgetError(UserError):
    """A batch of flocks would not fit in memory."""


@dataclass(frozen=True)
class Budget:
    """Estimated cost of stepping ``batch`` flocks of ``n`` drones."""

    n: int
    batch: int
    bytes: float
    """Memory of the simulator and its metrics [B]."""
    seconds_per_step: float
    """Wall time of one step of the whole batch, on one core [s]."""

    @classmethod
    def of(cls, n: int, batch: int, metrics: bool = True, cut: bool = False) -> Budget:
        """The estimate for ``batch`` flocks of ``n``; ``metrics`` adds the pair flags (of a
        flock small enough to keep them), ``cut`` prices the flocking sum to a tolerance."""
        from flockctl.measure.kernels import DENSE_MAX_DRONES

        flags = n * n if metrics and n <= DENSE_MAX_DRONES else 0
        per_flock = BYTES_PER_DRONE * n + flags
        pairs = n * CUT_PAIRS_PER_DRONE if cut else n * n
        step = SECONDS_PER_PAIR * pairs + SECONDS_PER_DRONE * n
        return cls(n, batch, float(batch * per_flock), batch * step)


def available_memory() -> float:
    """Memory this process may still use [B]: MemAvailable, else physical memory."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return float(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return math.inf


def _size(b: float) -> str:
    for unit, scale in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if b >= scale:
            return f"{b / scale:.1f} {unit}"
    return f"{b:.0f} B"


def _duration(s: float) -> str:
    for unit, scale in (("h", 3600.0), ("min", 60.0), ("s", 1.0)):
        if s >= scale:
            return f"{s / scale:.1f} {unit}"
    return f"{s * 1e3:.1f} ms"


def check(env: EnvConfig, batch: int, what: str = "flocks", cut: bool = False) -> str | None:
    """Refuse (``BudgetError``) a batch that does not fit in memory; return a warning with
    the numbers when an episode will take longer than ``SLOW_EPISODE``, else None. ``cut``:
    the flocking sum is cut to a tolerance (``cut_sum``)."""
    est = Budget.of(env.n_drones, batch, cut=cut)
    free = available_memory()
    if est.bytes > 0.8 * free:
        raise BudgetError(
            f"env.n_drones={env.n_drones} with {batch} {what} needs about {_size(est.bytes)}, "
            f"more than the {_size(0.8 * free)} this machine can spare: lower env.n_drones "
            f"or the batch"
        )
    episode = est.seconds_per_step * env.t_max
    if episode > SLOW_EPISODE:
        return (
            f"env.n_drones={env.n_drones} with {batch} {what}: about "
            f"{_duration(est.seconds_per_step)} per step, {_duration(episode)} per episode of "
            f"{env.t_max} steps (estimated)"
        )
    return None


def cut_sum(cfg: Config) -> bool:
    """Whether ``cfg``'s flocking sum is cut to a tolerance (docs/model.md §3.1)."""
    r = cfg.reward
    return r.flock_tolerance > 0 and r.flock_norm == "others"


MCAP_BYTES_PER_DRONE_STEP = 400
"""What a full-layout MCAP grows by per drone and framed step [B]: ~500 measured at N = 9
(the per-step messages weigh more there), ~380 at N = 10,000."""
SWARM_BYTES_PER_DRONE_STEP = 8.2
"""The swarm layout's point cloud per drone and step [B], measured at N = 10,000."""
SWARM_BYTES_PER_DRONE_FRAME = 140.0
"""The swarm layout's frame (the /flock/* channels, no /scene) per drone [B], N = 10,000."""
LARGE_RECORDING = 500e6
"""Episodes an evaluation records past this size in all are warned about [B]."""


def episode_bytes(cfg: Config) -> float:
    """The largest MCAP one recorded episode of ``cfg`` may write (``t_max`` steps) [B]."""
    from flockctl.config.derived import recording_layout

    n, steps = cfg.env.n_drones, cfg.env.t_max
    layout, every = recording_layout(cfg.eval, n)
    frames = steps // every + 2  # step 0, every every-th step, the last one
    if layout == "full":
        return n * min(frames, steps + 1) * MCAP_BYTES_PER_DRONE_STEP
    return n * ((steps + 1) * SWARM_BYTES_PER_DRONE_STEP + frames * SWARM_BYTES_PER_DRONE_FRAME)


def recording(cfg: Config, episodes: int | None = None) -> str | None:
    """A warning when the MCAP episodes an evaluation of ``cfg`` records (``episodes`` of
    them, default ``eval.episodes``, at most ``eval.record_episodes``) may exceed
    ``LARGE_RECORDING`` in all, with the setting that records less; else None."""
    e = cfg.eval
    if not e.record_mcap:
        return None
    total = e.episodes if episodes is None else episodes
    count = total if e.record_episodes is None else min(total, e.record_episodes)
    size = count * episode_bytes(cfg)
    if size <= LARGE_RECORDING:
        return None
    return (
        f"recording {count} episode(s) of {cfg.env.n_drones:,} drones may write up to "
        f"{_size(size)} of MCAP ({cfg.env.t_max} steps each); eval.record_episodes=1, "
        f"eval.record_layout=swarm or eval.record_mcap=false records less"
    )
