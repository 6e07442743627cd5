"""The main jobs on an idle machine and on a busy one, with OpenMP workers that sleep (what
flockctl sets) and with workers that spin (libgomp's default, what ran before).

A user's machine is rarely idle: a browser, a second run or ``make test`` holds a core. This
script times, in a fresh child process per measurement:

- ``train``: PPO on the default experiment (shared policy, 8 flocks of 9), timesteps/s over
  ``--steps`` timesteps after a warm-up rollout;
- ``evaluate``: ``flockctl.measure.evaluation.evaluate`` of constant gains on 64 seeds, per second;
- ``step``: ``FlockSim.step`` of 64 flocks of 9, env-steps/s;

each with the machine idle and with a second process spinning (``while True: pass``) for the
whole run, the "busy" state. The OpenMP wait policy is the shipped one
(``OMP_WAIT_POLICY=PASSIVE``, set by ``import flockctl``) or the old one
(``GOMP_SPINCOUNT=300000``: libgomp's default spin before a worker sleeps). States and
policies take turns, repeat by repeat, so a machine that slows down slows every column alike;
figures are medians of ``--repeats``.

    python benchmarks/busy.py              # table
    python benchmarks/busy.py --json       # JSON rows
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import statistics
import subprocess
import sys
import time

POLICIES = {"sleep (shipped)": {}, "spin (before)": {"GOMP_SPINCOUNT": "300000"}}
JOBS = ("train", "evaluate", "step")


def _spin() -> None:
    while True:
        pass


def child(job: str, steps: int) -> float:
    """Run one measurement here and return its rate."""
    if job == "train":
        from flockctl.config import load_config
        from flockctl.envs.vec import make_vec_env
        from flockctl.learn.agents import build_model

        cfg = load_config(None, [])
        model = build_model(cfg, make_vec_env(cfg))
        model.learn(2048)  # warm-up: kernels loaded, first allocations
        t0 = time.perf_counter()
        model.learn(steps, reset_num_timesteps=False)
        return steps / (time.perf_counter() - t0)
    if job == "evaluate":
        from flockctl.config import load_config
        from flockctl.measure.evaluation import constant, evaluate

        cfg = load_config(None, [])
        seeds = list(range(64))
        evaluate(cfg, constant(cfg.baseline.gains), seeds[:2])
        t0 = time.perf_counter()
        evaluate(cfg, constant(cfg.baseline.gains), seeds)
        return 1.0 / (time.perf_counter() - t0)
    import numba

    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from sim_throughput import time_case

    pool = int(numba.config.NUMBA_NUM_THREADS)
    return float(time_case(9, 64, (pool,), 3, 0.5)[0])


def measure(job: str, policy: dict[str, str], busy: bool, steps: int) -> float:
    """One child process's rate, with a spinning neighbour when ``busy``."""
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT")}
    env.update(policy)
    spinner = None
    if busy:
        spinner = mp.get_context("spawn").Process(target=_spin, daemon=True)
        spinner.start()
    try:
        out = subprocess.run(
            [sys.executable, __file__, "--child", job, "--steps", str(steps)],
            env=env,
            capture_output=True,
            text=True,
            check=True,
        ).stdout
    finally:
        if spinner is not None:
            spinner.terminate()
            spinner.join()
    return float(out.strip().splitlines()[-1])


def main() -> None:
    """Measure every job × policy × state and print a table (or JSON rows)."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--json", action="store_true", help="print JSON rows")
    ap.add_argument("--repeats", type=int, default=3, help="child runs per cell (median)")
    ap.add_argument("--steps", type=int, default=30_000, help="timed training timesteps")
    ap.add_argument("--jobs", default=",".join(JOBS), help="which of: " + ", ".join(JOBS))
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(child(args.child, args.steps))
        return
    jobs = [j.strip() for j in args.jobs.split(",") if j.strip()]
    rates: dict[tuple[str, str, bool], list[float]] = {}
    for _ in range(max(1, args.repeats)):
        for job in jobs:
            for name, policy in POLICIES.items():
                for busy in (False, True):
                    rate = measure(job, policy, busy, args.steps)
                    rates.setdefault((job, name, busy), []).append(rate)
    rows = [
        {
            "job": job,
            "policy": name,
            "state": "busy" if busy else "idle",
            "median": statistics.median(r),
            "runs": r,
        }
        for (job, name, busy), r in rates.items()
    ]
    if args.json:
        print(json.dumps(rows, indent=2))
        return
    units = {"train": "timesteps/s", "evaluate": "evaluations/s", "step": "env-steps/s (9, 64)"}
    print(f"{os.cpu_count()} cores; medians of {args.repeats} child processes per cell")
    print(f"{'job':<14} {'policy':<16} {'idle':>12} {'busy':>12} {'busy/idle':>10}  unit")
    for job in jobs:
        for name in POLICIES:
            idle = statistics.median(rates[(job, name, False)])
            busy = statistics.median(rates[(job, name, True)])
            fmt = "{:>12,.0f}" if idle >= 100 else "{:>12.2f}"
            print(
                f"{job:<14} {name:<16} {fmt.format(idle)} {fmt.format(busy)} "
                f"{busy / idle:>9.2f}x  {units[job]}"
            )


if __name__ == "__main__":
    main()
