"""Constant gains (docs/model.md §6): the paper's "no agent" run, and tuned gains read back
from a tune run (its folder made by ``flockctl.preflight.new_run``)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from flockctl.baselines.task import UNSEEN_BY_CONSTANT_GAINS
from flockctl.config import Config, ConfigError, compose_saved
from flockctl.config.schema import gains_problem
from flockctl.measure.evaluation import (
    Controller,
    EvalResult,
    Observer,
    constant,
    eval_seeds,
    evaluate,
)
from flockctl.runs import (
    Run,
    RunError,
    mcap_metadata,
    read_json,
    running,
    save_metrics,
)
from flockctl.sim import N_GAINS


def tuned_gains(path: Path, cfg: Config) -> tuple[tuple[float, ...], str]:
    """The best gains of a tune run folder (or its ``best_gains.json``), and where they came
    from, for ``Reference``; checked as config gains are (five finite numbers, inside
    ``cfg.env.action``'s limits) before anything flies them."""
    file = path / "best_gains.json" if path.is_dir() else path
    data = read_json(file)
    gains = data.get("gains") if isinstance(data, dict) else None
    if not (isinstance(gains, list) and len(gains) == N_GAINS):
        raise RunError(f"{file} holds no gains (a tune run's best_gains.json is needed)")
    problem = gains_problem(gains, cfg.env.action)
    if problem:
        raise RunError(f"{file}: {problem}")
    saved = file.parent / "config.yaml"
    if saved.is_file():
        try:
            tuned_in = world_of(compose_saved(saved)[0])
        except ConfigError as exc:
            raise RunError(f"{saved}: {exc}") from None
    elif isinstance(data.get("world"), dict):  # a best_gains.json away from its run
        tuned_in = data["world"]
    else:
        raise RunError(
            f"{file} does not say which world it was tuned in (no config.yaml beside it, no "
            "'world' in it): give its tune run's folder, or fly the gains as baseline.gains=[…]"
        )
    if (where := world_difference(tuned_in, world_of(cfg))) is not None:
        raise RunError(
            f"{file} was tuned in another world ({where}): tune this one "
            "(flockctl baseline tune with the same overrides) or drop --against"
        )
    return tuple(float(g) for g in gains), str(file)


def world_of(cfg: Config) -> dict[str, Any]:
    """What a constant law's tune depends on, as JSON: ``env`` but what the law does not see,
    ``scenario`` and ``reward``; ``best_gains.json`` carries it, so the file alone still
    names its world."""
    dumped = cfg.model_dump(mode="json")
    for key in UNSEEN_BY_CONSTANT_GAINS:
        dumped["env"].pop(key, None)
    return {section: dumped[section] for section in ("env", "scenario", "reward")}


def world_difference(there: dict[str, Any], here: dict[str, Any]) -> str | None:
    """The first setting where two worlds (``world_of``) differ, as ``key = value there,
    value here``; None for the same world."""
    for section in ("env", "scenario", "reward"):
        found = _first_difference(there.get(section), here[section], section)
        if found is not None:
            return found
    return None


def _first_difference(x: object, y: object, path: str) -> str | None:
    if isinstance(x, dict) and isinstance(y, dict):
        for key in sorted(set(x) | set(y)):
            found = _first_difference(x.get(key), y.get(key), f"{path}.{key}")
            if found is not None:
                return found
        return None
    return None if x == y else f"{path} = {x!r} there, {y!r} here"


def evaluate_gains(
    cfg: Config,
    gains: Sequence[float],
    run: Run,
    on_episode: Callable[[int], None] | None,
    fly: Controller | None = None,
    observer: Observer | None = None,
) -> EvalResult:
    """``gains`` (or the law ``fly``) on the evaluation seeds, episodes recorded in ``run`` if
    the config asks, ``observer`` told of every step (the live view)."""
    record = run.path / "episodes" if cfg.eval.record_mcap else None
    return evaluate(
        cfg,
        constant(gains) if fly is None else fly,
        eval_seeds(cfg),
        record_dir=record,
        record=cfg.eval.record_episodes,
        metadata=mcap_metadata(run, cfg),
        on_episode_end=on_episode,
        observer=observer,
    )


def constant_run(
    cfg: Config,
    run: Path,
    on_episode: Callable[[int], None] | None = None,
    observer: Observer | None = None,
) -> EvalResult:
    """``baseline.gains`` on the evaluation seeds, measured and recorded in ``run``;
    ``observer`` is told of every step (the live view)."""
    with running(run) as handle:
        result = evaluate_gains(cfg, cfg.baseline.gains, handle, on_episode, observer=observer)
        save_metrics(
            handle,
            f"{cfg.experiment}/constant {list(cfg.baseline.gains)}",
            result,
            gains=list(cfg.baseline.gains),
        )
    return result
