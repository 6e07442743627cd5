"""The simulator at swarm sizes: env-steps/s and drone-steps/s from N = 9 to 10⁵, one core.

One flock (B = 1) of N drones on a map scaled by sqrt(N/9), so the density of the default
9-drone world is kept, flown with random gains on one numba thread. Each N runs with the
flocking sum over every pair (``reward.flock_tolerance = 0``, today's worlds; skipped past
``--all-pairs-max`` drones, where it is hopeless) and cut to ε = 1e-6 (docs/model.md §3.1),
both with the default world's k_f = 0.105915 /m fixed (a derived k_f would shrink with the
map and the cut radius grow with it), and flockmates found as ``env.neighbours=auto`` finds
them: on a grid of r_p cells above 256 drones, where the column "cut, sweep" times the cut
sum with the sweep and prune of smaller flocks instead. The per-drone column is the cost of
a drone-step relative to N = 9's. ``--million`` also builds one swarm-world flock of 10⁶ drones
(``env=swarm``), resets and steps it, and prints its peak memory; ``--worlds`` times the swarm
world itself at each N, uniform and nofly (its circles drawn per tile, docs/model.md §2.8).

    python benchmarks/swarm.py                  # table
    python benchmarks/swarm.py --sizes 9,1000   # fewer sizes
    python benchmarks/swarm.py --json

Medians of ``--repeats`` runs of about ``--seconds`` each, every run from the same state.
Say whether the machine was idle.
"""

from __future__ import annotations

import argparse
import copy
import gc
import json
import math
import statistics
import time

import numba
import numpy as np

from flockctl.config import Config
from flockctl.sim import FlockSim, SimParams
from flockctl.sim.params import GRID_ABOVE

K_F = 0.105915
"""The default world's k_f [1/m] (docs/model.md §3.1), fixed at every N."""
TOLERANCE = 1e-6
SIZES = (9, 100, 1000, 10_000, 100_000)
TARGETS = {1000: 10_000, 10_000: 800, 100_000: 50}
"""env-steps/s on one core with the cut sum (issue 15)."""
PER_DRONE_TARGET = 3.0
"""Most a drone-step may cost, relative to N = 9, up to N = 10⁵."""


def make_sim(n: int, tolerance: float, neighbours: str = "auto") -> FlockSim:
    """One flock of n drones at the default density, reset; nothing lands mid-run."""
    side = 100.0 * math.sqrt(n / 9)
    env = {"n_drones": n, "width": side, "height": side, "t_max": 10**9, "arrival_radius": 0.0,
           "neighbours": neighbours}  # fmt: skip
    reward = {"flock_tolerance": tolerance, "k_f": K_F}
    cfg = Config.model_validate({"env": env, "reward": reward})
    sim = FlockSim(SimParams.from_config(cfg), batch=1)
    sim.reset([np.random.default_rng(0)])
    return sim


def rate(n: int, tolerance: float, repeats: int, seconds: float, neighbours: str = "auto") -> float:
    """Median env-steps/s of ``repeats`` runs of about ``seconds`` from the same state."""
    return timed(make_sim(n, tolerance, neighbours), repeats, seconds)


def world_rate(n: int, scenario: str, repeats: int, seconds: float) -> float:
    """``rate`` of the swarm world (``env=swarm``) with ``scenario``, reset from seed 0."""
    from flockctl.config import load_config

    cfg = load_config(None, ["env=swarm", f"scenario={scenario}", f"env.n_drones={n}"])
    sim = FlockSim(SimParams.from_config(cfg), batch=1)
    sim.reset([np.random.default_rng(0)])
    return timed(sim, repeats, seconds)


def timed(sim: FlockSim, repeats: int, seconds: float) -> float:
    """Median env-steps/s of ``repeats`` runs of about ``seconds`` of ``sim`` with random
    gains, every run from the same state."""
    n = sim.n
    rng = np.random.default_rng(1)
    lo, hi = sim.params.gain_low, sim.params.gain_high
    pool = lo + rng.random((4, 1, n, 5)) * (hi - lo)
    sim.step(pool[0])  # compile or load, warm the caches
    start = copy.deepcopy(sim)
    t0 = time.perf_counter()
    sim.step(pool[1])
    steps = max(3, int(seconds / max(time.perf_counter() - t0, 1e-7)))
    rates = []
    gc.disable()
    try:
        for _ in range(repeats):
            s = copy.deepcopy(start)
            t0 = time.perf_counter()
            for k in range(steps):
                s.step(pool[k & 3])
            rates.append(steps / (time.perf_counter() - t0))
    finally:
        gc.enable()
    return statistics.median(rates)


