"""The state-feedback law: its features on posed drones, the constant law at zero weights,
its tune, its file, the headroom statistic, and the commands that use it."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import SMOKE, fixture_study, not_one_line_errors, only_run, run_json
from reference import make_sim, pose

from flockctl.baselines.feedback import (
    FEATURES,
    Features,
    FeedbackLaw,
    law_gains,
    per_flock_law,
)
from flockctl.baselines.tuner import tune_feedback
from flockctl.cli._report import headroom_line
from flockctl.config import load_config
from flockctl.measure.evaluation import EvalResult, Reference, constant, evaluate
from flockctl.measure.metrics import paired_difference
from flockctl.measure.stats import share_two_way
from flockctl.sim import N_GAINS, FlockSim, SimParams

TINY = [
    "baseline.tune_budget=4",
    "baseline.tune_population=2",
    "baseline.tune_seeds=2",
    "baseline.feedback_budget=4",
    "baseline.feedback_population=2",
]


def test_features_of_posed_drones_by_hand() -> None:
    # Drone 0 at (10, 10) moving (3, 4) with drone 1 five metres away; drone 2 alone.
    sim = make_sim(3)
    p = [[10.0, 10.0], [13.0, 14.0], [80.0, 80.0]]
    g = [[40.0, 50.0], [13.0, 60.0], [80.0, 20.0]]
    pose(sim, p, g, v=[[3.0, 4.0], [0.0, 0.0], [0.0, 0.0]])
    prm = sim.params
    f = Features(prm)(sim.obs[0])
    assert Features(prm).names == FEATURES[:-1]  # no obstacles: no obstacle feature
    r_p, v_ref = prm.env.perception_radius, prm.env.v_max
    assert v_ref is not None
    np.testing.assert_allclose(f[:, 0], [50.0 / prm.h, 46.0 / prm.h, 60.0 / prm.h], rtol=1e-6)
    np.testing.assert_allclose(f[:, 1], [5.0 / v_ref, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(f[:, 2], [0.5, 0.5, 0.0], atol=1e-6)  # one mate of N − 1 = 2
    # |V_S| of a single mate at d is 1/d: spacing d / r_p; 1 with no mate.
    np.testing.assert_allclose(f[:, 3], [5.0 / r_p, 5.0 / r_p, 1.0], rtol=1e-5)


def test_features_read_the_same_in_either_frame_and_without_normalising() -> None:
    p = [[10.0, 10.0], [13.0, 14.0], [80.0, 80.0]]
    g = [[40.0, 50.0], [13.0, 60.0], [80.0, 20.0]]
    got = []
    for env in ({}, {"obs": {"frame": "relative"}}, {"obs": {"normalize": False}}):
        sim = make_sim(3, env=env)
        pose(sim, p, g, v=[[3.0, 4.0], [0.0, 0.0], [1.0, 0.0]])
        got.append(Features(sim.params)(sim.obs[0]))
    np.testing.assert_allclose(got[1], got[0], rtol=1e-5)
    np.testing.assert_allclose(got[2], got[0], rtol=1e-5)


def test_obstacle_worlds_add_the_nearest_obstacle() -> None:
    sim = make_sim(2, scenario={"circles": [[50.0, 50.0, 5.0]]})
    pose(sim, [[50.0, 60.0], [10.0, 10.0]], [[90.0, 90.0], [20.0, 10.0]])
    f = Features(sim.params)(sim.obs[0])
    assert f.shape == (2, 5)
    # 5 m from the circle's edge, over r_o; the far drone sees none in range (1).
    np.testing.assert_allclose(f[:, 4], [5.0 / sim.params.env.obstacle_range, 1.0], rtol=1e-5)


def test_the_law_is_affine_in_box_units_and_clipped_to_the_box() -> None:
    lo, hi = np.zeros(N_GAINS), np.full(N_GAINS, 20.0)
    x = np.zeros((1, N_GAINS * 3))
    x[0, :N_GAINS] = 0.5
    x[0, N_GAINS] = 0.25  # K_a rises with feature 0
    x[0, N_GAINS + 2 * 1 + 1] = -2.0  # K_s falls fast with feature 1: clipped at 0
    feats = np.array([[[1.0, 0.0], [0.0, 1.0]]])
    gains = law_gains(x, feats, lo, hi)
    np.testing.assert_allclose(gains[0, 0], [15.0, 10.0, 10.0, 10.0, 10.0])
    np.testing.assert_allclose(gains[0, 1], [10.0, 0.0, 10.0, 10.0, 10.0])


@pytest.mark.parametrize("frame", ["paper", "relative"])
def test_the_compiled_law_is_the_table_law(frame: str) -> None:
    cfg = load_config(SMOKE, ["scenario=nofly", f"env.obs.frame={frame}"])
    sim = FlockSim(SimParams.from_config(cfg), batch=4)
    sim.reset([np.random.default_rng(s) for s in range(4)])
    for _ in range(30):
        sim.step(np.broadcast_to(np.asarray(cfg.baseline.gains), (4, sim.n, N_GAINS)))
    x = np.random.default_rng(1).normal(0.5, 0.4, (4, N_GAINS * 6))
    lo, hi = sim.params.gain_low, sim.params.gain_high
    expect = law_gains(x, Features(sim.params)(sim.obs), lo, hi)
    np.testing.assert_allclose(per_flock_law(cfg, x)(sim), expect, rtol=1e-9, atol=1e-9)


def test_at_zero_weights_the_law_is_the_constant_law() -> None:
    cfg = load_config(SMOKE, ["scenario=nofly", "env.t_max=80"])
    gains = (6.0, 18.0, 0.5, 0.2, 1.5)
    law = FeedbackLaw.start(cfg, gains)
    a = evaluate(cfg, constant(gains), [3, 4, 5])
    b = evaluate(cfg, law.controller(cfg), [3, 4, 5])
    for ra, rb in zip(a.rows, b.rows, strict=True):
        assert ra["return"] == pytest.approx(rb["return"], abs=1e-9)
    assert law.constant_gains(cfg) == pytest.approx(gains)


def test_the_feedback_tune_finds_a_known_optimum_and_starts_at_the_constant() -> None:
    cfg = load_config(
        None,
        [
            "baseline.feedback_budget=3200",
            "baseline.feedback_population=16",
            "baseline.tune_tolerance=1e-6",
            "seed=1",
        ],
    )
    start = (5.0, 20.0, 1.0, 0.1, 0.25)
    target = FeedbackLaw.start(cfg, start).vector.copy()
    target[:N_GAINS] = [0.3, 0.7, 0.2, 0.4, 0.6]
    target[N_GAINS:] = np.linspace(-0.2, 0.2, target.size - N_GAINS)

    def bowl(laws: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return -((laws - target) ** 2).sum(axis=1) * 100.0, np.ones(len(laws))

    result = tune_feedback(cfg, start, scorer=bowl)
    first = next(c for c in reversed(result.leaderboard) if c.round == 0)
    assert any(
        np.allclose(c.gains, FeedbackLaw.start(cfg, start).vector)
        for c in result.leaderboard
        if c.round == 0
    ), first
    np.testing.assert_allclose(result.best.gains, target, atol=0.02)
    assert result.history == sorted(result.history)


def test_share_of_headroom_by_hand() -> None:
    gained, room = np.array([[1.0, 2.0, 3.0]]), np.array([2.0, 4.0, 6.0])
    assert share_two_way(gained, room) == (0.5, 0.5, 0.5)

    def rows(values: list[float]) -> EvalResult:
        return EvalResult([{"seed": s, "return": v} for s, v in enumerate(values)])

    learned, const, above = rows([-10, -8, -9]), rows([-12, -12, -12]), rows([-8, -8, -8])

    def ref(r: EvalResult) -> Reference:
        return Reference((0.0,) * 5, r, paired_difference(learned.rows, r.rows))

    line = headroom_line(learned, ref(const), ref(above))
    # headroom +4 on every episode; the learner gains 2, 4, 3: 9/12 of it.
    assert "headroom (feedback law − tuned constant): +4 [+4, +4]" in line
    assert "the learner takes 75%" in line
    flat = headroom_line(learned, ref(const), ref(rows([-12, -11, -13])))
    assert "no headroom" in flat


def _tune(cli: Any, *extra: str) -> Path:
    res = cli("baseline", "tune", SMOKE, *TINY, "--law", "feedback", *extra)
    assert res.code == 0, res.output
    assert "feedback − tuned constant, return" in res.out
    assert "search (feedback law): cmaes-feedback, 2 rounds" in res.out
    return Path(res.out.split("run folder: ")[1].split()[0])


def test_tune_law_feedback_writes_both_yardsticks(cli: Any, runs: Path) -> None:
    run = _tune(cli)
    cfg = load_config(SMOKE, TINY)
    law = FeedbackLaw.read(run / "feedback.json", cfg)
    assert law.features == FEATURES[:-1]
    assert (run / "best_gains.json").is_file()  # still a constant tune for --against
    header = (run / "feedback_leaderboard.csv").read_text().splitlines()[0]
    assert header.startswith("round,c.K_a,") and "w.K_d.spacing" in header
    search = json.loads((run / "search.json").read_text())
    assert search["rounds"] == 2 and search["feedback"]["rounds"] == 2
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["label"].endswith("/feedback") and metrics["law"]["law"] == "feedback"
    assert len(list((run / "episodes").glob("*.mcap"))) == 2
    # --start takes the constant from that tune instead of tuning it again
    again = _tune(cli, "--start", str(run))
    assert json.loads((again / "search.json").read_text())["constant_from"].startswith(str(run))
    res = cli("plot", str(again))
    assert res.code == 0, res.output


def test_eval_and_train_against_a_feedback_tune(
    cli: Any, runs: Path, trained: dict[str, Path], tmp_path: Path
) -> None:
    tune = _tune(cli)
    shared = Path(shutil.copytree(trained["shared"], tmp_path / "shared"))
    res = cli("eval", str(shared), "--against", str(tune))
    assert res.code == 0, res.output
    assert "return − feedback law" in res.out and "headroom (feedback law" in res.out
    res = cli("train", SMOKE, *TINY, "agent.init_gains=feedback", "--against", str(tune))
    assert res.code == 0, res.output
    run = only_run(runs, "train")
    fit = run_json(run)["start_fit"]
    assert fit["states"] > 0 and len(fit["rms_gain_error"]) == N_GAINS
    assert "feedback" in json.loads((run / "metrics.json").read_text())


def test_bad_feedback_inputs_are_one_line_and_write_nothing(
    cli: Any, runs: Path, tmp_path: Path, trained: dict[str, Path]
) -> None:
    tune = _tune(cli)
    before = set(runs.iterdir())
    file = tune / "feedback.json"
    good = json.loads(file.read_text())
    bad = {}
    changes: dict[str, dict[str, Any]] = {
        "nan": {"weights": [[float("nan")] * 4] * 5},
        "version": {"version": 99},
        "layout": {"layout": "relative-13"},
        "outside": {"constant": [2.0, 0.5, 0.5, 0.5, 0.5]},
    }
    for name, change in changes.items():
        folder = Path(shutil.copytree(tune, tmp_path / name))
        (folder / "feedback.json").write_text(json.dumps({**good, **change}))
        bad[name] = str(folder)
    shared = str(trained["shared"])
    cases = [
        (["baseline", "tune", SMOKE, "--law", "linear"], "baseline.law"),
        (["baseline", "tune", SMOKE, "--start", str(tune)], "--start serves --law feedback"),
        (
            [
                "baseline",
                "tune",
                SMOKE,
                "scenario=nofly",
                "--law",
                "feedback",
                "--start",
                str(tune),
            ],
            "tuned in another world",
        ),
        (["train", SMOKE, "agent.init_gains=feedback", "--untuned"], "give --against a tune run"),
        (["train", SMOKE, "--untuned", "--against", str(tune)], "drop --against"),
        (
            ["train", SMOKE, "agent.init_gains=feedback", "agent=sac", "--against", str(tune)],
            "squashed actor",
        ),
        (["eval", shared, "--against", bad["nan"]], "must be 4 numbers"),
        (["eval", shared, "--against", bad["version"]], "version 99"),
        (["eval", shared, "--against", bad["layout"]], "this world observes"),
        (["train", SMOKE, "--against", bad["outside"]], "must lie in [0, 1]"),
    ]
    failures = not_one_line_errors(cli, cases)
    assert not failures, failures
    assert set(runs.iterdir()) == before


def _with_yardsticks(
    folder: Path, root: Path, converged: bool, feedback: list[float] | None
) -> None:
    """The fixture study's tune record (``search.json`` beside its gains) and, per trial, the
    feedback law's episodes in ``metrics.json``."""
    (root / "search.json").write_text(json.dumps({"converged": converged, "rounds": 9,
                                                  "runs": [], "restart_spread": None}))  # fmt: skip
    if feedback is None:
        return
    for metrics in folder.glob("trials/*/metrics.json"):
        m = json.loads(metrics.read_text())
        rows = [
            {**r, "return": v} for r, v in zip(m["reference"]["episodes"], feedback, strict=True)
        ]
        m["feedback"] = {"gains": [1, 2, 3, 4, 5], "source": "law", "episodes": rows}
        metrics.write_text(json.dumps(m))


