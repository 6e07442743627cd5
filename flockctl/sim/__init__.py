"""The batched flock simulator: parameters, scenes, compiled kernels and the ``FlockSim`` state."""

from flockctl.config.schema import GAIN_NAMES
from flockctl.sim.core import FlockSim, SimulationDiverged
from flockctl.sim.layout import GUIDANCE_NAMES, N_GAINS
from flockctl.sim.params import SimParams
from flockctl.sim.scene import SceneError

__all__ = [
    "GAIN_NAMES",
    "GUIDANCE_NAMES",
    "N_GAINS",
    "FlockSim",
    "SceneError",
    "SimParams",
    "SimulationDiverged",
]
