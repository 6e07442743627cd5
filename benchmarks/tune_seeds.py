"""How many tuning seeds `baseline tune` needs: its result on its own seeds vs on fresh ones.

A tune that scores better on its tuning seeds than on fresh seeds has fitted those scenes,
and a learned policy compared with it is compared with an optimistic number. For each
`baseline.tune_seeds`, this tunes the gain box (same budget, same search seed) and evaluates
the winner on the tuning seeds and on fresh evaluation seeds (`eval.seed_offset`, 50 by
default), and prints the gap. Run: `python benchmarks/tune_seeds.py [--seeds 4,8,16,32]`.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from flockctl.baselines.tuner import score, tune
from flockctl.config import load_config
from flockctl.measure.evaluation import constant, eval_seeds, evaluate, seeds_from


def main() -> None:
    """Print one row per tuning-seed count."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="4,8,16,32", help="tuning-seed counts to try")
    ap.add_argument("--fresh", type=int, default=50, help="fresh evaluation episodes")
    ap.add_argument("--json", action="store_true", help="print JSON rows instead")
    ap.add_argument("overrides", nargs="*", help="config overrides, e.g. scenario=crossing")
    args = ap.parse_args()
    rows = []
    for k in [int(x) for x in args.seeds.split(",")]:
        cfg = load_config(
            None, [f"baseline.tune_seeds={k}", f"eval.episodes={args.fresh}", *args.overrides]
        )
        t0 = time.perf_counter()
        best = tune(cfg).best
        took = time.perf_counter() - t0
        own = seeds_from(cfg.baseline.tune_seed_offset, k)
        on_own = float(score(cfg, np.array([best.gains]), own)[0][0])
        fresh = evaluate(cfg, constant(best.gains), eval_seeds(cfg)).aggregates["return"]
        rows.append(
            {
                "tune_seeds": k,
                "own": on_own,
                "fresh": fresh.mean,
                "fresh_low": fresh.low,
                "fresh_high": fresh.high,
                "gap": on_own - (fresh.mean or 0.0),
                "seconds": took,
                "gains": [round(g, 3) for g in best.gains],
            }
        )
    if args.json:
        print(json.dumps(rows, indent=2))
        return
    print(f"| tune seeds | on its seeds | on {args.fresh} fresh seeds [95 % CI] | gap | tune [s] |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['tune_seeds']} | {r['own']:.1f} | {r['fresh']:.1f} "
            f"[{r['fresh_low']:.1f}, {r['fresh_high']:.1f}] | {r['gap']:+.1f} | "
            f"{r['seconds']:.0f} |"
        )


if __name__ == "__main__":
    main()