def test_report_between_the_two_yardsticks_by_hand(tmp_path: Path) -> None:
    from flockctl.study.gather import build
    from flockctl.study.output import markdown, rows

    folder = fixture_study(tmp_path)
    _with_yardsticks(folder, tmp_path, True, [-85.0, -95.0, -84.0])
    (cell,) = build([folder]).cells
    # headroom per episode 7, 6, 6 (learned − tuned over seeds × episodes: 22/9)
    assert cell.headroom is not None and cell.headroom.mean == pytest.approx(19 / 3)
    assert cell.share is not None and cell.share[0] == pytest.approx((22 / 9) / (19 / 3))
    assert cell.verdict == "headroom: learner takes 39%" and cell.tune_converged is True
    text = markdown(build([folder]))
    assert "## Between the two yardsticks" in text and "learner takes 39%" in text
    row = rows(build([folder]))[0]
    assert row["verdict"] == cell.verdict and row["tune_converged"] is True


def test_report_names_no_winner_against_an_unconverged_tune(tmp_path: Path) -> None:
    from flockctl.study.gather import NOT_CONVERGED, build
    from flockctl.study.output import markdown

    folder = fixture_study(tmp_path)
    _with_yardsticks(folder, tmp_path, False, None)
    (cell,) = build([folder]).cells
    assert cell.winner == NOT_CONVERGED == cell.verdict
    text = markdown(build([folder]))
    assert "the constant tune did not converge" in text and "Between the two" not in text


