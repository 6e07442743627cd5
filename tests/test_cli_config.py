"""`flockctl config show` and the CLI's error contract: one line on stderr, exit code 2."""

from __future__ import annotations

import math
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import typer.main
import yaml
from typer.testing import CliRunner

from flockctl.cli.main import app
from flockctl.config import Config, load_config

REPO = Path(__file__).resolve().parents[1]
runner = CliRunner()

BAD_ARGS = [
    ["env.n_drones=abc"],
    ["env.n_drones=-3"],
    ["env.dt=0"],
    ["env.dt=nan"],
    ["reward.k_ff=1"],
    ["reward=foo"],
    ["no/such/file.yaml"],
    ["conf/paper.yaml", "env.n_drones"],
]


@pytest.fixture(autouse=True)
def _in_repo(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(REPO)


def _show(*args: str) -> Any:
    result = runner.invoke(app, ["config", "show", *args])
    assert result.exit_code == 0, result.stderr
    return yaml.safe_load(result.stdout)


@pytest.mark.parametrize("args", BAD_ARGS, ids=" ".join)
def test_bad_config_is_one_line_on_stderr_and_exit_2(args: list[str]) -> None:
    result = runner.invoke(app, ["config", "show", *args])
    assert result.exit_code == 2
    assert result.stdout == ""
    lines = result.stderr.splitlines()
    assert len(lines) == 1
    assert lines[0].startswith("error: ")


def test_messages_name_the_key() -> None:
    result = runner.invoke(app, ["config", "show", "reward.k_ff=1"])
    assert "unknown key 'reward.k_ff' — did you mean 'reward.k_f'?" in result.stderr
    result = runner.invoke(app, ["config", "show", "no/such/file.yaml"])
    assert "config file not found: no/such/file.yaml" in result.stderr


def test_show_prints_config_and_derived_constants() -> None:
    out = _show()
    derived = out.pop("derived")
    h = 100 * math.sqrt(2)
    assert derived["h"] == pytest.approx(h)
    assert derived["k_f"] == pytest.approx(math.log(20) / (0.2 * h))
    assert derived["k_e"] == pytest.approx(math.log(20) / (0.6 * h))
    assert derived["k_p"] == pytest.approx(math.log(200) / 800)
    assert Config.model_validate(out) == load_config()


@pytest.mark.parametrize(
    ("args", "experiment"),
    [
        (["conf"], "default"),
        (["conf/paper.yaml"], "paper"),
        (["conf/smoke.yaml", "env.n_drones=3"], "smoke"),
        (["env.n_drones=3"], "default"),  # first positional with '=' is an override
    ],
)
def test_show_takes_conf_then_overrides(args: list[str], experiment: str) -> None:
    out = _show(*args)
    assert out["experiment"] == experiment
    if any(a.startswith("env.n_drones=") for a in args):
        assert out["env"]["n_drones"] == 3


def test_show_derived_follows_overrides() -> None:
    assert _show("reward.k_f=0.3", "env.t_max=100")["derived"]["k_f"] == 0.3
    assert _show("env.t_max=100")["derived"]["k_p"] == pytest.approx(math.log(200) / 100)


def _command_paths(cmd: Any, path: tuple[str, ...] = ()) -> Iterator[tuple[str, ...]]:
    yield path
    for name, sub in getattr(cmd, "commands", {}).items():
        yield from _command_paths(sub, (*path, name))


@pytest.mark.parametrize("path", list(_command_paths(typer.main.get_command(app))), ids=str)
def test_every_help_has_an_example(path: tuple[str, ...]) -> None:
    result = runner.invoke(app, [*path, "--help"])
    assert result.exit_code == 0
    assert "Example" in result.stdout


@pytest.mark.parametrize(
    "entry", [["-m", "flockctl.cli.main"], ["-m", "flockctl"]], ids=["cli.main", "flockctl"]
)
def test_real_process_exit_code_and_stderr(entry: list[str]) -> None:
    cmd = [sys.executable, *entry, "config", "show"]
    bad = subprocess.run([*cmd, "env.n_drones=abc"], cwd=REPO, capture_output=True, text=True)
    assert bad.returncode == 2
    assert bad.stdout == ""
    assert bad.stderr.splitlines() == ["error: env.n_drones: expected an integer, got 'abc'"]
    good = subprocess.run([*cmd, "conf/paper.yaml"], cwd=REPO, capture_output=True, text=True)
    assert good.returncode == 0, good.stderr
    assert yaml.safe_load(good.stdout)["experiment"] == "paper"


def test_console_script() -> None:
    script = Path(sys.executable).with_name("flockctl")
    if not script.exists():
        pytest.skip("console script not installed")
    bad = subprocess.run([script, "config", "show", "env.dt=0"], capture_output=True, text=True)
    assert bad.returncode == 2
    assert len(bad.stderr.splitlines()) == 1
    assert "env.dt" in bad.stderr
