"""SB3 VecEnvs over one batched ``FlockSim``: no Python loop over flocks (SPEC §4.2).

- ``CentralVecEnv``: the paper's structure, one slot per flock: observation ``N·D`` (flat),
  action ``(N, 5)`` in ``[-1, 1]``, the team reward.
- ``SharedVecEnv``: one policy for every drone, one slot per drone of every flock
  (``num_envs = B·N``): observation ``D``, action ``5``, reward ``λ·r_i + (1 − λ)·mean_j r_j``
  (``reward.credit_lambda``, SPEC §3.3). A flock's slots end and reset together.

Both reset a flock as soon as its episode ends, put ``terminal_observation`` and
``TimeLimit.truncated`` in the infos of its slots, and report ``episode`` statistics (team
return, length) once per flock — in its first slot for the shared structure — so SB3 counts
flocks, not drones. Each flock draws its scenes from its own generator, seeded by ``seed``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvStepReturn

from flockctl.config import Config
from flockctl.envs.flock_env import observation_bounds
from flockctl.envs.wrappers import GainScale
from flockctl.sim import FlockSim, SimParams
from flockctl.sim import kernels as K
from flockctl.types import Float32Array


class _FlockVecEnv(VecEnv):
    """B flocks in one simulator, reset as they end; subclasses map flocks to slots."""

    per_flock: int  # slots per flock

    def __init__(self, cfg: Config, n_flocks: int, seed: int | None = None) -> None:
        self.cfg = cfg
        self.params = SimParams.from_config(cfg)
        self.sim = FlockSim(self.params, batch=n_flocks, scenario=cfg.scenario)
        self.n_flocks = n_flocks
        self.scale = GainScale(self.params.gain_low, self.params.gain_high)
        self._ep_return = np.zeros(n_flocks)
        self._ep_length = np.zeros(n_flocks, dtype=np.int64)
        self._actions: np.ndarray | None = None
        self._seed_flocks(seed)
        obs_space, act_space = self._spaces()
        self.render_mode = None  # nothing renders; declared so SB3 does not warn
        super().__init__(n_flocks * self.per_flock, obs_space, act_space)

    def _spaces(self) -> tuple[spaces.Box, spaces.Box]:
        raise NotImplementedError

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
        return self._obs()

    def step_async(self, actions: np.ndarray) -> None:
        """Store the learner's actions in ``[-1, 1]`` for ``step_wait``."""
        self._actions = np.asarray(actions)

    def step_wait(self) -> VecEnvStepReturn:
        """Step every flock; reset those whose episode ended."""
        assert self._actions is not None, "step_async must come first"
        s = self.sim
        s.step(self.scale(self._actions.reshape(self.n_flocks, s.n, 5)))
        self._ep_return += s.reward
        self._ep_length += 1
        rewards = self._rewards()
        done_flock = s.terminated | s.truncated
        obs = self._obs()
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        ended = np.flatnonzero(done_flock)
        for b in ended:
            cut = bool(s.truncated[b] and not s.terminated[b])
            for k, slot in enumerate(self._slots(int(b))):
                infos[slot]["terminal_observation"] = obs[slot].copy()
                infos[slot]["TimeLimit.truncated"] = cut
                if k == 0:
                    infos[slot]["episode"] = {"r": float(self._ep_return[b]),
                                              "l": int(self._ep_length[b])}  # fmt: skip
                    infos[slot]["arrival_fraction"] = float(s.landed[b].mean())
        if ended.size:
            s.reset([self._rngs[b] for b in ended], which=ended.tolist())
            self._ep_return[ended] = 0.0
            self._ep_length[ended] = 0
            obs = self._obs()
        dones = np.repeat(done_flock, self.per_flock)
        return obs, rewards, dones, infos

    def _slots(self, b: int) -> range:
        return range(b * self.per_flock, (b + 1) * self.per_flock)

    def _obs(self) -> Float32Array:
        raise NotImplementedError

    def _rewards(self) -> np.ndarray:
        raise NotImplementedError

    def close(self) -> None:
        """Nothing to release: the simulator lives in this process."""

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """The attribute of this VecEnv, once per requested slot."""
        return [getattr(self, attr_name) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Set an attribute of this VecEnv (all slots share it)."""
        setattr(self, attr_name, value)

    def env_method(
        self, method_name: str, *method_args: Any, indices: VecEnvIndices = None,
        **method_kwargs: Any,
    ) -> list[Any]:  # fmt: skip
        """Call a method of this VecEnv once per requested slot."""
        fn = getattr(self, method_name)
        return [fn(*method_args, **method_kwargs) for _ in self._get_indices(indices)]

    def env_is_wrapped(
        self, wrapper_class: type[gym.Wrapper[Any, Any, Any, Any]], indices: VecEnvIndices = None
    ) -> list[bool]:
        """No slot is a wrapped gymnasium env."""
        return [False for _ in self._get_indices(indices)]


class CentralVecEnv(_FlockVecEnv):
    """One slot per flock: the centralised agent sees all N drones and sets all N×5 gains."""

    per_flock = 1

    def _spaces(self) -> tuple[spaces.Box, spaces.Box]:
        lo, hi = observation_bounds(self.params)
        n = self.params.n_drones
        obs = spaces.Box(np.tile(lo, n), np.tile(hi, n), dtype=np.float32)
        return obs, spaces.Box(-1.0, 1.0, shape=(n, 5), dtype=np.float32)

    def _obs(self) -> Float32Array:
        return self.sim.obs.reshape(self.n_flocks, -1).copy()

    def _rewards(self) -> np.ndarray:
        return self.sim.reward.astype(np.float32)


class SharedVecEnv(_FlockVecEnv):
    """One slot per drone: a shared policy maps each drone's observation to its own gains."""

    def __init__(self, cfg: Config, n_flocks: int, seed: int | None = None) -> None:
        self.per_flock = cfg.env.n_drones
        self.credit = cfg.reward.credit_lambda
        super().__init__(cfg, n_flocks, seed)

    def _spaces(self) -> tuple[spaces.Box, spaces.Box]:
        lo, hi = observation_bounds(self.params)
        return spaces.Box(lo, hi, dtype=np.float32), spaces.Box(-1.0, 1.0, (5,), np.float32)

    def _obs(self) -> Float32Array:
        return self.sim.obs.reshape(self.num_envs, -1).copy()

    def _rewards(self) -> np.ndarray:
        own = self.sim.terms[:, :, K.TERM_TOTAL]
        mixed = self.credit * own + (1.0 - self.credit) * self.sim.reward[:, None]
        return mixed.reshape(-1).astype(np.float32)


def make_vec_env(cfg: Config, n_flocks: int | None = None, seed: int | None = None) -> VecEnv:
    """The VecEnv of ``cfg.env.control`` with ``train.n_envs`` flocks (or ``n_flocks``)."""
    n = cfg.train.n_envs if n_flocks is None else n_flocks
    cls = SharedVecEnv if cfg.env.control == "shared" else CentralVecEnv
    return cls(cfg, n, cfg.seed if seed is None else seed)
