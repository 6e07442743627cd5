"""Throughput of the batched simulator core on one thread and on all: env-steps/s, speed-up.

Times ``FlockSim.step`` (control, dynamics, landing, reward and observation; the fused kernel
every environment uses) for several (N, B), each on one thread and on all of numba's threads
(``NUMBA_NUM_THREADS``, by default every core), side by side. The map side scales with
sqrt(N/9) so the density of the default 9-drone world is kept. Random gains, uniform in the
limits, are drawn before the timed region; ``env.t_max`` is raised and ``env.arrival_radius``
set to 0 so no flock ends or lands mid-run (a landed drone is cheaper, which would flatter the
numbers). Every run flies the same steps from the same state, the start of an episode: with
random gains flocks slowly bunch up and a step of N = 200 costs half as much again after
1,500 steps, so runs that carried on from each other measured more and more work. The last
row times what ``baseline tune`` and ``evaluate`` run: one whole
``flockctl.measure.evaluation.evaluate`` of constant gains on 64 seeds of the default world,
docs/model.md §7 metrics included, in evaluations per second.

A second table prices the worlds of docs/model.md §11 at (N = 9, B = 64): ten no-fly
circles, the 3 × 3 city, and a headwind with gusts, each step beside the open world's step
(the worlds taking turns run by run), with their targets (≤ 1.3× for ten obstacles, ≤ 1.1×
for wind), and the city with the four beams (``env.obs.beams``) or the stall count
(``env.obs.stall``) in the observation, each ≤ 1.2× the city without.

    python benchmarks/sim_throughput.py            # table
    python benchmarks/sim_throughput.py --json     # JSON list of rows on stdout

Run it on an idle machine. Figures are medians of ``--repeats`` runs; the thread counts take
turns run by run, so that a machine that slows down mid-way slows both columns alike.
"""

from __future__ import annotations

import argparse
import copy
import gc
import json
import math
import statistics
import time
from collections.abc import Callable

import numba
import numpy as np

from flockctl.config import Config
from flockctl.measure.evaluation import constant, evaluate, seeds_from
from flockctl.sim import FlockSim, SimParams

CASES = ((9, 1), (9, 64), (9, 1024), (200, 16), (1000, 1))
TARGETS = {(9, 64): 1_000_000, (1000, 1): 1_250}  # env-steps/s on one core: the targets
SPEEDUP_TARGET = 1.7  # all threads over one on 2 cores, for batches and the evaluation
EVAL_SEEDS = 64
WORLD_CASE = (9, 64)
WORLD_T_MAX = 50_000  # long enough for every run; gusts pre-draw (B, t_max, 2) normals
WORLDS: dict[str, tuple[dict, float | None]] = {  # name: (config, cost target vs open)
    "open": ({}, None),
    "10 no-fly circles": ({"scenario": {"name": "nofly", "count": 10, "radius": [4.0, 8.0]}}, 1.3),
    "city, 3 x 3 blocks": ({"scenario": {"name": "city"}}, 1.3),
    "city + beams": ({"scenario": {"name": "city"}, "env": {"obs": {"beams": True}}}, None),
    "city + stall": ({"scenario": {"name": "city"}, "env": {"obs": {"stall": True}}}, None),
    "wind and gusts": ({"env": {"wind": {"mean": [-2.0, 0.0], "gust_std": 1.5}}}, 1.1),
}


FEATURE_TARGET = 1.2
"""Step cost of the city with the beams, or the stall count, in the observation over the city
without."""


def make_sim(n: int, batch: int, world: dict | None = None, t_max: int = 10**9) -> FlockSim:
    """A flock of n drones on a map scaled to the default density, all flocks reset; ``world``
    adds config sections (a scenario, wind)."""
    side = 100.0 * math.sqrt(n / 9)
    world = world or {}
    env = {"n_drones": n, "width": side, "height": side, "t_max": t_max, "arrival_radius": 0.0}
    cfg = Config.model_validate({**world, "env": {**env, **world.get("env", {})}})
    sim = FlockSim(SimParams.from_config(cfg), batch=batch)
    sim.reset([np.random.default_rng(k) for k in range(batch)])
    return sim


