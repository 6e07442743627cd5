"""Time to a return: how soon a training configuration reaches the return a reference one
reaches at its budget, in wall time on one core (idle, or with the other cores busy).

Each *arm* is a source tree (this checkout, or a git worktree of another commit) and a list
of overrides. For every world and training seed the arms take turns, one fresh process at a
time pinned to CPU 0, as a study's worker runs a trial (one numba and one torch thread; the
trial's config is the study file's with ``scenario=WORLD seed=K`` and, where the tree knows
it, ``train.until=budget``, so the whole curve is there; started from the world's tuned
constant law; an arm whose overrides say ``agent.init_gains=feedback`` first tunes its own
feedback law from that constant law, ``baseline tune --law feedback --start``, on its own
clock). ``--state busy`` keeps every other CPU spinning while a trial runs;
``--state pair`` runs two lanes, one per CPU, so each trial has the other core busy with
another trial.

The first arm is the reference. Per world: R is the median over seeds of its best periodic
evaluation up to its last one (what ``best.zip`` would select), T the median wall time to
that last evaluation. For every arm, a seed's time to R is the wall time (from its process's
start) of the first periodic evaluation whose best-so-far reaches R, and the arm's time to R
is the median over seeds (a seed that never reaches R counts as never). Timesteps/s alone
does not enter: an arm that steps faster but learns less per step reaches R later.

    git worktree add ../flockctl-ref <commit>
    python benchmarks/learning_speed.py --arm ref:../flockctl-ref --arm new:. \\
        --worlds nofly,corridor --seeds 0,1,2 --out runs/bench-learning-idle
    python benchmarks/learning_speed.py ... --state busy --out runs/bench-learning-busy
    python benchmarks/learning_speed.py --report runs/bench-learning-idle   # the table again

An arm is ``LABEL:TREE[:OVERRIDE ...]`` (overrides space-separated). Finished trials are kept:
a second call with the same ``--out`` runs only what is missing. ``--parallel K`` runs K
trials at once, unpinned, for learning curves only (its times are not comparable).
"""

from __future__ import annotations

import argparse
import csv
import json
import multiprocessing as mp
import os
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

STUDY = "conf/study/worlds.yaml"
"""The experiment whose trials are timed (each tree's own copy)."""


@dataclass(frozen=True)
class Arm:
    label: str
    tree: Path
    overrides: tuple[str, ...]

    @classmethod
    def parse(cls, text: str) -> Arm:
        label, tree, *rest = text.split(":", 2)
        return cls(label, Path(tree).resolve(), tuple(rest[0].split()) if rest else ())


def _spin() -> None:
    while True:
        pass


def child(spec: dict[str, object]) -> None:
    """One trial in this process (its tree first on sys.path, cwd = the tree)."""
    t0 = time.perf_counter()
    cpu = spec.get("cpu")
    if isinstance(cpu, int):
        os.sched_setaffinity(0, {cpu})
    sys.path.insert(0, str(spec["tree"]))
    import numba
    import torch

    from flockctl.config import load_config
    from flockctl.learn import callbacks, training

    numba.set_num_threads(1)
    torch.set_num_threads(1)
    out = Path(str(spec["out"]))
    times: list[tuple[int, float]] = []
    evaluate = callbacks.Evaluations.evaluate

    def timed(self: object, model: object) -> object:
        result = evaluate(self, model)  # type: ignore[arg-type]
        times.append((int(model.num_timesteps), time.perf_counter() - t0))  # type: ignore[attr-defined]
        (out / "times.json").write_text(json.dumps(times))
        return result

    callbacks.Evaluations.evaluate = timed  # type: ignore[method-assign]
    overrides = [*spec["overrides"], f"scenario={spec['world']}", f"seed={spec['seed']}"]  # type: ignore[misc]
    from flockctl.config.schema import TrainConfig

    if "until" in TrainConfig.model_fields and not any(
        o.startswith("train.until=") for o in overrides
    ):
        overrides.append("train.until=budget")  # the whole curve: time to R is read off it
    cfg = load_config(STUDY, overrides)
    out.mkdir(parents=True, exist_ok=True)
    against = Path(str(spec["tune"]))
    tuned: dict[str, float] = {}
    if cfg.agent.init_gains == "feedback":  # its own feedback tune, on the arm's clock
        from flockctl.baselines.tuner import tune_run
        from flockctl.runs import create_run

        fb_cfg = load_config(STUDY, [*overrides, "baseline.law=feedback"])
        folder = create_run("tune", fb_cfg, root=out, name="feedback-tune")
        tune_run(fb_cfg, folder, start=against)
        against = folder
        tuned["tune_seconds"] = time.perf_counter() - t0
    run = training.new_run(cfg, root=out, name="run")
    training.start(cfg, run, against=against)
    (out / "done.json").write_text(json.dumps({"seconds": time.perf_counter() - t0, **tuned}))


