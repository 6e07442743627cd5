"""``FlockParallelEnv``: the shared-parameter structure as a PettingZoo ``ParallelEnv``.

Agents ``drone_0 … drone_{N−1}``; each observes its own numbers (docs/model.md §4.1) and
sets its own five gains in gain units (as ``flockctl/Flock-v0`` does), rewarded
``λ·r_i + (1 − λ)·mean_j r_j`` (``reward.credit_lambda``, docs/model.md §3.3). Every agent
stays until the flock's episode ends — a landed drone keeps observing, its actions are ignored
and, under ``delivery``, it earns 0 — so terminations (all landed) and truncations
(``env.t_max``) come for all agents at once.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from flockctl.config import Config
from flockctl.envs.flock_env import FlockEnv
from flockctl.envs.structure import credit
from flockctl.sim.layout import N_GAINS
from flockctl.sim.scene import POSE_KEYS
from flockctl.types import Float32Array

AgentID = str


class FlockParallelEnv(ParallelEnv[AgentID, Float32Array, Float32Array]):
    """N drones as N agents over one simulated flock; constructor as ``FlockEnv``."""

    metadata: dict[str, Any] = {"name": "flockctl_flock_v0", "render_modes": []}  # noqa: RUF012

    def __init__(
        self,
        conf: str | Path | None = None,
        overrides: Sequence[str] = (),
        config: Config | None = None,
    ) -> None:
        self._env = FlockEnv(conf, overrides, config)
        self.config = self._env.config
        n = self.config.env.n_drones
        self.possible_agents = [f"drone_{i}" for i in range(n)]
        self.agents: list[AgentID] = []
        self.render_mode = None
        obs_space, act_space = self._env.observation_space, self._env.action_space
        assert isinstance(obs_space, spaces.Box) and isinstance(act_space, spaces.Box)
        self._obs_space = spaces.Box(obs_space.low[0], obs_space.high[0], dtype=np.float32)
        self._act_space = spaces.Box(act_space.low[0], act_space.high[0], dtype=np.float32)
        self._credit = self.config.reward.credit_lambda

    def observation_space(self, agent: AgentID) -> spaces.Box:
        """Every drone observes the same numbers (``flockctl.sim.layout``)."""
        return self._obs_space

    def action_space(self, agent: AgentID) -> spaces.Box:
        """Every drone sets its five gains, order K_a K_s K_al K_c K_d, in gain units."""
        return self._act_space

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[AgentID, Float32Array], dict[AgentID, dict[str, Any]]]:
        """Start an episode; ``options`` may pose the scene as for ``FlockEnv``.

        Keys other than the scene's are ignored (``FlockEnv`` rejects them): PettingZoo's API
        test resets with an arbitrary option and expects it to be accepted.
        """
        pose = {k: v for k, v in (options or {}).items() if k in POSE_KEYS}
        obs, info = self._env.reset(seed=seed, options=pose)
        self.agents = list(self.possible_agents)
        infos = {a: {"landed": bool(info["landed"][i])} for i, a in enumerate(self.agents)}
        return {a: obs[i] for i, a in enumerate(self.agents)}, infos

    def step(
        self, actions: dict[AgentID, Float32Array]
    ) -> tuple[
        dict[AgentID, Float32Array],
        dict[AgentID, float],
        dict[AgentID, bool],
        dict[AgentID, bool],
        dict[AgentID, dict[str, Any]],
    ]:
        """Apply every agent's gains (missing agents: zero gains) for one step."""
        gains = np.zeros((len(self.possible_agents), N_GAINS), dtype=np.float32)
        for i, a in enumerate(self.possible_agents):
            if a in actions:
                gains[i] = actions[a]
        obs, _, terminated, truncated, info = self._env.step(gains)
        sim = self._env.sim
        reward = credit(sim.drone_rewards[0], sim.reward[0], self._credit)
        agents = self.agents
        out = (
            {a: obs[i] for i, a in enumerate(agents)},
            {a: float(reward[i]) for i, a in enumerate(agents)},
            {a: terminated for a in agents},
            {a: truncated for a in agents},
            {
                a: {
                    "landed": bool(info["landed"][i]),
                    "reward_terms": {
                        k: v if np.isscalar(v) else v[i] for k, v in info["reward_terms"].items()
                    },
                }
                for i, a in enumerate(agents)
            },
        )
        if terminated or truncated:
            self.agents = []
        return out
