"""flockctl/study/plan.py, sweep.py, engines.py and worker.py: study folders, both engines,
faults, resume and Ctrl-C.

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

import pytest
from conftest import CONF, SMOKE, run_json, spawn, wait_for

from flockctl.config import ConfigError, load_config
from flockctl.learn import training
from flockctl.learn.checkpoint import checkpoints
from flockctl.study import engines, plan
from flockctl.study.sweep import sweep

STUDY_SMOKE = str(CONF / "study" / "smoke.yaml")

# --- study folders ----------------------------------------------------------------------------


def test_a_study_is_written_before_any_trial_and_a_bad_grid_leaves_nothing(runs: Path) -> None:
    study = plan.create(STUDY_SMOKE, ["scenario=uniform,crossing"], root=runs)
    data = json.loads((study.path / "study.json").read_text())
    assert data["grid"] == {"seed": ["0", "1"], "scenario": ["uniform", "crossing"]}
    assert [t["status"] for t in data["trials"]] == ["pending"] * 4
    assert {c["name"] for c in data["cells"]} == {"scenario=uniform", "scenario=crossing"}
    for t in data["trials"]:
        assert set(t) == {"id", "overrides", "cell", "run", "status", "seconds", "error", "notes"}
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
    """Two done trials on each engine, identical metrics."""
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


class _Recording(engines.LocalEngine):
    """The local engine, noting the order tasks reach it."""

    def __init__(self, jobs: int) -> None:
        super().__init__(jobs)
        self.order: list[Path] = []

    def submit(self, task: Any) -> Any:
        self.order.append(task.run)
        return super().submit(task)


def test_trials_are_submitted_costliest_first(runs: Path) -> None:
    """The drone-steps of their budgets order the trials that are ready (the longest-
    processing-time rule; central control here, so timesteps × drones); equal costs keep
    the grid's order."""
    from flockctl.study.worker import Task, execute

    grid = ["seed=range(2)", "env.n_drones=3,9", "baseline.tune_budget=16"]
    study = plan.create(STUDY_SMOKE, grid, root=runs)
    for cell in study.cells:  # every tune done first: all trials are ready at once
        assert execute(Task("tune", study.path / cell.tune)).status == "done"
    engine = _Recording(2)
    study = engines.run(study, engine)
    assert [t.status for t in study.trials] == ["done"] * 4
    trials = [p for p in engine.order if p.parent.name == "trials"]
    costs = [engines.cost(study, next(t for t in study.trials if t.run == f"trials/{p.name}"))
             for p in trials]  # fmt: skip
    assert costs == [256 * 9, 256 * 9, 256 * 3, 256 * 3]
    assert trials[0].name.endswith("_s0")  # equal costs: the grid's order


def _raylet_of(pid: int) -> int:
    """The parent of process ``pid``: for a Ray worker, its node's raylet."""
    return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])


@pytest.mark.e2e
@pytest.mark.slow  # two to three minutes: a three-node Ray cluster, two trials, one retried
def test_a_study_on_a_cluster_survives_losing_a_node(runs: Path) -> None:
    """A real Ray cluster on this machine: a head with no CPU for tasks and two worker nodes
    of one CPU each. The two trials run one per node; one node is removed once both have a
    checkpoint. The study still finishes: the lost trial is retried on the other node,
    resumed from its checkpoint (not from step 0), study.json notes it, and the trial that
    ran through gives the numbers of the same trial trained by the local engine."""
    from ray.cluster_utils import Cluster

    overrides = ["train.total_timesteps=60000", "train.checkpoint_every=4096", "train.until=budget"]
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 0})
    nodes = [cluster.add_node(num_cpus=1) for _ in range(2)]
    cluster.wait_for_nodes()
    raylets = {n.all_processes["raylet"][0].process.pid: n for n in nodes}
    study = plan.create(STUDY_SMOKE, overrides, root=runs / "cluster")
    folders = [study.path / t.run for t in study.trials]
    placed: dict[Path, int] = {}

    def remove_a_node() -> None:  # once both trials have a checkpoint, from another thread
        wait_for(lambda: all(checkpoints(f / "checkpoints") for f in folders), timeout=600)
        for f in folders:
            placed[f] = _raylet_of(run_json(f)["pid"])
        cluster.remove_node(raylets[placed[folders[0]]], allow_graceful=False)

    import threading

    remover = threading.Thread(target=remove_a_node)
    try:
        remover.start()
        study = engines.run(study, engines.RayEngine(address=cluster.address))
        remover.join()
    finally:
        import ray

        ray.shutdown()
        cluster.shutdown()
    assert set(placed.values()) == set(raylets)  # one trial on each worker node
    assert [t.status for t in study.trials] == ["done", "done"]
    lost, kept = study.trials
    saved = json.loads((study.path / "study.json").read_text())["trials"]
    assert saved[0]["notes"] == lost.notes and saved[1]["notes"] == kept.notes == []
    assert any("resumed from its checkpoint at" in n for n in lost.notes), lost.notes
    (resume,) = run_json(folders[0])["resumes"]
    assert resume["from"] >= 4096  # from its checkpoint: nothing trained twice from scratch
    local = plan.create(STUDY_SMOKE, overrides, root=runs / "local")
    local = engines.run(local, engines.LocalEngine(2))
    here, there = (json.loads((s.path / s.trials[1].run / "metrics.json").read_text())
                   for s in (local, study))  # fmt: skip
    assert here["episodes"] == there["episodes"]