def million() -> None:
    """Allocate, reset and step one flock of 10⁶ drones in the swarm world; peak memory."""
    import resource

    from flockctl.config import load_config

    cfg = load_config(None, ["env=swarm", "env.n_drones=1000000"])
    t0 = time.perf_counter()
    sim = FlockSim(SimParams.from_config(cfg), batch=1)
    t1 = time.perf_counter()
    sim.reset([np.random.default_rng(0)])
    t2 = time.perf_counter()
    gains = np.tile(np.array(cfg.baseline.gains), (1, cfg.env.n_drones, 1))
    sim.step(gains)
    times = []
    for _ in range(3):
        t = time.perf_counter()
        sim.step(gains)
        times.append(time.perf_counter() - t)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6  # kB on Linux
    print(
        f"N = 10^6 (swarm world): allocate {t1 - t0:.1f} s, reset {t2 - t1:.1f} s, "
        f"step {statistics.median(times):.2f} s (median of 3), peak memory of the process "
        f"{peak:.2f} GB (target <= 2 GB {'ok' if peak <= 2.0 else 'MISS'})"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default=",".join(map(str, SIZES)))
    ap.add_argument("--all-pairs-max", type=int, default=10_000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--seconds", type=float, default=0.5)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--million", action="store_true", help="Also build and step N = 10^6.")
    ap.add_argument(
        "--worlds", action="store_true", help="Also the swarm world, uniform and nofly, per N."
    )
    args = ap.parse_args()
    numba.set_num_threads(1)
    if args.million:
        million()  # first: the peak memory is the process's
    sizes = [int(s) for s in args.sizes.split(",")]
    rows = []
    for n in sizes:
        row: dict = {"n": n}
        if n <= args.all_pairs_max:
            row["all_pairs"] = rate(n, 0.0, args.repeats, args.seconds)
        row["cut"] = rate(n, TOLERANCE, args.repeats, args.seconds)
        if n > GRID_ABOVE:  # what the grid neighbour search (auto here) saves over the sweep
            row["cut_sweep"] = rate(n, TOLERANCE, args.repeats, args.seconds, "sweep")
        rows.append(row)
    worlds = []
    if args.worlds:
        for n in sizes:
            uniform = world_rate(n, "uniform", args.repeats, args.seconds)
            nofly = world_rate(n, "nofly", args.repeats, args.seconds)
            worlds.append({"n": n, "uniform": uniform, "nofly": nofly})
    if args.json:
        print(json.dumps({"rows": rows, "worlds": worlds}, indent=2))
        return
    base = next((r["cut"] * 9 for r in rows if r["n"] == 9), None)
    print(f"one flock, one thread, default density; k_f = {K_F} /m, cut eps = {TOLERANCE:g}")
    head = f"{'N':>8} {'all pairs':>11} {'cut':>11} {'cut, sweep':>11}"
    print(f"{head} {'drone-steps/s':>14} {'per drone':>10} target")
    for r in rows:
        n, cut = r["n"], r["cut"]
        allp = f"{r['all_pairs']:>11,.1f}" if "all_pairs" in r else f"{'-':>11}"
        sweep = f"{r['cut_sweep']:>11,.1f}" if "cut_sweep" in r else f"{'-':>11}"
        per = f"{base / (cut * n):>9.2f}x" if base else f"{'-':>10}"
        goal = TARGETS.get(n)
        mark = "" if goal is None else f">= {goal:,} {'ok' if cut >= goal else 'MISS'}"
        print(f"{n:>8,} {allp} {cut:>11,.1f} {sweep} {cut * n:>14,.0f} {per} {mark}")
    if base:
        worst = max(base / (r["cut"] * r["n"]) for r in rows)
        ok = "ok" if worst <= PER_DRONE_TARGET else "MISS"
        print(f"per-drone cost: at most {worst:.2f}x N = 9's (target <= {PER_DRONE_TARGET}x {ok})")
    if worlds:
        print("the swarm world (env=swarm), one thread: env-steps/s")
        print(f"{'N':>8} {'uniform':>11} {'nofly':>11} {'nofly/uniform':>14}")
        for w in worlds:
            ratio = w["uniform"] / w["nofly"]
            print(f"{w['n']:>8,} {w['uniform']:>11,.1f} {w['nofly']:>11,.1f} {ratio:>13.2f}x")


if __name__ == "__main__":
    main()
