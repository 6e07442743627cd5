"""Hand-made files and usage, round two: studies, reports, tunes, MCAP, worlds and faults.

Every bad input is one ``error:`` line on stderr, exit 2, nothing on stdout and nothing
written: no run, study or report folder, no tune; the files it points at are unchanged.
Concurrency is tested with a second real process holding a lock; a full disk with a real
file-size limit (``RLIMIT_FSIZE``) on a real training process.
"""

from __future__ import annotations

import json
import os
import resource
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from conftest import (
    CONF,
    HOLD,
    REPO,
    SMOKE,
    fixture_study,
    not_one_line_errors,
    run_json,
    spawn,
    wait_for,
)

from flockctl.study import plan
from flockctl.study.gather import ONE_SEED, build

STUDY_SMOKE = str(CONF / "study" / "smoke.yaml")


def _copy(src: Path, dst: Path) -> Path:
    return Path(shutil.copytree(src, dst))


def _edit_json(path: Path, **changes: Any) -> None:
    path.write_text(json.dumps({**json.loads(path.read_text()), **changes}))


def _tune_with(tmp: Path, name: str, gain: Any) -> str:
    folder = tmp / name
    folder.mkdir()
    text = json.dumps({"gains": [5.0, 20.0, 1.0, 0.1, gain]})
    (folder / "best_gains.json").write_text(text.replace('"NaN"', "NaN"))
    return str(folder)


