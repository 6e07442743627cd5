"""The learner's view of an environment: actions in [-1, 1], flat observations."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import ArrayLike

from flockctl.types import Float32Array, FloatArray


class GainScale:
    """Learner actions in ``[-1, 1]`` to gains: ``K = lo + (a + 1)/2 · (hi − lo)``, a clipped.

    The one rescaling of the project: the gymnasium wrapper, both VecEnvs and the controllers
    built from trained policies all use it.
    """

    def __init__(self, low: ArrayLike, high: ArrayLike) -> None:
        self.low = np.asarray(low, dtype=np.float64)
        self.span = np.asarray(high, dtype=np.float64) - self.low

    def __call__(self, action: np.ndarray) -> FloatArray:
        """Gains (float64) for actions shaped (..., 5) or broadcastable to the limits."""
        a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        return self.low + (a + 1.0) * 0.5 * self.span


class LearnerView(gym.Wrapper[Float32Array, Float32Array, Float32Array, Float32Array]):
    """Rescale ``[-1, 1]`` actions to the gain limits and flatten the observation to 1-D.

    Actions become gains through ``GainScale``. SB3 expects 1-D observations for its MLP
    policies.
    """

    def __init__(self, env: gym.Env[Float32Array, Float32Array]) -> None:
        super().__init__(env)
        act = env.action_space
        obs = env.observation_space
        assert isinstance(act, spaces.Box) and isinstance(obs, spaces.Box)
        self._scale = GainScale(act.low, act.high)
        self.action_space = spaces.Box(-1.0, 1.0, shape=act.shape, dtype=np.float32)
        self.observation_space = spaces.Box(
            low=obs.low.reshape(-1), high=obs.high.reshape(-1), dtype=np.float32
        )

    def to_gains(self, action: Float32Array) -> Float32Array:
        """Gains in gain units for a learner action in ``[-1, 1]``."""
        return self._scale(action).astype(np.float32)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Float32Array, dict[str, Any]]:
        """Reset the wrapped env and flatten its observation."""
        obs, info = self.env.reset(seed=seed, options=options)
        return obs.reshape(-1), info

    def step(self, action: Float32Array) -> tuple[Float32Array, float, bool, bool, dict[str, Any]]:
        """Step with gains rescaled from ``action``; flatten the observation."""
        obs, reward, terminated, truncated, info = self.env.step(self.to_gains(action))
        return obs.reshape(-1), float(reward), terminated, truncated, info
