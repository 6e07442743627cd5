"""A trained policy evaluated from its run folder: what ``flockctl eval`` does, as a library.

``evaluate_run(run, overrides)`` loads the run's config (``overrides`` applied, group swaps
included), builds the policy and loads a checkpoint (``best``, ``final`` or a file; one trained
for another layout is refused), evaluates it on the evaluation seeds beside constant gains on
the same seeds, and writes ``evals/<stamp>/metrics.json`` and ``episodes/*.mcap`` in the run.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import torch
from stable_baselines3.common.base_class import BaseAlgorithm

from flockctl import budget
from flockctl.baselines.constant import tuned_gains
from flockctl.baselines.feedback import feedback_reference, tuned_law
from flockctl.config import Config
from flockctl.envs.vec import make_vec_env
from flockctl.learn.agents import build_model, controller
from flockctl.learn.checkpoint import fit_observation, load_weights
from flockctl.measure.evaluation import EvalResult, Reference, eval_seeds, evaluate, reference
from flockctl.runs import (
    Run,
    RunError,
    Status,
    latest_run,
    make_folder,
    mcap_metadata,
    save_metrics,
    stamp,
)

if TYPE_CHECKING:
    from flockctl.io.live import LiveView


@dataclass(frozen=True)
class RunEvaluation:
    """One evaluation of a run's policy, and where it was written."""

    run: Path
    status: Status
    """The run's status when it was evaluated (``stale``: its process died mid-training)."""
    checkpoint: Path
    config: Config
    deterministic: bool
    result: EvalResult
    reference: Reference
    folder: Path
    """``evals/<stamp>/`` of the run: ``metrics.json``, ``episodes/``."""
    other: EvalResult
    """The same policy the other way, on the same seeds: sampled beside the mean action (or
    the mean beside sampled), so the law training flew is seen beside the one judged."""
    feedback: Reference | None = None
    """The feedback law of ``against`` on the same seeds, when that tune has one."""
    baseline: Reference | None = None
    """``baseline.gains`` on the same seeds, when the comparison is with a tune."""


def default_against(run: Run, cfg: Config, on_tune: Callable[[Path], None] | None = None) -> Path:
    """What ``eval`` compares a run with when not told: the tune it was trained against (its
    ``run.json``), while that still fits the world ``cfg`` flies, else the cached tune of the
    task (``task_tune``; ``on_tune`` is told before one is made)."""
    recorded = run.info.against
    if recorded is not None and recorded.exists():
        try:
            tuned_gains(recorded, cfg)
            return recorded
        except RunError:
            pass  # flown in another world than it was trained against
    return task_tune(cfg, on_tune)


def task_tune(cfg: Config, on_tune: Callable[[Path], None] | None = None) -> Path:
    """The cached tune of ``cfg``'s task: its feedback tune where one is cached or
    ``agent.init_gains=feedback`` needs one, else its constant tune (made now if missing)."""
    from flockctl.baselines.task import cache_folder, cached_tune

    feedback = (
        cfg.agent.init_gains == "feedback"
        or (cache_folder(cfg, "feedback") / "feedback.json").is_file()
    )
    return cached_tune(cfg, "feedback" if feedback else "constant", on_start=on_tune)


def load_policy(cfg: Config, path: Path) -> tuple[Config, BaseAlgorithm]:
    """The policy of checkpoint ``path`` as ``cfg`` flies it: ``cfg`` with the observation
    fitted to the checkpoint (``fit_observation``), and the model with its weights loaded
    (``load_weights`` refuses another layout in one line). ``eval`` and the report's other N
    both fly a policy through this."""
    cfg = fit_observation(cfg, path)
    model = build_model(cfg, make_vec_env(cfg, n_flocks=1))
    load_weights(model, path, cfg)
    return cfg, model


def checkpoint_path(run: Path, which: str) -> Path:
    """``best`` → ``run/best.zip``, ``final`` → ``run/final.zip``, else the path given."""
    return {"best": run / "best.zip", "final": run / "final.zip"}.get(which, Path(which))


