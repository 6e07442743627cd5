"""Cost of recording an episode: ``/scene`` encoding and the whole ``EpisodeWriter.write``.

Every evaluated episode is recorded, so both are on the evaluation path. For N = 9 and
N = 100 drones (synthetic flights at the default density, trail_length 100, labels on) this
times, per step, ``SceneBuilder.encode`` alone and ``EpisodeWriter.write`` (all five channels,
compression, file writes), and gives the file's size. The first ``trail_length`` steps of
each run are untimed, so the trails are full, as they are for most of an episode. Figures are
medians over the timed steps of ``--repeats`` runs, in µs per step.

    python benchmarks/mcap_scene.py                    # the working tree
    python benchmarks/mcap_scene.py --baseline HEAD    # ... next to a git revision

``--baseline REV`` exports ``flockctl/`` at REV (``git archive``) into a temporary directory
outside the checkout and times it in a subprocess, so old and new run on the same frames and
machine, one after the other. Run it on an idle machine; it uses one core.
"""

from __future__ import annotations

import argparse
import gc
import io
import json
import math
import os
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path
from typing import Any

CASES = (9, 100)
TRAIL = 100
REPO = Path(__file__).resolve().parent.parent


def make_frames(n: int, steps: int) -> list[Any]:
    """``steps`` + 1 frames of n drones on smooth random flights; nobody lands.

    Synthetic rather than simulated, so a baseline and the working tree time the very same
    frames, whatever state the simulator is in; the encoders only see the numbers.
    """
    import numpy as np

    from flockctl.trace import ARRAY_FIELDS, StepFrame

    rng = np.random.default_rng(0)
    side = 100.0 * math.sqrt(n / 9)  # the default density of 9 drones on 100 m × 100 m
    dt = 0.1
    pos = rng.uniform(0.0, side, (n, 2))
    heading = rng.uniform(-math.pi, math.pi, n)
    speed = rng.uniform(2.0, 6.0, n)
    dest = rng.uniform(0.0, side, (n, 2))
    frames = []
    for step in range(steps + 1):
        heading = heading + rng.normal(0.0, 0.05, n)
        vel = speed[:, None] * np.stack([np.cos(heading), np.sin(heading)], axis=1)
        pos = pos + dt * vel
        # the other per-drone fields only fill /flock/*: noise of their (current) shapes
        fill: dict[str, Any] = {
            k: rng.normal(0.0, 1.0, (n, *shape)) for k, shape in ARRAY_FIELDS.items()
        }
        fill |= {"positions": pos.copy(), "velocities": vel, "destinations": dest}
        fill |= {"landed": np.zeros(n, dtype=bool), "flockmates": rng.integers(0, n, n)}
        frames.append(
            StepFrame(
                step=step,
                time=step * dt,
                **fill,
                penalty=-0.01,
                reward=float(rng.normal()),
                metrics={"polarisation": float(rng.uniform())},
            )
        )
    return frames


def _median_us(samples: list[int]) -> float:
    return statistics.median(samples) / 1e3


def time_case(n: int, repeats: int, timed: int) -> dict[str, float]:
    """Median µs per step of the scene encoding and of ``EpisodeWriter.write`` for n drones."""
    from flockctl.io.scene import SceneBuilder, SceneStyle
    from flockctl.io.writer import EpisodeWriter

    style = SceneStyle(trail_length=TRAIL, labels=True)
    frames = make_frames(n, TRAIL + timed)
    stamps = [round(f.time * 1e9) for f in frames]
    scene: list[int] = []
    write: list[int] = []
    clock = time.perf_counter_ns
    gc.disable()  # as timeit does: a collection mid-run measures the interpreter, not the step
    try:
        for _ in range(repeats):
            builder = SceneBuilder(style)
            for k, frame in enumerate(frames):
                t0 = clock()
                builder.encode(frame, stamps[k])
                if k >= TRAIL:
                    scene.append(clock() - t0)
            with tempfile.TemporaryDirectory() as tmp:
                with EpisodeWriter(Path(tmp) / "bench.mcap", {"seed": "0"}, scene=style) as w:
                    for k, frame in enumerate(frames):
                        t0 = clock()
                        w.write(frame)
                        if k >= TRAIL:
                            write.append(clock() - t0)
                size = (Path(tmp) / "bench.mcap").stat().st_size
            gc.collect()
    finally:
        gc.enable()
    return {"n": n, "scene_us": _median_us(scene), "write_us": _median_us(write), "bytes": size}


def run_here(repeats: int, timed: int) -> list[dict[str, float]]:
    """Every case against the ``flockctl`` this interpreter imports."""
    return [time_case(n, repeats, timed) for n in CASES]


def run_revision(rev: str, repeats: int, timed: int) -> list[dict[str, float]]:
    """Every case against ``flockctl/`` as of git revision ``rev``, in a subprocess."""
    with tempfile.TemporaryDirectory() as tmp:
        archive = subprocess.run(
            ["git", "-C", str(REPO), "archive", "--format=tar", rev, "flockctl"],
            check=True,
            capture_output=True,
        ).stdout
        with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
            tar.extractall(tmp, filter="data")
        # PYTHONPATH precedes the editable install's finder, so ``flockctl`` is the export.
        env = {**os.environ, "PYTHONPATH": tmp}
        out = subprocess.run(
            [sys.executable, __file__, "--worker", f"--repeats={repeats}", f"--steps={timed}"],
            check=True,
            stdout=subprocess.PIPE,
            env=env,
            cwd=tmp,
            text=True,
        ).stdout
    return json.loads(out)


def main() -> None:
    """Time the working tree (and ``--baseline``), print a table or JSON rows."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--baseline", metavar="REV", help="also time flockctl/ at this git revision")
    ap.add_argument("--repeats", type=int, default=5, help="runs per case")
    ap.add_argument("--steps", type=int, default=200, help="timed steps per run (after warm-up)")
    ap.add_argument("--json", action="store_true", help="print JSON rows")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        print(json.dumps(run_here(args.repeats, args.steps)))
        return
    old = run_revision(args.baseline, args.repeats, args.steps) if args.baseline else None
    new = run_here(args.repeats, args.steps)
    if args.json:
        print(json.dumps({"baseline": old, "current": new}))
        return
    print(f"median µs per step, trail_length {TRAIL}, labels on, {args.repeats}×{args.steps} steps")
    head = f"{'N':>4}  {'':<9} {'scene':>9} {'write':>9} {'file':>10}"
    print(head)
    for k, row in enumerate(new):
        rows = [(args.baseline, old[k]), ("current", row)] if old else [("current", row)]
        for name, r in rows:
            print(
                f"{r['n']:>4}  {name[:9]:<9} {r['scene_us']:>9.1f} {r['write_us']:>9.1f} "
                f"{r['bytes'] / 1e3:>8.0f}kB"
            )
        if old:
            o = old[k]
            print(
                f"{'':>4}  {'ratio':<9} {row['scene_us'] / o['scene_us']:>8.2f}x "
                f"{row['write_us'] / o['write_us']:>8.2f}x {row['bytes'] / o['bytes']:>9.2f}x"
            )


if __name__ == "__main__":
    main()
