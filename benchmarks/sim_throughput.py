"""Throughput of the batched simulator core: env-steps/s and drone-steps/s.

Times ``FlockSim.step`` (control, dynamics, landing, reward and observation; the fused kernel
every environment uses) for several (N, B). The map side scales with sqrt(N/9) so the density
of the default 9-drone world is kept. Random gains, uniform in the limits, are drawn before
the timed region; ``env.t_max`` is raised and ``env.arrival_radius`` set to 0 so no flock ends
or lands mid-run (a landed drone is cheaper, which would flatter the numbers).

    python benchmarks/sim_throughput.py            # table
    python benchmarks/sim_throughput.py --json     # JSON list of rows on stdout

Run it on an idle machine; it uses one core. Figures are medians of ``--repeats`` runs.
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import statistics
import time

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np

from flockctl.config import Config
from flockctl.sim import FlockSim, SimParams

CASES = ((9, 1), (9, 64), (9, 1024), (200, 16), (1000, 1))
TARGETS = {(9, 64): 1_000_000, (1000, 1): 1_250}  # env-steps/s on one core (issue #2)


def make_sim(n: int, batch: int) -> FlockSim:
    """A flock of n drones on a map scaled to the default density, all flocks reset."""
    side = 100.0 * math.sqrt(n / 9)
    cfg = Config.model_validate(
        {"env": {"n_drones": n, "width": side, "height": side, "t_max": 10**9,
                 "arrival_radius": 0.0}}
    )  # fmt: skip
    sim = FlockSim(SimParams.from_config(cfg), batch=batch, scenario=cfg.scenario)
    sim.reset([np.random.default_rng(k) for k in range(batch)])
    return sim


def time_case(n: int, batch: int, repeats: int, seconds: float) -> float:
    """Median env-steps/s of ``repeats`` timed runs of about ``seconds`` each."""
    sim = make_sim(n, batch)
    rng = np.random.default_rng(0)
    lo, hi = sim.params.gain_low, sim.params.gain_high
    pool = lo + rng.random((16, batch, n, 5)) * (hi - lo)  # drawn outside the timed region
    sim.step(pool[0])  # compile / warm caches
    t0 = time.perf_counter()
    sim.step(pool[1])
    per_step = max(time.perf_counter() - t0, 1e-7)
    steps = max(10, int(seconds / per_step))
    rates = []
    gc.disable()  # as timeit does: a collection mid-run measures the interpreter, not the step
    try:
        for _ in range(repeats):
            t0 = time.perf_counter()
            for k in range(steps):
                sim.step(pool[k & 15])
            rates.append(steps * batch / (time.perf_counter() - t0))
    finally:
        gc.enable()
    return statistics.median(rates)


def main() -> None:
    """Run every case and print a table (or JSON rows with ``--json``)."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--json", action="store_true", help="print a JSON list of rows")
    ap.add_argument("--repeats", type=int, default=5, help="timed runs per case (median taken)")
    ap.add_argument("--seconds", type=float, default=0.5, help="approximate length of one run")
    args = ap.parse_args()
    rows = []
    for n, b in CASES:
        rate = time_case(n, b, max(3, args.repeats), args.seconds)
        rows.append({"n_drones": n, "batch": b, "env_steps_per_s": rate,
                     "drone_steps_per_s": rate * n})  # fmt: skip
    if args.json:
        print(json.dumps(rows, indent=2))
        return
    print(f"{'N':>6} {'B':>6} {'env-steps/s':>14} {'drone-steps/s':>15} {'target':>12}")
    for r in rows:
        target = TARGETS.get((r["n_drones"], r["batch"]))
        verdict = (
            ""
            if target is None
            else f"{target:>8,} {'ok' if r['env_steps_per_s'] >= target else 'MISS'}"
        )
        print(f"{r['n_drones']:>6} {r['batch']:>6} {r['env_steps_per_s']:>14,.0f} "
              f"{r['drone_steps_per_s']:>15,.0f} {verdict:>12}")  # fmt: skip


if __name__ == "__main__":
    main()
