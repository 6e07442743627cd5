"""SB3 agents from config, their checkpoints (save, load, resume), and controllers (SPEC §5).

A checkpoint is SB3's own zip (``model.save``), but it is loaded without ever touching its
``data`` member, which holds cloudpickled objects: the model is built from the run's config
and only the ``*.pth`` tensors are read, with ``torch.load(weights_only=True)``.
"""

from __future__ import annotations

import inspect
import io
import os
import re
import warnings
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import torch
from stable_baselines3 import A2C, PPO, SAC, TD3
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.vec_env import VecEnv
from torch import nn

from flockctl.config import Config, ConfigError
from flockctl.envs.wrappers import GainScale
from flockctl.evaluation import Controller
from flockctl.sim import FlockSim
from flockctl.types import FloatArray

# Typed as Any: the four constructors differ, and agent.params is checked against each one.
ALGOS: dict[str, Any] = {"ppo": PPO, "a2c": A2C, "sac": SAC, "td3": TD3}
ACTIVATIONS: dict[str, type[nn.Module]] = {"tanh": nn.Tanh, "relu": nn.ReLU, "sigmoid": nn.Sigmoid}


class CheckpointError(ValueError):
    """A checkpoint is missing, truncated, or does not fit the config."""


def check_params(cfg: Config) -> None:
    """Reject ``agent.params`` keys the algorithm does not take, before any work."""
    cls = ALGOS[cfg.agent.algo]
    params = inspect.signature(cls.__init__).parameters
    accepted = {p for p in params if not p.startswith("_")} - {"self", "policy", "env"}
    reserved = {"learning_rate", "gamma", "seed", "device", "policy_kwargs", "verbose",
                "tensorboard_log"}  # fmt: skip
    for key in cfg.agent.params:
        if key in reserved:
            raise ConfigError(f"agent.params.{key}: set it through agent.* or the run, not params")
        if key not in accepted:
            raise ConfigError(
                f"agent.params.{key}: {cls.__name__} takes no such argument "
                f"(choose from: {', '.join(sorted(accepted - reserved))})"
            )


def build_model(cfg: Config, env: VecEnv, tensorboard_log: str | None = None) -> BaseAlgorithm:
    """A fresh SB3 model for ``env`` from ``cfg.agent``; torch threads set from config."""
    check_params(cfg)
    torch.set_num_threads(cfg.agent.torch_threads)
    a = cfg.agent
    policy_kwargs: dict[str, Any] = {"net_arch": list(a.net_arch),
                                     "activation_fn": ACTIVATIONS[a.activation]}  # fmt: skip
    if a.log_std_init is not None and a.algo in ("ppo", "a2c", "sac"):
        policy_kwargs["log_std_init"] = a.log_std_init
    params: dict[str, Any] = dict(a.params)
    if a.algo == "ppo" and "batch_size" in params:
        rollout = int(params.get("n_steps", 2048)) * env.num_envs
        params["batch_size"] = even_minibatch(rollout, int(params["batch_size"]))
    model = ALGOS[a.algo](
        "MlpPolicy", env, learning_rate=a.learning_rate, gamma=a.gamma, seed=cfg.seed,
        device="cpu", verbose=0, policy_kwargs=policy_kwargs, tensorboard_log=tensorboard_log,
        **params,
    )  # fmt: skip
    if a.init_gains == "baseline":
        start_at(model, cfg.baseline.gains, GainScale(cfg.env.action.low, cfg.env.action.high))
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


def start_at(model: BaseAlgorithm, gains: tuple[float, ...], scale: GainScale) -> None:
    """Make the policy's initial mean action ``gains`` (for every observation, nearly).

    The output layer's weights shrink to 1 % and its bias becomes the action of ``gains``
    (through tanh's inverse where the policy squashes), so learning starts from the
    classical law with constant gains and schedules around it.
    """
    a0 = np.clip(2.0 * (np.asarray(gains) - scale.low) / np.maximum(scale.span, 1e-12) - 1.0,
                 -1.0, 1.0)  # fmt: skip
    policy: Any = model.policy
    if isinstance(model, SAC | TD3):
        layer = policy.actor.mu if isinstance(model, SAC) else policy.actor.mu[-2]
        target = np.arctanh(np.clip(a0, -0.97, 0.97))
    else:
        layer = policy.action_net
        target = a0
    n = layer.bias.shape[0]
    with torch.no_grad():
        layer.weight.mul_(0.01)
        layer.bias.copy_(torch.as_tensor(np.resize(target, n), dtype=torch.float32))
    if isinstance(model, TD3):
        policy.actor_target.load_state_dict(policy.actor.state_dict())


