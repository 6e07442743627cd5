"""flockctl/study: the sweep grammar, study folders, both engines, faults, resume, reports.

Ray runs for real: the ray engine starts a local Ray instance (2 CPUs) for its test.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from conftest import CONF, LEARNED, SMOKE, TUNED, fixture_study, run_json, spawn, wait_for

from flockctl.config import ConfigError, load_config
from flockctl.learn import training
from flockctl.learn.checkpoint import checkpoints
from flockctl.measure.stats import two_way
from flockctl.plots.study import study_figures
from flockctl.study import engines, plan
from flockctl.study.gather import build
from flockctl.study.grid import axes, cell_name, expand
from flockctl.study.output import markdown, rows, write
from flockctl.study.sweep import sweep

STUDY_SMOKE = str(CONF / "study" / "smoke.yaml")

# --- the grammar --------------------------------------------------------------------------


def test_the_grid_is_the_cartesian_product_in_hydra_order() -> None:
    points = expand(
        ["seed=range(2)", "env.n_drones=9,25", "scenario=uniform,crossing", "reward=paper"]
    )
    assert len(points) == 8
    assert points[0].overrides == ("seed=0", "env.n_drones=9", "scenario=uniform", "reward=paper")
    assert points[1].overrides[2] == "scenario=crossing"  # the last swept key varies fastest
    cells = {p.cell for p in points}
    assert len(cells) == 4 and ("env.n_drones=25", "scenario=crossing") in cells
    assert {p.seed for p in points} == {"0", "1"}
    assert all("reward=paper" not in p.cell for p in points)  # not swept: not a cell key


@pytest.mark.parametrize(
    ("raw", "values"),
    [
        ("seed=range(3)", ("0", "1", "2")),
        ("seed=range(1,7,3)", ("1", "4")),
        ("x=choice(a,b)", ("a", "b")),
        ("x=1,2,3", ("1", "2", "3")),
        ("x=[1,2]", ("[1,2]",)),  # a list value, not a sweep
        ("env.v_max=null", ("null",)),
    ],
)
def test_sweep_forms(raw: str, values: tuple[str, ...]) -> None:
    (axis,) = axes([raw])
    assert axis.values == values


def test_a_later_override_of_a_key_replaces_an_earlier_one() -> None:
    (axis,) = axes(["seed=range(5)", "seed=0,1"])
    assert axis.values == ("0", "1")
    assert cell_name(()) == "all"


@pytest.mark.parametrize(
    ("raw", "fragment"),
    [
        ("x=interval(0,1)", "cannot sweep"),
        ("x=range(3", "malformed sweep override"),
        ("x=glob(*)", "cannot sweep"),
    ],
)
def test_bad_sweeps_are_one_line(raw: str, fragment: str) -> None:
    with pytest.raises(ConfigError, match=fragment) as info:
        axes([raw])
    assert "\n" not in str(info.value)


def test_train_refuses_a_sweep_with_a_hint(cli: Any, runs: Path) -> None:
    res = cli("train", SMOKE, "seed=0,1,2")
    assert res.code == 2 and "run it with flockctl sweep" in res.err


# --- study folders ----------------------------------------------------------------------------


def test_a_study_is_written_before_any_trial_and_a_bad_grid_leaves_nothing(runs: Path) -> None:
    study = plan.create(STUDY_SMOKE, ["scenario=uniform,crossing"], root=runs)
    data = json.loads((study.path / "study.json").read_text())
    assert data["grid"] == {"seed": ["0", "1"], "scenario": ["uniform", "crossing"]}
    assert [t["status"] for t in data["trials"]] == ["pending"] * 4
    assert {c["name"] for c in data["cells"]} == {"scenario=uniform", "scenario=crossing"}
    for t in data["trials"]:
        assert set(t) == {"id", "overrides", "cell", "run", "status", "seconds", "error"}
        assert run_json(study.path / t["run"])["kind"] == "train"
    with pytest.raises(ConfigError, match=r"env\.n_drones"):
        plan.create(STUDY_SMOKE, ["env.n_drones=3,-1"], root=runs / "bad")
    assert not (runs / "bad").exists()


def test_the_study_records_the_overrides_in_force(runs: Path) -> None:
    """A key the experiment file sweeps, given one value on the command line, is that value
    in the study's record, as in its trials: not the file's sweep beside it."""
    study = plan.create(STUDY_SMOKE, ["seed=1", "scenario=crossing"], root=runs)
    data = json.loads((study.path / "study.json").read_text())
    assert data["grid"] == {}
    assert sorted(data["base"]) == ["scenario=crossing", "seed=1"]
    assert [sorted(t["overrides"]) for t in data["trials"]] == [["scenario=crossing", "seed=1"]]


@pytest.mark.e2e
def test_a_study_on_ray_gives_the_numbers_of_a_run_trained_here(cli: Any, runs: Path) -> None:
    """Two trials on a real local Ray instance, done and paired with the cell's tuned gains;
    seed 0's episodes are those of the same config trained in this process against (and so
    started at) that tune. ``test_local_and_ray_give_the_same_numbers`` (slow) runs both
    engines."""
    res = cli("sweep", SMOKE, "seed=range(2)", "--jobs", "2", "--engine", "ray")
    assert res.code == 0, res.output
    folder = Path(res.out.splitlines()[0].removeprefix("study folder: "))
    study = plan.Study.load(folder)
    assert [t.status for t in study.trials] == ["done", "done"] and study.engine == "ray"
    first = json.loads((folder / study.trials[0].run / "metrics.json").read_text())
    assert first["reference"]["source"].endswith("best_gains.json")
    assert [r["seed"] for r in first["reference"]["episodes"]] == [
        r["seed"] for r in first["episodes"]
    ]
    cfg = load_config(SMOKE, ["train.progress=false", "eval.record_mcap=false"])
    run = training.new_run(cfg, root=runs / "here")
    tune = folder / study.cells[0].tune
    here = training.start(cfg, run, against=tune)
    assert first["episodes"] == here.final.rows


@pytest.mark.e2e
@pytest.mark.slow  # a minute: a sweep on each engine
def test_local_and_ray_give_the_same_numbers(cli: Any, runs: Path) -> None:
    """The issue's done-means: two done trials on each engine, identical metrics."""
    finals = {}
    for engine in ("local", "ray"):
        res = cli("sweep", SMOKE, "seed=range(2)", "--jobs", "2", "--engine", engine)
        assert res.code == 0, res.output
        folder = Path(res.out.splitlines()[0].removeprefix("study folder: "))
        study = plan.Study.load(folder)
        assert [t.status for t in study.trials] == ["done", "done"] and study.engine == engine
        finals[engine] = [
            json.loads((folder / t.run / "metrics.json").read_text()) for t in study.trials
        ]
        for m in finals[engine]:  # paired with the cell's tuned gains, on the same seeds
            assert m["reference"]["source"].endswith("best_gains.json")
            assert [r["seed"] for r in m["reference"]["episodes"]] == [
                r["seed"] for r in m["episodes"]
            ]
        res = cli("report", str(folder))
        assert res.code == 0, res.output
        with (folder / "report" / "results.csv").open() as f:
            assert len(list(csv.DictReader(f))) == 1  # one cell row
        assert (folder / "report" / "report.md").is_file()
    assert [m["episodes"] for m in finals["local"]] == [m["episodes"] for m in finals["ray"]]


