"""flockctl/learn/stopping.py: the plateau rule on synthetic evaluations, and in a real run —
its record in metrics.json and on the CLI, a resumed run keeping its state, bad values."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from conftest import SMOKE, not_one_line_errors, only_run

from flockctl.config import load_config
from flockctl.learn import training
from flockctl.learn.stopping import Stop, gained, plateaued

RISING = [-120.0, -118.0, -115.0, -113.0, -110.0, -108.5, -106.0]
FLAT = [-120.0, -112.0, -110.0, -110.2, -109.9, -110.4, -109.8]
"""Best so far: rising by ≥ 1.5 every evaluation; flat after the third (the best gains 0.1)."""


def test_a_flat_sequence_plateaus_once_patience_evaluations_add_less_than_the_tolerance() -> None:
    # The best is -109.8 after all 7, -110.0 up to the 4th from the end: gained 0.2.
    assert gained(FLAT, 3) == pytest.approx(0.2)
    assert plateaued(FLAT, 3, 0.5)
    first = next(k for k in range(1, len(FLAT) + 1) if plateaued(FLAT[:k], 3, 0.5))
    assert first == 6  # evaluations 3..6 add 0.1 to the best of the first 3 (−110.0 → −109.9)
    assert not plateaued(FLAT, 3, 0.05)  # a tolerance below the rise: still improving


def test_a_rising_sequence_never_plateaus_and_a_short_one_cannot() -> None:
    assert not any(plateaued(RISING[:k], 3, 0.5) for k in range(1, len(RISING) + 1))
    assert gained(RISING[:3], 3) is None and not plateaued(RISING[:3], 3, 1e9)
    assert gained([-5.0, -6.0, -7.0], 2) == 0.0  # worse evaluations: the best did not rise


def test_a_tolerance_of_zero_never_stops_a_run() -> None:
    """The best never falls, so its rise is never below 0: train.plateau_tolerance=0 runs to
    the cap."""
    assert not plateaued([-1.0] * 20, 3, 0.0)


def test_the_record_says_how_a_run_ended() -> None:
    train = load_config(SMOKE, ["train.until=plateau", "train.eval_every=128"]).train
    cap = Stop.of(train, RISING, 6_000_000, "cap")
    assert cap.ended == "cap" and cap.evaluations == 7
    assert "hit the cap train.total_timesteps at 6,000,000" in cap.describe()
    assert "still improving" in cap.describe()
    flat = Stop.of(train, FLAT, 2_500_000, "plateau")
    assert flat.describe().startswith("plateaued at 2,500,000 timesteps")
    assert Stop.read(flat.as_dict(), 0) == flat
    old = Stop.read(None, 1_000)  # metrics.json of a run saved before the rule existed
    assert old.until == "budget" and old.ended == "cap" and old.timesteps == 1_000


PLATEAU = [
    SMOKE,
    "train.progress=false",
    "eval.record_mcap=false",
    "train.eval_every=36",
    "train.checkpoint_every=36",
    "train.eval_episodes=1",
    "env.n_drones=3",
    "train.until=plateau",
]
"""Smoke runs of 3 drones (central control: a timestep is a flock-step, 2 flocks a step),
evaluated every 36 timesteps on one episode."""


@pytest.mark.e2e
def test_a_run_that_plateaus_stops_there_and_says_so(cli: object, runs: Path) -> None:
    """With a tolerance no evaluation can meet, the run stops at its patience-th evaluation
    after step 0's; metrics.json and the CLI line say where, and that it plateaued."""
    res = cli(  # type: ignore[operator]
        "train",
        *PLATEAU,
        "train.total_timesteps=100000",
        "train.plateau_patience=2",
        "train.plateau_tolerance=1e9",
    )
    assert res.code == 0, res.output
    run = only_run(runs)
    stop = json.loads((run / "metrics.json").read_text())["stop"]
    assert stop["ended"] == "plateau" and stop["until"] == "plateau" and stop["evaluations"] == 3
    assert 72 <= stop["timesteps"] < 100_000  # two evaluations after step 0's, far before the cap
    assert f"done: plateaued at {stop['timesteps']:,} timesteps" in res.out