def alternate(run: Callable[[], float], threads: tuple[int, ...], repeats: int) -> list[float]:
    """Median of ``repeats`` calls of ``run`` (a rate) per thread count, the counts taking
    turns."""
    rates: dict[int, list[float]] = {t: [] for t in threads}
    gc.disable()  # as timeit does: a collection mid-run measures the interpreter, not the step
    try:
        for _ in range(repeats):
            for t in threads:
                numba.set_num_threads(t)
                rates[t].append(run())
    finally:
        gc.enable()
    return [statistics.median(rates[t]) for t in threads]


def time_case(
    n: int, batch: int, threads: tuple[int, ...], repeats: int, seconds: float
) -> list[float]:
    """Median env-steps/s of runs of about ``seconds`` each, per thread count."""
    run = runner(make_sim(n, batch), threads, seconds)
    return alternate(run, threads, repeats)


def runner(sim: FlockSim, threads: tuple[int, ...], seconds: float) -> Callable[[], float]:
    """A timed run of ``sim``: about ``seconds`` of steps from its current state, in
    env-steps/s."""
    n, batch = sim.params.n_drones, sim.batch
    rng = np.random.default_rng(0)
    lo, hi = sim.params.gain_low, sim.params.gain_high
    pool = lo + rng.random((16, batch, n, 5)) * (hi - lo)  # drawn outside the timed region
    for t in threads:  # compile / warm caches and the threads
        numba.set_num_threads(t)
        sim.step(pool[0])
    start = copy.deepcopy(sim)
    t0 = time.perf_counter()
    sim.step(pool[1])
    per_step = max(time.perf_counter() - t0, 1e-7)
    steps = max(10, int(seconds / per_step))

    def run() -> float:
        # Every run flies the same steps from the same state: a step's cost depends on the
        # state (a dense flock has more candidate pairs), so a run continuing where the
        # last one stopped would time other work.
        s = copy.deepcopy(start)
        t0 = time.perf_counter()
        for k in range(steps):
            s.step(pool[k & 15])
        return steps * batch / (time.perf_counter() - t0)

    return run


def time_worlds(threads: tuple[int, ...], repeats: int, seconds: float) -> list[dict]:
    """Median env-steps/s of every world of ``WORLDS`` at ``WORLD_CASE``, the worlds and
    thread counts taking turns run by run."""
    n, batch = WORLD_CASE
    runs = {
        name: runner(make_sim(n, batch, cfg, WORLD_T_MAX), threads, seconds)
        for name, (cfg, _) in WORLDS.items()
    }
    rates: dict[tuple[str, int], list[float]] = {}
    gc.disable()
    try:
        for _ in range(repeats):
            for name, run in runs.items():
                for t in threads:
                    numba.set_num_threads(t)
                    rates.setdefault((name, t), []).append(run())
    finally:
        gc.enable()
    rows = []
    for name, (_, target) in WORLDS.items():
        med = [statistics.median(rates[(name, t)]) for t in threads]
        rows.append(
            {
                "world": name,
                "n_drones": n,
                "batch": batch,
                "threads": list(threads),
                "env_steps_per_s": med,
                "target_cost": target,
            }
        )
    open_rates = rows[0]["env_steps_per_s"]
    for r in rows:
        r["cost_vs_open"] = [o / x for o, x in zip(open_rates, r["env_steps_per_s"], strict=True)]
    return rows


def time_evaluation(threads: tuple[int, ...], repeats: int) -> list[float]:
    """Median evaluations/s of ``evaluate`` (constant ``baseline.gains``, 64 seeds, metrics)."""
    cfg = Config()
    seeds = seeds_from(cfg.eval.seed_offset, EVAL_SEEDS)
    controller = constant(cfg.baseline.gains)
    for t in threads:
        numba.set_num_threads(t)
        evaluate(cfg, controller, seeds[:2])

    def run() -> float:
        t0 = time.perf_counter()
        evaluate(cfg, controller, seeds)
        return 1.0 / (time.perf_counter() - t0)

    return alternate(run, threads, repeats)


