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
    from flockctl.evaluation import constant, evaluate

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


def spawn(args: list[str], root: Path, **kw: Any) -> subprocess.Popen[str]:
    """``python -m flockctl args…`` in a child process with ``$FLOCKCTL_RUNS=root``."""
    env = {**os.environ, "FLOCKCTL_RUNS": str(root)}
    return subprocess.Popen(
        [sys.executable, "-m", "flockctl", *args], cwd=REPO, env=env, text=True,
        stdout=kw.pop("stdout", subprocess.PIPE), stderr=kw.pop("stderr", subprocess.STDOUT),
        **kw,
    )  # fmt: skip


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
