"""SB3 agents from config, their start at a static law, and controllers (docs/model.md §5).
Their checkpoints are ``flockctl.learn.checkpoint``'s."""

from __future__ import annotations

import inspect
import math
from typing import Any

import numpy as np
import torch
from stable_baselines3 import A2C, PPO, SAC, TD3
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.distributions import SquashedDiagGaussianDistribution
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.preprocessing import get_action_dim
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from stable_baselines3.common.utils import LinearSchedule
from stable_baselines3.common.vec_env import VecEnv
from torch import nn

from flockctl.config import Config, ConfigError
from flockctl.envs.structure import slot_gains, slot_observations
from flockctl.envs.wrappers import GainScale
from flockctl.measure.evaluation import Controller
from flockctl.sim import FlockSim
from flockctl.types import FloatArray

# Typed as Any: the four constructors differ, and agent.params is checked against each one.
ALGOS: dict[str, Any] = {"ppo": PPO, "a2c": A2C, "sac": SAC, "td3": TD3}
ACTIVATIONS: dict[str, type[nn.Module]] = {"tanh": nn.Tanh, "relu": nn.ReLU, "sigmoid": nn.Sigmoid}
SQUASH_LIMIT = 1.0 - 1e-6
"""|a| bound before arctanh for the squashed policies (SAC, TD3): 1e-5 of a gain's range."""
ON_POLICY_SQUASH_LIMIT = 1.0 - 1e-4
"""The same bound for ``SquashedPolicy`` (5e-5 of a gain's range). PPO re-evaluates the
log-probability of the float32 actions it stored, through arctanh: for a mean at 1 − 1e-6
the round trip moved it by up to 2.0 (a ratio of e², clipped by PPO), at 1 − 1e-4 by 0.013
(500 samples of the default policy at K_s = 20)."""


HALF_LOG_2PI = 0.5 * math.log(2 * math.pi)
PPO_ADAM = {"eps": 1e-5, "fused": True}
"""PPO's optimiser arguments: SB3's Adam (its ``eps``), as one fused kernel per step. The same
update; the step of the default networks took 1.4 ms in SB3's per-parameter loop and 0.26 ms
fused (one loaded host, in isolation)."""


