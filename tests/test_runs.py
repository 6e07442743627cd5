"""flockctl/runs.py: run folders never leave their root; status, and stale runs."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import run_json

from flockctl.config import Config, load_config
from flockctl.runs import (
    Interrupted,
    Run,
    RunError,
    create_run,
    inside,
    make_folder,
    running,
)


@pytest.mark.parametrize("name", ["../x", "/etc", "a/b", "..", ".", "", "x/../../y"])
def test_a_folder_name_cannot_leave_its_root(tmp_path: Path, name: str) -> None:
    with pytest.raises(RunError, match="would leave"):
        inside(tmp_path, name)
    with pytest.raises(RunError):
        make_folder(tmp_path, name)


def test_the_library_path_refuses_an_escaping_experiment_name(tmp_path: Path) -> None:
    root = tmp_path / "runs"
    root.mkdir()
    with pytest.raises(ValueError, match="experiment"):  # the schema refuses the name
        Config(experiment="/../../escaped")
    cfg = load_config(None).model_copy(update={"experiment": "../../escaped"})  # unvalidated
    with pytest.raises(RunError, match="would leave"):
        create_run("train", cfg, root=root)
    with pytest.raises(RunError, match="would leave"):
        create_run("../../x", load_config(None), root=root)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["runs"] and not list(root.iterdir())


def test_a_run_records_its_process_and_ends_with_a_status(tmp_path: Path) -> None:
    cfg = load_config(None)
    run = create_run("constant-gains", cfg, root=tmp_path)
    info = run_json(run)
    assert info["pid"] == os.getpid() and info["host"] and info["status"] == "running"
    assert Run.open(run).status == "running"  # this process is alive
    with running(run):
        pass
    assert Run.open(run).status == "done" and "ended" in run_json(run)
    with pytest.raises(Interrupted), running(run):
        raise Interrupted("stop")
    assert Run.open(run).status == "interrupted"
    with pytest.raises(ZeroDivisionError), running(run):
        _ = 1 / 0
    assert Run.open(run).status == "failed" and "ZeroDivisionError" in run_json(run)["error"]


def test_a_run_whose_process_died_is_stale(tmp_path: Path) -> None:
    cfg = load_config(None)
    code = (
        "from pathlib import Path; from flockctl.config import load_config;"
        "from flockctl.runs import create_run;"
        f"print(create_run('train', load_config(None), root=Path({str(tmp_path)!r})))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    run = Path(out.stdout.strip())
    assert run_json(run)["status"] == "running"  # it never said otherwise
    assert Run.open(run).status == "stale"
    assert cfg.experiment == "default"


def test_liveness_is_the_lock_on_every_host(tmp_path: Path) -> None:
    """A run recorded ``running`` by another host, or by a live pid without its start time,
    is stale while nobody holds its lock, and running while a process holds it."""
    import textwrap

    run = create_run("train", load_config(None), root=tmp_path)
    info = run_json(run)
    (run / "run.json").write_text(json.dumps({**info, "host": "elsewhere"}))
    assert Run.open(run).status == "stale"  # what a dead Ray worker node leaves
    (run / "run.json").write_text(json.dumps({**info, "pid_start": None}))
    assert Run.open(run).status == "stale"  # our own live pid, but not provably the run's process
    hold = textwrap.dedent("""
        import sys, time
        from pathlib import Path
        from flockctl.runs import locked
        with locked(Path(sys.argv[1])):
            print("held", flush=True)
            time.sleep(60)
    """)
    holder = subprocess.Popen(
        [sys.executable, "-c", hold, str(run)], stdout=subprocess.PIPE, text=True
    )
    try:
        assert holder.stdout is not None and holder.stdout.readline() == "held\n"
        (run / "run.json").write_text(json.dumps({**info, "host": "elsewhere"}))
        assert Run.open(run).status == "running"  # held: alive, wherever it runs
    finally:
        holder.kill()
        holder.wait()
    assert Run.open(run).status == "stale"  # the kernel dropped a killed holder's lock


def test_a_reused_pid_is_not_mistaken_for_the_run(tmp_path: Path) -> None:
    run = create_run("train", load_config(None), root=tmp_path)
    info = run_json(run)
    info["pid_start"] = (info["pid_start"] or 0) + 12345  # our pid, another start time
    (run / "run.json").write_text(json.dumps(info))
    assert Run.open(run).status == "stale"