def test_a_failing_trial_is_marked_and_the_others_go_on(runs: Path) -> None:
    study = plan.create(STUDY_SMOKE, [], root=runs)
    broken = study.path / study.trials[1].run / "config.yaml"
    broken.write_text("env:\n  n_drones: -4\n")  # the worker cannot even compose it
    study = engines.run(study, engines.LocalEngine(2))
    first, second = study.trials
    assert first.status == "done" and second.status == "failed"
    assert second.error is not None and "env.n_drones" in second.error
    saved = json.loads((study.path / "study.json").read_text())
    assert [t["status"] for t in saved["trials"]] == ["done", "failed"]


def test_a_resume_can_run_only_the_cells_it_names(runs: Path) -> None:
    study = plan.create(STUDY_SMOKE, ["seed=0", "scenario=uniform,crossing"], root=runs)
    study = sweep(None, resume=study.path, cells=["scenario=crossing"], jobs=1)
    status = {t.cell: t.status for t in study.trials}
    assert status == {"scenario=uniform": "pending", "scenario=crossing": "done"}
    assert {c.name: c.status for c in study.cells}["scenario=uniform"] == "pending"
    counts = plan.summary(study)  # of the cell it ran: the other's pending trial is not counted
    assert counts["done"] == 1 and counts["pending"] == 0


