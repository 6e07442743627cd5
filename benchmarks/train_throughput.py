"""Training throughput (timesteps/s) of both control structures, PPO, on one core.

For each structure it trains a fresh agent of the recommended configuration for a fixed
number of rollouts, outside of any evaluation or checkpointing, and reports median
timesteps/s over ``--repeats`` runs. Timesteps count VecEnv slots: flock-steps for
``central`` (one slot per flock), drone-steps for ``shared`` (one slot per drone), so the
table also gives flock-steps/s for a like-for-like comparison.

    python benchmarks/train_throughput.py            # table
    python benchmarks/train_throughput.py --json     # JSON rows on stdout
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

from flockctl.config import load_config
from flockctl.envs.vec import make_vec_env
from flockctl.learn.agents import build_model


def rate(control: str, n_drones: int, rollouts: int) -> tuple[float, int]:
    """Timesteps/s of ``rollouts`` PPO iterations (collection + update) and slots per flock."""
    cfg = load_config(None, [f"env.control={control}", f"env.n_drones={n_drones}"])
    env = make_vec_env(cfg)
    model = build_model(cfg, env)
    per_iter = int(cfg.agent.params["n_steps"]) * env.num_envs  # type: ignore[call-overload]
    model.learn(per_iter)  # warm-up: compile the kernels, first allocations
    t0 = time.perf_counter()
    model.learn(per_iter * rollouts, reset_num_timesteps=False)
    slots = env.num_envs // cfg.train.n_envs
    return per_iter * rollouts / (time.perf_counter() - t0), slots


def main() -> None:
    """Measure both structures and print a table (or JSON with ``--json``)."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--json", action="store_true", help="print JSON rows")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs per case (median)")
    ap.add_argument("--rollouts", type=int, default=4, help="PPO iterations per timed run")
    ap.add_argument("--drones", type=int, default=9, help="N")
    args = ap.parse_args()
    rows = []
    for control in ("central", "shared"):
        runs = [rate(control, args.drones, args.rollouts) for _ in range(max(1, args.repeats))]
        ts = statistics.median(r for r, _ in runs)
        slots = runs[0][1]
        rows.append(
            {
                "control": control,
                "n_drones": args.drones,
                "timesteps_per_s": ts,
                "flock_steps_per_s": ts / slots,
            }
        )
    if args.json:
        print(json.dumps(rows, indent=2))
        return
    print(f"{'control':>8} {'N':>4} {'timesteps/s':>12} {'flock-steps/s':>14}")
    for r in rows:
        print(
            f"{r['control']:>8} {r['n_drones']:>4} {r['timesteps_per_s']:>12,.0f} "
            f"{r['flock_steps_per_s']:>14,.0f}"
        )


if __name__ == "__main__":
    main()