def main() -> None:
    """Run every case on one and on all threads and print a table (or JSON rows with
    ``--json``)."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--json", action="store_true", help="print a JSON list of rows")
    ap.add_argument("--repeats", type=int, default=5, help="timed runs per case (median taken)")
    ap.add_argument("--seconds", type=float, default=0.5, help="approximate length of one run")
    args = ap.parse_args()
    pool = int(numba.config.NUMBA_NUM_THREADS)
    threads = (1, pool) if pool > 1 else (1,)
    repeats = max(3, args.repeats)
    rows = []
    for n, b in CASES:
        rates = time_case(n, b, threads, repeats, args.seconds)
        rows.append(
            {
                "n_drones": n,
                "batch": b,
                "threads": list(threads),
                "env_steps_per_s": rates,
                "drone_steps_per_s": [r * n for r in rates],
                "speedup": rates[-1] / rates[0],
            }
        )
    rates = time_evaluation(threads, repeats)
    rows.append(
        {
            "evaluation": f"evaluate, constant gains, {EVAL_SEEDS} seeds, metrics",
            "threads": list(threads),
            "evaluations_per_s": rates,
            "speedup": rates[-1] / rates[0],
        }
    )
    worlds = time_worlds(threads, repeats, args.seconds)
    if args.json:
        print(json.dumps(rows + worlds, indent=2))
        return
    layer = numba.threading_layer()
    print(f"numba threading layer {layer}, {pool} threads (NUMBA_NUM_THREADS); env-steps/s")
    head = f"{'N':>6} {'B':>6} {'1 thread':>12}"
    if pool > 1:
        head += f" {f'{pool} threads':>12} {'speed-up':>9} {'drone-steps/s':>14}"
    print(f"{head} {'1-thread target':>18}")
    for r in rows[:-1]:
        one, allt = r["env_steps_per_s"][0], r["env_steps_per_s"][-1]
        line = f"{r['n_drones']:>6} {r['batch']:>6} {one:>12,.0f}"
        if pool > 1:
            mark = "" if r["batch"] == 1 else (" ok" if r["speedup"] >= SPEEDUP_TARGET else " MISS")
            line += f" {allt:>12,.0f} {r['speedup']:>6.2f}x{mark:<5} {allt * r['n_drones']:>11,.0f}"
        target = TARGETS.get((r["n_drones"], r["batch"]))
        if target is not None:
            line += f" {target:>11,} {'ok' if one >= target else 'MISS'}"
        print(line)
    ev = rows[-1]
    one, allt = ev["evaluations_per_s"][0], ev["evaluations_per_s"][-1]
    line = f"{'evaluate':>13} {one:>12.2f}"
    if pool > 1:
        mark = " ok" if ev["speedup"] >= SPEEDUP_TARGET else " MISS"
        line += f" {allt:>12.2f} {ev['speedup']:>6.2f}x{mark}"
    print(f"{line}   evaluations/s ({ev['evaluation']})")
    if pool > 1:
        print(f"speed-up target {SPEEDUP_TARGET}x on 2 cores for batches (B > 1) and evaluate")
    print(
        f"\nworlds at N = {WORLD_CASE[0]}, B = {WORLD_CASE[1]}: env-steps/s and step cost vs open"
    )
    head = f"{'world':<20}" + "".join(f" {f'{t} thr':>11} {'cost':>6}" for t in threads)
    print(f"{head} {'target':>8}")
    for r in worlds:
        line = f"{r['world']:<20}"
        for rate, cost in zip(r["env_steps_per_s"], r["cost_vs_open"], strict=True):
            line += f" {rate:>11,.0f} {cost:>5.2f}x"
        target = r["target_cost"]
        if target is not None:
            ok = "ok" if r["cost_vs_open"][0] <= target else "MISS"
            line += f" {f'<= {target}x':>8} {ok}"
        print(line)
    by = {r["world"]: r["env_steps_per_s"] for r in worlds}
    for feature in ("beams", "stall"):
        with_it = by[f"city + {feature}"]
        cost = [c / f for c, f in zip(by["city, 3 x 3 blocks"], with_it, strict=True)]
        ok = "ok" if cost[0] <= FEATURE_TARGET else "MISS"
        shown = ", ".join(f"{x:.2f}x" for x in cost)
        print(f"{feature} in the city, cost vs the city without: {shown} "
              f"(target <= {FEATURE_TARGET}x {ok})")  # fmt: skip


if __name__ == "__main__":
    main()