LONG = [
    "train.total_timesteps=400000",
    "train.checkpoint_every=512",
    "train.eval_every=100000",
    "train.keep_checkpoints=50",
]


def _first_checkpoints(folder: Path, proc: Any, n: int) -> None:
    def ready() -> bool:
        trials = sorted((folder / "trials").iterdir()) if (folder / "trials").is_dir() else []
        return len(trials) == n and all(checkpoints(t / "checkpoints") for t in trials)

    wait_for(ready, proc, timeout=180)


@pytest.mark.e2e
@pytest.mark.slow  # a minute; a killed run's resume is in the default suite (test_training)
@pytest.mark.parametrize("how", ["SIGKILL"])  # SIGINT: the Ctrl-C test below resumes too
def test_a_stopped_sweep_resumes_from_its_checkpoints(tmp_path: Path, how: str) -> None:
    proc = spawn(["sweep", STUDY_SMOKE, *LONG, "--jobs", "2"], tmp_path, start_new_session=True)
    folder = wait_for(lambda: next(iter(tmp_path.glob("*_sweep/study.json")), None), proc).parent
    _first_checkpoints(folder, proc, 2)
    os.kill(proc.pid, signal.SIGKILL if how == "SIGKILL" else signal.SIGINT)
    out, _ = proc.communicate(timeout=180)
    study = plan.Study.load(folder)
    study.refresh()
    trials = [study.path / t.run for t in study.trials]
    if how == "SIGINT":
        assert proc.returncode == 130, out
        assert "flockctl sweep --resume" in out
    # A killed sweep's workers are stopped by the kernel (SIGTERM): they checkpoint too.
    wait_for(
        lambda: all(run_json(t)["status"] in ("interrupted", "stale") for t in trials), timeout=120
    )
    saved = {t: max(s for s, _ in checkpoints(t / "checkpoints")) for t in trials}
    resumed = spawn(
        [
            "sweep",
            "--resume",
            str(folder),
            "--jobs",
            "2",
            f"train.total_timesteps={max(saved.values()) + 1024}",
        ],
        tmp_path,
    )
    out, _ = resumed.communicate(timeout=600)
    assert resumed.returncode == 0, out
    study = plan.Study.load(folder)
    assert [t.status for t in study.trials] == ["done", "done"]
    for t in trials:
        info = run_json(t)
        assert info["resumes"][0]["from"] == saved[t]  # nothing lost before the checkpoint
        with (t / "logs" / "progress.csv").open() as f:
            steps = [float(r["time/total_timesteps"]) for r in csv.DictReader(f)]
        assert steps == sorted(steps) and len(steps) == len(set(steps))


@pytest.mark.e2e
@pytest.mark.parametrize(
    "presses",
    [pytest.param(1, marks=pytest.mark.slow), 2],  # one press resumes too: 45 s
)
def test_ctrl_c_starts_no_queued_trial_and_a_second_stops_at_once(
    tmp_path: Path, presses: int
) -> None:
    proc = spawn(
        ["sweep", STUDY_SMOKE, "seed=range(4)", *LONG, "--jobs", "1"],
        tmp_path,
        start_new_session=True,
    )
    folder = wait_for(lambda: next(iter(tmp_path.glob("*_sweep/study.json")), None), proc).parent
    first = folder / "trials" / "000_all_s0"
    wait_for(lambda: checkpoints(first / "checkpoints"), proc, timeout=180)
    t0 = time.monotonic()
    for _ in range(presses):
        os.kill(proc.pid, signal.SIGINT)
        time.sleep(0.05)
    out, _ = proc.communicate(timeout=120)
    took = time.monotonic() - t0
    assert proc.returncode == 130, out
    assert "flockctl sweep --resume" in out
    assert took < 60, f"{took:.0f} s to stop"
    study = plan.Study.load(folder)
    later = [study.path / t.run for t in study.trials[1:]]
    assert [run_json(t)["status"] for t in later] == ["pending"] * 3  # none started
    assert not any((t / "checkpoints").is_dir() and checkpoints(t / "checkpoints") for t in later)
    assert [t.status for t in study.trials[1:]] == ["pending"] * 3
    stopped = ("interrupted",) if presses == 1 else ("interrupted", "stale")
    assert study.trials[0].status in stopped
    if presses == 2:
        return
    # What was stopped resumes from its checkpoint; what never started runs from 0.
    saved = max(s for s, _ in checkpoints(first / "checkpoints"))
    resumed = spawn(
        ["sweep", "--resume", str(folder), "--jobs", "2", f"train.total_timesteps={saved + 1024}"],
        tmp_path,
    )
    out, _ = resumed.communicate(timeout=600)
    assert resumed.returncode == 0, out
    assert [t.status for t in plan.Study.load(folder).trials] == ["done"] * 4
    assert run_json(first)["resumes"][0]["from"] == saved
    with (first / "logs" / "progress.csv").open() as f:
        steps = [float(r["time/total_timesteps"]) for r in csv.DictReader(f)]
    assert steps == sorted(steps) and len(steps) == len(set(steps))


