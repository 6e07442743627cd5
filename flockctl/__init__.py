"""flockctl: learned gain scheduling for boids + potential-field UAV flocking.

``import flockctl`` registers the gymnasium id ``flockctl/Flock-v0`` (centralised control,
docs/model.md §10); ``gymnasium.make("flockctl/Flock-v0", overrides=["env.n_drones=3"])``.
"""

from __future__ import annotations

import os

# OpenMP threads that finished a parallel step sleep instead of spinning for the next one.
# numba's OpenMP layer and torch read this once, when their runtime loads (after this line,
# for any program that imports flockctl first). Spinning is slightly faster on an idle
# machine, but with the other core busy a spinning worker holds the core the main thread
# needs: training ran 1,300–2,400 timesteps/s instead of ~11,000 and an evaluation 7× slower
# (benchmarks/busy.py). An explicit OMP_WAIT_POLICY or GOMP_SPINCOUNT is left as it is.
if "OMP_WAIT_POLICY" not in os.environ and "GOMP_SPINCOUNT" not in os.environ:
    os.environ["OMP_WAIT_POLICY"] = "PASSIVE"

import gymnasium as gym

__version__ = "0.1.0"

ENV_ID = "flockctl/Flock-v0"

if ENV_ID not in gym.registry:
    # No TimeLimit wrapper: the env truncates itself at env.t_max, which is also the penalty's
    # horizon, so the limit lives in one place.
    gym.register(id=ENV_ID, entry_point="flockctl.envs.flock_env:FlockEnv")

__all__ = ["ENV_ID", "__version__"]