def test_a_rounding_difference_is_the_same_law_in_a_report(tmp_path: Path) -> None:
    from flockctl.study.gather import SAME, build

    folder = fixture_study(tmp_path)
    for metrics in folder.glob("trials/*/metrics.json"):
        m = json.loads(metrics.read_text())
        for row, ref in zip(m["episodes"], m["reference"]["episodes"], strict=True):
            row["return"] = ref["return"] + 0.0005  # float32 rounding of the same law
        metrics.write_text(json.dumps(m))
    (cell,) = build([folder]).cells
    assert cell.difference is not None and cell.difference.excludes_zero
    assert cell.winner == SAME


def test_the_n_matrix_carries_the_headroom_at_each_n(cli: Any, runs: Path) -> None:
    """``report --eval-n`` of a cell compared with a feedback law tunes the law again at
    each N (from that N's constant tune) and puts its headroom beside the learner's row."""
    sweep = ["seed=range(2)", "env.control=shared", "baseline.law=feedback"]
    res = cli("sweep", SMOKE, *sweep, *TINY, "train.total_timesteps=2000", "--jobs", "1")
    assert res.code == 0, res.output
    folder = Path(res.out.splitlines()[0].removeprefix("study folder: "))
    res = cli("report", str(folder), "--eval-n", "5", *(f"--eval-set={o}" for o in TINY))
    assert res.code == 0, res.output
    (row,) = json.loads((folder / "report" / "results.json").read_text())["generalisation"]
    assert row["n"] == 5 and row["feedback"]["n"] == 2  # the smoke world's two episodes
    h = row["headroom"]
    assert h["mean"] == pytest.approx(row["feedback"]["mean"] - row["tuned"]["mean"])
    assert row["verdict"] and set(row["contact"]) == {"collisions", "incursions"}
    (tune,) = (folder / "report" / "tunes").glob("*_n5_feedback_*")
    assert (tune / "feedback.json").is_file() and (tune / "best_gains.json").is_file()
    text = (folder / "report" / "report.md").read_text()
    assert "Between the two yardsticks at each N" in text
    header = (folder / "report" / "generalisation.csv").read_text().splitlines()[0]
    assert "headroom_mean" in header and "verdict" in header
    # the report's --eval-set can keep the N matrix to the constant law
    res = cli(
        "report",
        str(folder),
        "--eval-n",
        "5",
        "--out",
        str(folder / "constant"),
        *(f"--eval-set={o}" for o in [*TINY, "baseline.law=constant"]),
    )
    assert res.code == 0, res.output
    (row,) = json.loads((folder / "constant" / "results.json").read_text())["generalisation"]
    assert row["headroom"] is None and row["feedback"] is None


def test_a_learner_above_the_constant_says_so_where_the_headroom_is_not_shown() -> None:
    """No-fly on 10 episodes: the learner +20.9 [+0.5, +59.7] over the constant law, the
    headroom +20.8 [−0.3, +60.4]: the verdict names the win and that no headroom is shown."""
    from flockctl.measure.stats import Summary
    from flockctl.study.gather import between_verdict

    def s(mean: float, low: float, high: float) -> Summary:
        return Summary.from_dict(
            {"mean": mean, "iqm": mean, "std": 1.0, "ci_low": low, "ci_high": high, "n": 10}
        )

    above = s(0.0, -2.1, 1.2)
    assert between_verdict("learned", s(20.8, -0.3, 60.4), above, None, False) == (
        "learned; no headroom shown"
    )
    assert between_verdict("tie", s(0.0, -0.1, 0.1), above, None, False) == "no headroom"
    assert between_verdict("learned", s(6.0, 5.0, 7.0), above, (0.9, 0.7, 1.1), False) == (
        "headroom: learner takes 90%"
    )