# --- the report, checked by hand -----------------------------------------------------------


def test_report_matches_a_hand_computation(tmp_path: Path) -> None:
    folder = fixture_study(tmp_path)
    report = build([folder])
    (cell,) = report.cells
    learned, tuned = np.array(LEARNED), np.array(TUNED)
    assert cell.learned["return"].mean == pytest.approx(learned.mean())  # −91.888…
    middle = np.sort(learned.ravel())[2:7]  # IQM of 9 values: drop 2 each side
    assert cell.learned["return"].iqm == pytest.approx(middle.mean())
    assert cell.tuned["return"].mean == pytest.approx(tuned.mean())  # −94.333…
    diff = learned - tuned
    assert cell.difference is not None and cell.difference.mean == pytest.approx(diff.mean())
    assert (cell.difference.low, cell.difference.high) == pytest.approx(two_way(diff))
    wins = (learned > tuned).mean()  # 6 of 9 paired episodes: 0.667
    assert cell.improvement is not None and cell.improvement.mean == pytest.approx(wins)
    assert 0.0 <= cell.improvement.low <= cell.improvement.high <= 1.0  # type: ignore[operator]
    assert (
        cell.learned["arrival_fraction"].mean == 1.0 and cell.tuned["arrival_fraction"].mean == 0.5
    )
    # +2.44 on average, but seed 2 loses on episode 1 by 19: the interval includes 0.
    assert cell.difference.low < 0 < cell.difference.high  # type: ignore[operator]
    assert cell.winner == "tie"
    # The aim: ≥ 10 % of the tuned return on every seed; seed 1 gains +1.33 on −94.33.
    assert cell.aim() == "no: +1.4 % on seed 1"
    (row,) = rows(report)
    assert row["cell"] == "all" and row["seeds"] == 3 and row["winner"] == "tie"
    assert row["meets_aim"] == cell.aim()
    text = markdown(report)
    assert "| all | 3 |" in text and "tie" in text and "no: +1.4 % on seed 1" in text
    written = write(report, tmp_path / "out") + study_figures(report, tmp_path / "out")
    assert {p.name for p in written} >= {
        "report.md",
        "results.csv",
        "results.json",
        "curves.png",
        "differences.png",
    }


def test_the_report_says_how_many_trials_plateaued_and_marks_a_budget_bound_cell(
    tmp_path: Path,
) -> None:
    """A cell with a trial that ran to the cap is marked: its verdict may move with budget;
    a run that recorded nothing ran its budget, so it counts at the cap."""
    report = build([fixture_study(tmp_path / "a", ["plateau", "cap", None])])
    (cell,) = report.cells
    assert cell.at_cap == 2
    (row,) = rows(report)
    assert row["plateaued"] == 1 and row["at_cap"] == 2
    text = markdown(report)
    assert "| 1 plateaued, 2 at the cap |" in text
    assert "tie (interval includes 0) (budget-bound: 2 of 3 trials at the cap" in text
    flat = markdown(build([fixture_study(tmp_path / "b", ["plateau"] * 3)]))
    assert "| 3 plateaued |" in flat and "budget-bound" not in flat


