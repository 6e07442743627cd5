"""flockctl: learned gain scheduling for boids + potential-field UAV flocking.

``import flockctl`` registers the gymnasium id ``flockctl/Flock-v0`` (centralised control,
docs/model.md §10); ``gymnasium.make("flockctl/Flock-v0", overrides=["env.n_drones=3"])``.
"""

from __future__ import annotations

import gymnasium as gym

__version__ = "0.1.0"

ENV_ID = "flockctl/Flock-v0"

if ENV_ID not in gym.registry:
    # No TimeLimit wrapper: the env truncates itself at env.t_max, which is also the penalty's
    # horizon, so the limit lives in one place.
    gym.register(id=ENV_ID, entry_point="flockctl.envs.flock_env:FlockEnv")

__all__ = ["ENV_ID", "__version__"]