def bad_inputs(tmp: Path, trained: dict[str, Path]) -> list[tuple[list[str], str]]:
    """(arguments, a fragment the error line must hold)."""
    central, shared = str(trained["central"]), str(trained["shared"])
    study = fixture_study(tmp / "studies")
    escaped = _copy(study, tmp / "escaped_sweep")
    (tmp / "victim").mkdir()
    data = json.loads((escaped / "study.json").read_text())
    data["trials"][0]["run"] = "../../victim"
    (escaped / "study.json").write_text(json.dumps(data))
    nocells = _copy(study, tmp / "nocells_sweep")
    _edit_json(nocells / "study.json", cells=[])
    badmetrics = _copy(study, tmp / "badmetrics_sweep")
    (badmetrics / "trials" / "000_all_s0" / "metrics.json").write_text('{"episodes": [1, 2]}')
    pending = plan.create(STUDY_SMOKE, [], root=tmp / "pending").path
    afile = tmp / "afile"
    afile.write_text("not a folder")
    episode = next(trained["central"].rglob("*.mcap"))
    (tmp / "dir.gif").mkdir()
    elsewhere = Path(_tune_with(tmp, "t_elsewhere", 0.25))  # a tune run of 5 drones
    saved = (trained["central"] / "config.yaml").read_text()
    assert "n_drones: 9\n" in saved
    (elsewhere / "config.yaml").write_text(saved.replace("n_drones: 9\n", "n_drones: 5\n"))
    edited = {}  # hand-edited run.json of a copy of the central run
    for key, value in (("seed", "zero"), ("status", "finished"), ("overrides", "seed=1")):
        edited[key] = _copy(trained["central"], tmp / f"edited_{key}")
        _edit_json(edited[key] / "run.json", **{key: value})
    return [
        (["sweep", STUDY_SMOKE, "seed=range(100000)"], "100,000 trials, more than the limit"),
        (["sweep", STUDY_SMOKE, "seed=range(5)", "--max-trials", "4"], "raise --max-trials"),
        (["sweep", STUDY_SMOKE, "seed=range(1,5,0)"], "must not be zero"),
        (["sweep", STUDY_SMOKE, "sweep=a,b"], "sweep is not a setting a grid varies"),
        (["sweep", STUDY_SMOKE, "agent.params.n_steps=0"], "agent.params.n_steps: must be >= 1"),
        (["train", SMOKE, "agent.params.n_steps=0"], "agent.params.n_steps: must be >= 1"),
        (["train", SMOKE, "agent.params.n_epochs=abc"], "agent.params.n_epochs: expected an"),
        (["train", SMOKE, "agent.params.gae_lambda=2"], "agent.params.gae_lambda: must be <= 1"),
        (["train", SMOKE, "agent.params.normalize_advantage=3"], "expected true or false"),
        (["sweep", STUDY_SMOKE, "--engine", "ray", "--address", "bogus"], "not a Ray address"),
        (["sweep", STUDY_SMOKE, "--engine", "ray", "--address", "127.0.0.1:1"], "cannot reach"),
        (["sweep", STUDY_SMOKE, "--address", "auto"], "--address needs --engine ray"),
        (["sweep", "--resume", str(escaped)], "outside the study folder"),
        (["sweep", "--resume", str(nocells)], "lists no cells"),
        (["sweep", "--resume", str(pending), "train.total_timestepz=5"], "did you mean"),
        (["sweep", "--resume", str(tmp / "nope")], "not a study folder"),
        (["sweep", "--resume", str(pending), "--cell", "scenario=nope"], "has no such cell"),
        (["sweep", STUDY_SMOKE, "--cell", "all"], "give it with --resume"),
        (
            ["train", SMOKE, "reward.flock_norm=flockmates", "reward.flock_tolerance=1e-6"],
            "under flock_norm=flockmates",
        ),
        (["train", SMOKE, "env.obs.stall_margin=0"], "stall_margin: must be > 0"),
        (["report", str(tmp / "nope")], "run folder not found"),
        (["report", str(escaped)], "outside the study folder"),
        (["report", str(badmetrics)], "is malformed"),
        (["report", str(study), "--out", str(afile)], "is a file, not a folder"),
        (["report", shared, "--eval-n", "1000001"], "must be >= 1 and <= 1000000"),
        (["report", shared, "--eval-n", "3,5,3"], "names N = 3 twice"),
        (["report", shared, "--eval-n", "3", "--eval-set", "env.n_drones=5"], "would replace"),
        # a flag that changes the policy's layout is refused before a tune is written
        (["report", shared, "--eval-n", "5", "--eval-set", "env.control=central"], "trained for"),
        (["eval", central, "--against", _tune_with(tmp, "t500", 500)], "K_d = 500 is outside"),
        (["eval", central, "--against", _tune_with(tmp, "tneg", -5)], "K_d = -5 is outside"),
        (["eval", central, "--against", _tune_with(tmp, "ttrue", True)], "is not a number"),
        (["eval", central, "--against", _tune_with(tmp, "tstr", "x")], "is not a number"),
        (["eval", central, "--against", _tune_with(tmp, "tnull", None)], "is not a number"),
        (["eval", central, "--against", _tune_with(tmp, "tnan", "NaN")], "is not finite"),
        (["train", SMOKE, "env.wind.mean=[1e308,0]"], "env.wind.mean"),
        (["train", SMOKE, "env.wind.gust_std=1", "env.wind.tau=0.01"], "wind.tau = 0.01 s"),
        (["replay", str(episode), "--out", str(tmp / "dir.gif")], "it is a folder"),
        (["eval", central, "--against", str(elsewhere)], "env.n_drones = 5 there, 9 here"),
        (["eval", central, "--against", _tune_with(tmp, "tbare", 0.25)], "does not say which"),
        (["eval", str(edited["seed"])], "seed is 'zero', not an integer"),
        (["eval", str(edited["status"])], "unknown status 'finished'"),
        (["report", str(edited["overrides"])], "overrides is 'seed=1', not a list"),
        (["train", "--resume", str(edited["status"])], "unknown status 'finished'"),
    ]


