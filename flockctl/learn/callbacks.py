"""SB3 callbacks: the extensions of training.

- ``EpisodeLog``: one CSV row per finished training episode (one per flock, not per drone).
- ``PeriodicEval``: every ``train.eval_every`` timesteps, one of the run's ``Evaluations``
  (deterministic, on fixed seeds, keeping ``best.zip``), which training also calls outside
  the loop; under ``train.until: plateau`` it ends training once they stop improving.
- ``Checkpoints``: atomic ``checkpoints/ckpt_<timesteps>.zip`` every ``checkpoint_every``,
  the newest ``keep_checkpoints`` kept.
- ``TorchThreads``: holds torch at ``agent.torch_threads`` against numba's OpenMP layer.
- ``StopOnSignal``: ends training cleanly at the next step once a ``StopRequest`` caught
  SIGINT or SIGTERM.
- ``LiveRollouts``: one flock of the rollouts in the live view (``flockctl.io.live``).
- ``ProgressBar``: timesteps, speed, ETA and the latest eval return and arrival fraction, on
  stderr (stdout stays for results, and a closed pipe there cannot end the run).
"""

from __future__ import annotations

import csv
import shutil
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from rich.console import Console
from rich.progress import BarColumn, Progress, TaskID, TextColumn, TimeRemainingColumn
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from flockctl.config import Config
from flockctl.envs.vec import FlockVecEnv
from flockctl.learn.agents import controller
from flockctl.learn.checkpoint import save_checkpoint, save_state
from flockctl.learn.stopping import stops
from flockctl.measure.evaluation import EvalResult, evaluate, seeds_from
from flockctl.runs import read_json, write_json
from flockctl.signals import StopRequest
from flockctl.sim import FlockSim

if TYPE_CHECKING:
    from flockctl.io.live import LiveFlock, LiveView

EVAL_FIELDS = (
    "timesteps",
    "return",
    "return_ci_low",
    "return_ci_high",
    "arrival_fraction",
    "steps",
    "collisions",
    "polarisation",
)


