"""Baselines: constant gains and the tuned search, through the library and the CLI."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from flockctl.baselines.constant import tuned_gains
from flockctl.baselines.tuner import score, tune
from flockctl.config import load_config
from flockctl.measure.evaluation import seeds_from
from flockctl.runs import RunError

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


OPTIMUM = np.array([3.0, 7.0, 2.0, 0.5, 9.0])


def _quadratic(cand: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A known bowl in the gain box, peak 0 at ``OPTIMUM`` (units of the 20-wide box)."""
    ret = -(((cand - OPTIMUM) / 20.0) ** 2).sum(axis=1) * 1000.0
    return ret, np.ones(len(cand))


def test_cmaes_converges_on_a_known_quadratic_and_restarts_with_the_budget_left() -> None:
    budget = ["baseline.tune_budget=2400", "baseline.tune_population=12"]
    cfg = load_config(None, [*budget, "baseline.tune_tolerance=1e-6", "seed=3"])
    result = tune(cfg, scorer=_quadratic)
    assert result.tuner == "cmaes" and result.converged and result.restarts >= 1
    np.testing.assert_allclose(result.best.gains, OPTIMUM, atol=0.05)
    assert result.history == sorted(result.history)  # best so far never falls
    assert result.gain_over(cfg.baseline.tune_patience) < cfg.baseline.tune_tolerance
    assert result.leaderboard[0].mean_return > -1e-2
    again = tune(cfg, scorer=_quadratic)
    assert again.best.gains == result.best.gains  # seeded


def test_cmaes_stops_once_a_restart_confirms_its_best_and_records_each_run() -> None:
    budget = ["baseline.tune_budget=2400", "baseline.tune_population=12"]
    cfg = load_config(None, [*budget, "baseline.tune_tolerance=1e-6", "seed=3"])
    result = tune(cfg, scorer=_quadratic)
    rounds = len(result.history)
    assert result.converged and rounds < 200  # the budget's 200 rounds were not all needed
    assert [r for _, _, r in result.runs] and sum(r for _, _, r in result.runs) == rounds
    best_run = max(range(len(result.runs)), key=lambda i: result.runs[i][0])
    later = [stopped for _, stopped, _ in result.runs[best_run + 1 :]]
    assert result.runs[best_run][1] and sum(later) == cfg.baseline.tune_confirm == 1
    assert result.spread is not None and result.spread >= 0
    alone = tune(load_config(None, [*budget, "baseline.tune_tolerance=1e-6", "seed=3",
                                    "baseline.tune_confirm=0"]), scorer=_quadratic)  # fmt: skip
    assert alone.converged and len(alone.runs) == 1 and alone.spread is None
    cut = tune(load_config(None, ["baseline.tune_budget=24", "baseline.tune_population=12"]),
               scorer=_quadratic)  # fmt: skip
    assert not cut.converged and len(cut.history) == 2  # the budget ended it


def test_cmaes_converges_on_a_seeded_world_no_lower_than_the_cross_entropy_method() -> None:
    """The tuning seeds make the objective deterministic: CMA-ES stops on its criterion with
    budget left and ends no lower than the cross-entropy search (benchmarks/tuner.py has the
    comparison at scale)."""
    small = ["baseline.tune_population=12", "baseline.tune_seeds=2", "baseline.tune_budget=240"]
    cma = tune(load_config(None, [*small, *WEAK, "baseline.tune_patience=3"]))
    ce = tune(load_config(None, [*small, *WEAK, "baseline.tuner=ce"]))
    assert cma.converged and cma.restarts >= 1
    assert cma.best.mean_return >= ce.best.mean_return - 1.0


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


def test_cli_tune_saves_leaderboard_and_best_gains(cli: Any, runs: Path, tmp_path: Path) -> None:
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
    search = json.loads((run / "search.json").read_text())
    assert search["tuner"] == "cmaes" and search["rounds"] == 2 and len(search["best_so_far"]) == 2
    assert "search: cmaes, 2 rounds, did not converge: raise --budget" in res.out
    # best_gains.json names its world: away from its run it is still checked
    alone = tmp_path / "alone.json"
    shutil.copy(run / "best_gains.json", alone)
    assert tuned_gains(alone, load_config("conf/smoke.yaml"))[0] == tuple(best["gains"])
    with pytest.raises(RunError, match=r"tuned in another world \(scenario.name = 'uniform' there"):
        tuned_gains(alone, load_config("conf/smoke.yaml", ["scenario=crossing"]))
    alone.write_text(json.dumps({"gains": best["gains"]}))
    with pytest.raises(RunError, match="does not say which world it was tuned in"):
        tuned_gains(alone, load_config("conf/smoke.yaml"))


@pytest.mark.slow
def test_default_tune_beats_baseline_gains_under_delivery() -> None:
    """The issue's claim on the default world and budget, on the evaluation seeds."""
    from flockctl.measure.evaluation import constant, eval_seeds, evaluate

    cfg = load_config(None, ["reward=delivery"])
    best = tune(cfg).best
    won = evaluate(cfg, constant(best.gains), eval_seeds(cfg)).aggregates["return"]
    ref = evaluate(cfg, constant(cfg.baseline.gains), eval_seeds(cfg)).aggregates["return"]
    assert won.low is not None and ref.high is not None and won.low > ref.high


def test_a_tune_holds_in_its_world_whatever_the_control_structure() -> None:
    """``eval --against`` compares worlds: env (but control and observation, which constant
    gains do not see), scenario and reward."""
    from flockctl.baselines.constant import world_difference as differ
    from flockctl.baselines.constant import world_of

    def world_difference(a: Any, b: Any) -> str | None:
        return differ(world_of(a), world_of(b))

    base = load_config(None, [])
    assert world_difference(base, load_config(None, ["env.control=shared"])) is None
    assert world_difference(base, load_config(None, ["env.obs.frame=relative"])) is None
    windy = world_difference(base, load_config(None, ["env=windy"]))
    assert windy is not None and windy.startswith("env.")
    assert world_difference(base, load_config(None, ["scenario=crossing"])) == (
        "scenario.name = 'uniform' there, 'crossing' here"
    )
    assert world_difference(base, load_config(None, ["reward=paper"])) is not None


def test_a_large_recording_is_warned_about_before_any_work() -> None:
    """An evaluation that would write hundreds of MB of MCAP says so first, with the setting
    that records less (``budget.recording``); a small one, or one that records nothing, not."""
    from flockctl import budget
    from flockctl.preflight import preflight

    swarm = ["env.n_drones=10000", "env.width=3333", "env.height=3333"]
    big = load_config(None, [*swarm, "eval.record_layout=full"])
    text = budget.recording(big, episodes=2)
    assert text is not None and "2 episode(s) of 10,000 drones" in text and "6.4 GB" in text
    assert "eval.record_episodes=1" in text and "eval.record_layout=swarm" in text
    # the swarm layout (auto above 256 drones): 800 steps of 10^4 drones in <= 100 MB
    auto = load_config(None, swarm)
    assert budget.recording(auto, episodes=2) is None and budget.episode_bytes(auto) <= 100e6
    assert any("MCAP" in w for w in preflight(big, "constant-gains"))
    assert not any("MCAP" in w for w in preflight(big, "tune"))  # a tune records nothing
    off = load_config(None, ["env.n_drones=10000", "eval.record_mcap=false"])
    assert budget.recording(off) is None
    assert budget.recording(load_config(None, [])) is None  # 10 episodes of 9 drones: 29 MB
