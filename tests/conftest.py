"""Shared fixtures: the CLI through its real entry point, run roots, trained smoke runs built
once per session, subprocess helpers, and a numba warm-up so that no test pays another's JIT.

Markers: ``e2e`` — end-to-end runs of the CLI that take seconds each (run by ``make test``);
``slow`` — minutes, run only by ``make test-slow``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from flockctl.cli.main import main

REPO = Path(__file__).resolve().parents[1]
CONF = REPO / "conf"
SMOKE = str(CONF / "smoke.yaml")


@pytest.fixture(scope="session", autouse=True)
def _warm_numba() -> None:
    """Compile (or load from cache) every simulator kernel once, before any test is timed."""
    from flockctl.config import load_config
    from flockctl.measure.evaluation import constant, evaluate

    cfg = load_config(SMOKE, ["env.n_drones=3", "env.t_max=3"])
    evaluate(cfg, constant(cfg.baseline.gains), [0])


@dataclass
class CliResult:
    """What a command printed and how it ended."""

    code: int
    out: str
    err: str

    @property
    def output(self) -> str:
        """stdout and stderr together."""
        return self.out + self.err


@pytest.fixture
def cli(capsys: pytest.CaptureFixture[str]) -> Any:
    """``cli(*args)`` runs ``flockctl args…`` in-process through ``main`` (exit codes and
    error lines exactly as the console script gives them)."""

    def run(*args: str) -> CliResult:
        capsys.readouterr()
        try:
            main(list(args))
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else 1
        else:  # pragma: no cover - main always exits
            code = 0
        captured = capsys.readouterr()
        return CliResult(code, captured.out, captured.err)

    return run


@pytest.fixture(scope="session")
def _session_runs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("session-runs")


@pytest.fixture(autouse=True)
def _hermetic_runs(_session_runs: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """No test writes under the checkout's runs/: a test without its own ``runs`` root gets
    one of the session (where, e.g., a task's cached tune is made once); SB3's own logger
    folder, made by a ``learn`` given no logger, goes there too rather than the system's
    temporary folder."""
    monkeypatch.setenv("FLOCKCTL_RUNS", str(_session_runs))
    monkeypatch.setenv("SB3_LOGDIR", str(_session_runs / "sb3"))


@pytest.fixture
def runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """An empty runs root (``$FLOCKCTL_RUNS``) for the test."""
    root = tmp_path / "runs"
    root.mkdir()
    monkeypatch.setenv("FLOCKCTL_RUNS", str(root))
    return root


def only_run(root: Path, kind: str | None = None) -> Path:
    """The one run folder under ``root`` (of ``kind``)."""
    found = [p for p in root.iterdir() if (p / "run.json").exists()]
    if kind is not None:
        found = [p for p in found if json.loads((p / "run.json").read_text())["kind"] == kind]
    assert len(found) == 1, found
    return found[0]


def not_one_line_errors(cli: Any, cases: list[tuple[list[str], str]]) -> list[tuple[Any, ...]]:
    """The cases of (arguments, fragment) whose run is not one ``error:`` line holding the
    fragment on stderr, exit 2, nothing on stdout and no traceback: each with what it gave."""
    failures = []
    for args, fragment in cases:
        res = cli(*args)
        ok = (
            res.code == 2
            and res.out == ""
            and res.err.count("\n") == 1
            and res.err.startswith("error: ")
            and fragment in res.err
            and "Traceback" not in res.err
        )
        if not ok:
            failures.append((args, res.code, res.out[-200:], res.err[-400:]))
    return failures


def run_json(run: Path) -> dict[str, Any]:
    """A run's ``run.json``."""
    return dict(json.loads((run / "run.json").read_text()))


def _train_once(root: Path, *overrides: str) -> Path:
    from flockctl.config import load_config
    from flockctl.learn import training

    cfg = load_config(SMOKE, ["train.progress=false", *overrides])
    run = training.new_run(cfg, root=root)
    training.start(cfg, run)
    return run


@pytest.fixture(scope="session")
def trained(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Finished smoke training runs, built once per session: ``central`` and ``shared``.

    Tests must not change them; copy one (``shutil.copytree``) to modify it.
    """
    root = tmp_path_factory.mktemp("trained")
    return {c: _train_once(root, f"env.control={c}") for c in ("central", "shared")}


HOLD = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    from flockctl.runs import locked
    with locked(Path(sys.argv[1]), sys.argv[2]):
        print("held", flush=True)
        time.sleep(120)
""")
"""``python -c HOLD FOLDER WHAT``: a second process that holds FOLDER's lock (``runs.locked``),
says ``held`` and sleeps."""


def hold(folder: Path, what: str) -> subprocess.Popen[str]:
    """A process holding ``folder``'s lock, once it said so; kill it when done."""
    proc = subprocess.Popen(
        [sys.executable, "-c", HOLD, str(folder), what], cwd=REPO, stdout=subprocess.PIPE, text=True
    )
    assert proc.stdout is not None and proc.stdout.readline() == "held\n"
    return proc


def spawn(args: list[str], root: Path, **kw: Any) -> subprocess.Popen[str]:
    """``python -m flockctl args…`` in a child process with ``$FLOCKCTL_RUNS=root``."""
    env = {**os.environ, "FLOCKCTL_RUNS": str(root)}
    return subprocess.Popen(
        [sys.executable, "-m", "flockctl", *args],
        cwd=REPO,
        env=env,
        text=True,
        stdout=kw.pop("stdout", subprocess.PIPE),
        stderr=kw.pop("stderr", subprocess.STDOUT),
        **kw,
    )


def wait_for(
    predicate: Any, proc: subprocess.Popen[str] | None = None, timeout: float = 120
) -> Any:
    """Poll ``predicate()`` until it returns something truthy; fail if ``proc`` exits first."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        found = predicate()
        if found:
            return found
        if proc is not None and proc.poll() is not None:
            out = proc.stdout.read() if proc.stdout else ""
            raise AssertionError(f"process exited with {proc.returncode} first: {out}")
        time.sleep(0.1)
    raise AssertionError("timed out waiting")


@pytest.fixture
def rng() -> Iterator[np.random.Generator]:
    """A seeded generator."""
    yield np.random.default_rng(0)


# A finished study with known numbers (tests/test_report.py checks the report by hand).
LEARNED = [[-90.0, -100.0, -80.0], [-95.0, -99.0, -85.0], [-70.0, -120.0, -88.0]]
TUNED = [-92.0, -101.0, -90.0]


def fixture_study(root: Path, stops: list[str | None] | None = None) -> Path:
    """A finished study of one cell, three seeds, three evaluation episodes: known numbers.

    ``stops``: per seed, how its training ended (``plateau``, ``cap``, or None: a run that
    recorded nothing, as before the plateau rule); by default nothing is recorded."""
    folder = root / "20260101-000000_fix_sweep"
    trials = []
    for s, returns in enumerate(LEARNED):
        run = folder / "trials" / f"{s:03d}_all_s{s}"
        run.mkdir(parents=True)
        info = {
            "kind": "train",
            "experiment": "fix",
            "seed": s,
            "status": "done",
            "overrides": [f"seed={s}"],
        }
        (run / "run.json").write_text(json.dumps(info))

        def ep(seed: int, ret: float, arrived: float) -> dict[str, Any]:
            return {
                "seed": seed,
                "return": ret,
                "arrival_fraction": arrived,
                "steps": 100,
                "collisions": 0,
            }

        ended = (stops or [None] * len(LEARNED))[s]
        stop = {
            "until": "plateau",
            "ended": ended,
            "timesteps": 200,
            "evaluations": 2,
            "gained": 0.0 if ended == "plateau" else 5.0,
            "patience": 1,
            "tolerance": 0.5,
        }
        metrics = {
            **({"stop": stop} if ended else {}),
            "episodes": [ep(10000 + k, r, 1.0) for k, r in enumerate(returns)],
            "reference": {
                "gains": [1, 2, 3, 4, 5],
                "source": str(root / "best.json"),
                "episodes": [ep(10000 + k, r, 0.5) for k, r in enumerate(TUNED)],
            },
        }
        (run / "metrics.json").write_text(json.dumps(metrics))
        (run / "evals.csv").write_text(f"timesteps,return\n100,-150\n200,{returns[0]}\n")
        trials.append(
            {
                "id": s,
                "overrides": [f"seed={s}"],
                "cell": "all",
                "run": str(run.relative_to(folder)),
                "status": "done",
                "seconds": 1.0,
                "error": None,
            }
        )
    tune = folder / "tunes" / "c00_all"
    tune.mkdir(parents=True)
    (tune / "run.json").write_text(json.dumps({"kind": "tune", "status": "done"}))
    study = {
        "kind": "sweep",
        "experiment": "fix",
        "conf": "x",
        "base": [],
        "grid": {"seed": ["0", "1", "2"]},
        "engine": "local",
        "command": [],
        "cells": [
            {
                "name": "all",
                "overrides": [],
                "tune": "tunes/c00_all",
                "status": "done",
                "seconds": 1.0,
                "error": None,
            }
        ],
        "trials": trials,
    }
    (folder / "study.json").write_text(json.dumps(study))
    return folder