def _append_csv(path: Path, fields: tuple[str, ...], row: dict[str, Any]) -> None:
    new = not path.exists()
    with path.open("a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(fields))
        if new:
            w.writeheader()
        w.writerow(row)


class EpisodeLog(BaseCallback):
    """Writes ``episodes.csv``: timesteps, team return, length, arrival fraction per episode."""

    FIELDS = ("timesteps", "return", "length", "arrival_fraction")

    def __init__(self, path: Path) -> None:
        super().__init__()
        self.path = path

    def _on_step(self) -> bool:
        for info in self.locals.get("infos", ()):
            ep = info.get("episode")
            if ep is not None:
                row = {
                    "timesteps": self.num_timesteps,
                    "return": ep["r"],
                    "length": ep["l"],
                    "arrival_fraction": info.get("arrival_fraction", ""),
                }
                _append_csv(self.path, self.FIELDS, row)
        return True


class Evaluations:
    """The periodic evaluation of a training run: deterministic, on fixed seeds, through the
    evaluation path; logged to ``evals.csv``; keeps ``best.zip`` by mean eval return (the
    guard against the collapse the paper saw in §5.2) and the best evaluation's MCAP
    episodes; tells when the run has plateaued (``train.until: plateau``). Called by
    ``PeriodicEval`` inside SB3's loop, and by training itself outside it.

    ``history``: the returns of the evaluations a resumed run made before its checkpoint, so
    the plateau rule goes on where it stood.
    """

    def __init__(
        self,
        cfg: Config,
        run: Path,
        metadata: dict[str, str],
        history: Sequence[float] = (),
        live: LiveView | None = None,
    ) -> None:
        self.cfg = cfg
        self.run = run
        self.metadata = metadata
        self.live = live
        """Where each evaluation's episodes are shown as they are flown, if anywhere."""
        self.seeds = seeds_from(cfg.train.eval_seed_offset, cfg.train.eval_episodes)
        self.returns: list[float] = list(history)
        """Mean return of every periodic evaluation, oldest first."""
        self.plateau_at: int | None = None
        """Timesteps at which the plateau rule stopped the run (None while it has not)."""
        self.best = -np.inf
        self.best_at: int | None = None
        """Timesteps of the best evaluation so far (None before the first)."""
        self.latest: dict[str, float] = {}
        self.last_at: int | None = None
        """Timesteps of the latest evaluation (None before the first)."""
        best_file = run / "best.json"
        if best_file.exists():  # resumed: keep beating the best so far
            kept = read_json(best_file)
            self.best, self.best_at = float(kept["return"]), int(kept["timesteps"])

    def evaluate(self, model: BaseAlgorithm) -> EvalResult:
        """Evaluate ``model``'s policy on the periodic seeds; log it; keep it if best.

        Episodes are recorded into ``evals/latest``; a new best moves them to ``evals/best``.
        """
        latest, best_dir = self.run / "evals" / "latest", self.run / "evals" / "best"
        shutil.rmtree(latest, ignore_errors=True)
        res = evaluate(
            self.cfg,
            controller(model, self.cfg),
            self.seeds,
            record_dir=latest,
            record=self.cfg.train.eval_record_episodes,
            metadata=self.metadata,
            observer=self.live.watch(self.cfg) if self.live is not None else None,
        )
        ret = res.aggregates["return"]
        self.latest = {k: res.mean(k) for k in ("return", "arrival_fraction")}
        self.returns.append(self.latest["return"])
        row = {
            "timesteps": model.num_timesteps,
            "return": ret.mean,
            "return_ci_low": ret.low,
            "return_ci_high": ret.high,
            **{k: res.aggregates[k].mean for k in EVAL_FIELDS[4:]},
        }
        _append_csv(self.run / "evals.csv", EVAL_FIELDS, row)
        self.last_at = int(model.num_timesteps)
        if self.latest["return"] > self.best:
            self.best, self.best_at = self.latest["return"], int(model.num_timesteps)
            save_checkpoint(model, self.run / "best.zip", self.cfg)
            write_json(self.run / "best.json", {"timesteps": model.num_timesteps, **self.latest})
            shutil.rmtree(best_dir, ignore_errors=True)
            latest.rename(best_dir)
        return res

    def plateaued(self) -> bool:
        """Whether the run should stop here under ``train.until: plateau``
        (``flockctl.learn.stopping``); always False under ``budget``."""
        return stops(self.cfg.train, self.returns)


class PeriodicEval(BaseCallback):
    """Every ``train.eval_every`` timesteps, one of ``evaluations``."""

    def __init__(self, evaluations: Evaluations) -> None:
        super().__init__()
        self.evaluations = evaluations
        self.every = evaluations.cfg.train.eval_every
        self._next = self.every

    def _on_training_start(self) -> None:
        self._next = (self.num_timesteps // self.every + 1) * self.every

    def _on_step(self) -> bool:
        if self.num_timesteps >= self._next:
            while self._next <= self.num_timesteps:
                self._next += self.every
            self.evaluations.evaluate(self.model)
            if self.evaluations.plateaued():
                self.evaluations.plateau_at = int(self.num_timesteps)
                return False  # ends SB3's loop: the run stops here
        return True


class Checkpoints(BaseCallback):
    """Atomic checkpoints (``checkpoint.save_state``) every ``train.checkpoint_every`` timesteps."""

    def __init__(self, cfg: Config, folder: Path) -> None:
        super().__init__()
        self.cfg = cfg
        self.every = cfg.train.checkpoint_every
        self.folder = folder
        self._next = self.every

    def _on_training_start(self) -> None:
        self._next = (self.num_timesteps // self.every + 1) * self.every

    def _on_step(self) -> bool:
        if self.num_timesteps >= self._next:
            self._next += self.every
            save_state(self.model, self.folder, self.cfg)
        return True


class TorchThreads(BaseCallback):
    """Keeps torch on ``agent.torch_threads`` intra-op threads through the learning loop.

    numba's OpenMP layer sets the process's OpenMP thread count to its own at its first
    parallel kernel, and torch reads the same count: after the first reset of 8 flocks the
    updates ran on numba's threads (every core), not the configured ones, so two trials on
    two cores ran four busy threads. Set again after every step (and the periodic
    evaluation's simulator) and before every update; a call costs ~0.2 µs.
    """

    def __init__(self, threads: int) -> None:
        super().__init__()
        self.threads = threads

    def _on_step(self) -> bool:
        torch.set_num_threads(self.threads)
        return True

    def _on_rollout_end(self) -> None:
        torch.set_num_threads(self.threads)


class CriticWarmup(BaseCallback):
    """Holds the actor (its layers, its output and ``log_std``) while the critic learns, for
    the first ``steps`` timesteps (``train.critic_warmup``): the actor's parameters take no
    gradient, so the optimiser leaves them where they started, and PPO's ratio stays 1."""

    def __init__(self, steps: int) -> None:
        super().__init__()
        self.steps = steps

    def _actor(self) -> list[torch.nn.Parameter]:
        policy: Any = self.model.policy
        return [
            *policy.mlp_extractor.policy_net.parameters(),
            *policy.action_net.parameters(),
            policy.log_std,
        ]

    def _on_training_start(self) -> None:
        self._hold(self.model.num_timesteps < self.steps)

    def _on_rollout_end(self) -> None:
        self._hold(self.model.num_timesteps < self.steps)

    def _on_training_end(self) -> None:
        self._hold(False)

    def _hold(self, held: bool) -> None:
        for p in self._actor():
            p.requires_grad_(not held)

    def _on_step(self) -> bool:
        return True


class StopOnSignal(BaseCallback):
    """Ends the learning loop at the next step once ``request`` caught a signal."""

    def __init__(self, request: StopRequest) -> None:
        super().__init__()
        self.request = request

    def _on_step(self) -> bool:
        return not self.request.requested


def simulator(env: VecEnv) -> FlockSim:
    """The batched simulator under ``env`` and its wrappers (``VecNormalize``)."""
    while isinstance(env, VecEnvWrapper):
        env = env.venv
    if not isinstance(env, FlockVecEnv):
        raise TypeError(f"{type(env).__name__} is not a flockctl VecEnv")
    return env.sim


def _unmeasured(b: int) -> dict[str, float]:
    """The step metrics of a rollout's flock: none (training does not measure its steps)."""
    return {}


class LiveRollouts(BaseCallback):
    """Shows one flock of the training rollouts in ``view`` after every step (a flock that
    ends restarts in place: the view starts a new episode)."""

    def __init__(self, view: LiveView, cfg: Config) -> None:
        super().__init__()
        self.view, self.cfg = view, cfg
        self._watch: LiveFlock | None = None
        self._sim: FlockSim | None = None
        self._live = np.ones(0, dtype=np.bool_)

    def _on_training_start(self) -> None:
        self._sim = simulator(self.training_env)
        self._watch = self.view.watch(self.cfg)
        self._live = np.ones(self._sim.batch, dtype=np.bool_)  # a rollout's flocks never stop

    def _on_step(self) -> bool:
        if self._watch is not None and self._sim is not None:
            self._watch(self._sim, self._live, _unmeasured)
        return True


class ProgressBar(BaseCallback):
    """Rich progress bar: timesteps, speed, ETA, latest eval return and arrival fraction."""

    def __init__(self, total: int, evaluations: Evaluations) -> None:
        super().__init__()
        self.total = total
        self.evaluations = evaluations
        self._bar: Progress | None = None
        self._task: TaskID | None = None
        self._t0 = 0.0
        self._n0 = 0

    def _on_training_start(self) -> None:
        self._bar = Progress(
            TextColumn("train"),
            BarColumn(),
            TextColumn("{task.completed:,.0f}/{task.total:,.0f} steps"),
            TextColumn("{task.fields[speed]}"),
            TimeRemainingColumn(),
            TextColumn("{task.fields[last]}"),
            console=Console(stderr=True),
        )
        self._bar.start()
        self._task = self._bar.add_task(
            "train", total=self.total, completed=self.num_timesteps, speed="", last=""
        )
        self._t0, self._n0 = time.perf_counter(), self.num_timesteps

    def _on_step(self) -> bool:
        if self._bar is not None and self._task is not None and self.n_calls % 16 == 0:
            rate = (self.num_timesteps - self._n0) / max(time.perf_counter() - self._t0, 1e-9)
            last = self.evaluations.latest
            text = (
                f"eval return {last['return']:.1f}, arrival {last['arrival_fraction']:.2f}"
                if last
                else ""
            )
            self._bar.update(
                self._task, completed=self.num_timesteps, speed=f"{rate:,.0f} steps/s", last=text
            )
        return True

    def _on_training_end(self) -> None:
        if self._bar is not None:
            self._bar.stop()