def test_every_bad_input_is_one_line_and_writes_nothing(
    cli: Any, runs: Path, tmp_path: Path, trained: dict[str, Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(REPO)
    cases = bad_inputs(tmp_path, trained)
    watched = [trained["central"], trained["shared"], tmp_path]
    before = {p: p.stat().st_mtime_ns for w in watched for p in w.rglob("*")}
    failures = not_one_line_errors(cli, cases)
    assert not failures, failures
    assert not list(runs.iterdir())  # no run, study or report folder
    assert {p: p.stat().st_mtime_ns for w in watched for p in w.rglob("*")} == before
    assert not list((tmp_path / "victim").iterdir())


def test_an_empty_runs_root_is_refused(cli: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("FLOCKCTL_RUNS", "")
    res = cli("train", SMOKE)
    assert res.code == 2 and res.err.startswith("error: $FLOCKCTL_RUNS is set but empty")


def test_a_study_given_twice_counts_its_seeds_once(tmp_path: Path) -> None:
    study = fixture_study(tmp_path)
    once, twice = build([study]), build([study, study, Path(str(study) + "/")])
    assert len(twice.cells) == 1 and len(twice.cells[0].runs) == len(once.cells[0].runs) == 3
    assert twice.cells[0].difference == once.cells[0].difference
    runs = [study / "trials" / t for t in ("000_all_s0", "001_all_s1")]
    assert len(build([study, *runs]).cells[0].runs) == 3  # a run inside a given study too


def test_a_one_seed_cell_names_no_winner(tmp_path: Path) -> None:
    study = fixture_study(tmp_path)
    data = json.loads((study / "study.json").read_text())
    data["trials"] = data["trials"][:1]
    (study / "study.json").write_text(json.dumps(data))
    cell = build([study]).cells[0]
    assert cell.winner == ONE_SEED


# --- two processes at once -------------------------------------------------------------------


@pytest.mark.parametrize("what", ["study", "run", "report"])
def test_a_second_process_is_refused_naming_the_holder(
    cli: Any, tmp_path: Path, trained: dict[str, Path], what: str
) -> None:
    """The study's (run's, report folder's) lock is held by another process: ``sweep
    --resume`` (``train --resume``, a second ``report`` to that ``--out``) is one line naming
    it, and writes nothing."""
    if what == "study":
        folder = plan.create(STUDY_SMOKE, [], root=tmp_path).path
        args = ["sweep", "--resume", str(folder)]
    elif what == "report":
        folder = tmp_path / "report"
        folder.mkdir()
        args = ["report", str(fixture_study(tmp_path / "s")), "--out", str(folder)]
    else:
        folder = _copy(trained["shared"], tmp_path / "run")
        args = ["train", "--resume", str(folder), "train.total_timesteps=4096"]
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLD, str(folder), what], cwd=REPO, stdout=subprocess.PIPE, text=True
    )
    try:
        assert holder.stdout is not None and holder.stdout.readline() == "held\n"
        before = {p: p.stat().st_mtime_ns for p in folder.rglob("*")}
        res = cli(*args)
        assert res.code == 2 and res.err.count("\n") == 1, res.err
        assert f"is in use by process {holder.pid}" in res.err
        assert {p: p.stat().st_mtime_ns for p in folder.rglob("*")} == before
    finally:
        holder.kill()
        holder.wait()


def test_a_killed_holder_never_leaves_the_lock_taken(tmp_path: Path) -> None:
    from flockctl.runs import locked

    holder = subprocess.Popen(
        [sys.executable, "-c", HOLD, str(tmp_path), "run"],
        cwd=REPO,
        stdout=subprocess.PIPE,
        text=True,
    )
    assert holder.stdout is not None and holder.stdout.readline() == "held\n"
    os.kill(holder.pid, signal.SIGKILL)
    holder.wait()
    with locked(tmp_path):
        pass


# --- faults ----------------------------------------------------------------------------------


def _limit_file_size() -> None:
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG
    resource.setrlimit(resource.RLIMIT_FSIZE, (64_000, 64_000))


@pytest.mark.e2e
def test_a_full_disk_is_one_line_and_the_run_does_not_stay_running(tmp_path: Path) -> None:
    """Training under a file-size limit the first checkpoint exceeds: one ``error:`` line
    naming the file, exit 1, and the run reads ``failed`` (or ``stale``), never ``running``."""
    env = {**os.environ, "FLOCKCTL_RUNS": str(tmp_path)}
    proc = subprocess.run(
        [sys.executable, "-m", "flockctl", "train", SMOKE, "train.progress=false", "--untuned"],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        preexec_fn=_limit_file_size,
        timeout=300,
    )
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 1, proc.stderr[-2000:]
    assert lines[-1].startswith("error: cannot write") and "File too large" in lines[-1]
    assert "Traceback" not in proc.stderr
    (run,) = [p for p in tmp_path.iterdir() if p.is_dir()]
    from flockctl.runs import Run

    now = Run.open(run).status
    assert now in ("failed", "stale")
    assert run_json(run)["status"] != "running" or now == "stale"


def _resume_refused(cli: Any, run: Path, fragment: str) -> None:
    res = cli("train", "--resume", str(run), "train.total_timesteps=4096")
    assert res.code == 2 and res.out == "", res.output
    assert res.err.count("\n") == 1 and res.err.startswith("error: ") and fragment in res.err


def test_a_received_folder_s_links_and_fifos_are_never_written_through(
    cli: Any, trained: dict[str, Path], tmp_path: Path
) -> None:
    outside = tmp_path / "outside.txt"
    outside.write_text("untouched\n")
    linked = Path(shutil.copytree(trained["shared"], tmp_path / "linked"))
    (linked / ".lock").symlink_to(outside)
    _resume_refused(cli, linked, "is a symbolic link")
    deep = Path(shutil.copytree(trained["shared"], tmp_path / "deep"))
    (deep / "evals.csv").unlink()
    (deep / "evals.csv").symlink_to(outside)
    _resume_refused(cli, deep, "evals.csv is a symbolic link")
    fifo = Path(shutil.copytree(trained["shared"], tmp_path / "fifo"))
    os.mkfifo(fifo / ".lock")
    _resume_refused(cli, fifo, "is not a regular file")
    assert outside.read_text() == "untouched\n"
    assert not (trained["shared"] / ".lock").exists()  # a released lock is removed


def test_json_is_never_written_through_a_planted_temporary_link(tmp_path: Path) -> None:
    from flockctl.runs import write_json

    outside = tmp_path / "outside.txt"
    outside.write_text("untouched\n")
    (tmp_path / "run.json.tmp").symlink_to(outside)
    write_json(tmp_path / "run.json", {"a": 1})
    assert outside.read_text() == "untouched\n"
    assert json.loads((tmp_path / "run.json").read_text()) == {"a": 1}
    (tmp_path / "linked.json").symlink_to(outside)
    write_json(tmp_path / "linked.json", {"b": 2})  # the link is replaced, not followed
    assert outside.read_text() == "untouched\n" and not (tmp_path / "linked.json").is_symlink()


def test_a_report_folder_holding_a_link_is_refused_before_any_work(
    cli: Any, tmp_path: Path
) -> None:
    folder = fixture_study(tmp_path)
    outside = tmp_path / "outside.md"
    outside.write_text("untouched\n")
    (folder / "report").mkdir()
    (folder / "report" / "report.md").symlink_to(outside)
    res = cli("report", str(folder))
    assert res.code == 2 and res.err.startswith("error: ") and "symbolic link" in res.err
    assert outside.read_text() == "untouched\n"


def _interrupt_when(proc: subprocess.Popen[str], ready: Any) -> tuple[int, str]:
    wait_for(ready, proc, timeout=240)
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=120)
    return proc.returncode, out


