"""Wall time of a study: 4 short trials with --jobs 1 and --jobs 2, on both engines; with
``--threads``, the shared experiment's trials two at a time on one torch thread each against
one at a time on two.

Each row runs `flockctl sweep` (as a user would, in a child process) on the smoke experiment
with `train.total_timesteps` raised so that a trial takes about 20 s, and reports the
sweep's wall time, the trials' own time (the sum of what the workers measured), the overhead
the sweep adds per trial, and the ratio to `--jobs 1`. Ray's row also states the start-up of
the Ray instance the sweep starts for itself. Run: `python benchmarks/study_throughput.py`.

``--threads`` sweeps 4 seeds of the recommended experiment (``conf/shared.yaml``, a quick
tune) twice: ``--jobs 2`` with ``agent.torch_threads=1`` (the default) and ``--jobs 1`` with
``agent.torch_threads=2``, and reports wall time and training timesteps/s per trial.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


QUICK_TUNE = ["baseline.tune_budget=32", "baseline.tune_population=16", "baseline.tune_seeds=4"]


def sweep(
    root: Path,
    jobs: int,
    engine: str,
    steps: int,
    conf: str = "conf/study/smoke.yaml",
    extra: tuple[str, ...] = (),
) -> dict[str, float]:
    """Run one sweep; return its wall time and its trials' and tune's own seconds."""
    args = [
        sys.executable,
        "-m",
        "flockctl",
        "sweep",
        str(REPO / conf),
        "seed=range(4)",
        f"train.total_timesteps={steps}",
        "train.eval_every=100000",
        "train.checkpoint_every=100000",
        *extra,
        "--jobs",
        str(jobs),
        "--engine",
        engine,
    ]
    env = {**os.environ, "FLOCKCTL_RUNS": str(root)}
    t0 = time.perf_counter()
    out = subprocess.run(args, cwd=REPO, env=env, capture_output=True, text=True, check=True)
    wall = time.perf_counter() - t0
    folder = Path(out.stdout.splitlines()[0].removeprefix("study folder: "))
    study = json.loads((folder / "study.json").read_text())
    trials = sum(t["seconds"] for t in study["trials"])
    tunes = sum(c["seconds"] for c in study["cells"])
    return {"wall": wall, "trials": trials, "tunes": tunes, "n": len(study["trials"])}


def ray_startup() -> float:
    """Seconds for `ray.init(num_cpus=2)` to return, in a fresh process."""
    code = (
        "import time, ray; t = time.perf_counter(); ray.init(num_cpus=2, "
        "include_dashboard=False); print(time.perf_counter() - t); ray.shutdown()"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return float(out.stdout.strip().splitlines()[-1])


def threads(steps: int) -> list[dict[str, float]]:
    """Two trials on two cores (one torch thread each) against one on two threads."""
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for jobs, n in ((2, 1), (1, 2)):
            extra = ("train.until=budget", f"agent.torch_threads={n}", *QUICK_TUNE)
            r = sweep(Path(tmp) / f"j{jobs}", jobs, "local", steps, "conf/shared.yaml", extra)
            rows.append({"jobs": jobs, "torch_threads": n, **r, "per_trial": r["trials"] / r["n"]})
    return rows


def main() -> None:
    """Print the table (or JSON rows)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=60000, help="timesteps per trial (~20 s each)")
    ap.add_argument("--engines", default="local,ray")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--threads", action="store_true", help="jobs × torch threads instead")
    args = ap.parse_args()
    if args.threads:
        steps = args.steps if args.steps != 60000 else 500_000
        found = threads(steps)
        print(f"4 trials of conf/shared.yaml, {steps:,} timesteps each")
        print("| jobs | torch threads | sweep wall [s] | trial's own [s] | timesteps/s per trial |")
        print("|---|---|---|---|---|")
        for r in found:
            print(
                f"| {r['jobs']} | {r['torch_threads']} | {r['wall']:.0f} | {r['per_trial']:.0f} "
                f"| {steps / r['per_trial']:,.0f} |"
            )
        return
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for engine in args.engines.split(","):
            one = sweep(Path(tmp) / f"{engine}1", 1, engine, args.steps)
            two = sweep(Path(tmp) / f"{engine}2", 2, engine, args.steps)
            for jobs, r in ((1, one), (2, two)):
                own = r["trials"] + r["tunes"]
                overhead = (r["wall"] * jobs - own) / r["n"]
                rows.append(
                    {
                        "engine": engine,
                        "jobs": jobs,
                        "wall": r["wall"],
                        "own": own,
                        "overhead_per_trial": overhead,
                        "ratio": r["wall"] / one["wall"],
                    }
                )
        startup = ray_startup() if "ray" in args.engines else None
    if args.json:
        print(json.dumps({"rows": rows, "ray_startup": startup}, indent=2))
        return
    print(
        "| engine | jobs | wall [s] | trials' own [s] | sweep overhead per trial [s] | "
        "wall / jobs=1 |"
    )
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['engine']} | {r['jobs']} | {r['wall']:.1f} | {r['own']:.1f} | "
            f"{r['overhead_per_trial']:.2f} | {r['ratio']:.2f} |"
        )
    if startup is not None:
        print(f"\nray.init(num_cpus=2) in a fresh process: {startup:.1f} s")


if __name__ == "__main__":
    main()
