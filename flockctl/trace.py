"""One flock's step as plain arrays: what MCAP episodes record and what the reader returns.

``StepFrame`` is a single step of a single flock (copied out of ``FlockSim``'s buffers);
``EpisodeTrace`` is a whole episode, every field stacked over steps. Step 0 is the state after
``reset``: its control and reward fields are zeros.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from flockctl.sim import N_GAINS, FlockSim
from flockctl.sim import kernels as K
from flockctl.types import BoolArray, FloatArray, IntArray

# Per-drone array fields of a frame, with their per-drone shapes (docs/model.md §8, §10).
ARRAY_FIELDS: dict[str, tuple[int, ...]] = {
    "positions": (2,),
    "velocities": (2,),
    "destinations": (2,),
    "landed": (),
    "gains": (N_GAINS,),
    "u": (2,),
    "guidance": (5, 2),
    "flockmates": (),
    "flock": (),
    "endpoint": (),
    "arrival": (),
    "total": (),
    "obstacle_vector": (2,),
    "inside": (),
    "incursion": (),
    "collision": (),
}
STEP_VECTORS: dict[str, tuple[int, ...]] = {"wind": (2,)}
"""Per-step (not per-drone) array fields of a frame, with their shapes."""
OPTIONAL_FIELDS = ("obstacle_vector", "inside", "incursion", "wind", "collision")
"""Fields of docs/model.md §11 and the collision term (§3.2), absent from files written before
them: read back as zeros."""


@dataclass(frozen=True)
class StepFrame:
    """One flock at one step: state after the step, the control and reward that produced it."""

    step: int  # steps taken (0 = after reset)
    time: float  # simulation time [s] = step · dt
    positions: FloatArray  # (N, 2) [m]
    velocities: FloatArray  # (N, 2) [m/s]
    destinations: FloatArray  # (N, 2) [m]
    landed: BoolArray  # (N,)
    gains: FloatArray  # (N, 5) applied, order K_a K_s K_al K_c K_d
    u: FloatArray  # (N, 2) applied acceleration [m/s²]
    guidance: FloatArray  # (N, 5, 2) V_E V_S V_Al V_C V_d of the pre-step state
    flockmates: IntArray  # (N,) |F_i| of the pre-step state
    flock: FloatArray  # (N,) r_f
    endpoint: FloatArray  # (N,) r_e
    arrival: FloatArray  # (N,) episodic or landing term
    total: FloatArray  # (N,) per-drone reward
    penalty: float  # r_p(t)
    reward: float  # team reward of the step
    obstacle_vector: FloatArray  # (N, 2) V_O of the pre-step state [1/m] (docs/model.md §11.1)
    inside: BoolArray  # (N,) airborne during the step and inside an obstacle after it
    incursion: FloatArray  # (N,) incursion penalty paid
    collision: FloatArray  # (N,) collision penalty paid (docs/model.md §3.2)
    wind: FloatArray  # (2,) wind acceleration w(t) of the step [m/s²] (§11.2)
    metrics: dict[str, float] = field(
        default_factory=dict
    )  # step metrics (flockctl.measure.metrics)

    @classmethod
    def from_sim(cls, sim: FlockSim, b: int, metrics: dict[str, float]) -> StepFrame:
        """Copy flock ``b`` of ``sim`` as it is after a step (or a reset, when ``t == 0``)."""
        t = int(sim.t[b])
        first = t == 0
        n = sim.n
        terms = sim.terms[b]
        zeros = np.zeros(n)
        return cls(
            step=t,
            time=t * sim.params.env.dt,
            positions=sim.positions[b].copy(),
            velocities=sim.velocities[b].copy(),
            destinations=sim.destinations[b].copy(),
            landed=sim.landed[b].copy(),
            gains=np.zeros((n, N_GAINS)) if first else sim.gains[b].copy(),
            u=np.zeros((n, 2)) if first else sim.u[b].copy(),
            guidance=(sim.guidance if first else sim.guidance_prev)[b].copy(),
            flockmates=(sim.flockmates if first else sim.flockmates_prev)[b].astype(np.int64),
            flock=zeros if first else terms[:, K.TERM_FLOCK].copy(),
            endpoint=zeros if first else terms[:, K.TERM_ENDPOINT].copy(),
            arrival=zeros if first else terms[:, K.TERM_ARRIVAL].copy(),
            total=zeros if first else terms[:, K.TERM_TOTAL].copy(),
            penalty=0.0 if first else float(sim.penalty[b]),
            reward=0.0 if first else float(sim.reward[b]),
            obstacle_vector=(sim.avoidance if first else sim.avoidance_prev)[b, :, :2].copy(),
            inside=np.zeros(n, dtype=np.bool_)
            if first
            else ((sim.avoidance[b, :, 3] > 0) & (~sim.landed[b] | sim.new_landed[b])),
            incursion=zeros if first else terms[:, K.TERM_INCURSION].copy(),
            collision=zeros if first else terms[:, K.TERM_COLLISION].copy(),
            wind=sim.wind[b, K.WIND_USED_X : K.WIND_USED_Y + 1].copy()
            if not first
            else np.zeros(2),
            metrics=dict(metrics),
        )


@dataclass
class Track:
    """Where the drones were at every recorded step, also between frames: S steps of
    ``positions`` (S, N, 2) [m, float32] and ``landed`` (S, N) (the swarm layout's
    ``/flock/points``, docs/model.md §8)."""

    step: IntArray
    positions: np.ndarray
    landed: BoolArray


@dataclass
class EpisodeTrace:
    """A recorded episode: every ``StepFrame`` field stacked over T steps.

    Array fields are ``(T, N, ...)`` (``wind`` ``(T, 2)``); ``step``, ``time``, ``penalty``,
    ``reward`` are ``(T,)``;
    ``metrics`` maps each step metric to ``(T,)``. ``metadata`` holds the MCAP metadata
    (config, seed, versions). ``complete`` is False when the file was cut short and only
    its complete chunks were read; ``messages`` counts the messages read.
    """

    step: IntArray
    time: FloatArray
    arrays: dict[str, np.ndarray]
    penalty: FloatArray
    reward: FloatArray
    metrics: dict[str, FloatArray]
    metadata: dict[str, Any]
    complete: bool = True
    messages: int = 0
    track: Track | None = None
    """Positions at every step where the frames are every few steps (swarm layout)."""

    def motion(self) -> Track:
        """The finest record of the drones' motion: the track, else the frames' positions."""
        if self.track is not None:
            return self.track
        return Track(self.step, self.arrays["positions"], self.arrays["landed"])

    def __getattr__(self, name: str) -> np.ndarray:
        """``trace.positions`` etc. for the per-drone fields."""
        arrays = self.__dict__.get("arrays", {})
        if name in arrays:
            return arrays[name]
        raise AttributeError(name)

    @property
    def n_steps(self) -> int:
        """Number of recorded steps T (including step 0)."""
        return int(self.step.shape[0])
