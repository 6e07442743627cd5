"""Environments over the flock simulator: gymnasium (centralised) and the learner wrapper."""

from flockctl.envs.flock_env import FlockEnv
from flockctl.envs.wrappers import LearnerView

__all__ = ["FlockEnv", "LearnerView"]
