"""flockctl/study/generalise.py: the N matrix (policies flown at other N beside gains re-tuned
there) and what it leaves out."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
import yaml
from conftest import SMOKE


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
