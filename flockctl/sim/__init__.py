"""The batched flock simulator: parameters, scenes, compiled kernels and the ``FlockSim`` state."""

from flockctl.sim.core import FlockSim, SimulationDiverged
from flockctl.sim.params import GAIN_NAMES, GUIDANCE_NAMES, SimParams
from flockctl.sim.scene import SceneError

__all__ = [
    "GAIN_NAMES",
    "GUIDANCE_NAMES",
    "FlockSim",
    "SceneError",
    "SimParams",
    "SimulationDiverged",
]