def save_checkpoint(model: BaseAlgorithm, path: Path) -> None:
    """``model.save`` to a temporary file, then rename: a crash never leaves half a zip."""
    tmp = path.with_name(path.stem + ".tmp.zip")
    model.save(tmp)
    os.replace(tmp, path)


def load_weights(model: BaseAlgorithm, path: Path) -> None:
    """Load a checkpoint's tensors into ``model``; no code from the file runs.

    Raises ``CheckpointError`` naming the file when it is missing, truncated, or its
    tensors do not fit the model (another N for ``central``, other spaces or network).
    """
    if not path.is_file():
        raise CheckpointError(f"checkpoint not found: {path}")
    try:
        with zipfile.ZipFile(path) as z:
            names = [n for n in z.namelist() if n.endswith(".pth")]
            params = {n[: -len(".pth")]: torch.load(io.BytesIO(z.read(n)), map_location="cpu",
                                                    weights_only=True) for n in names}  # fmt: skip
    except (zipfile.BadZipFile, EOFError, RuntimeError, OSError) as exc:
        raise CheckpointError(f"checkpoint {path} is truncated or corrupt ({exc})") from None
    extra = params.pop("pytorch_variables", {})
    if "policy" not in params:
        raise CheckpointError(
            f"checkpoint {path} is truncated or corrupt (no policy weights in it)"
        )
    try:
        model.set_parameters(params, exact_match=False, device="cpu")
    except (RuntimeError, ValueError) as exc:
        first = str(exc).strip().splitlines()
        detail = next((ln.strip() for ln in first if "size mismatch" in ln), first[0])
        raise CheckpointError(
            f"checkpoint {path} does not fit this config: {detail} "
            "(trained with another env.n_drones, observation frame or network?)"
        ) from None
    for name, value in extra.items():
        target = getattr(model, name, None)
        if isinstance(target, torch.Tensor) and isinstance(value, torch.Tensor):
            with torch.no_grad():
                target.copy_(value)


def controller(model: BaseAlgorithm, cfg: Config, deterministic: bool = True) -> Controller:
    """The policy as a controller for ``evaluate``, for either control structure.

    ``central`` feeds each flock's N·D observation; ``shared`` feeds every drone's D numbers
    to the same policy, so it runs at any N.
    """
    scale = GainScale(cfg.env.action.low, cfg.env.action.high)
    shared = cfg.env.control == "shared"

    def act(sim: FlockSim) -> FloatArray:
        obs = sim.obs.reshape(sim.batch * sim.n, -1) if shared else sim.obs.reshape(sim.batch, -1)
        action, _ = model.predict(obs, deterministic=deterministic)
        return scale(np.asarray(action).reshape(sim.batch, sim.n, 5))

    return act


CKPT = re.compile(r"ckpt_(\d+)\.zip$")
BUFFER_FIELDS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")


def save_state(model: BaseAlgorithm, folder: Path) -> Path:
    """Checkpoint ``model`` as ``folder/ckpt_<timesteps>.zip``, atomically.

    Off-policy agents also get their replay buffer as plain arrays (``.npz``, no pickle).
    """
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"ckpt_{model.num_timesteps:012d}.zip"
    if isinstance(model, OffPolicyAlgorithm) and model.replay_buffer is not None:
        buf = model.replay_buffer
        tmp = path.with_suffix(".buffer.tmp.npz")
        arrays = {k: getattr(buf, k) for k in BUFFER_FIELDS if getattr(buf, k, None) is not None}
        np.savez(tmp, pos=buf.pos, full=buf.full, **arrays)
        tmp.replace(path.with_suffix(".buffer.npz"))
    save_checkpoint(model, path)  # last: a zip whose buffer is missing is never newest
    return path


def restore(model: BaseAlgorithm, folder: Path) -> int:
    """Load the newest checkpoint that loads; set the timestep counter; returns it.

    A checkpoint that fails to load (half written, corrupt) is skipped with a warning.
    """
    found = sorted((int(m.group(1)), p) for p in folder.glob("ckpt_*.zip")
                   if (m := CKPT.search(p.name)))  # fmt: skip
    for steps, path in reversed(found):
        try:
            load_weights(model, path)
        except CheckpointError as exc:
            warnings.warn(f"skipping {path.name}: {exc}", stacklevel=2)
            continue
        model.num_timesteps = steps
        buffer_file = path.with_suffix(".buffer.npz")
        if isinstance(model, OffPolicyAlgorithm) and buffer_file.exists():
            with np.load(buffer_file) as data:
                buf = model.replay_buffer
                assert buf is not None
                for k in BUFFER_FIELDS:
                    if k in data:
                        setattr(buf, k, data[k])
                buf.pos, buf.full = int(data["pos"]), bool(data["full"])
        return steps
    raise CheckpointError(f"no checkpoint under {folder} loads")
