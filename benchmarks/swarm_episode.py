"""One recorded episode of the swarm world at each N: wall time, steps/s, MB of MCAP, read-back.

The scaling table of docs/performance.md: ``env=swarm`` (the default world's density, 100 m tiles,
the flocking sum cut at ε = 1e-6; docs/model.md §2.8), scenario ``uniform`` or ``crossing``,
the constant ``baseline.gains`` flown for one episode on one numba thread and recorded as
``flockctl eval`` and ``flockctl baseline constant-gains`` record it (``eval.record_layout=auto``:
the full layout up to 1,000 drones, the swarm layout above). Columns: the episode's steps,
its wall time with recording and env-steps/s over it, the MCAP's size, the time to read it
back (``read_episode``) and, with ``--replay``, to render ``flockctl replay``'s GIF.

    python benchmarks/swarm_episode.py                      # N = 9, 100, 1000, 10^4
    python benchmarks/swarm_episode.py --sizes 9,1000 --scenario crossing --replay
    python benchmarks/swarm_episode.py --json

One episode per N (seed 10000): a single timing, not a median; say whether the machine was
idle.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numba

from flockctl.config import load_config, to_yaml
from flockctl.io import read_episode
from flockctl.measure.evaluation import constant, evaluate

SIZES = (9, 100, 1000, 10_000)
EPISODE_MB_TARGET = 100.0
"""An episode of 10⁴ drones in at most this many MB: the target."""


def one(n: int, scenario: str, replay: bool, folder: Path) -> dict[str, float | int | str]:
    """Fly, record, read back (and render) one episode of ``n`` drones."""
    cfg = load_config(None, ["env=swarm", f"env.n_drones={n}", f"scenario={scenario}"])
    meta = {"config": to_yaml(cfg)}
    start = time.perf_counter()
    result = evaluate(
        cfg, constant(cfg.baseline.gains), [10_000], record_dir=folder / str(n), metadata=meta
    )
    wall = time.perf_counter() - start
    (path,) = result.files
    row = result.rows[0]
    start = time.perf_counter()
    trace = read_episode(path)
    read = time.perf_counter() - start
    out: dict[str, float | int | str] = {
        "n": n,
        "layout": "swarm" if trace.track is not None else "full",
        "steps": int(row["steps"]),
        "arrival": round(float(row["arrival_fraction"]), 4),
        "episode_s": round(wall, 2),
        "steps_per_s": round(int(row["steps"]) / wall, 1),
        "mb": round(path.stat().st_size / 1e6, 2),
        "read_s": round(read, 2),
    }
    if replay:
        from flockctl.plots import render_animation

        start = time.perf_counter()
        render_animation(trace, path.with_suffix(".gif"), cfg=cfg)
        out["replay_s"] = round(time.perf_counter() - start, 1)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default=",".join(map(str, SIZES)))
    ap.add_argument("--scenario", default="uniform", choices=["uniform", "crossing", "corridor"])
    ap.add_argument("--replay", action="store_true", help="Also time the replay GIF.")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    numba.set_num_threads(1)
    sizes = [int(s) for s in args.sizes.split(",")]
    with tempfile.TemporaryDirectory() as tmp:
        one(9, args.scenario, False, Path(tmp) / "warm")  # compile and load, untimed
        rows = [one(n, args.scenario, args.replay, Path(tmp)) for n in sizes]
    if args.json:
        print(json.dumps(rows, indent=2))
        return
    keys = list(rows[0])
    print(f"swarm world, {args.scenario}, one episode per N, one thread")
    print(" | ".join(f"{k:>11}" for k in keys))
    for r in rows:
        print(" | ".join(f"{r.get(k, ''):>11}" for k in keys))
    big = [r for r in rows if r["n"] == 10_000]
    if big:
        mb = float(big[0]["mb"])
        verdict = "met" if mb <= EPISODE_MB_TARGET else "missed"
        print(f"N = 10^4 episode: {mb:.1f} MB (target <= {EPISODE_MB_TARGET:g} MB: {verdict})")


if __name__ == "__main__":
    main()
