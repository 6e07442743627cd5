"""flockctl/cli: config show, help texts, --version, --json, tables off a terminal, and the
error contract: every bad input is one line on stderr, exit code 2, no traceback, nothing
written."""

from __future__ import annotations

import json
import math
import re
import shutil
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import typer.main
import yaml
from conftest import CONF, REPO, SMOKE, CliResult, not_one_line_errors
from typer.testing import CliRunner

from flockctl import __version__
from flockctl.cli.main import app
from flockctl.config import Config, load_config

Cli = Callable[..., CliResult]


@pytest.fixture(autouse=True)
def _in_repo(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(REPO)


def _show(cli: Cli, *args: str) -> Any:
    res = cli("config", "show", *args)
    assert res.code == 0, res.err
    return yaml.safe_load(res.out)


# --- config show --------------------------------------------------------------------------


def test_show_prints_config_and_derived_constants(cli: Cli) -> None:
    out = _show(cli)
    derived = out.pop("derived")
    h = 100 * math.sqrt(2)
    assert derived["h"] == pytest.approx(h)
    assert derived["k_f"] == pytest.approx(math.log(20) / (0.2 * h))
    assert derived["k_e"] == pytest.approx(math.log(20) / (0.6 * h))
    assert derived["k_p"] == pytest.approx(math.log(200) / 800)
    assert Config.model_validate(out) == load_config()


def test_show_prints_the_map_a_density_derives(cli: Cli) -> None:
    """Under env.density the saved map is left out (it follows N), so `config show` prints
    it with the tiles among the derived numbers; the printed config composes back."""
    out = _show(cli, "env=swarm", "env.n_drones=10000")
    derived = out.pop("derived")
    assert "width" not in out["env"]
    assert derived["width"] == derived["height"] == pytest.approx(1000 * math.sqrt(10000 / 900))
    assert derived["tiles"] == [33, 33] and derived["tile_size"][0] == pytest.approx(
        3333.33 / 33, rel=1e-4
    )
    assert Config.model_validate(out).env.width == pytest.approx(derived["width"])


@pytest.mark.parametrize(
    ("args", "experiment"),
    [
        (["conf"], "default"),
        (["conf/paper.yaml"], "paper"),
        (["conf/smoke.yaml", "env.n_drones=3"], "smoke"),
        (["env.n_drones=3"], "default"),  # first positional with '=' is an override
    ],
)
def test_show_takes_conf_then_overrides(cli: Cli, args: list[str], experiment: str) -> None:
    out = _show(cli, *args)
    assert out["experiment"] == experiment
    if any(a.startswith("env.n_drones=") for a in args):
        assert out["env"]["n_drones"] == 3


def test_show_derived_follows_overrides(cli: Cli) -> None:
    assert _show(cli, "reward.k_f=0.3", "env.t_max=100")["derived"]["k_f"] == 0.3
    assert _show(cli, "env.t_max=100")["derived"]["k_p"] == pytest.approx(math.log(200) / 100)


def test_smoke_trains_the_control_structure_the_readme_says(cli: Cli) -> None:
    assert _show(cli, SMOKE)["env"]["control"] == "central"
    readme = (REPO / "README.md").read_text()
    assert "conf/smoke.yaml" in readme
    paragraphs = [" ".join(p.split()) for p in readme.split("\n\n")]  # lines wrap anywhere
    said = next(p for p in paragraphs if "`conf/smoke.yaml`, seconds-long runs" in p)
    assert "central control" in said.split("`conf/smoke.yaml`, seconds-long runs")[1]


# --- help and version ---------------------------------------------------------------------


def _command_paths(cmd: Any, path: tuple[str, ...] = ()) -> Iterator[tuple[str, ...]]:
    yield path
    for name, sub in getattr(cmd, "commands", {}).items():
        yield from _command_paths(sub, (*path, name))


@pytest.mark.parametrize("path", list(_command_paths(typer.main.get_command(app))), ids=str)
def test_every_help_has_an_example(path: tuple[str, ...]) -> None:
    result = CliRunner().invoke(app, [*path, "--help"])
    assert result.exit_code == 0
    assert "Example" in result.stdout


def _commands(
    group: typer.Typer, path: tuple[str, ...] = ()
) -> Iterator[tuple[tuple[str, ...], Any]]:
    """(path, callback) of every command of ``group``, read off typer's registrations."""
    for info in group.registered_commands:
        yield (*path, info.name or info.callback.__name__), info.callback
    for sub in group.registered_groups:
        yield from _commands(sub.typer_instance, (*path, sub.typer_instance.info.name))


def _usage_errors() -> Iterator[tuple[str, ...]]:
    """Every command's usage errors: an unknown option, a missing argument, a value of the
    wrong type for every number option, and both sides of every bounded option (read off
    the commands' ``Annotated`` parameters)."""
    import inspect
    import typing

    yield ("--nope",)
    for path, callback in _commands(app):
        yield (*path, "--nope")
        sig = inspect.signature(callback)
        hints = typing.get_type_hints(callback, include_extras=True)
        for name, param in sig.parameters.items():
            meta = next((m for m in getattr(hints[name], "__metadata__", ())), None)
            if isinstance(meta, typer.models.ArgumentInfo) and param.default is param.empty:
                yield path  # a required argument left out
            if not isinstance(meta, typer.models.OptionInfo):
                continue
            default_flag = "--" + name.replace("_", "-")
            flag = next((d for d in meta.param_decls if d.startswith("--")), default_flag)
            base = typing.get_args(hints[name])[0]
            kinds = set(typing.get_args(base)) | {base}
            if kinds & {int, float}:
                yield (*path, flag, "abc")
            if meta.min is not None:
                yield (*path, flag, str(meta.min - 1))
            if meta.max is not None:
                yield (*path, flag, str(meta.max + 1))
    yield ("sweep", "conf/study/smoke.yaml", "--engine", "foo")
    yield ("report", "x", "--eval-n", "abc")
    yield ("report", "x", "--eval-n", "0")
    yield ("nope",)


def test_every_usage_error_is_one_line_exit_2(cli: Cli, runs: Path) -> None:
    cases = [(list(args), "--help") for args in _usage_errors()]
    failures = not_one_line_errors(cli, cases)
    assert not failures, failures
    assert len(cases) >= 25
    assert not list(runs.iterdir())


def test_a_bare_group_shows_its_help(cli: Cli) -> None:
    res = cli("baseline")
    assert res.code == 2 and "Usage: flockctl baseline" in res.output


def test_version(cli: Cli) -> None:
    res = cli("--version")
    assert res.code == 0 and res.out == f"flockctl {__version__}\n"


# --- output off a terminal ----------------------------------------------------------------

CELL = re.compile(r"^-?[\d.]+(e[+-]?\d+)?  \[-?[\d.]+(e[+-]?\d+)?, -?[\d.]+(e[+-]?\d+)?\]  iqm ")


def test_a_piped_table_never_splits_a_number(cli: Cli, runs: Path) -> None:
    res = cli("baseline", "constant-gains", SMOKE, "--episodes", "3", "eval.record_mcap=false")
    assert res.code == 0, res.output
    rows = [ln for ln in res.out.splitlines() if ln.startswith("│")]
    assert len(rows) == 12  # one line per metric, none wrapped
    for row in rows:
        cell = row.strip("│ ").split("│")[-1].strip()
        assert cell == "—" or CELL.match(cell), row


def test_json_documents(cli: Cli, runs: Path) -> None:
    base = cli(
        "baseline", "constant-gains", SMOKE, "--episodes", "2", "--json", "eval.record_mcap=false"
    )
    doc = json.loads(base.out)
    assert doc["gains"] == [5, 20, 1, 0.1, 0.25] and doc["metrics"]["return"]["n"] == 2
    assert base.err == ""  # no progress bar with --json
    audit = json.loads(cli("reward", "audit", SMOKE, "--json").out)
    assert [s["strategy"] for s in audit["strategies"]] == ["straight", "loiter", "never", "pack"]
    small = ["baseline.tune_population=4", "baseline.tune_seeds=1", "eval.record_mcap=false"]
    tune = cli("baseline", "tune", SMOKE, "--budget", "4", "--episodes", "1", "--json", *small)
    doc = json.loads(tune.out)
    assert len(doc["gains"]) == 5 and doc["reference"]["return_difference"]["n"] == 1


# --- bad input: one line, exit 2, no traceback, nothing written -----------------------------


def _checkpoint_with(trained: Path, tmp: Path, member: str, body: bytes) -> str:
    import zipfile

    dst = tmp / f"crafted_{member.replace('/', '_')}.zip"
    with zipfile.ZipFile(trained / "final.zip") as a, zipfile.ZipFile(dst, "w") as b:
        for item in a.infolist():
            b.writestr(item, body if item.filename == member else a.read(item.filename))
    return str(dst)


def _pickle_payload(tmp: Path) -> bytes:
    import pickle

    class Payload:
        def __reduce__(self) -> tuple[Any, tuple[str]]:
            import os

            return (os.system, (f"touch {tmp / 'pwned'}",))

    return pickle.dumps(Payload())


def bad_inputs(tmp: Path, trained: dict[str, Path], conf: Path) -> list[tuple[list[str], str]]:
    """(arguments, a fragment the error line must hold) for every bad input tried."""
    central = str(trained["central"])
    (conf / "lst.yaml").write_text("- a\n- b\n")
    (conf / "broken.yaml").write_text("env: [1\n")
    (tmp / "empty.mcap").write_bytes(b"")
    (tmp / "text.mcap").write_text("not an episode")
    episode = str(next(trained["central"].rglob("*.mcap")))
    notrun = tmp / "notrun"
    notrun.mkdir(exist_ok=True)
    badjson = Path(shutil.copytree(trained["central"], tmp / "badjson", dirs_exist_ok=True))
    (badjson / "run.json").write_text("{not json")
    nockpt = Path(shutil.copytree(trained["central"], tmp / "nockpt", dirs_exist_ok=True))
    shutil.rmtree(nockpt / "checkpoints")
    tune_run = Path(shutil.copytree(trained["central"], tmp / "tune", dirs_exist_ok=True))
    (tune_run / "run.json").write_text(
        json.dumps({**json.loads((tune_run / "run.json").read_text()), "kind": "tune"})
    )
    pickled = _checkpoint_with(trained["central"], tmp, "policy.pth", _pickle_payload(tmp))
    cut = tmp / "cut.zip"
    cut.write_bytes((trained["central"] / "final.zip").read_bytes()[:300])
    cases: list[tuple[list[str], str]] = [
        (["config", "show", "env.n_drones=abc"], "env.n_drones: expected an integer"),
        (["config", "show", "env.n_drones=-3"], "env.n_drones: must be >= 1"),
        (["config", "show", "env.dt=0"], "env.dt: must be > 0"),
        (["config", "show", "env.dt=nan"], "env.dt: must be a finite number"),
        (["config", "show", "env.dt=inf"], "env.dt: must be a finite number"),
        (["config", "show", "env.v_max=-1"], "env.v_max"),
        (["config", "show", "reward.k_ff=1"], "did you mean 'reward.k_f'?"),
        (["config", "show", "reward=foo"], "unknown option 'foo' for group 'reward'"),
        (["config", "show", "agent=nope"], "unknown option 'nope' for group 'agent'"),
        (["config", "show", "scenario.name=ring"], "scenario.name"),
        (["config", "show", "no/such/file.yaml"], "config file not found"),
        (["config", "show", "conf/paper.yaml", "env.n_drones"], "malformed override"),
        (["config", "show", "env.n_drones=[1,"], "malformed override"),
        (["config", "show", "=3"], "malformed override"),
        (["config", "show", "seed=-1"], "seed: must be >= 0"),
        (["config", "show", "seed=0,1"], "sweep"),
        (["config", "show", "env.action.low=[1,2]"], "5 values"),
        (["config", "show", "env.margin=60"], "2*margin"),
        (["config", "show", str(conf / "lst.yaml")], "holds a list, not a mapping"),
        (["config", "show", str(conf / "broken.yaml")], "invalid YAML"),
        (
            ["config", "show", "reward=paper", "reward.landing_bonus=5"],
            "not a setting of reward preset 'paper'",
        ),
        (["train", SMOKE, "experiment=/../../escaped"], "experiment: must be a name"),
        (["train", SMOKE, "agent.params.n_stepz=8"], "PPO takes no such argument"),
        (["train", SMOKE, "train.total_timesteps=2.5"], "train.total_timesteps"),
        (["train", SMOKE, "env.n_drones=100000", "train.n_envs=1000"], "more than the"),
        (["train", SMOKE, "scenario=city", "scenario.street=45"], "do not fit the map"),
        (["baseline", "tune", SMOKE, "scenario=city", "scenario.blocks=[9,9]"], "do not fit"),
        (["sweep", SMOKE, "scenario=city", "scenario.street=10,45"], "do not fit the map"),
        (["train", SMOKE, "scenario=nofly", "scenario.radius=[3,1]"], "scenario.radius"),
        (["train", SMOKE, "env.wind.tau=0"], "env.wind.tau"),
        (["train", SMOKE, "env.obs.obstacles=maybe"], "env.obs.obstacles"),
        (["train", "--resume", str(tmp / "nope")], "run folder not found"),
        (["train", "--resume", str(nockpt), "train.total_timesteps=512"], "nothing to resume from"),
        (["train", "--resume", central, SMOKE], "drop CONF"),
        (
            ["baseline", "constant-gains", SMOKE, "--gains", "5,20,1,0.1,99"],
            "baseline.gains: K_d = 99 is outside env.action [0, 20]",
        ),
        (["baseline", "constant-gains", SMOKE, "--gains", "5,20"], "baseline.gains"),
        (["baseline", "constant-gains", SMOKE, "--gains", "nan,20,1,0.1,0.25"], "baseline.gains"),
        (["baseline", "tune", SMOKE, "--budget", "0"], "baseline.tune_budget"),
        (
            [
                "reward",
                "audit",
                "env.n_drones=400",
                "env.width=20",
                "env.height=20",
                "env.margin=1",
            ],
            "400 starts 2 m apart in a 18 m × 18 m box can never fit (at most 112 do)",
        ),
        (["eval", str(tmp / "nope")], "run folder not found"),
        (["eval", str(notrun)], "run.json not found"),
        (["eval", str(badjson)], "is not valid JSON"),
        (["eval", central, "--checkpoint", str(tmp / "missing.zip")], "checkpoint not found"),
        (["eval", central, "--checkpoint", str(cut)], "truncated or corrupt"),
        (["eval", central, "--checkpoint", pickled], "truncated or corrupt"),
        (
            ["eval", central, "env.n_drones=4"],
            "trained for ppo, squashed actions, central control, N = 9",
        ),
        (["eval", central, "scenario=nope"], "unknown option 'nope' for group 'scenario'"),
        (["eval", central, "reward=paper", "reward.landing_bonus=1"], "not a setting"),
        (["plot", str(tmp / "nope")], "run folder not found"),
        (["plot", str(notrun)], "run.json not found"),
        (["replay", str(tmp / "nope.mcap")], "no such episode file"),
        (["replay", str(tmp / "empty.mcap")], "empty file, not MCAP"),
        (["replay", str(tmp / "text.mcap")], "not an MCAP file"),
        (["replay", episode, "--out", "/proc/flockctl.gif"], "cannot write /proc/flockctl.gif"),
        (["eval", str(tune_run)], "not a training run"),
        (["train", "--resume", str(tune_run)], "not a training run"),
    ]
    return cases


def test_every_bad_input_is_one_line_and_writes_nothing(
    cli: Cli, runs: Path, tmp_path: Path, trained: dict[str, Path]
) -> None:
    conf = Path(shutil.copytree(CONF, tmp_path / "conf"))
    cases = bad_inputs(tmp_path, trained, conf)
    before = {p: p.stat().st_mtime_ns for p in trained["central"].rglob("*")}
    failures = not_one_line_errors(cli, cases)
    assert not failures, failures
    assert len(cases) >= 48
    assert not list(runs.iterdir())  # no run folder made
    assert not (tmp_path / "escaped").exists() and not (REPO / "escaped").exists()
    assert not (tmp_path / "pwned").exists()  # the pickle payload never ran
    assert {p: p.stat().st_mtime_ns for p in trained["central"].rglob("*")} == before


def test_the_runs_root_must_be_writable(cli: Cli, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("FLOCKCTL_RUNS", "/proc/x")
    res = cli("train", SMOKE)
    assert (
        res.code == 2
        and res.err == "error: cannot create a folder under /proc/x: No such file or directory\n"
    )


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
    assert script.exists(), "the console script is installed with the package"
    bad = subprocess.run([script, "config", "show", "env.dt=0"], capture_output=True, text=True)
    assert bad.returncode == 2
    assert len(bad.stderr.splitlines()) == 1
    assert "env.dt" in bad.stderr
