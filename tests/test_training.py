"""Training end to end on a tiny budget: train → eval, resume after SIGKILL, safe loading."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import pytest
import torch
from typer.testing import CliRunner

from flockctl.agents import CKPT, CheckpointError, build_model, load_weights, restore, save_state
from flockctl.cli.main import app
from flockctl.config import load_config
from flockctl.envs.vec import make_vec_env
from flockctl.runs import create_run
from flockctl.training import train

REPO = Path(__file__).resolve().parents[1]
SMOKE = str(REPO / "conf" / "smoke.yaml")
runner = CliRunner()


@pytest.fixture
def runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv("FLOCKCTL_RUNS", str(tmp_path))
    return tmp_path


def _only_run(root: Path) -> Path:
    (run,) = [p for p in root.iterdir() if (p / "run.json").exists()]
    return run


@pytest.mark.parametrize("control", ["central", "shared"])
def test_smoke_train_then_eval(runs: Path, control: str) -> None:
    res = runner.invoke(app, ["train", SMOKE, f"env.control={control}"])
    assert res.exit_code == 0, res.output
    run = _only_run(runs)
    info = json.loads((run / "run.json").read_text())
    assert info["status"] == "done" and info["kind"] == "train"
    for name in ("config.yaml", "best.zip", "final.zip", "evals.csv", "episodes.csv",
                 "logs/progress.csv", "metrics.json"):  # fmt: skip
        assert (run / name).exists(), name
    assert list((run / "checkpoints").glob("ckpt_*.zip"))
    assert len(list((run / "episodes").glob("*.mcap"))) == 2
    res = runner.invoke(app, ["eval", str(run), "--deterministic", "--episodes", "2"])
    assert res.exit_code == 0, res.output
    assert "baseline.gains" in res.output and "return − baseline.gains" in res.output
    (out,) = (run / "evals").glob("2*/metrics.json")
    assert len(json.loads(out.read_text())["episodes"]) == 2
    res = runner.invoke(app, ["plot", str(run)])
    assert res.exit_code == 0, res.output
    for name in ("training", "trajectories", "gains", "metrics", "reward_field", "penalty"):
        assert (run / "plots" / f"{name}.png").stat().st_size > 10_000, name
    episode = sorted((run / "episodes").glob("*.mcap"))[0]
    res = runner.invoke(app, ["replay", str(episode), "--out", str(run / "ep.gif")])
    assert res.exit_code == 0, res.output
    assert (run / "ep.gif").stat().st_size > 10_000


def test_shared_policy_runs_at_another_n(runs: Path) -> None:
    assert runner.invoke(app, ["train", SMOKE, "env.control=shared"]).exit_code == 0
    run = _only_run(runs)
    res = runner.invoke(app, ["eval", str(run), "--episodes", "1", "env.n_drones=5"])
    assert res.exit_code == 0, res.output


def test_central_checkpoint_at_another_n_is_one_clear_error(runs: Path) -> None:
    assert runner.invoke(app, ["train", SMOKE]).exit_code == 0
    run = _only_run(runs)
    res = runner.invoke(app, ["eval", str(run), "--episodes", "1", "env.n_drones=4"])
    assert res.exit_code == 2
    assert "best.zip does not fit this config" in res.output
    assert "size mismatch" in res.output
    cut = run / "cut.zip"
    data = (run / "best.zip").read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    res = runner.invoke(app, ["eval", str(run), "--checkpoint", str(cut)])
    assert res.exit_code == 2 and "truncated or corrupt" in res.output
    res = runner.invoke(app, ["eval", str(run), "--checkpoint", str(run / "nope.zip")])
    assert res.exit_code == 2 and "checkpoint not found" in res.output


def test_loading_runs_no_code_from_the_checkpoint(tmp_path: Path) -> None:
    cfg = load_config(SMOKE)
    model = build_model(cfg, make_vec_env(cfg, n_flocks=1))
    good = tmp_path / "model.zip"
    model.save(good)
    marker = tmp_path / "pwned"
    payload = (
        "import pickle, os\n"
        "class P:\n"
        f"    def __reduce__(self): return (os.system, ('touch {marker}',))\n"
        "print(pickle.dumps(P()).hex())\n"
    )
    evil = bytes.fromhex(subprocess.check_output([sys.executable, "-c", payload], text=True))
    crafted = tmp_path / "crafted.zip"
    with zipfile.ZipFile(good) as src, zipfile.ZipFile(crafted, "w") as dst:
        for item in src.infolist():
            body = src.read(item.filename)
            if item.filename == "data":
                body = json.dumps({"policy_class": {":serialized:": evil.hex()}}).encode()
            dst.writestr(item, body)
    fresh = build_model(cfg, make_vec_env(cfg, n_flocks=1))
    load_weights(fresh, crafted)
    assert not marker.exists()
    for a, b in zip(model.policy.state_dict().values(), fresh.policy.state_dict().values(),
                    strict=True):  # fmt: skip
        assert torch.equal(a, b)
    with pytest.raises(CheckpointError, match="not found"):
        load_weights(fresh, tmp_path / "missing.zip")


def _weights_hash(path: Path) -> str:
    with zipfile.ZipFile(path) as z:
        return hashlib.sha256(z.read("policy.pth")).hexdigest()


def test_same_seed_same_weights_and_metrics(tmp_path: Path) -> None:
    cfg = load_config(SMOKE, ["train.progress=false", "eval.record_mcap=false"])
    results = []
    for k in range(2):
        run = create_run("train", cfg, root=tmp_path / str(k))
        out = train(cfg, run)
        assert out.final is not None
        results.append((_weights_hash(run / "final.zip"), out.final.rows))
    assert results[0] == results[1]


def _spawn(args: list[str], env_runs: Path) -> subprocess.Popen[str]:
    env = {**os.environ, "FLOCKCTL_RUNS": str(env_runs)}
    cmd = [sys.executable, "-m", "flockctl", *args]
    return subprocess.Popen(
        cmd, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )


def _wait_for_checkpoint(root: Path, proc: subprocess.Popen[str], timeout: float = 120) -> Path:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        found = [p for p in root.glob("*/checkpoints/ckpt_*.zip") if CKPT.search(p.name)]
        if found:
            return found[0].parents[1]
        assert proc.poll() is None, proc.stdout.read() if proc.stdout else ""
        time.sleep(0.2)
    raise AssertionError("no checkpoint appeared")


LONG = [SMOKE, "train.total_timesteps=200000", "train.checkpoint_every=512",
        "train.eval_every=100000"]  # fmt: skip


def test_sigkill_then_resume(tmp_path: Path) -> None:
    proc = _spawn(["train", *LONG], tmp_path)
    run = _wait_for_checkpoint(tmp_path, proc)
    time.sleep(1.0)
    proc.kill()
    proc.wait()
    (run / "checkpoints" / "ckpt_999999999999.zip").write_bytes(b"PK\x03\x04 half written")
    (run / "checkpoints" / "ckpt_999999999998.tmp.zip").write_bytes(b"PK")  # an unfinished save
    # the kill may land mid-save and leave a ckpt_….tmp.zip: the library never reads those
    names = [CKPT.search(p.name) for p in (run / "checkpoints").glob("ckpt_*.zip")]
    steps = sorted(int(m.group(1)) for m in names if m and m.group(1) != "999999999999")
    env = {**os.environ, "FLOCKCTL_RUNS": str(tmp_path)}
    resumed = subprocess.run(
        [sys.executable, "-m", "flockctl", "train", "--resume", str(run),
         f"train.total_timesteps={steps[-1] + 1024}"],
        cwd=REPO, env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    assert "skipping ckpt_999999999999.zip" in resumed.stderr
    info = json.loads((run / "run.json").read_text())
    assert info["status"] == "done" and info["timesteps"] >= steps[-1] + 1024
    assert (run / "final.zip").exists()


def test_sigint_stops_cleanly_with_exit_130(tmp_path: Path) -> None:
    proc = _spawn(["train", *LONG], tmp_path)
    run = _wait_for_checkpoint(tmp_path, proc)
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 130, out
    info = json.loads((run / "run.json").read_text())
    assert info["status"] == "interrupted"
    assert "--resume" in out


def test_bad_agent_params_fail_before_a_run_folder_exists(runs: Path) -> None:
    res = runner.invoke(app, ["train", SMOKE, "agent.params.n_stepz=8"])
    assert res.exit_code == 2
    assert "agent.params.n_stepz: PPO takes no such argument" in res.output
    assert not list(runs.iterdir())


def test_off_policy_resume_restores_the_replay_buffer(tmp_path: Path) -> None:
    cfg = load_config(SMOKE, ["agent=sac", "agent.params.buffer_size=2000",
                              "agent.params.learning_starts=50"])  # fmt: skip
    model = build_model(cfg, make_vec_env(cfg))
    model.learn(200)
    save_state(model, tmp_path)
    fresh = build_model(cfg, make_vec_env(cfg))
    assert restore(fresh, tmp_path) == model.num_timesteps
    a, b = model.replay_buffer, fresh.replay_buffer
    assert a is not None and b is not None and a.pos == b.pos and a.pos > 0
    assert (a.observations == b.observations).all() and (a.rewards == b.rewards).all()


def test_even_minibatch_splits_the_rollout() -> None:
    from flockctl.agents import even_minibatch

    assert even_minibatch(9216, 1152) == 1152  # 8 flocks × 9 drones × 128 steps
    assert even_minibatch(1024, 1152) == 1024  # central: one minibatch
    assert even_minibatch(2304, 1024) == 1152
    assert all(r % even_minibatch(r, t) == 0 for r in (640, 1000, 4608) for t in (64, 300))
