"""CMA-ES against the cross-entropy method for the constant-gain tune, at equal budgets.

For each world and budget, both searches (``baseline.tuner``) tune on the same tuning seeds;
the table gives the best mean return on those seeds, the winner's mean return on fresh
evaluation seeds (the number a report compares with), the rounds run, whether CMA-ES
converged (and how often it restarted), and the gain of the last ``tune_patience`` rounds.
A budget is large enough when doubling it no longer moves the fresh-seed return.

    python benchmarks/tuner.py                                  # the default table
    python benchmarks/tuner.py --worlds uniform --budgets 256,512 --tune-seeds 32
    python benchmarks/tuner.py --worlds crossing,windy --budgets 256,512,1024,2048 \
        --tune-seeds 32 --tuners cmaes                            # the default's budget

Wall time: about a minute per 1,000 candidates at 16 tuning seeds on one core.
"""

from __future__ import annotations

import argparse
import time

from flockctl.baselines.tuner import tune
from flockctl.config import load_config
from flockctl.measure.evaluation import constant, evaluate, seeds_from

WORLDS = {
    "uniform": [],
    "crossing": ["scenario=crossing"],
    "windy": ["env=windy"],
}
FRESH_OFFSET = 50_000  # evaluation seeds of this table, apart from tuning and the study's


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--worlds", default="uniform,crossing,windy")
    ap.add_argument("--budgets", default="128,256,512")
    ap.add_argument("--tune-seeds", type=int, default=16)
    ap.add_argument("--fresh", type=int, default=64, help="fresh evaluation episodes")
    ap.add_argument("--tuners", default="ce,cmaes", help="searches to run (baseline.tuner)")
    args = ap.parse_args()
    fresh = seeds_from(FRESH_OFFSET, args.fresh)
    print(
        f"{'world':<9} {'budget':>6} {'tuner':<6} {'tuning return':>13} {'fresh return':>12} "
        f"{'rounds':>6} {'converged':>9} {'restarts':>8} {'last gain':>9} {'s':>5}"
    )
    for world in args.worlds.split(","):
        for budget in (int(b) for b in args.budgets.split(",")):
            for tuner in args.tuners.split(","):
                cfg = load_config(
                    None,
                    [
                        *WORLDS[world],
                        f"baseline.tuner={tuner}",
                        f"baseline.tune_budget={budget}",
                        f"baseline.tune_seeds={args.tune_seeds}",
                    ],
                )
                t0 = time.perf_counter()
                result = tune(cfg)
                took = time.perf_counter() - t0
                rows = evaluate(cfg, constant(result.best.gains), fresh).rows
                back = sum(r["return"] for r in rows) / len(rows)
                gain = result.gain_over(cfg.baseline.tune_patience)
                print(
                    f"{world:<9} {budget:>6} {tuner:<6} {result.best.mean_return:>13.2f} "
                    f"{back:>12.2f} {len(result.history):>6} {result.converged!s:>9} "
                    f"{result.restarts:>8} {gain:>9.2f} {took:>5.0f}",
                    flush=True,
                )


if __name__ == "__main__":
    main()
