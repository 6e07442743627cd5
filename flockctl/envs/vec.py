"""SB3 VecEnvs over one batched ``FlockSim``: no Python loop over flocks (docs/model.md §4.2).

``FlockVecEnv`` maps the flocks to learner slots through ``flockctl.envs.structure``:

- ``central``: one slot per flock: observation ``N·D`` (flat), action ``(N, 5)`` in
  ``[-1, 1]``, the team reward (``CentralVecEnv``).
- ``shared``: one slot per drone of every flock (``num_envs = B·N``): observation ``D``,
  action ``5``, reward ``λ·r_i + (1 − λ)·mean_j r_j`` (``reward.credit_lambda``, docs/model.md §3.3)
  (``SharedVecEnv``). A flock's slots end and reset together.

A flock is reset as soon as its episode ends; its slots get ``terminal_observation`` and
``TimeLimit.truncated`` in their infos, and ``episode`` statistics (team return, length) are
reported once per flock — in its first slot — so SB3 counts flocks, not drones. Each flock
draws its scenes from its own generator, seeded by ``seed``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvStepReturn

from flockctl.config import Config
from flockctl.envs.structure import (
    Control,
    slot_gains,
    slot_observations,
    slot_rewards,
    slot_spaces,
    slots_per_flock,
)
from flockctl.envs.wrappers import GainScale
from flockctl.sim import FlockSim, SimParams
from flockctl.types import Float32Array


class FlockVecEnv(VecEnv):
    """B flocks in one simulator, reset as they end, mapped to slots by ``control``."""

    control: Control

    def __init__(self, cfg: Config, n_flocks: int, seed: int | None = None) -> None:
        self.cfg = cfg
        self.params = SimParams.from_config(cfg)
        self.sim = FlockSim(self.params, batch=n_flocks)
        self.n_flocks = n_flocks
        self.per_flock = slots_per_flock(self.control, cfg.env.n_drones)
        self.credit = cfg.reward.credit_lambda
        self.scale = GainScale(self.params.gain_low, self.params.gain_high)
        self._ep_return = np.zeros(n_flocks)
        self._ep_length = np.zeros(n_flocks, dtype=np.int64)
        self._actions: np.ndarray | None = None
        self._seed_flocks(seed)
        obs_space, act_space = slot_spaces(self.params, self.control)
        self.render_mode = None  # nothing renders; declared so SB3 does not warn
        super().__init__(n_flocks * self.per_flock, obs_space, act_space)

    def _seed_flocks(self, seed: int | None) -> None:
        children = np.random.SeedSequence(seed).spawn(self.n_flocks)
        self._rngs = [np.random.default_rng(c) for c in children]

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Reseed every flock's generator (takes effect at the next reset of each flock)."""
        self._seed_flocks(seed)
        return [seed] * self.num_envs

    def reset(self) -> Float32Array:
        """Start a new episode in every flock."""
        self.sim.reset(self._rngs)
        self._ep_return[:] = 0.0
        self._ep_length[:] = 0
        return slot_observations(self.sim, self.control)

    def step_async(self, actions: np.ndarray) -> None:
        """Store the learner's actions in ``[-1, 1]`` for ``step_wait``."""
        self._actions = np.asarray(actions)

    def step_wait(self) -> VecEnvStepReturn:
        """Step every flock; reset those whose episode ended."""
        assert self._actions is not None, "step_async must come first"
        s = self.sim
        s.step(slot_gains(self._actions, s, self.scale))
        self._ep_return += s.reward
        self._ep_length += 1
        rewards = slot_rewards(s, self.control, self.credit)
        done_flock = s.terminated | s.truncated
        obs = slot_observations(s, self.control)
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        ended = np.flatnonzero(done_flock)
        for b in ended:
            cut = bool(s.truncated[b] and not s.terminated[b])
            for k, slot in enumerate(range(b * self.per_flock, (b + 1) * self.per_flock)):
                infos[slot]["terminal_observation"] = obs[slot].copy()
                infos[slot]["TimeLimit.truncated"] = cut
                if k == 0:
                    infos[slot]["episode"] = {
                        "r": float(self._ep_return[b]),
                        "l": int(self._ep_length[b]),
                    }
                    infos[slot]["arrival_fraction"] = float(s.landed[b].mean())
        if ended.size:
            s.reset([self._rngs[b] for b in ended], which=ended.tolist())
            self._ep_return[ended] = 0.0
            self._ep_length[ended] = 0
            obs = slot_observations(s, self.control)
        dones = np.repeat(done_flock, self.per_flock)
        return obs, rewards, dones, infos

    def close(self) -> None:
        """Nothing to release: the simulator lives in this process."""

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """The attribute of this VecEnv, once per requested slot."""
        return [getattr(self, attr_name) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Set an attribute of this VecEnv (all slots share it)."""
        setattr(self, attr_name, value)

    def env_method(
        self,
        method_name: str,
        *method_args: Any,
        indices: VecEnvIndices = None,
        **method_kwargs: Any,
    ) -> list[Any]:
        """Call a method of this VecEnv once per requested slot."""
        fn = getattr(self, method_name)
        return [fn(*method_args, **method_kwargs) for _ in self._get_indices(indices)]

    def env_is_wrapped(
        self, wrapper_class: type[gym.Wrapper[Any, Any, Any, Any]], indices: VecEnvIndices = None
    ) -> list[bool]:
        """No slot is a wrapped gymnasium env."""
        return [False for _ in self._get_indices(indices)]


class CentralVecEnv(FlockVecEnv):
    """One slot per flock: the centralised agent sees all N drones and sets all N×5 gains."""

    control: Control = "central"


class SharedVecEnv(FlockVecEnv):
    """One slot per drone: a shared policy maps each drone's observation to its own gains."""

    control: Control = "shared"


def make_vec_env(cfg: Config, n_flocks: int | None = None, seed: int | None = None) -> VecEnv:
    """The VecEnv of ``cfg.env.control`` with ``train.n_envs`` flocks (or ``n_flocks``)."""
    n = cfg.train.n_envs if n_flocks is None else n_flocks
    cls = SharedVecEnv if cfg.env.control == "shared" else CentralVecEnv
    return cls(cfg, n, cfg.seed if seed is None else seed)
