"""What every run is checked for before its folder exists, and the folder made after
(``new_run``): one definition for a training run, a tune and a constant-gains run.

A run that cannot be done — an algorithm's argument out of range, a batch too large for this
machine's memory, a world that cannot be sampled — is refused here in one line, before any
work; what it will cost (a large recording, a batch near the memory limit) comes back as
warnings.
"""

from __future__ import annotations

import importlib.util
from collections.abc import Sequence
from pathlib import Path
from typing import Literal

from flockctl import budget
from flockctl.config import Config, ConfigError, ConfigSource
from flockctl.runs import create_run
from flockctl.sim import scene

Kind = Literal["train", "tune", "constant-gains"]


def preflight(cfg: Config, kind: Kind) -> list[str]:
    """Refuse a ``kind`` run of ``cfg`` that cannot be done; its warnings otherwise."""
    if kind == "train":
        from flockctl.learn.agents import check_params  # torch and SB3: for training only

        check_params(cfg)
        if cfg.train.tensorboard and importlib.util.find_spec("tensorboard") is None:
            raise ConfigError(
                "train.tensorboard=true needs the tensorboard package "
                "(pip install -e '.[tensorboard]')"
            )
        flocks = max(cfg.train.n_envs, cfg.eval.episodes, cfg.train.eval_episodes)
    else:
        b = cfg.baseline
        population = max(b.tune_population, b.feedback_population if b.law == "feedback" else 0)
        batch = population * b.tune_seeds if kind == "tune" else cfg.eval.episodes
        flocks = max(batch, cfg.eval.episodes)
    warning = budget.check(cfg.env, flocks, "flocks", cut=budget.cut_sum(cfg))
    scene.check(cfg.env, cfg.scenario)
    large = budget.recording(cfg) if kind == "constant-gains" else None
    return [w for w in (warning, large) if w]


def new_run(
    kind: Kind,
    cfg: Config,
    source: ConfigSource | None = None,
    argv: Sequence[str] | None = None,
    root: Path | None = None,
    name: str | None = None,
    pending: bool = False,
) -> tuple[Path, list[str]]:
    """A run folder for a ``kind`` run of ``cfg``, made once ``preflight`` passed; it and the
    warnings about the run's cost."""
    warnings = preflight(cfg, kind)
    return create_run(kind, cfg, source, argv, root, name, pending), warnings
