"""Wall time of a study: 4 short trials with --jobs 1 and --jobs 2, on both engines.

Each row runs `flockctl sweep` (as a user would, in a child process) on the smoke experiment
with `train.total_timesteps` raised so that a trial takes about 20 s, and reports the
sweep's wall time, the trials' own time (the sum of what the workers measured), the overhead
the sweep adds per trial, and the ratio to `--jobs 1`. Ray's row also states the start-up of
the Ray instance the sweep starts for itself. Run: `python benchmarks/study_throughput.py`.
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


def sweep(root: Path, jobs: int, engine: str, steps: int) -> dict[str, float]:
    """Run one sweep; return its wall time and its trials' and tune's own seconds."""
    args = [
        sys.executable,
        "-m",
        "flockctl",
        "sweep",
        str(REPO / "conf" / "study" / "smoke.yaml"),
        "seed=range(4)",
        f"train.total_timesteps={steps}",
        "train.eval_every=100000",
        "train.checkpoint_every=100000",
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


def main() -> None:
    """Print the table (or JSON rows)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=60000, help="timesteps per trial (~20 s each)")
    ap.add_argument("--engines", default="local,ray")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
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
