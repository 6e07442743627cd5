"""The one evaluation path: a controller on seeded episodes, batched, measured, recorded.

Baselines, the reward audit, tuning and trained agents all go through ``evaluate``: one flock
per seed in a single ``FlockSim``, stepped together until every episode has ended (a flock
that has ended is stepped with the others but no longer counted), docs/model.md §7 metrics per
episode, and on request one MCAP file per episode.

Seeds are documented lists: evaluation uses ``eval.seed_offset + k`` for
``k < eval.episodes`` (default 10000–10009), the audit ``audit.seed_offset + k``, tuning
``baseline.tune_seed_offset + k``; they never overlap with the defaults.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from contextlib import ExitStack
from dataclasses import dataclass, field
from functools import cached_property, partial
from pathlib import Path
from typing import Any

import numpy as np

from flockctl.config import Config
from flockctl.config.derived import recording_layout
from flockctl.measure.metrics import EpisodeMetrics, aggregate, paired_difference
from flockctl.measure.stats import Summary
from flockctl.signals import between_steps
from flockctl.sim import N_GAINS, FlockSim, SimParams
from flockctl.trace import StepFrame
from flockctl.types import BoolArray, FloatArray

Controller = Callable[[FlockSim], FloatArray]
"""State of B flocks → gains ``(B, N, 5)`` in gain units."""

Observer = Callable[[FlockSim, BoolArray, Callable[[int], dict[str, float]]], None]
"""Watches an evaluation, told after the reset and after every step: the simulator, which
flocks ran that step as live episodes (``(B,)``; an ended flock is stepped on), and flock b's
latest step metrics (``metrics(b)``). The live view (``flockctl.io.live``) is one."""


def seeds_from(offset: int, count: int) -> list[int]:
    """The documented seed list ``offset, offset + 1, …, offset + count − 1``."""
    return list(range(offset, offset + count))


def eval_seeds(cfg: Config) -> list[int]:
    """Evaluation seeds of ``cfg``: ``eval.seed_offset + k`` for ``k < eval.episodes``."""
    return seeds_from(cfg.eval.seed_offset, cfg.eval.episodes)


def constant(gains: Sequence[float] | FloatArray) -> Controller:
    """Controller that applies one gain vector (5,) to every drone of every flock, every step."""
    g = np.asarray(gains, dtype=np.float64)

    def act(sim: FlockSim) -> FloatArray:
        return np.broadcast_to(g, (sim.batch, sim.n, N_GAINS))

    return act


def per_flock(gains: FloatArray) -> Controller:
    """Controller that applies gain vector ``gains[b]`` (B, 5) to every drone of flock b."""
    g = np.asarray(gains, dtype=np.float64)

    def act(sim: FlockSim) -> FloatArray:
        return np.broadcast_to(g[:, None, :], (sim.batch, sim.n, N_GAINS))

    return act


@dataclass
class EvalResult:
    """Per-episode metric rows, their summaries by metric name, and the MCAP files written.

    ``aggregates`` are computed when first read: the tuner evaluates thousands of episodes
    and reads only their rows, and 30 bootstrap intervals cost more than the episodes.
    """

    rows: list[dict[str, Any]]
    files: list[Path] = field(default_factory=list)

    @cached_property
    def aggregates(self) -> dict[str, Summary]:
        """``Summary`` of every scalar metric over the episodes."""
        return aggregate(self.rows)

    def mean(self, metric: str) -> float:
        """The mean of ``metric`` over the episodes (NaN when it has no value)."""
        m = self.aggregates[metric].mean
        return float("nan") if m is None else m


@dataclass(frozen=True)
class Reference:
    """Constant gains flown on an evaluation's seeds, and the paired difference of returns."""

    gains: tuple[float, ...]
    result: EvalResult
    difference: Summary
    """Per-seed return of the evaluation minus the reference's."""
    source: str = ""
    """Where the gains came from (``baseline.gains``, a tune run's ``best_gains.json``)."""
    law: Mapping[str, Any] | None = None
    """A state-feedback law's parameters (``feedback.json``) when the reference is one;
    ``gains`` are then its constant part."""

    def as_dict(self) -> dict[str, Any]:
        """JSON form, as ``metrics.json`` stores it (the per-episode rows included, so a
        report across runs can pair episodes)."""
        return {
            "gains": list(self.gains),
            "source": self.source,
            **({"law": dict(self.law)} if self.law is not None else {}),
            "aggregates": {k: v.as_dict() for k, v in self.result.aggregates.items()},
            "return_difference": self.difference.as_dict(),
            "episodes": self.result.rows,
        }