class SquashedPolicy(ActorCriticPolicy):
    """SB3's MLP actor-critic with a tanh-squashed Gaussian (``agent.distribution:
    squashed``, docs/model.md §5.1).

    Its samples lie inside the action box, so nothing is clipped: the rollouts fly a law
    whose median is the mean action that ``eval`` flies, and the noise shrinks toward an
    edge (multiplicative for a small gain near 0). The log-probability carries tanh's
    Jacobian; the entropy has no closed form and PPO then estimates it from the samples.

    The rollout's ``forward`` and the update's ``evaluate_actions`` compute that
    log-probability directly, as SB3's distribution does (the stored action back through
    arctanh, the Gaussian's density, the Jacobian), without building a
    ``torch.distributions.Normal`` per call: the same numbers (tested against SB3's path),
    the rollout's call ~5 % faster. ``predict`` (the law ``eval`` flies) is SB3's.
    """

    def _build(self, lr_schedule: Schedule) -> None:
        dist = SquashedDiagGaussianDistribution(get_action_dim(self.action_space))
        self.action_dist, self._jacobian_eps = dist, dist.epsilon
        super()._build(lr_schedule)

    def forward(
        self, obs: torch.Tensor, deterministic: bool = False
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Actions (tanh of a Gaussian sample, or of the mean), values and log-probabilities."""
        latent_pi, latent_vf = self.mlp_extractor(self.extract_features(obs))
        mean = self.action_net(latent_pi)
        u = mean if deterministic else mean + self.log_std.exp() * torch.randn_like(mean)
        actions = torch.tanh(u)  # flat, as the log-probability and the rollout buffer take it
        shape = tuple(self.action_space.shape or ())  # (N, 5) under central control
        return (
            actions.reshape((-1, *shape)),
            self.value_net(latent_vf),
            self._log_prob(actions, mean),
        )

    def evaluate_actions(
        self, obs: PyTorchObs, actions: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, None]:
        """Values and log-probabilities of stored actions; no entropy (it has no closed form,
        and PPO then estimates it from the log-probabilities, as with SB3's distribution)."""
        latent_pi, latent_vf = self.mlp_extractor(self.extract_features(obs))
        return self.value_net(latent_vf), self._log_prob(actions, self.action_net(latent_pi)), None

    def _log_prob(self, actions: torch.Tensor, mean: torch.Tensor) -> torch.Tensor:
        """SB3's ``SquashedDiagGaussianDistribution.log_prob(actions)``, operation for
        operation: arctanh of the action clamped one float32 ulp inside ±1, the diagonal
        Gaussian's log-density, minus tanh's log-Jacobian (its epsilon)."""
        lim = 1.0 - torch.finfo(actions.dtype).eps
        a = actions.clamp(-lim, lim)
        u = 0.5 * (a.log1p() - (-a).log1p())
        z = (u - mean) * torch.exp(-self.log_std)
        density = -0.5 * z.square() - self.log_std - HALF_LOG_2PI
        jacobian = torch.log(1 - actions.square() + self._jacobian_eps)
        return (density - jacobian).sum(dim=1)


PARAM_RANGES: dict[str, tuple[float | None, float | None]] = {
    "n_steps": (1, None),
    "batch_size": (1, None),
    "n_epochs": (1, None),
    "gae_lambda": (0, 1),
    "clip_range": (0, None),
    "clip_range_vf": (0, None),
    "ent_coef": (0, None),
    "vf_coef": (0, None),
    "max_grad_norm": (0, None),
    "target_kl": (0, None),
    "rms_prop_eps": (0, None),
    "buffer_size": (1, None),
    "learning_starts": (0, None),
    "tau": (0, 1),
    "train_freq": (1, None),
    "gradient_steps": (-1, None),
    "policy_delay": (1, None),
    "target_policy_noise": (0, None),
    "target_noise_clip": (0, None),
    "sde_sample_freq": (-1, None),
    "target_update_interval": (1, None),
    "stats_window_size": (1, None),
}
"""Inclusive bounds of the SB3 arguments a config may set through ``agent.params``; ``0``
is refused where SB3 divides by it or loops on it (``n_steps``, ``batch_size``, …): those
start at 1."""


def _param_problem(key: str, value: object, default: object) -> str | None:
    """What is wrong with ``value`` for the SB3 argument ``key`` whose default is
    ``default`` (its type, then its range), or None."""
    integer = isinstance(value, int) and not isinstance(value, bool)
    number = integer or isinstance(value, float)
    if isinstance(default, bool):
        return None if isinstance(value, bool) else f"expected true or false, got {value!r}"
    if isinstance(default, int) and not integer:
        if key == "train_freq" and isinstance(value, list | tuple):  # (4, "step") is SB3's too
            return None
        return f"expected an integer, got {value!r}"
    if isinstance(default, float) and not number:
        return f"expected a number, got {value!r}"
    if not number:
        return None
    x = float(value)  # type: ignore[arg-type]
    lo, hi = PARAM_RANGES.get(key, (None, None))
    if not math.isfinite(x):
        return f"expected a finite number, got {value!r}"
    if lo is not None and x < lo:
        return f"must be >= {lo:g}, got {value!r}"
    if hi is not None and x > hi:
        return f"must be <= {hi:g}, got {value!r}"
    return None


def check_params(cfg: Config) -> None:
    """Reject ``agent.params`` keys the algorithm does not take, and values of the wrong
    type (the SB3 default's) or out of range (``PARAM_RANGES``), before any work."""
    cls = ALGOS[cfg.agent.algo]
    params = inspect.signature(cls.__init__).parameters
    accepted = {p for p in params if not p.startswith("_")} - {"self", "policy", "env"}
    reserved = {
        "learning_rate",
        "gamma",
        "seed",
        "device",
        "policy_kwargs",
        "verbose",
        "tensorboard_log",
    }
    if cfg.agent.init_gains == "feedback" and not (cfg.agent.spec.on_policy and cfg.agent.squashed):
        raise ConfigError(
            "agent.init_gains=feedback fits PPO's or A2C's squashed actor "
            "(agent.distribution=squashed)"
        )
    if cfg.train.critic_warmup > 0 and not cfg.agent.spec.on_policy:
        raise ConfigError(
            f"train.critic_warmup: {cfg.agent.algo} has no separate critic phase (PPO and A2C only)"
        )
    if cfg.agent.distribution == "squashed" and cfg.agent.params.get("use_sde"):
        raise ConfigError(
            "agent.params.use_sde: gSDE brings its own distribution; "
            "use it with agent.distribution=gaussian"
        )
    for key in cfg.agent.params:
        if key in reserved:
            raise ConfigError(f"agent.params.{key}: set it through agent.* or the run, not params")
        if key not in accepted:
            raise ConfigError(
                f"agent.params.{key}: {cls.__name__} takes no such argument "
                f"(choose from: {', '.join(sorted(accepted - reserved))})"
            )
        default = params[key].default
        problem = _param_problem(key, cfg.agent.params[key], default)
        if problem and not (cfg.agent.params[key] is None and default is None):
            raise ConfigError(f"agent.params.{key}: {problem}")


def model_arguments(cfg: Config, num_envs: int) -> dict[str, Any]:
    """The keyword arguments the SB3 constructor receives, as ``run.json`` records them.

    PPO's ``batch_size`` is the one given after ``even_minibatch`` made it divide the rollout.
    """
    a = cfg.agent
    policy_kwargs: dict[str, Any] = {"net_arch": list(a.net_arch), "activation_fn": a.activation}
    if a.log_std_init is not None and a.spec.log_std:
        policy_kwargs["log_std_init"] = a.log_std_init
    if a.algo == "ppo":
        policy_kwargs["optimizer_kwargs"] = dict(PPO_ADAM)
    params: dict[str, Any] = dict(a.params)
    if a.algo == "ppo" and "batch_size" in params:
        rollout = int(params.get("n_steps", 2048)) * num_envs
        params["batch_size"] = even_minibatch(rollout, int(params["batch_size"]))
    return {
        "algo": ALGOS[a.algo].__name__,
        "learning_rate": a.learning_rate,
        "gamma": a.gamma,
        "seed": cfg.seed,
        "policy_kwargs": policy_kwargs,
        **params,
    }


def build_model(
    cfg: Config,
    env: VecEnv,
    tensorboard_log: str | None = None,
    reference: tuple[float, ...] | None = None,
) -> BaseAlgorithm:
    """A fresh SB3 model for ``env`` from ``cfg.agent``; torch threads set from config.
    ``reference``: the gains ``agent.init_gains=reference`` starts at (default
    baseline.gains)."""
    check_params(cfg)
    torch.set_num_threads(cfg.agent.torch_threads)
    args = model_arguments(cfg, env.num_envs)
    args.pop("algo")
    if cfg.agent.lr_schedule == "linear":  # SB3's progress runs from 1 to 0 over the cap
        args["learning_rate"] = LinearSchedule(cfg.agent.learning_rate, 0.0, 1.0)
    args["policy_kwargs"] = {
        **args["policy_kwargs"],
        "activation_fn": ACTIVATIONS[cfg.agent.activation],
    }
    on_policy = cfg.agent.spec.on_policy
    policy = SquashedPolicy if on_policy and cfg.agent.squashed else "MlpPolicy"
    model = ALGOS[cfg.agent.algo](
        policy, env, device="cpu", verbose=0, tensorboard_log=tensorboard_log, **args
    )
    scale = GainScale(cfg.env.action.low, cfg.env.action.high)
    if cfg.agent.init_gains == "baseline":
        start_at(model, cfg.baseline.gains, scale)
    elif cfg.agent.init_gains in ("reference", "feedback"):  # feedback: then fitted to it
        start_at(model, reference or tuple(cfg.baseline.gains), scale, exact=True)
    return model


def even_minibatch(rollout: int, target: int) -> int:
    """PPO minibatch size near ``target`` that splits a rollout of ``rollout`` samples evenly.

    The rollout is ``n_steps × num_envs`` and ``num_envs`` depends on the control structure
    (B flocks, or B·N drones), so ``agent.params.batch_size`` is read as a target: the
    rollout is cut into ``round(rollout / target)`` equal minibatches (at least one).
    """
    m = max(1, round(rollout / max(target, 1)))
    while rollout % m:
        m += 1
    return rollout // m


def start_at(
    model: BaseAlgorithm, gains: tuple[float, ...], scale: GainScale, exact: bool = False
) -> None:
    """Make the policy's initial mean action ``gains`` (for every observation, nearly; with
    ``exact``, to rounding: the output layer's weights are then zero).

    The output layer's weights shrink to 1 % and its bias becomes the action of ``gains``
    (through tanh's inverse where the policy squashes: SAC, TD3, ``SquashedPolicy``), so
    learning starts from the classical law with constant gains and schedules around it. A
    gain at its limit maps to ``|a| = 1``, where arctanh is infinite: ``SQUASH_LIMIT`` and
    ``ON_POLICY_SQUASH_LIMIT`` keep it finite (a clip at 0.97 had put K_c = 0.1 at 0.3).
    """
    a0 = np.clip(
        2.0 * (np.asarray(gains) - scale.low) / np.maximum(scale.span, 1e-12) - 1.0, -1.0, 1.0
    )
    policy: Any = model.policy
    layer: Any
    if isinstance(policy, SquashedPolicy):
        layer = policy.action_net
        target = np.arctanh(np.clip(a0, -ON_POLICY_SQUASH_LIMIT, ON_POLICY_SQUASH_LIMIT))
    elif isinstance(model, SAC | TD3):
        layer = policy.actor.mu if isinstance(model, SAC) else policy.actor.mu[-2]
        target = np.arctanh(np.clip(a0, -SQUASH_LIMIT, SQUASH_LIMIT))
    else:
        layer = policy.action_net
        target = a0
    n = layer.bias.shape[0]
    with torch.no_grad():
        layer.weight.mul_(0.0 if exact else 0.01)
        layer.bias.copy_(torch.as_tensor(np.resize(target, n), dtype=torch.float32))
    if isinstance(model, TD3):
        policy.actor_target.load_state_dict(policy.actor.state_dict())


def controller(model: BaseAlgorithm, cfg: Config, deterministic: bool = True) -> Controller:
    """The policy as a controller for ``evaluate``, for either control structure.

    ``central`` feeds each flock's N·D observation; ``shared`` feeds every drone's D numbers
    to the same policy, so it runs at any N.
    """
    scale = GainScale(cfg.env.action.low, cfg.env.action.high)
    control, threads = cfg.env.control, cfg.agent.torch_threads

    def act(sim: FlockSim) -> FloatArray:
        torch.set_num_threads(threads)  # the simulator's kernels just reset it (TorchThreads)
        action, _ = model.predict(slot_observations(sim, control), deterministic=deterministic)
        return slot_gains(action, sim, scale)

    return act
