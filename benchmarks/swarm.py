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
world itself at each N, uniform, nofly (its circles drawn per tile) and city (its blocks laid
out in every tile; docs/model.md §2.8), and each obstacle world's step time over uniform's;
``--stages`` takes the cut step apart at each N past 256 (a swarm's step): how long its stages
take (the split step's own calls, one thread) and how many pairs the cut sum and the
flockmate search visit.

    python benchmarks/swarm.py                  # table
    python benchmarks/swarm.py --sizes 9,1000   # fewer sizes
    python benchmarks/swarm.py --json
    python benchmarks/swarm.py --stages --sizes 1000,10000

Medians of ``--repeats`` runs of about ``--seconds`` each, every run from the same state.
Say whether the machine was idle.
"""

from __future__ import annotations

import argparse
import copy
import gc
import itertools
import json
import math
import statistics
import time

import numba
import numpy as np

from flockctl.config import Config
from flockctl.sim import FlockSim, SimParams
from flockctl.sim import cells as C
from flockctl.sim import kernels as K
from flockctl.sim import params as P
from flockctl.sim.pairs import FAST
from flockctl.sim.params import GRID_ABOVE

K_F = 0.105915
"""The default world's k_f [1/m] (docs/model.md §3.1), fixed at every N."""
TOLERANCE = 1e-6
SIZES = (9, 100, 1000, 10_000, 100_000)
TARGETS = {1000: 10_000, 10_000: 800, 100_000: 50}
"""env-steps/s on one core with the cut sum: the target."""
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


STAGES = ("control, dynamics", "flockmates (grid)", "flocking sum (cut)", "observation", "reward")


@numba.njit(cache=True)
def _visits(pos: np.ndarray, radius: float, grid: np.ndarray, xy32: np.ndarray) -> float:
    """Mean drones in a drone's 3 × 3 block of cells of side >= ``radius``: the pairs a
    drone's sum on that grid visits (itself included)."""
    n = pos.shape[0]
    nx, ny = C.build(pos, radius, grid, xy32[0], xy32[1])
    total = 0
    for i in range(n):
        total += C._block_size(grid[2 * n :], nx, ny, grid[i])
    return total / n


@numba.njit(fastmath=FAST, cache=True)
def _pair_loop(
    xs: np.ndarray, ys: np.ndarray, bx: np.ndarray, by: np.ndarray, out: np.ndarray
) -> None:
    """The cut sum's inner loop (``cells._buffer_sum``) of every drone over one buffer, with
    the kernels' flags (an inlined body is compiled with its caller's: without ``FAST`` the
    loop does not vectorise and runs 10× slower)."""
    for i in range(xs.shape[0]):
        out[i] = C._buffer_sum(xs[i], ys[i], bx, by, np.float32(K_F))


def pair_rates(lengths: tuple[int, ...] = (16, 144, 1024)) -> dict[int, float]:
    """ns a pair of the cut sum's inner loop, 1,000 drones over a buffer of each length."""
    rng = np.random.default_rng(0)
    xs, ys = (rng.random(1000, dtype=np.float32) * 100 for _ in range(2))
    out = np.zeros(1000, dtype=np.float32)
    rates = {}
    for m in lengths:
        bx, by = (rng.random(m, dtype=np.float32) * 100 for _ in range(2))
        _pair_loop(xs, ys, bx, by, out)
        runs = []
        for _ in range(15):
            t = time.perf_counter()
            for _ in range(10):
                _pair_loop(xs, ys, bx, by, out)
            runs.append((time.perf_counter() - t) / 10)
        rates[m] = statistics.median(runs) / (1000 * m) * 1e9
    return rates


def _flockmates_by_cell(sim: FlockSim, repeats: int = 5) -> tuple[float, float]:
    """Median µs of the flockmate search on the flock's state as numbered, and on the same
    drones renumbered by their cell: what a numbering that keeps neighbours near in memory
    would save."""
    prm, work = sim._prm, sim._groups[3]
    grid, scratch = work[K.K_GRID][0].copy(), work[K.K_SCRATCH][0].copy()
    n = sim.n
    _visits(sim.positions[0], float(prm[P.R_P]), grid, scratch)
    by_cell = grid[n : 2 * n].copy()
    arrays = (sim.positions[0], sim.velocities[0], sim.destinations[0], sim.landed[0])
    sides = [tuple(a.copy() for a in arrays), tuple(a[by_cell].copy() for a in arrays)]
    v, cnt, mates, contacts = np.zeros((n, 5, 2)), np.zeros(n), np.zeros(n), np.zeros(n)
    rp, kf, rc2 = prm[P.R_P], prm[P.K_F], K.contact_r2(prm)
    times: list[list[float]] = [[], []]
    for _ in range(repeats):
        for k, (pos, vel, dest, landed) in enumerate(sides):
            t = time.perf_counter()
            C.guidance_grid(pos, vel, dest, landed, rp, kf, False, grid, scratch, v, cnt, mates,
                            rc2, contacts)  # fmt: skip
            times[k].append(time.perf_counter() - t)
    return statistics.median(times[0]) * 1e6, statistics.median(times[1]) * 1e6


def stages(n: int, warm: int, steps: int) -> dict:
    """The cut step of one flock of n drones (as ``rate`` flies it) taken apart: median µs of
    each stage over ``steps`` steps after ``warm`` whole steps, the median of as many whole
    steps in between, and the pairs per drone its two pair searches visit.

    The stages are the calls the split step over one flock's drones makes (kernels.py,
    ``step_batch``), made here one by one on one thread; reads the simulator's argument
    groups, as ``flockctl.warm`` does."""
    sim = make_sim(n, TOLERANCE)
    rng = np.random.default_rng(1)
    lo, hi = sim.params.gain_low, sim.params.gain_high
    pool = lo + rng.random((4, 1, n, 5)) * (hi - lo)
    for k in range(warm):
        sim.step(pool[k & 3])
    prm = sim._prm
    rc2 = K.contact_r2(prm)
    times: list[list[float]] = [[] for _ in STAGES]
    whole = []
    for k in range(steps):  # a step taken apart, then a whole one: both see the host alike
        state, now, nxt, work, world, out = sim._groups
        if sim._parity:
            now, nxt = nxt, now
        pos, vel, dest, landed = (state[i][0] for i in (K.S_POS, K.S_VEL, K.S_DEST, K.S_LANDED))
        grid, scratch = work[K.K_GRID][0], work[K.K_SCRATCH][0]
        t = [time.perf_counter()]
        K._advance_alone(0, prm, sim._lo, sim._hi, pool[k & 3], state, now, world, out)
        t.append(time.perf_counter())
        C.guidance_grid_split(pos, vel, dest, landed, prm[P.R_P], prm[P.K_F], False, grid,
                              scratch, nxt[K.F_V][0], nxt[K.F_CNT][0], work[K.K_MATES][0], rc2,
                              work[K.K_CONTACTS][0], 1)  # fmt: skip
        t.append(time.perf_counter())
        C.flock_sums_cut_split(pos, prm[P.K_F], prm[P.FLOCK_CUT], grid, scratch,
                               work[K.K_ALL][0], 1)  # fmt: skip
        t.append(time.perf_counter())
        K._observe(prm, 0, state, nxt, world, out[K.O_OBS])
        t.append(time.perf_counter())
        K._conclude_alone(0, prm, state, nxt, work, world, out)
        t.append(time.perf_counter())
        sim._parity ^= 1  # as FlockSim.step: the new state's fields are now the current ones
        for s, (a, b) in enumerate(itertools.pairwise(t)):
            times[s].append(b - a)
        a = time.perf_counter()
        sim.step(pool[(k + 1) & 3])
        whole.append(time.perf_counter() - a)
    pos, work = sim.positions[0], sim._groups[3]
    grid, scratch = work[K.K_GRID][0], work[K.K_SCRATCH][0]
    medians = [statistics.median(v) * 1e6 for v in times]
    as_numbered, by_cell = _flockmates_by_cell(sim)
    return {
        "n": n,
        "stages_us": dict(zip(STAGES, medians, strict=True)),
        "flockmates_us": {"as numbered": as_numbered, "by cell": by_cell},
        "step_us": statistics.median(whole) * 1e6,
        "cut_visits": _visits(pos, float(prm[P.FLOCK_CUT]), grid, scratch),
        "mate_visits": _visits(pos, float(prm[P.R_P]), grid, scratch),
        "mates": float(sim.flockmates[0].mean()),
    }


def print_stages(rows: list[dict]) -> None:
    print("the cut step taken apart, one thread: median us per step (share of their sum)")
    print(f"{'N':>8} " + " ".join(f"{name:>20}" for name in STAGES) + f" {'step':>9}")
    for r in rows:
        total = sum(r["stages_us"].values())
        cols = " ".join(f"{v:>11,.0f} ({v / total:>4.0%})" for v in r["stages_us"].values())
        print(f"{r['n']:>8,} {cols} {r['step_us']:>9,.0f}")
    print(
        "pairs visited per drone-step: flocking sum (3 x 3 block of R cells), flockmate "
        "search (3 x 3 block of r_p cells), flockmates found"
    )
    for r in rows:
        print(f"{r['n']:>8,} {r['cut_visits']:>8.1f} {r['mate_visits']:>8.1f} {r['mates']:>8.2f}")
    print("the flockmate search alone, the drones as numbered and renumbered by cell [us]")
    for r in rows:
        t = r["flockmates_us"]
        print(f"{r['n']:>8,} {t['as numbered']:>11,.0f} {t['by cell']:>11,.0f}")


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
        "--worlds",
        action="store_true",
        help="Also the swarm world, uniform, nofly and city, per N.",
    )
    ap.add_argument(
        "--stages", action="store_true", help="Only the cut step's stages and pairs, per N."
    )
    ap.add_argument("--warm", type=int, default=200, help="Whole steps before --stages times.")
    args = ap.parse_args()
    numba.set_num_threads(1)
    if args.million:
        million()  # first: the peak memory is the process's
    sizes = [int(s) for s in args.sizes.split(",")]
    if args.stages:  # the split step's stages: flocks past GRID_ABOVE drones (a swarm)
        parts = [stages(n, args.warm, max(5, int(2e5 / n))) for n in sizes if n > GRID_ABOVE]
        rates = pair_rates()
        if args.json:
            print(json.dumps({"stages": parts, "pair_ns": rates}, indent=2))
            return
        print_stages(parts)
        shown = ", ".join(f"{v:.2f} over {m:,}" for m, v in rates.items())
        print(f"the cut sum's pair loop alone, 1,000 drones over one buffer: ns a pair {shown}")
        return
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
            city = world_rate(n, "city", args.repeats, args.seconds)
            worlds.append({"n": n, "uniform": uniform, "nofly": nofly, "city": city})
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
        head = f"{'N':>8} {'uniform':>11} {'nofly':>11} {'city':>11}"
        print(f"{head} {'nofly cost':>11} {'city cost':>10}  (a step's time over uniform's)")
        for w in worlds:
            u, nf, c = w["uniform"], w["nofly"], w["city"]
            print(
                f"{w['n']:>8,} {u:>11,.1f} {nf:>11,.1f} {c:>11,.1f} {u / nf:>10.2f}x {u / c:>9.2f}x"
            )


if __name__ == "__main__":
    main()
