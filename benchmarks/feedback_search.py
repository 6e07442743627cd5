"""How the feedback law's search settings change what it finds: its first step and the
constant part's share of it, each search started at a world's tuned constant law, the winner
judged on fresh seeds against that constant law, paired per episode.

    python benchmarks/feedback_search.py runs/<study>/tunes/c02_scenario-corridor \\
        --world scenario=corridor --variant 0.1:1 --variant 0.01:1 --variant 0.003:1

``--variant SIGMA:SCALE``: CMA-ES's first step in box units, and the constant part's share of
it (1: as the weights'). The budget, population and tuning seeds are the config's
(``baseline.feedback_*``, ``baseline.tune_seeds``).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from flockctl.baselines.constant import tuned_gains
from flockctl.baselines.feedback import FeedbackLaw
from flockctl.baselines.tuner import tune_feedback
from flockctl.config import load_config
from flockctl.measure.evaluation import constant, evaluate, seeds_from
from flockctl.measure.stats import Summary


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("tune", type=Path, help="a tune run of the world (its constant law)")
    ap.add_argument("--conf", default="conf/study/worlds.yaml")
    ap.add_argument("--world", action="append", default=[], help="an override, e.g. scenario=nofly")
    ap.add_argument("--variant", action="append", default=[], help="SIGMA:SCALE, repeatable")
    ap.add_argument("--fresh", type=int, default=100, help="fresh evaluation seeds")
    args = ap.parse_args()
    cfg = load_config(args.conf, args.world)
    gains = tuned_gains(args.tune, cfg)[0]
    fresh = seeds_from(900_000, args.fresh)
    base = [r for r in evaluate(cfg, constant(gains), fresh).rows]
    c = np.array([r["return"] for r in base])
    print(f"{cfg.scenario.name}: constant {c.mean():.2f} on {args.fresh} fresh seeds")
    print("| first step | constant part | tuning: start → best | rounds | feedback − constant "
          "(fresh) | collisions (constant → feedback) | wall time |")  # fmt: skip
    print("|---|---|---|---|---|---|---|")
    for variant in args.variant or ["0.1:1"]:
        sigma, scale = (float(x) for x in variant.split(":"))
        t0 = time.perf_counter()
        res = tune_feedback(cfg, gains, sigma=sigma, constant_scale=scale)
        law = FeedbackLaw.from_vector(cfg, res.best.gains)
        rows = evaluate(cfg, law.controller(cfg), fresh).rows
        d = Summary.of(list(np.array([r["return"] for r in rows]) - c))
        hits = (np.mean([r["collisions"] for r in base]), np.mean([r["collisions"] for r in rows]))
        print(
            f"| {sigma:g} | {scale:g} | {res.history[0]:.2f} → {res.best.mean_return:.2f} | "
            f"{len(res.history)} | {d.mean:+.2f} [{d.low:+.2f}, {d.high:+.2f}] | "
            f"{hits[0]:.2f} → {hits[1]:.2f} | {time.perf_counter() - t0:.0f} s |",
            flush=True,
        )


if __name__ == "__main__":
    main()
