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
from dataclasses import dataclass
from pathlib import Path

from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

from flockctl.agents import build_model, check_params, controller, restore, save_checkpoint
from flockctl.callbacks import Checkpoints, EpisodeLog, PeriodicEval, ProgressBar, StopOnSignal
from flockctl.config import Config, ConfigError
from flockctl.envs.vec import make_vec_env
from flockctl.evaluation import EvalResult, eval_seeds, evaluate
from flockctl.runs import mcap_metadata, save_metrics


@dataclass(frozen=True)
class TrainOutcome:
    """How training ended, and the final evaluation when it completed."""

    timesteps: int
    interrupted: bool
    resumed_from: int | None
    final: EvalResult | None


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
