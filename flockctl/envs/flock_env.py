"""``flockctl/Flock-v0``: the paper's centralised environment over one ``FlockSim`` flock."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from flockctl.config import Config, load_config
from flockctl.sim import FlockSim, SimParams
from flockctl.sim.layout import describe, observation_bounds
from flockctl.trace import StepFrame
from flockctl.types import Float32Array


class FlockEnv(gym.Env[Float32Array, Float32Array]):
    """N drones flown by one centralised agent that sets every drone's five gains each step.

    ## Description
    Boids separation, alignment and cohesion, attraction to each drone's own destination and
    damping, combined by the gains ``K = [K_a, K_s, K_al, K_c, K_d]`` (docs/model.md §2,
    paper eq. 16); double-integrator dynamics with speed and acceleration limits; drones land on
    arrival.

    ## Action Space
    ``Box(low, high, (N, 5), float32)`` in gain units, order ``K_a K_s K_al K_c K_d``, limits
    ``env.action.low/high`` (default 0-20). Out-of-range gains are clipped; landed drones
    ignore theirs. Learners see ``[-1, 1]`` through ``flockctl.envs.LearnerView``.

    ## Observation Space
    ``Box((N, D), float32)``, per drone the columns of ``flockctl.sim.layout``
    (docs/model.md §4.1), normalised by default (``SimParams.obs_scales``); raw values are in
    ``info``. The paper's frame (``env.obs.frame=paper``, D = 15)::

    {paper}

    ``env.obs.frame=relative`` (D = 13) keeps ``g − p`` instead of ``p`` and ``g``::

    {relative}

    ## Rewards
    Team reward = mean over drones of the preset's per-drone reward (docs/model.md §3):
    ``delivery`` (default; every airborne step costs, landing pays ``landing_bonus``) or ``paper``
    (``r_f + r_e − r_p(t)`` plus the episodic arrival term). Terms per drone in
    ``info["reward_terms"]``.

    ## Starting State
    Starts and destinations sampled in the map shrunk by ``env.margin`` (or the scenario's
    regions) with minimum separation and trip length, velocities 0; or posed with
    ``reset(options={"positions": P, "velocities": V, "destinations": G})``.

    ## Episode End
    Terminated when every drone has landed; truncated after ``env.t_max`` steps.

    ## Arguments
    ``gymnasium.make("flockctl/Flock-v0", overrides=["env.n_drones=3", "reward=paper"])``;
    ``conf`` names an experiment file or folder, ``config`` passes a resolved ``Config``.
    """

    # The observation tables come from the layout, so the docstring cannot drift from it.
    __doc__ = (__doc__ or "").replace("    {paper}", describe("paper", "        "))
    __doc__ = __doc__.replace("    {relative}", describe("relative", "        "))
    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012

    def __init__(
        self,
        conf: str | Path | None = None,
        overrides: Sequence[str] = (),
        config: Config | None = None,
    ) -> None:
        self.config = config if config is not None else load_config(conf, overrides)
        self.params = SimParams.from_config(self.config)
        self.sim = FlockSim(self.params, batch=1)
        n = self.params.n_drones
        lo, hi = self.params.gain_low, self.params.gain_high
        self.action_space = spaces.Box(
            low=np.tile(lo, (n, 1)).astype(np.float32),
            high=np.tile(hi, (n, 1)).astype(np.float32),
            dtype=np.float32,
        )
        o_lo, o_hi = observation_bounds(self.config.env, n, self.params.obstacle_features)
        self.observation_space = spaces.Box(
            low=np.tile(o_lo, (n, 1)), high=np.tile(o_hi, (n, 1)), dtype=np.float32
        )
        self._needs_reset = True

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Float32Array, dict[str, Any]]:
        """Start an episode; ``seed`` seeds ``self.np_random``, ``options`` may pose the scene."""
        super().reset(seed=seed)
        self.sim.reset([self.np_random], options=options)
        self._needs_reset = False
        f = StepFrame.from_sim(self.sim, 0, {})
        keys = ("positions", "velocities", "destinations", "landed", "flockmates")
        info = {k: getattr(f, k) for k in keys}
        return self.sim.obs[0].copy(), info

    def step(self, action: Float32Array) -> tuple[Float32Array, float, bool, bool, dict[str, Any]]:
        """Apply the (N, 5) gains for one step of ``env.dt`` seconds."""
        if self._needs_reset:
            raise RuntimeError("FlockEnv.step called before reset() or after the episode ended")
        s = self.sim
        s.step(np.asarray(action, dtype=np.float64)[None])
        terminated, truncated = bool(s.terminated[0]), bool(s.truncated[0])
        self._needs_reset = terminated or truncated
        f = StepFrame.from_sim(s, 0, {})  # the same copies an MCAP frame takes
        info = {
            "positions": f.positions,
            "velocities": f.velocities,
            "destinations": f.destinations,
            "landed": f.landed,
            "gains": f.gains,
            "u": f.u,
            "guidance": f.guidance,
            "flockmates": f.flockmates,
            "obstacle_vector": f.obstacle_vector,
            "inside": f.inside,
            "wind": f.wind,
            "reward_terms": {
                "flock": f.flock,
                "endpoint": f.endpoint,
                "penalty": f.penalty,
                "arrival": f.arrival,
                "incursion": f.incursion,
                "collision": f.collision,
                "total": f.total,
            },
        }
        return s.obs[0].copy(), float(s.reward[0]), terminated, truncated, info
