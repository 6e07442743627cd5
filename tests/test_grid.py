"""flockctl/study/grid.py: the sweep grammar (Hydra's), its errors, and train refusing a sweep."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from conftest import SMOKE

from flockctl.config import ConfigError
from flockctl.study.grid import axes, cell_name, expand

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
