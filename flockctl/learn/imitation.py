"""Start the policy at a state-feedback law (``agent.init_gains: feedback``, docs/model.md §5).

The tuned feedback law (``flockctl.baselines.feedback``) is found at the simulator's speed,
thousands of times faster than PPO learns. Starting PPO there, rather than at the constant
law, spends the learner's samples on what the law cannot do. The law is not a network, so the
start is fitted: the law flies ``IMITATION_EPISODES`` episodes of the training world (seeds
apart from every evaluation), and the actor's mean action is regressed onto the law's action
at every airborne drone's observation, in action units (an error there is an error in gains).
The fit is checked on episodes it did not see; ``Fit`` records how close it came.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from stable_baselines3.common.base_class import BaseAlgorithm

from flockctl.baselines.feedback import FeedbackLaw
from flockctl.config import Config
from flockctl.envs.structure import slot_observations
from flockctl.measure.evaluation import seeds_from
from flockctl.sim import N_GAINS, FlockSim, SimParams

IMITATION_SEED_OFFSET = 50_000
"""First seed of the episodes the start is fitted on (+ 1,000 · seed), apart from the
evaluation (10,000), audit (20,000), tuning (30,000) and periodic-evaluation (40,000) seeds."""
IMITATION_EPISODES = 48
"""Episodes the law flies for the fit; 16 more check it."""
HELD_OUT = 16
FIT_STEPS = 3000
FIT_BATCH = 1024
FIT_LR = 1e-3


@dataclass(frozen=True)
class Fit:
    """How closely the fitted start follows the law: RMS error of the gains on states the fit
    did not see, per gain (gain units) and over all, and how many states it was fitted on."""

    rms: tuple[float, ...]
    states: int

    def as_dict(self) -> dict[str, object]:
        return {"rms_gain_error": list(self.rms), "states": self.states}

    def describe(self) -> str:
        per = ", ".join(f"{v:.3g}" for v in self.rms)
        return f"fitted on {self.states:,} states; held-out RMS gain error [{per}]"


def law_states(cfg: Config, law: FeedbackLaw, seeds: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """(M, D) observations of the policy's slots and (M, A) the law's actions in [−1, 1]
    there, at every step the law flies on ``seeds`` (shared control: airborne drones only;
    central: every flock's step)."""
    params = SimParams.from_config(cfg)
    sim = FlockSim(params, batch=len(seeds))
    sim.reset([np.random.default_rng(s) for s in seeds])
    fly = law.controller(cfg)
    lo, span = params.gain_low, np.maximum(params.gain_high - params.gain_low, 1e-12)
    central = cfg.env.control == "central"
    obs, act = [], []
    live = np.ones(len(seeds), dtype=np.bool_)
    while live.any():
        gains = fly(sim)
        a = 2.0 * (gains - lo) / span - 1.0  # (B, N, 5)
        o = slot_observations(sim, cfg.env.control)
        if central:
            obs.append(o[live])
            act.append(a[live].reshape(int(live.sum()), -1))
        else:
            keep = (live[:, None] & ~sim.landed).reshape(-1)
            obs.append(o[keep])
            act.append(a.reshape(-1, N_GAINS)[keep])
        sim.step(gains)
        live &= ~(sim.terminated | sim.truncated)
    return np.concatenate(obs).astype(np.float32), np.concatenate(act).astype(np.float32)


def fit_start(model: BaseAlgorithm, cfg: Config, law: FeedbackLaw) -> Fit:
    """Regress the actor's mean action (tanh of its mean under ``SquashedPolicy``) onto
    ``law``'s actions on its own states; the critic and ``log_std`` are left as built."""
    first = IMITATION_SEED_OFFSET + 1000 * cfg.seed
    x, y = law_states(cfg, law, seeds_from(first, IMITATION_EPISODES))
    xv, yv = law_states(cfg, law, seeds_from(first + IMITATION_EPISODES, HELD_OUT))
    policy: Any = model.policy
    actor = [*policy.mlp_extractor.policy_net.parameters(), *policy.action_net.parameters()]
    opt = torch.optim.Adam(actor, lr=FIT_LR)
    gen = torch.Generator().manual_seed(cfg.seed)
    xt, yt = torch.as_tensor(x), torch.as_tensor(y)
    for _ in range(FIT_STEPS):
        idx = torch.randint(0, len(xt), (FIT_BATCH,), generator=gen)
        loss = (_mean_action(policy, xt[idx]) - yt[idx]).square().mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        err = _mean_action(policy, torch.as_tensor(xv)).numpy() - yv
    span = np.asarray(cfg.env.action.high) - np.asarray(cfg.env.action.low)
    per_gain = np.sqrt((err.reshape(-1, N_GAINS) ** 2).mean(axis=0)) * span / 2.0
    return Fit(tuple(map(float, per_gain)), len(x))


def _mean_action(policy: Any, obs: torch.Tensor) -> torch.Tensor:
    latent_pi = policy.mlp_extractor.forward_actor(policy.extract_features(obs))
    return torch.tanh(policy.action_net(latent_pi))