@pytest.mark.e2e
def test_a_run_still_improving_runs_to_the_cap(runs: Path) -> None:
    cfg = load_config(
        PLATEAU[0],
        [*PLATEAU[1:], "train.total_timesteps=144", "train.plateau_tolerance=0"],
    )
    run = training.new_run(cfg, root=runs)
    out = training.start(cfg, run)
    assert out.stop.ended == "cap" and out.stop.timesteps >= 144
    assert json.loads((run / "metrics.json").read_text())["stop"]["ended"] == "cap"


@pytest.mark.e2e
def test_a_resumed_run_keeps_its_plateau_state(runs: Path) -> None:
    """A run resumed under the plateau rule counts the evaluations it made before: with a
    patience of as many evaluations as it has, one more decides, where a fresh count would
    need that many again."""
    cfg = load_config(PLATEAU[0], [*PLATEAU[1:], "train.until=budget", "train.total_timesteps=108"])
    run = training.new_run(cfg, root=runs)
    first = training.start(cfg, run)
    made = len((run / "evals.csv").read_text().splitlines()) - 1
    assert made >= 4, made
    more = [
        "train.until=plateau",
        "train.total_timesteps=100000",
        f"train.plateau_patience={made}",
        "train.plateau_tolerance=1e9",
    ]
    out = training.resume(run, more)
    assert out.stop.ended == "plateau" and out.stop.evaluations == made + 1
    assert first.timesteps < out.stop.timesteps <= first.timesteps + 36


def test_a_done_run_that_plateaued_is_not_resumed_under_the_same_rule(
    cli: object, runs: Path
) -> None:
    cfg = load_config(
        PLATEAU[0],
        [
            *PLATEAU[1:],
            "train.total_timesteps=100000",
            "train.plateau_patience=1",
            "train.plateau_tolerance=1e9",
        ],
    )
    run = training.new_run(cfg, root=runs)
    training.start(cfg, run)
    res = cli("train", "--resume", str(run))  # type: ignore[operator]
    assert res.code == 2 and "it plateaued" in res.err and "train.until=budget" in res.err


def test_bad_plateau_settings_are_one_line_errors_before_any_work(cli: object, runs: Path) -> None:
    cases = [
        (
            ["train", *PLATEAU, "train.plateau_tolerance=-1"],
            "train.plateau_tolerance: must be >= 0",
        ),
        (["train", *PLATEAU, "train.plateau_patience=0"], "train.plateau_patience: must be >= 1"),
        (["train", *PLATEAU, "train.plateau_tolerance=nan"], "train.plateau_tolerance"),
        (
            ["train", *PLATEAU, "train.until=forever"],
            "train.until: expected one of: budget, plateau",
        ),
        (
            ["train", *PLATEAU, "train.total_timesteps=20"],
            "train.total_timesteps: 20 is below one periodic evaluation",
        ),
    ]
    assert not_one_line_errors(cli, cases) == []
    assert not list(runs.iterdir())


def test_evaluations_inside_the_critic_warmup_count_as_the_start() -> None:
    from flockctl.config.schema import TrainConfig
    from flockctl.learn.stopping import stops

    rule = {"until": "plateau", "plateau_patience": 3, "plateau_tolerance": 0.5}
    flat = [-100.0, -100.0, -100.0, -100.0]  # step 0, 500k, 1M, 1.5M
    assert stops(TrainConfig(**rule, eval_every=500_000), flat)
    held = TrainConfig(**rule, eval_every=500_000, critic_warmup=1_000_000)
    assert not stops(held, flat)  # 0, 500k and 1M judged one actor: one evaluation
    assert stops(held, [*flat, -100.0, -100.0])  # three evaluations after the warm-up
