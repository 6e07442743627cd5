"""Baselines: constant gains and the tuned search, through the library and the CLI."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from flockctl.baselines.tuner import score, tune
from flockctl.config import load_config
from flockctl.measure.evaluation import seeds_from

SMALL_TUNE = ["baseline.tune_budget=24", "baseline.tune_population=12", "baseline.tune_seeds=2"]
WEAK = ["baseline.gains=[1,20,1,0.1,0.25]", "env.t_max=300"]
"""A world where baseline.gains are poor (K_a = 1: slow), so a search has room to improve."""


def test_tune_finds_better_gains_than_a_poor_baseline() -> None:
    cfg = load_config(None, [*SMALL_TUNE, *WEAK])
    result = tune(cfg)
    assert len(result.leaderboard) == 24
    seeds = seeds_from(cfg.baseline.tune_seed_offset, cfg.baseline.tune_seeds)
    ref, _ = score(cfg, np.array([cfg.baseline.gains]), seeds)
    assert result.best.mean_return > ref[0] + 100  # measured: −477 against −630
    again, _ = score(cfg, np.array([result.best.gains]), seeds)
    assert again[0] == pytest.approx(result.best.mean_return)  # the board is reproducible
    returns = [c.mean_return for c in result.leaderboard]
    assert returns == sorted(returns, reverse=True)
    lo, hi = np.array(cfg.env.action.low), np.array(cfg.env.action.high)
    assert all(
        (lo <= c.gains).all() and (np.array(c.gains) <= hi).all() for c in result.leaderboard
    )


def test_round_one_holds_the_baseline_so_tune_never_loses_on_its_seeds() -> None:
    cfg = load_config(None, SMALL_TUNE)
    result = tune(cfg)
    first = [c for c in result.leaderboard if c.round == 0]
    assert tuple(cfg.baseline.gains) in [c.gains for c in first]


def test_cli_constant_gains_writes_a_run_folder(cli: Any, runs: Path) -> None:
    args = [
        "baseline",
        "constant-gains",
        "conf/smoke.yaml",
        "--episodes",
        "2",
        "--gains",
        "5,20,1,0.1,0.25",
        "eval.record_mcap=false",
    ]
    res = cli(*args)
    assert res.code == 0, res.output
    (run,) = runs.iterdir()
    info = json.loads((run / "run.json").read_text())
    assert info["kind"] == "constant-gains" and info["status"] == "done"
    assert "eval.episodes=2" in info["overrides"] and info["versions"]["numpy"]
    metrics = json.loads((run / "metrics.json").read_text())
    assert len(metrics["episodes"]) == 2 and metrics["ci"].startswith("percentile bootstrap")
    assert load_config(run / "config.yaml").eval.episodes == 2  # the folder describes itself
    assert "return" in res.output and str(run) in res.output


def test_cli_rejects_bad_gains_before_any_work(cli: Any, runs: Path) -> None:
    res = cli("baseline", "constant-gains", "--gains", "5,20,1")
    assert res.code == 2
    assert "baseline.gains" in res.output
    assert not list(runs.iterdir())  # no run folder for a config that does not validate


def test_cli_tune_saves_leaderboard_and_best_gains(cli: Any, runs: Path) -> None:
    args = [
        "baseline",
        "tune",
        "conf/smoke.yaml",
        *SMALL_TUNE,
        "--episodes",
        "2",
        "eval.record_mcap=false",
    ]
    res = cli(*args)
    assert res.code == 0, res.output
    (run,) = runs.iterdir()
    best = json.loads((run / "best_gains.json").read_text())
    assert len(best["gains"]) == 5
    board = (run / "leaderboard.csv").read_text().splitlines()
    assert board[0].startswith("round,K_a,K_s,K_al,K_c,K_d") and len(board) == 25
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["reference"]["gains"] == [5.0, 20.0, 1.0, 0.1, 0.25]


@pytest.mark.slow
def test_default_tune_beats_baseline_gains_under_delivery() -> None:
    """The issue's claim on the default world and budget, on the evaluation seeds."""
    from flockctl.measure.evaluation import constant, eval_seeds, evaluate

    cfg = load_config(None, ["reward=delivery"])
    best = tune(cfg).best
    won = evaluate(cfg, constant(best.gains), eval_seeds(cfg)).aggregates["return"]
    ref = evaluate(cfg, constant(cfg.baseline.gains), eval_seeds(cfg)).aggregates["return"]
    assert won.low is not None and ref.high is not None and won.low > ref.high
