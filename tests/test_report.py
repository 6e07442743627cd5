"""flockctl/study/gather.py and output.py: the report of a study, checked by hand."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import LEARNED, TUNED, fixture_study, hold

from flockctl.measure.stats import two_way
from flockctl.plots.study import study_figures
from flockctl.study.gather import build
from flockctl.study.output import markdown, rows, write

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


def test_a_study_still_running_reports_its_finished_trials_and_names_the_rest(
    cli: Any, tmp_path: Path
) -> None:
    """The sweep holds the study's lock and a trial's: ``report`` reads what is finished,
    reports it over the seeds that are, and says which trial is missing and why."""
    folder = fixture_study(tmp_path)
    last = folder / "trials" / "002_all_s2"
    (last / "metrics.json").unlink()
    info = json.loads((last / "run.json").read_text())
    (last / "run.json").write_text(json.dumps({**info, "status": "running"}))
    holders = [hold(folder, "study"), hold(last, "run")]
    try:
        res = cli("report", str(folder), "--out", str(tmp_path / "r"))
    finally:
        for proc in holders:
            proc.kill()
            proc.wait()
    assert res.code == 0, res.output
    assert f"left out: {last}: running" in res.err
    assert f"{last}: running" in (tmp_path / "r" / "report.md").read_text()
    (cell,) = json.loads((tmp_path / "r" / "results.json").read_text())["cells"]
    assert cell["seeds"] == 2