def tune(world: str, folder: Path, tree: Path) -> Path:
    """The world's constant law, tuned once by the reference arm's tree (every arm reads its
    config: a newer tree reads an older one's, not always the reverse)."""
    run = folder / world
    if (run / "best_gains.json").is_file():
        return run
    if run.exists():
        import shutil

        shutil.rmtree(run)
    folder.mkdir(parents=True, exist_ok=True)
    script = (
        "import sys; from pathlib import Path;"
        "from flockctl.baselines.tuner import tune_run;"
        "from flockctl.config import load_config;"
        "from flockctl.runs import create_run;"
        f"cfg = load_config({STUDY!r}, ['scenario={world}']);"
        f"tune_run(cfg, create_run('tune', cfg, root=Path({str(folder.resolve())!r}),"
        f" name={world!r}))"
    )
    env = {**os.environ, "PYTHONPATH": str(tree)}
    subprocess.run([sys.executable, "-c", script], cwd=tree, env=env, check=True)
    return run


def launch(spec: dict[str, object], tree: Path) -> subprocess.Popen[bytes]:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    log = Path(str(spec["out"])).with_suffix(".log").open("wb")
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", json.dumps(spec)]
    return subprocess.Popen(cmd, cwd=tree, env=env, stdout=log, stderr=subprocess.STDOUT)


def trial_dir(out: Path, arm: str, world: str, seed: int) -> Path:
    return out / arm / f"{world}_s{seed}"


def run_all(args: argparse.Namespace, arms: list[Arm]) -> None:
    tunes = {w: tune(w, args.out / "tunes", arms[0].tree) for w in args.worlds}
    queue = [
        (arm, w, s)
        for w in args.worlds
        for s in args.seeds
        for arm in arms
        if not (trial_dir(args.out, arm.label, w, s) / "done.json").is_file()
    ]
    cpus = sorted(os.sched_getaffinity(0))
    specs = [_spec(args, tunes, arm, w, s) for arm, w, s in queue]
    if args.state == "pair":
        _pairs(specs, cpus[:2])
        return
    running: list[subprocess.Popen[bytes]] = []
    for spec in specs:
        out = Path(str(spec["out"]))
        spec["cpu"] = cpus[0] if args.parallel == 1 else None
        print(f"{time.strftime('%H:%M:%S')} {spec['label']} {spec['world']} seed {spec['seed']}")
        if args.parallel > 1:
            running.append(launch(spec, Path(str(spec["tree"]))))
            while len(running) >= args.parallel:
                running = [p for p in running if p.poll() is None]
                time.sleep(1)
            continue
        spinners = []
        if args.state == "busy":
            for c in cpus[1:]:
                p = mp.Process(target=_spin, daemon=True)
                p.start()
                assert p.pid is not None
                os.sched_setaffinity(p.pid, {c})
                spinners.append(p)
        try:
            if launch(spec, Path(str(spec["tree"]))).wait() != 0:
                print(f"  failed: see {out.with_suffix('.log')}", flush=True)
        finally:
            for p in spinners:
                p.terminate()
                p.join()
    for p in running:
        p.wait()