def evaluate_run(
    run: Path | None = None,
    overrides: Sequence[str] = (),
    checkpoint: str = "best",
    deterministic: bool | None = None,
    on_start: Callable[[int], None] | None = None,
    on_episode: Callable[[int], None] | None = None,
    against: Path | None = None,
    on_warning: Callable[[str], None] | None = None,
    tuned: bool = False,
    on_tune: Callable[[Path], None] | None = None,
    live: LiveView | None = None,
) -> RunEvaluation:
    """Evaluate a training run's policy (default the newest training run) beside
    ``baseline.gains`` — or a tune run's best gains, ``against`` (its folder or
    ``best_gains.json``); with ``tuned`` and no ``against``, ``default_against``'s, once every
    other check passed — on the same seeds; ``deterministic`` None takes
    ``eval.deterministic``.

    ``on_start(episodes)`` is called once every check passed, ``on_episode(k)`` with the
    number of finished episodes, ``on_warning(text)`` before any work with what it will cost
    (a large recording, ``budget.recording``). ``live`` shows the policy's episodes as they
    are flown (not the yardsticks'), its flock checked against ``eval.episodes`` first.
    """
    run = latest_run(kinds=("train",)) if run is None else run
    handle = Run.open(run, kind="train")
    cfg = handle.config(overrides)
    mean_action = cfg.eval.deterministic if deterministic is None else deterministic
    # another world's tune is refused before any work
    given = tuned_gains(against, cfg) if against is not None else None
    path = checkpoint_path(run, checkpoint)
    cfg, model = load_policy(cfg, path)
    if against is not None:
        tuned_law(against, cfg)  # its layout and numbers checked before any work
    if live is not None:
        live.check({"eval.episodes": cfg.eval.episodes})
    if against is None and tuned:  # every check passed: the tune may take a while
        against = default_against(handle, cfg, on_tune)
    if given is None and against is not None:
        given = tuned_gains(against, cfg)
    gains, source = given or (cfg.baseline.gains, "baseline.gains")
    large = budget.recording(cfg)
    if large and on_warning is not None:
        on_warning(large)
    observer = live.watch(cfg) if live is not None else None
    if live is not None:
        live.wait_for_viewer()  # before the folder: a Ctrl-C while waiting leaves nothing
    folder = make_folder(run / "evals", stamp())
    if on_start is not None:
        on_start(cfg.eval.episodes)
    record = folder / "episodes" if cfg.eval.record_mcap else None
    torch.manual_seed(cfg.eval.seed_offset)  # sampled actions: the same draws every time
    result = evaluate(
        cfg,
        controller(model, cfg, mean_action),
        eval_seeds(cfg),
        record_dir=record,
        record=cfg.eval.record_episodes,
        metadata=mcap_metadata(handle, cfg),
        on_episode_end=on_episode,
        observer=observer,
    )
    ref = reference(cfg, result, gains, source)
    above = feedback_reference(cfg, result, against)
    base = reference(cfg, result, cfg.baseline.gains) if against is not None else None
    torch.manual_seed(cfg.eval.seed_offset)
    other = evaluate(cfg, controller(model, cfg, not mean_action), eval_seeds(cfg))
    save_metrics(
        handle,
        f"{cfg.experiment}/{cfg.agent.algo} {path.name}",
        result,
        folder=folder,
        checkpoint=str(path),
        deterministic=mean_action,
        overrides=list(overrides),
        reference=ref.as_dict(),
        **({"feedback": above.as_dict()} if above is not None else {}),
        **({"baseline_reference": base.as_dict()} if base is not None else {}),
        other={
            "deterministic": not mean_action,
            "aggregates": {k: v.as_dict() for k, v in other.aggregates.items()},
            "episodes": other.rows,
        },
    )
    return RunEvaluation(
        run, handle.status, path, cfg, mean_action, result, ref, folder, other, above, base
    )