@pytest.mark.e2e
def test_ctrl_c_in_a_tune_keeps_the_search_so_far_and_exits_130(tmp_path: Path) -> None:
    """A signal inside the compiled kernels is acted on after the round: exit 130, the run
    ``interrupted``, the leaderboard of the rounds done saved, no traceback."""
    never = ["baseline.tune_patience=100000", "baseline.tune_confirm=100000"]  # no early end
    args = ["baseline", "tune", SMOKE, "--budget", "100000", "--law", "constant", *never]
    proc = spawn(args, tmp_path, stderr=subprocess.STDOUT)
    runs_ = lambda: [p for p in tmp_path.iterdir() if (p / "run.json").is_file()]  # noqa: E731

    def rounds_started() -> bool:  # running, and past the first rounds' compilation
        found = runs_()
        if not (found and run_json(found[0]).get("status") == "running"):
            return False
        time.sleep(5.0)
        return True

    code, out = _interrupt_when(proc, rounds_started)
    assert code == 130 and "Traceback" not in out and "SystemError" not in out, out[-2000:]
    assert "interrupted after" in out
    (run,) = runs_()
    assert run_json(run)["status"] == "interrupted"
    assert len((run / "leaderboard.csv").read_text().splitlines()) > 1
    assert json.loads((run / "search.json").read_text())["interrupted"] is True


@pytest.mark.e2e
def test_ctrl_c_in_an_evaluation_exits_130_without_a_traceback(
    trained: dict[str, Path], tmp_path: Path
) -> None:
    run = Path(shutil.copytree(trained["shared"], tmp_path / "run"))
    long = ["env.t_max=100000", "env.v_max=0.01", "eval.record_mcap=false"]  # hours of crawling
    args = ["eval", str(run), "--episodes", "3000", "--untuned", *long]
    before = set((run / "evals").glob("2*"))  # the session's other tests may have left some
    proc = spawn(args, tmp_path, stderr=subprocess.STDOUT)

    def flying() -> bool:  # its own evaluation folder, then a moment into the episodes
        if not set((run / "evals").glob("2*")) - before:
            return False
        time.sleep(3.0)
        return True

    code, out = _interrupt_when(proc, flying)
    assert code == 130 and "Traceback" not in out and "SystemError" not in out, out[-2000:]
    assert out.strip().endswith("interrupted")


