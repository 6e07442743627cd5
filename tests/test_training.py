"""flockctl/learn/training.py end to end on a tiny budget: start, resume, interrupts, curves.

The e2e tests run the real CLI (in-process through ``main``, or as a child process where a
signal or a kill is part of the test).
"""

from __future__ import annotations

import csv
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from conftest import REPO, SMOKE, only_run, run_json, spawn, wait_for

from flockctl.config import load_config
from flockctl.learn import training
from flockctl.learn.checkpoint import checkpoints
from flockctl.preflight import preflight
from flockctl.runs import Run

LONG = [
    SMOKE,
    "train.total_timesteps=400000",
    "train.checkpoint_every=512",
    "train.eval_every=100000",
    "train.keep_checkpoints=50",
]


def _rows(path: Path, column: str) -> list[float]:
    with path.open(newline="") as f:
        return [float(r[column]) for r in csv.DictReader(f)]


def _tree(run: Path) -> dict[str, str]:
    """Every file of a run folder with a hash of its content."""
    return {
        str(p.relative_to(run)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(run.rglob("*"))
        if p.is_file()
    }


@pytest.mark.e2e
@pytest.mark.parametrize("control", ["central", "shared"])
def test_smoke_train_eval_plot(cli: object, runs: Path, control: str) -> None:
    res = cli("train", SMOKE, f"env.control={control}")  # type: ignore[operator]
    assert res.code == 0, res.output
    assert res.out.startswith("run folder: ")
    run = only_run(runs)
    info = run_json(run)
    assert info["status"] == "done" and info["kind"] == "train" and info["pid"] == os.getpid()
    assert info["agent_arguments"]["algo"] == "PPO"
    for name in (
        "config.yaml",
        "best.zip",
        "final.zip",
        "evals.csv",
        "episodes.csv",
        "logs/progress.csv",
        "metrics.json",
    ):
        assert (run / name).exists(), name
    assert 1 <= len(checkpoints(run / "checkpoints")) <= 3  # train.keep_checkpoints
    assert len(list((run / "episodes").glob("*.mcap"))) == 2
    res = cli("eval", str(run), "--deterministic", "--episodes", "2")  # type: ignore[operator]
    assert res.code == 0, res.output
    assert "baseline.gains" in res.out and "return − baseline.gains" in res.out
    assert "(sampled, not compared)" in res.out  # the law training flew, beside
    (out,) = (run / "evals").glob("2*/metrics.json")
    saved = json.loads(out.read_text())
    assert len(saved["episodes"]) == 2 and saved["other"]["deterministic"] is False
    if control == "central":  # sampled, yet the same draws each time
        res = cli("eval", str(run), "--episodes", "2", "--json")  # type: ignore[operator]
        assert json.loads(res.out)["other"]["metrics"] == saved["other"]["aggregates"]
    res = cli("plot", str(run))  # type: ignore[operator]
    assert res.code == 0, res.output


@pytest.mark.e2e
def test_with_nothing_learned_the_start_is_selected(runs: Path) -> None:
    """A step-0 evaluation makes the start a candidate: with a learning rate too small to
    move it, best.zip is the start, and the final evaluation flies exactly the reference
    law (agent.init_gains=reference) on its seeds; metrics.json says what was selected."""
    cfg = load_config(
        SMOKE, ["agent.init_gains=reference", "agent.learning_rate=1e-12", "train.eval_episodes=3"]
    )
    run = training.new_run(cfg, root=runs)
    out = training.start(cfg, run)
    # Evaluated at step 0 and, the budget being below train.eval_every, at the end.
    assert _rows(run / "evals.csv", "timesteps") == [0.0, float(out.timesteps)]
    start, end = _rows(run / "evals.csv", "return")
    assert end == pytest.approx(start, rel=1e-6)  # nothing learned: the same law
    best = json.loads((run / "best.json").read_text())
    assert best["return"] == max(start, end)
    sel = json.loads((run / "metrics.json").read_text())["selection"]
    assert sel["checkpoint"] == "best.zip" and sel["timesteps"] == best["timesteps"]
    assert sel["selection_episodes"] == 3 and sel["selection_return"] == best["return"]
    assert sel["fresh_return"] == pytest.approx(out.final.mean("return"))
    learned = [r["return"] for r in out.final.rows]
    static = [r["return"] for r in out.reference.result.rows]
    # float32 actions, and the squashed start 5e-5 of the box inside K_s = 20 (its edge)
    assert learned == pytest.approx(static, rel=1e-5)


def test_a_restart_from_zero_sets_the_last_attempts_best_aside(runs: Path) -> None:
    """A trial that never reached a checkpoint trains again from 0: its step-0 evaluation
    starts the selection afresh, the earlier attempt's best policy moved aside."""
    cfg = load_config(SMOKE, ["train.progress=false", "eval.record_mcap=false"])
    run = training.new_run(cfg, root=runs)
    training.start(cfg, run)
    shutil.rmtree(run / "checkpoints")
    training.restart(run, ["train.eval_episodes=2"])
    assert (run / "best.discarded.zip").is_file() and (run / "best.discarded.json").is_file()
    assert (run / "evals" / "best.discarded").is_dir() and (run / "best.zip").is_file()
    assert _rows(run / "evals.csv", "timesteps")[0] == 0.0


def test_shared_policy_runs_at_another_n_and_in_another_scenario(
    cli: object, trained: dict[str, Path]
) -> None:
    run = trained["shared"]
    res = cli(
        "eval",
        str(run),
        "env.n_drones=5",
        "scenario=corridor",
        "--episodes",
        "1",  # type: ignore[operator]
        "--json",
    )
    assert res.code == 0, res.output
    doc = json.loads(res.out)
    assert doc["metrics"]["return"]["n"] == 1 and doc["status"] == "done"
    saved = json.loads((Path(doc["folder"]) / "metrics.json").read_text())
    assert saved["overrides"] == ["env.n_drones=5", "scenario=corridor", "eval.episodes=1"]


def test_a_central_checkpoint_at_another_n_is_one_clear_error(
    cli: object, trained: dict[str, Path]
) -> None:
    run = trained["central"]
    before = _tree(run)
    res = cli("eval", str(run), "env.n_drones=4")  # type: ignore[operator]
    assert res.code == 2 and res.out == ""
    assert res.err.count("\n") == 1 and res.err.startswith("error: checkpoint ")
    assert (
        "trained for ppo, squashed actions, central control, N = 9" in res.err
        and "N = 4" in res.err
    )
    assert _tree(run) == before  # nothing written


def test_eval_of_another_runs_checkpoint_names_both_algorithms(
    cli: object, trained: dict[str, Path], tmp_path: Path
) -> None:
    other = tmp_path / "a2c_run"
    cfg = load_config(SMOKE, ["agent=a2c", "train.progress=false", "eval.record_mcap=false"])
    run = training.new_run(cfg, root=tmp_path)
    training.start(cfg, run)
    run.rename(other)
    res = cli("eval", str(trained["central"]), "--checkpoint", str(other / "final.zip"))  # type: ignore[operator]
    assert res.code == 2
    assert "was trained for a2c" in res.err and "this config asks for ppo" in res.err


def test_same_seed_same_weights_and_metrics(tmp_path: Path) -> None:
    cfg = load_config(SMOKE, ["train.progress=false", "eval.record_mcap=false"])
    results = []
    for k in range(2):
        run = training.new_run(cfg, root=tmp_path / str(k))
        out = training.start(cfg, run)
        with zipfile.ZipFile(run / "final.zip") as z:
            results.append((hashlib.sha256(z.read("policy.pth")).hexdigest(), out.final.rows))
    assert results[0] == results[1]


@pytest.mark.filterwarnings("ignore:skipping ckpt_")
@pytest.mark.parametrize("case", ["no checkpoints", "done", "running", "corrupt only"])
def test_a_refused_resume_changes_nothing_on_disk(
    cli: object, trained: dict[str, Path], tmp_path: Path, case: str
) -> None:
    run = Path(shutil.copytree(trained["central"], tmp_path / "run"))
    if case == "no checkpoints":
        shutil.rmtree(run / "checkpoints")
    elif case == "corrupt only":
        for _, p in checkpoints(run / "checkpoints"):
            p.write_bytes(b"PK\x03\x04 cut")
    elif case == "running":  # this very process claims the run
        info = run_json(run)
        info.update(status="running", pid=os.getpid())
        (run / "run.json").write_text(json.dumps(info))
    before = _tree(run)
    extra = [] if case == "done" else ["train.total_timesteps=512"]
    res = cli("train", "--resume", str(run), *extra)  # type: ignore[operator]
    assert res.code == 2, res.output
    assert res.err.startswith("error: ") and res.err.count("\n") == 1
    expect = {
        "no checkpoints": "nothing to resume from",
        "corrupt only": "nothing to resume",
        "done": "is done at 256 timesteps",
        "running": "is being trained by process",
    }
    assert expect[case] in res.err
    assert _tree(run) == before


def test_resume_refuses_a_conf(cli: object, trained: dict[str, Path]) -> None:
    res = cli("train", "--resume", str(trained["central"]), SMOKE)  # type: ignore[operator]
    assert res.code == 2 and "drop CONF" in res.err


def _start_long(root: Path, *extra: str) -> tuple[subprocess.Popen[str], Path]:
    proc = spawn(["train", *LONG, *extra], root)
    run = wait_for(lambda: next(iter(root.glob("*/checkpoints/ckpt_*.zip")), None), proc)
    return proc, run.parents[1]


def _curves_hold_each_timestep_once(run: Path) -> None:
    for name, column in training.CURVES:
        steps = _rows(run / name, column)
        assert steps == sorted(steps), name
        if name != "episodes.csv":  # several flocks may end an episode on the same step
            assert len(steps) == len(set(steps)), name


@pytest.mark.e2e
def test_sigkill_leaves_a_stale_run_that_resumes_with_whole_curves(tmp_path: Path) -> None:
    proc, run = _start_long(tmp_path)
    wait_for(lambda: len(checkpoints(run / "checkpoints")) >= 3, proc)
    proc.kill()
    proc.wait()
    assert run_json(run)["status"] == "running" and Run.open(run).status == "stale"
    (run / "checkpoints" / "ckpt_999999999999.zip").write_bytes(b"PK\x03\x04 half written")
    (run / "checkpoints" / "ckpt_999999999998.tmp.zip").write_bytes(b"PK")  # an unfinished save
    good = [s for s, _ in checkpoints(run / "checkpoints") if s != 999999999999]
    rows_before = _rows(run / "logs" / "progress.csv", "time/total_timesteps")
    target = good[-1] + 1024
    resumed = spawn(["train", "--resume", str(run), f"train.total_timesteps={target}"], tmp_path)
    out, _ = resumed.communicate(timeout=300)
    assert resumed.returncode == 0, out
    assert "skipping ckpt_999999999999.zip" in out and f"resuming at {good[-1]:,}" in out
    info = run_json(run)
    assert info["status"] == "done" and info["timesteps"] >= target
    assert info["resumes"][0]["from"] == good[-1]
    rows = _rows(run / "logs" / "progress.csv", "time/total_timesteps")
    kept = [r for r in rows_before if r <= good[-1]]
    assert rows[: len(kept)] == kept and rows[len(kept)] > good[-1]  # rows before survive
    _curves_hold_each_timestep_once(run)
    lost = [r for r in rows_before if r > good[-1]]
    if lost:  # the stretch after the checkpoint was trained again; its old rows are kept aside
        assert _rows(run / "logs" / "progress.discarded.csv", "time/total_timesteps") == lost


@pytest.mark.e2e
def test_interrupts_and_resumes_keep_every_curve_row_once(tmp_path: Path) -> None:
    proc, run = _start_long(tmp_path)
    wait_for(
        lambda: (
            (run / "logs" / "progress.csv").is_file()
            and len(_rows(run / "logs" / "progress.csv", "time/total_timesteps")) >= 2
        ),
        proc,
    )
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 130, out
    assert run_json(run)["status"] == "interrupted" and "--resume" in out
    first = _rows(run / "logs" / "progress.csv", "time/total_timesteps")
    stopped = run_json(run)["timesteps"]
    resumed = spawn(
        ["train", "--resume", str(run), f"train.total_timesteps={stopped + 2048}"], tmp_path
    )
    out, _ = resumed.communicate(timeout=300)
    assert resumed.returncode == 0, out
    rows = _rows(run / "logs" / "progress.csv", "time/total_timesteps")
    assert rows[: len(first)] == first and len(rows) > len(first)
    _curves_hold_each_timestep_once(run)


@pytest.mark.e2e
def test_ctrl_c_to_a_pipeline_ends_interrupted(tmp_path: Path) -> None:
    """Ctrl-C reaches every process of `flockctl train … | tail -3`; tail dies, flockctl must
    still save, end `interrupted` and exit 130; its `run folder:` line reached the pipe."""
    rc, first = tmp_path / "rc", tmp_path / "first"
    train = " ".join([sys.executable, "-m", "flockctl", "train", *LONG])
    script = f"({train}; echo $? > {rc}) | tee {first} | tail -3"
    env = {**os.environ, "FLOCKCTL_RUNS": str(tmp_path)}
    shell = subprocess.Popen(
        ["bash", "-c", script],
        cwd=REPO,
        env=env,
        start_new_session=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    ckpt = wait_for(lambda: next(iter(tmp_path.glob("*/checkpoints/ckpt_*.zip")), None), shell)
    run = ckpt.parents[1]
    assert first.read_text().startswith(f"run folder: {run}")  # flushed at once
    os.killpg(shell.pid, signal.SIGINT)
    shell.communicate(timeout=120)
    wait_for(lambda: rc.is_file() and rc.read_text().strip(), timeout=60)
    assert rc.read_text().strip() == "130"
    assert run_json(run)["status"] == "interrupted"


def test_bad_agent_params_fail_before_a_run_folder_exists(cli: object, runs: Path) -> None:
    res = cli("train", SMOKE, "agent.params.n_stepz=8")  # type: ignore[operator]
    assert res.code == 2
    assert "agent.params.n_stepz: PPO takes no such argument" in res.err
    assert not list(runs.iterdir())


def test_critic_warmup_holds_the_actor_and_trains_the_critic(tmp_path: Path) -> None:
    import torch

    from flockctl.learn.checkpoint import load_weights

    cfg = load_config(SMOKE, ["train.progress=false", "train.critic_warmup=1000000"])
    run = training.new_run(cfg, root=tmp_path)
    training.start(cfg, run)
    fresh = training._model(cfg, run)  # the start, as built for this seed
    load_weights(fresh, run / "final.zip", cfg)
    trained = fresh.policy.state_dict()
    start = training._model(cfg, run).policy.state_dict()
    actor = [
        k for k in start if k.startswith(("mlp_extractor.policy_net", "action_net", "log_std"))
    ]
    critic = [k for k in start if k.startswith(("mlp_extractor.value_net", "value_net"))]
    assert actor and critic
    assert all(torch.equal(start[k], trained[k]) for k in actor)
    assert any(not torch.equal(start[k], trained[k]) for k in critic)
    bad = load_config(SMOKE, ["agent=sac", "train.critic_warmup=10"])
    with pytest.raises(Exception, match="PPO and A2C only"):
        preflight(bad, "train")
