"""Training: an SB3 agent on the configured control structure, extended by callbacks.

``train(cfg, run)`` fills a run folder made by ``flockctl.runs.create_run``:
``logs/progress.csv`` (SB3's training curves), ``episodes.csv``, ``evals.csv``, ``best.zip``,
``checkpoints/ckpt_<timesteps>.zip``, ``final.zip`` and, after a final evaluation on the
evaluation seeds, ``metrics.json`` and ``episodes/*.mcap``. Timesteps count VecEnv slots:
flock-steps under ``central``, drone-steps under ``shared``. A resumed run restarts the
running reward scale of ``train.normalize_reward`` (it only shapes training, never the
reported returns).
"""

from __future__ import annotations

import importlib.util
import re
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.logger import configure
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

from flockctl.agents import (
    CheckpointError,
    build_model,
    check_params,
    controller,
    load_weights,
    save_checkpoint,
)
from flockctl.callbacks import Checkpoints, EpisodeLog, PeriodicEval, ProgressBar, StopOnSignal
from flockctl.config import Config, ConfigError
from flockctl.envs.vec import make_vec_env
from flockctl.evaluation import EvalResult, eval_seeds, evaluate
from flockctl.runs import mcap_metadata, save_metrics

CKPT = re.compile(r"ckpt_(\d+)\.zip$")
BUFFER_FIELDS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")


@dataclass(frozen=True)
class TrainOutcome:
    """How training ended, and the final evaluation when it completed."""

    timesteps: int
    interrupted: bool
    resumed_from: int | None
    final: EvalResult | None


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


def preflight(cfg: Config) -> None:
    """Reject what would fail only once training starts, as a ``ConfigError``, before work."""
    check_params(cfg)
    if cfg.train.tensorboard and importlib.util.find_spec("tensorboard") is None:
        raise ConfigError(
            "train.tensorboard=true needs the tensorboard package (pip install tensorboard)"
        )


def train(cfg: Config, run: Path, resume: bool = False) -> TrainOutcome:
    """Train ``cfg.agent`` in ``run``; from its newest checkpoint when ``resume``."""
    env: VecEnv = make_vec_env(cfg)
    if cfg.train.normalize_reward:
        env = VecNormalize(env, norm_obs=False, norm_reward=True, gamma=cfg.agent.gamma)
    tb = str(run / "tensorboard") if cfg.train.tensorboard else None
    model = build_model(cfg, env, tensorboard_log=tb)
    start = restore(model, run / "checkpoints") if resume else None
    model.set_logger(configure(str(run / "logs"), ["csv"] + (["tensorboard"] if tb else [])))
    meta = mcap_metadata(run, cfg)
    evaluator = PeriodicEval(cfg, run, meta)
    stop = StopOnSignal()
    ckpt = Checkpoints(cfg, run / "checkpoints")
    cbs: list[BaseCallback] = [EpisodeLog(run / "episodes.csv"), evaluator, ckpt, stop]
    if cfg.train.progress:
        cbs.append(ProgressBar(cfg.train.total_timesteps, evaluator))
    remaining = max(cfg.train.total_timesteps - model.num_timesteps, 0)
    if remaining:
        model.learn(remaining, callback=CallbackList(cbs), reset_num_timesteps=start is None)
    ckpt.save()
    if stop.stopped is not None:
        return TrainOutcome(model.num_timesteps, True, start, None)
    save_checkpoint(model, run / "final.zip")
    if not (run / "best.zip").exists():  # budget below one evaluation period
        evaluator.init_callback(model)
        evaluator.evaluate_now()
    record = run / "episodes" if cfg.eval.record_mcap else None
    final = evaluate(cfg, controller(model, cfg), eval_seeds(cfg), record_dir=record,
                     metadata=meta)  # fmt: skip
    save_metrics(run, f"{cfg.experiment}/{cfg.agent.algo} final", final,
                 checkpoint="final.zip", timesteps=model.num_timesteps)  # fmt: skip
    return TrainOutcome(model.num_timesteps, False, start, final)