def test_a_task_whose_lock_another_process_holds_is_running_not_failed(tmp_path: Path) -> None:
    """A worker handed a tune another process is working on (it holds the run's lock) says
    so, and the study reads it ``running``, not ``failed``."""
    from flockctl.study.worker import Task, execute

    study = plan.create(STUDY_SMOKE, [], root=tmp_path).path
    tune = next((study / "tunes").iterdir())
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLD, str(tune), "run"], cwd=REPO, stdout=subprocess.PIPE, text=True
    )
    try:
        assert holder.stdout is not None and holder.stdout.readline() == "held\n"
        out = execute(Task("tune", tune))
        assert out.status == "running" and f"in use by process {holder.pid}" in str(out.error)
    finally:
        holder.kill()
        holder.wait()


@pytest.mark.e2e
def test_ctrl_c_in_a_replay_exits_130_and_leaves_no_half_animation(tmp_path: Path) -> None:
    from flockctl.config import load_config
    from flockctl.measure.evaluation import constant, evaluate

    slow = ["env.t_max=800", "env.v_max=0.2", "env.n_drones=3", "eval.record_every=1"]
    cfg = load_config(SMOKE, slow)
    (episode,) = evaluate(cfg, constant(cfg.baseline.gains), [1], record_dir=tmp_path / "e").files
    gif = tmp_path / "out" / "replay.gif"
    proc = spawn(["replay", str(episode), "--out", str(gif)], tmp_path, stderr=subprocess.STDOUT)
    started = time.monotonic()
    code, out = _interrupt_when(proc, lambda: time.monotonic() - started > 8.0)
    assert code == 130 and "Traceback" not in out, out[-2000:]
    assert out.strip().endswith("interrupted")
    assert not gif.exists() and not list(gif.parent.glob("*partial*"))


@pytest.mark.e2e
def test_ctrl_c_in_a_reward_audit_exits_130_without_a_traceback(tmp_path: Path) -> None:
    proc = spawn(["reward", "audit", SMOKE, "audit.episodes=100000"], tmp_path)
    started = time.monotonic()
    code, out = _interrupt_when(proc, lambda: time.monotonic() - started > 6.0)
    assert code == 130 and "Traceback" not in out, out[-2000:]
    assert out.strip().endswith("interrupted")


@pytest.mark.e2e
def test_ctrl_c_in_a_report_with_eval_n_keeps_the_tune_so_far(
    trained: dict[str, Path], tmp_path: Path
) -> None:
    """The N matrix's tune stops after its round, says where its search is, and the report
    writes no half report."""
    never = ["baseline.tune_budget=100000", "baseline.tune_patience=100000"]
    never += ["baseline.tune_confirm=100000"]  # no early end
    out_dir = tmp_path / "report"
    args = ["report", str(trained["shared"]), "--eval-n", "3", "--out", str(out_dir)]
    proc = spawn([*args, *(f"--eval-set={o}" for o in never)], tmp_path)

    def tuning() -> bool:  # its tune running, a few rounds in
        if not [t for t in out_dir.glob("tunes/*/run.json") if run_json(t.parent)["status"]]:
            return False
        time.sleep(5.0)
        return True

    code, out = _interrupt_when(proc, tuning)
    assert code == 130 and "Traceback" not in out, out[-2000:]
    assert "interrupted after" in out and "the search so far is in" in out, out
    (board,) = out_dir.glob("tunes/*/leaderboard.csv")
    assert len(board.read_text().splitlines()) > 1 and (board.parent / "search.json").is_file()
    assert not (out_dir / "report.md").exists()


@pytest.mark.e2e
def test_ctrl_c_in_a_plot_of_a_study_leaves_no_half_figure(tmp_path: Path) -> None:
    folder = fixture_study(tmp_path / "studies")
    curve = "\n".join(f"{100 * (k + 1)},{-150 + k / 1000}" for k in range(20_000))
    for trial in (folder / "trials").iterdir():  # 20,000 evaluations: a band that takes a while
        (trial / "evals.csv").write_text(f"timesteps,return\n{curve}\n")
    proc = spawn(["plot", str(folder)], tmp_path)
    started = time.monotonic()
    code, out = _interrupt_when(proc, lambda: time.monotonic() - started > 5.0)
    assert code == 130 and "Traceback" not in out, out[-2000:]
    assert out.strip().endswith("interrupted")
    left = list((folder / "plots").glob("*")) if (folder / "plots").is_dir() else []
    assert not [p for p in left if "partial" in p.name]