def episode_path(folder: Path, seed: int) -> Path:
    """Where the episode of ``seed`` is recorded inside a run's ``episodes/`` folder."""
    return folder / f"seed_{seed:06d}.mcap"


def evaluate(
    cfg: Config,
    controller: Controller,
    seeds: Sequence[int],
    *,
    record_dir: Path | None = None,
    record: int | None = None,
    metadata: Mapping[str, str] | None = None,
    on_episode_end: Callable[[int], None] | None = None,
    observer: Observer | None = None,
) -> EvalResult:
    """Run one episode per seed, all batched, and measure them (docs/model.md §7).

    With ``record_dir``, the episodes of the first ``record`` seeds (default all) are written
    to ``record_dir/seed_NNNNNN.mcap`` (docs/model.md §8) with ``metadata`` plus the seed;
    files are finished even if an error interrupts the run.
    ``on_episode_end(k)`` is called with the number of finished episodes (progress bars);
    ``observer`` after the reset and every step (``Observer``; none: nothing is called).
    """
    sim = FlockSim(SimParams.from_config(cfg), batch=len(seeds))
    sim.reset([np.random.default_rng(s) for s in seeds])
    acc = EpisodeMetrics(sim, cfg)
    acc.start()
    recorded = list(seeds)[: len(seeds) if record is None else record]
    files = [episode_path(record_dir, s) for s in recorded] if record_dir is not None else []
    with ExitStack() as stack:
        writers = []
        if files:
            from flockctl.io import EpisodeWriter  # mcap is only needed when recording
            from flockctl.io.scene import obstacle_entities

            layout, every = recording_layout(cfg.eval, cfg.env.n_drones)

            for b, (path, seed) in enumerate(zip(files, recorded, strict=True)):
                path.parent.mkdir(parents=True, exist_ok=True)
                rows = sim.obstacles[b, : sim.n_obstacles[b]]
                meta = {
                    **(metadata or {}),
                    "seed": str(seed),
                    "obstacles": json.dumps(rows.tolist()),
                }
                writer = EpisodeWriter(
                    path, meta, scene_static=obstacle_entities(rows), layout=layout, every=every
                )
                writers.append(stack.enter_context(writer))
        for b, w in enumerate(writers):
            w.write(StepFrame.from_sim(sim, b, _step_metrics(acc, b)))
        live = np.ones(len(seeds), dtype=np.bool_)
        metrics = partial(_step_metrics, acc)
        if observer is not None:
            observer(sim, live, metrics)
        done = 0
        check = stack.enter_context(between_steps())  # Ctrl-C acts between steps
        while live.any():
            check()
            sim.step(controller(sim))
            acc.update(live)
            ended = live & (sim.terminated | sim.truncated)
            for k in np.flatnonzero(live[: len(writers)]):
                w, t = writers[k], int(sim.t[k])
                if ended[k] or w.wants_frame(t):  # the last step is always a frame
                    w.write(StepFrame.from_sim(sim, int(k), _step_metrics(acc, int(k))))
                else:
                    w.write_motion(t, t * cfg.env.dt, sim.positions[k], sim.landed[k])
            if observer is not None:
                observer(sim, live, metrics)
            for k in np.flatnonzero(ended):
                if k < len(writers):
                    writers[k].close()
                done += 1
                if on_episode_end is not None:
                    on_episode_end(done)
            live &= ~ended
    return EvalResult(rows=acc.rows(seeds), files=files)


def _step_metrics(acc: EpisodeMetrics, b: int) -> dict[str, float]:
    """Flock b's latest step metrics as plain floats (for its MCAP frame)."""
    return {k: float(v[b]) for k, v in acc.last_step.items()}


def reference(
    cfg: Config,
    result: EvalResult,
    gains: Sequence[float],
    source: str = "baseline.gains",
    law: tuple[Controller, Mapping[str, Any]] | None = None,
) -> Reference:
    """Constant ``gains`` — or ``law`` (its controller and parameters), a state-feedback law
    whose constant part is ``gains`` — on the seeds of ``result``, and the paired difference
    of returns (``result`` − reference)."""
    fly = constant(gains) if law is None else law[0]
    ref = evaluate(cfg, fly, [r["seed"] for r in result.rows])
    return Reference(
        tuple(float(g) for g in gains),
        ref,
        paired_difference(result.rows, ref.rows),
        source,
        None if law is None else law[1],
    )
