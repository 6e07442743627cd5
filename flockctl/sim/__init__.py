"""The batched flock simulator: parameters, scenes, compiled kernels and the ``FlockSim`` state."""

from flockctl.sim import freshness

freshness.invalidate_stale()  # before any kernel is decorated: see flockctl/sim/freshness.py

from flockctl.config.schema import GAIN_NAMES  # noqa: E402
from flockctl.sim.core import FlockSim, SimulationDiverged  # noqa: E402
from flockctl.sim.layout import GUIDANCE_NAMES, N_GAINS  # noqa: E402
from flockctl.sim.params import SimParams  # noqa: E402
from flockctl.sim.scene import SceneError  # noqa: E402

__all__ = [
    "GAIN_NAMES",
    "GUIDANCE_NAMES",
    "N_GAINS",
    "FlockSim",
    "SceneError",
    "SimParams",
    "SimulationDiverged",
]