def test_a_cell_meets_the_aim_only_on_every_seed_with_arrival(tmp_path: Path) -> None:
    """Every learned episode at −70 against the tuned −94.33: +25.8 % on every seed, the aim
    is met; one seed's arrival edited to 0.9 in every episode breaks it, naming that seed."""
    folder = fixture_study(tmp_path)
    for trial in sorted((folder / "trials").iterdir()):
        m = json.loads((trial / "metrics.json").read_text())
        for e in m["episodes"]:
            e["return"] = -70.0
        (trial / "metrics.json").write_text(json.dumps(m))
    (cell,) = build([folder]).cells
    assert cell.aim() == "yes"
    metrics = folder / "trials" / "002_all_s2" / "metrics.json"
    m = json.loads(metrics.read_text())
    for e in m["episodes"]:
        e["arrival_fraction"] = 0.9
    metrics.write_text(json.dumps(m))
    (cell,) = build([folder]).cells
    assert cell.aim() == "no: arrival 0.90 on seed 2"


def test_the_tail_beside_the_mean(tmp_path: Path) -> None:
    """Median and IQM of the paired differences, and the stranded episodes per side, by hand:
    the fixture's tuned side strands a drone in all 3 of its episodes (arrival 0.5), the
    learned side in one of its 9 once one is edited to arrive at 0.9."""
    folder = fixture_study(tmp_path)
    metrics = folder / "trials" / "001_all_s1" / "metrics.json"
    m = json.loads(metrics.read_text())
    m["episodes"][2]["arrival_fraction"] = 0.9
    metrics.write_text(json.dumps(m))
    (cell,) = build([folder]).cells
    diff = np.sort((np.array(LEARNED) - np.array(TUNED)).ravel())
    assert cell.median_difference == pytest.approx(np.median(diff))  # +2.0
    assert cell.difference is not None and cell.difference.iqm == pytest.approx(diff[2:7].mean())
    assert cell.stranded == {"learned": (1, 9), "tuned": (3, 3)}
    (row,) = rows(build([folder]))
    assert row["learned_stranded_episodes"] == 1 and row["tuned_episodes"] == 3
    text = markdown(build([folder]))
    assert "| all | +2.44 | +2.00 |" in text and "1 / 9 (11 %) | 3 / 3 (100 %) |" in text
    assert "with probability 14%" in text  # 1 − 0.95³: three episodes per seed


def test_a_clear_winner_is_named(tmp_path: Path) -> None:
    folder = fixture_study(tmp_path)
    for t in (folder / "trials").iterdir():  # every learned episode 10 better than tuned
        m = json.loads((t / "metrics.json").read_text())
        for e, r in zip(m["episodes"], m["reference"]["episodes"], strict=True):
            e["return"] = r["return"] + 10.0
        (t / "metrics.json").write_text(json.dumps(m))
    (cell,) = build([folder]).cells
    assert cell.winner == "learned" and cell.difference is not None
    assert cell.difference.low == pytest.approx(10.0) and cell.improvement.mean == 1.0  # type: ignore[union-attr]


@pytest.mark.parametrize(("collisions", "named"), [(0.1, "learned"), (0.2, "more contact")])
def test_a_win_bought_with_contact_is_not_named(
    tmp_path: Path, collisions: float, named: str
) -> None:
    """Learned 10 better on every episode, with collisions per episode at the tuned law's
    0 + 0.1 (inside the margin) or + 0.2 (past it: a packed flock earns the flocking term)."""
    folder = fixture_study(tmp_path)
    for t in (folder / "trials").iterdir():
        m = json.loads((t / "metrics.json").read_text())
        for e, r in zip(m["episodes"], m["reference"]["episodes"], strict=True):
            e["return"], e["collisions"] = r["return"] + 10.0, collisions
        (t / "metrics.json").write_text(json.dumps(m))
    report = build([folder])
    (cell,) = report.cells
    assert cell.winner == named
    if named == "more contact":
        assert "none: learned wins on return with more collisions" in markdown(report)