def _spec(
    args: argparse.Namespace, tunes: dict[str, Path], arm: Arm, world: str, seed: int
) -> dict[str, object]:
    """A trial's child spec; its folder emptied of an unfinished attempt."""
    out = trial_dir(args.out, arm.label, world, seed)
    if out.exists():
        import shutil

        shutil.rmtree(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    return {
        "label": arm.label,
        "tree": str(arm.tree),
        "overrides": list(arm.overrides),
        "world": world,
        "seed": seed,
        "tune": str(tunes[world].resolve()),
        "out": str(out.resolve()),
    }


def _pairs(specs: list[dict[str, object]], cpus: list[int]) -> None:
    """``--state pair``: two lanes, one per CPU, each trial pinned to its lane's CPU, so
    every trial runs with the other core busy (with the next trial, or a spinner once the
    queue is empty), as two trials of a sweep run on two cores."""
    lanes: dict[int, subprocess.Popen[bytes] | None] = dict.fromkeys(cpus)
    logs: dict[int, Path] = {}
    spinners: dict[int, mp.Process] = {}
    queue = list(specs)
    while queue or any(p is not None for p in lanes.values()):
        for cpu, proc in lanes.items():
            if proc is not None and proc.poll() is None:
                continue
            if proc is not None and proc.returncode != 0:
                print(f"  failed: see {logs[cpu]}", flush=True)
            lanes[cpu] = None
            if queue:
                spec = {**queue.pop(0), "cpu": cpu}
                print(
                    f"{time.strftime('%H:%M:%S')} cpu {cpu}: {spec['label']} {spec['world']} "
                    f"seed {spec['seed']}",
                    flush=True,
                )
                lanes[cpu] = launch(spec, Path(str(spec["tree"])))
                logs[cpu] = Path(str(spec["out"])).with_suffix(".log")
            elif cpu not in spinners and any(p is not None for p in lanes.values()):
                spinners[cpu] = mp.Process(target=_spin, daemon=True)
                spinners[cpu].start()
                assert spinners[cpu].pid is not None
                os.sched_setaffinity(spinners[cpu].pid, {cpu})  # type: ignore[arg-type]
        time.sleep(1)
    for p in spinners.values():
        p.terminate()
        p.join()


@dataclass
class Curve:
    """One trial: (timesteps, seconds, best so far) at each periodic evaluation."""

    points: list[tuple[int, float, float]]
    rate: float
    """Training timesteps/s between the first and the last evaluation."""

    @classmethod
    def read(cls, folder: Path) -> Curve | None:
        evals, times = folder / "run" / "evals.csv", folder / "times.json"
        if not (evals.is_file() and times.is_file() and (folder / "done.json").is_file()):
            return None
        rows = list(csv.DictReader(evals.open()))
        stamps = json.loads(times.read_text())
        best, points = -float("inf"), []
        for row, (steps, seconds) in zip(rows, stamps, strict=False):
            best = max(best, float(row["return"]))
            points.append((int(steps), float(seconds), best))
        (s0, t0, _), (s1, t1, _) = points[0], points[-1]
        return cls(points, (s1 - s0) / max(t1 - t0, 1e-9))

    def time_to(self, target: float) -> tuple[float, int] | None:
        """(seconds, timesteps) of the first evaluation whose best so far reaches target."""
        return next(((t, s) for s, t, b in self.points if b >= target), None)


def _median_time(times: list[float | None]) -> float | None:
    """Median of per-seed times where a missing one (never reached) is infinite."""
    ordered = sorted(t if t is not None else float("inf") for t in times)
    m = statistics.median(ordered)
    return None if m == float("inf") else m


def report(out: Path) -> None:
    meta = json.loads((out / "arms.json").read_text())
    arms, worlds, seeds = meta["arms"], meta["worlds"], meta["seeds"]
    ref = arms[0]
    print(f"{out.name}: state {meta['state']}; R and T from arm '{ref}'")
    head = (
        f"{'world':<9} {'arm':<10} {'seeds':>5} {'steps/s':>8} {'best at end':>11} "
        f"{'R':>8} {'T [s]':>7} {'time to R [s]':>13} {'T / time':>8} {'steps at R':>11}"
    )
    print(head)
    for w in worlds:
        curves = {
            a: [c for s in seeds if (c := Curve.read(trial_dir(out, a, w, s))) is not None]
            for a in arms
        }
        if not curves[ref]:
            continue
        target = statistics.median(c.points[-1][2] for c in curves[ref])
        span = statistics.median(c.points[-1][1] for c in curves[ref])
        for a in arms:
            cs = curves[a]
            if not cs:
                continue
            reach = [c.time_to(target) for c in cs]
            t = _median_time([r[0] if r else None for r in reach])
            steps = [r[1] for r in reach if r]
            print(
                f"{w:<9} {a:<10} {len(cs):>5} {statistics.median(c.rate for c in cs):>8,.0f} "
                f"{statistics.median(c.points[-1][2] for c in cs):>11.2f} {target:>8.2f} "
                f"{span:>7.0f} {t if t is not None else float('nan'):>13.0f} "
                f"{(span / t) if t else float('nan'):>7.2f}x "
                f"{statistics.median(steps) if steps else float('nan'):>11,.0f}"
            )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--arm", action="append", default=[], help="LABEL:TREE[:OVERRIDES]")
    ap.add_argument("--worlds", default="nofly,corridor")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--state", choices=("idle", "busy", "pair"), default="idle")
    ap.add_argument("--parallel", type=int, default=1)
    ap.add_argument("--out", type=Path, default=Path("runs/bench-learning"))
    ap.add_argument("--report", type=Path, help="print the table of a finished --out")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(json.loads(args.child))
        return
    if args.report:
        report(args.report)
        return
    arms = [Arm.parse(a) for a in args.arm]
    if not arms:
        ap.error("give at least one --arm")
    args.worlds = args.worlds.split(",")
    args.seeds = [int(s) for s in args.seeds.split(",")]
    args.out.mkdir(parents=True, exist_ok=True)
    meta = {
        "arms": [a.label for a in arms],
        "trees": {a.label: str(a.tree) for a in arms},
        "overrides": {a.label: list(a.overrides) for a in arms},
        "worlds": args.worlds,
        "seeds": args.seeds,
        "state": args.state,
    }
    (args.out / "arms.json").write_text(json.dumps(meta, indent=2))
    run_all(args, arms)
    report(args.out)


if __name__ == "__main__":
    main()