def test_cells_of_two_studies_are_never_merged(tmp_path: Path) -> None:
    # Each study paired its trials with its own tuned gains: pooling them would mix references.
    one = fixture_study(tmp_path / "a")
    two = fixture_study(tmp_path / "b")
    info = json.loads((two / "study.json").read_text())
    (two / "study.json").write_text(json.dumps({**info, "experiment": "other"}))
    names = [c.name for c in build([one, two]).cells]
    assert names == ["fix", "other"]
    three = fixture_study(tmp_path / "c")
    three = three.rename(three.with_name("20260102-000000_fix_sweep"))
    same = [c.name for c in build([one, three]).cells]
    assert len(same) == 2 and all(n.endswith("_fix_sweep") for n in same)


def test_report_of_run_folders_groups_them_by_cell(
    cli: Any, trained: dict[str, Path], tmp_path: Path
) -> None:
    res = cli(
        "report", str(trained["central"]), str(trained["shared"]), "--out", str(tmp_path / "rep")
    )
    assert res.code == 0, res.output
    data = json.loads((tmp_path / "rep" / "results.json").read_text())
    assert len(data["cells"]) == 2  # env.control differs: two cells of one seed each
    # which reward, and which flocking normaliser, each cell trained under
    assert {c["reward"] for c in data["cells"]} == {"delivery, r_f over others, N = 9"}
    assert "r_f over others" in (tmp_path / "rep" / "report.md").read_text()


@pytest.mark.slow  # ~2 minutes: every kernel compiled cold, in both workers
def test_a_sweep_compiles_in_its_workers(
    cli: Any, runs: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # A fresh clone has no numba cache: the workers compile, which once raised "Cannot set
    # NUMBA_NUM_THREADS …" in every tune and trial.
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "cache"))
    res = cli("sweep", SMOKE, "seed=0", "train.total_timesteps=64", "--jobs", "2")
    assert res.code == 0, res.output
    study = plan.Study.load(Path(res.out.splitlines()[0].removeprefix("study folder: ")))
    assert [t.status for t in study.trials] == ["done"] and any((tmp_path / "cache").iterdir())


def test_a_central_cell_left_out_of_the_n_matrix_is_said(
    cli: Any, trained: dict[str, Path], tmp_path: Path
) -> None:
    res = cli("report", str(trained["central"]), "--eval-n", "3", "--out", str(tmp_path / "r"))
    assert res.code == 0, res.output
    assert "central control, not flown at other N" in res.err
    assert "central control, not flown at other N" in (tmp_path / "r" / "report.md").read_text()
    assert not (tmp_path / "r" / "tunes").exists()


def test_shared_policies_flown_at_a_larger_n_in_the_swarm_world(cli: Any, runs: Path) -> None:
    """``report --eval-n`` with ``--eval-set``: two shared policies trained at N = 9 in the
    swarm world fly at N = 40 (four tiles) beside gains re-tuned there, the tune started
    from the cell's own tuned gains (never worse on the tuning seeds) and those gains flown
    too; the row carries the tail and its wall time."""
    shared = ["env=swarm", "env.control=shared", "train.total_timesteps=2000"]
    res = cli("sweep", SMOKE, "seed=range(2)", *shared, "--jobs", "1")
    assert res.code == 0, res.output
    folder = Path(res.out.splitlines()[0].removeprefix("study folder: "))
    small = ["baseline.tune_budget=8", "baseline.tune_population=4", "baseline.tune_seeds=2"]
    args = [f"--eval-set={o}" for o in small]
    res = cli("report", str(folder), "--eval-n", "40", *args)
    assert res.code == 0, res.output
    data = json.loads((folder / "report" / "results.json").read_text())
    (row,) = data["generalisation"]
    assert row["n"] == 40 and row["seconds"] > 0
    assert 0 <= row["arrival"][0] <= 1 and 0 <= row["stranded"][1] <= 1
    own = json.loads(next((folder / "tunes").glob("*/best_gains.json")).read_text())["gains"]
    tune = next((folder / "report" / "tunes").glob("*_n40_constant_*"))
    started = yaml.safe_load((tune / "config.yaml").read_text())["baseline"]["gains"]
    assert started == pytest.approx(own)  # the re-tune starts at the cell's own gains
    assert yaml.safe_load((tune / "config.yaml").read_text())["env"]["n_drones"] == 40
    text = (folder / "report" / "report.md").read_text()
    assert "| 40 |" in text and "transferred" in text
    bad = cli("report", str(folder), "--eval-set", "baseline.tune_budget=8")
    assert bad.code == 2 and "give --eval-n" in bad.err
