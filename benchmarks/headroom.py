"""Learners between the two yardsticks: each arm's trials of ``benchmarks/learning_speed.py``
flown beside one world's tuned constant and feedback laws, pooled over training seeds.

For every world, one feedback tune (``--tune WORLD=FOLDER``, a ``baseline tune --law
feedback`` run; by default the first feedback tune an arm of the ``--out`` folder made for
that world) is the yardstick of every arm's every seed: each trial's ``best.zip`` is flown on
``--episodes`` evaluation seeds (``flockctl eval --against``), and per arm and world the
table pools seeds × episodes with the two-way bootstrap of the reports:

- learned − constant, learned − feedback (paired), and the share of the headroom the
  learner takes, (learned − constant) / (feedback − constant);
- the seeds on which the learner is above the constant law (by its paired mean);
- collisions and incursions per episode, learned / feedback;
- the median wall time of a trial (its ``done.json``: its own tune included).

    python benchmarks/headroom.py runs/bench-learning-feedback --episodes 100
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path
from typing import Any

import numpy as np

from flockctl.learn.policy import evaluate_run
from flockctl.measure.stats import Summary, share_two_way


def _episodes(rows: list[dict[str, object]], key: str) -> list[float]:
    return [float(r[key]) if r.get(key) is not None else float("nan") for r in rows]  # type: ignore[arg-type]


def default_tune(out: Path, world: str) -> Path | None:
    found = sorted(out.glob(f"*/{world}_s*/feedback-tune"))
    return found[0] if found else None


def fly(trial: Path, tune: Path, episodes: int) -> dict[str, list[float]] | None:
    """Per-episode returns (learned, constant, feedback) and contact of one trial."""
    run = trial / "run"
    if not (run / "best.zip").is_file():
        return None
    ev = evaluate_run(run, [f"eval.episodes={episodes}", "eval.record_mcap=false"], against=tune)
    assert ev.feedback is not None, f"{tune} has no feedback law"
    learned = ev.result.rows
    return {
        "learned": _episodes(learned, "return"),
        "constant": _episodes(ev.reference.result.rows, "return"),
        "feedback": _episodes(ev.feedback.result.rows, "return"),
        "collisions": _episodes(learned, "collisions"),
        "incursions": _episodes(learned, "incursions"),
        "feedback_collisions": _episodes(ev.feedback.result.rows, "collisions"),
        "feedback_incursions": _episodes(ev.feedback.result.rows, "incursions"),
    }


def _ci(s: Summary) -> str:
    return f"{s.mean:+.2f} [{s.low:+.2f}, {s.high:+.2f}]"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("out", type=Path, help="a benchmarks/learning_speed.py --out folder")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--tune", action="append", default=[], help="WORLD=FEEDBACK_TUNE_FOLDER")
    args = ap.parse_args()
    meta = json.loads((args.out / "arms.json").read_text())
    tunes = dict(t.split("=", 1) for t in args.tune)
    cache = args.out / "headroom.json"
    flown: dict[str, Any] = json.loads(cache.read_text()) if cache.is_file() else {}
    print(f"{args.out.name}: {args.episodes} evaluation episodes per trial")
    print(
        f"{'world':<9} {'arm':<8} {'seeds':>5} {'learned − constant':>24} "
        f"{'learned − feedback':>24} {'share of headroom':>22} {'above const':>11} "
        f"{'contact (l / f)':>17} {'wall [s]':>8}"
    )
    for world in meta["worlds"]:
        tune = Path(tunes[world]) if world in tunes else default_tune(args.out, world)
        if tune is None:
            print(f"{world}: no feedback tune (give --tune {world}=FOLDER)")
            continue
        yardstick: dict[str, Any] | None = None
        for arm in meta["arms"]:
            per_seed, walls = [], []
            for seed in meta["seeds"]:
                trial = args.out / arm / f"{world}_s{seed}"
                key = f"{arm}/{world}_s{seed}@{tune}:{args.episodes}"
                if key not in flown:
                    got = fly(trial, tune, args.episodes)
                    if got is None:
                        continue
                    flown[key] = got
                    cache.write_text(json.dumps(flown))
                per_seed.append(flown[key])
                done = trial / "done.json"
                if done.is_file():
                    walls.append(float(json.loads(done.read_text())["seconds"]))
            if not per_seed:
                continue
            yardstick = yardstick or per_seed[0]
            learned = np.array([d["learned"] for d in per_seed])
            const = np.array(per_seed[0]["constant"])
            above = np.array(per_seed[0]["feedback"])
            share, lo, hi = share_two_way(learned - const, above - const)
            over = sum(
                float(np.mean(np.subtract(d["learned"], d["constant"]))) > 0 for d in per_seed
            )
            contact = (
                f"{np.mean([d['collisions'] for d in per_seed]):.2f}+"
                f"{np.nanmean([d['incursions'] for d in per_seed]):.2f} / "
                f"{np.mean(per_seed[0]['feedback_collisions']):.2f}+"
                f"{np.nanmean(per_seed[0]['feedback_incursions']):.2f}"
            )
            print(
                f"{world:<9} {arm:<8} {len(per_seed):>5} "
                f"{_ci(Summary.of_matrix(learned - const)):>24} "
                f"{_ci(Summary.of_matrix(learned - above)):>24} "
                f"{f'{share:.0%} [{lo:.0%}, {hi:.0%}]':>22} {f'{over}/{len(per_seed)}':>11} "
                f"{contact:>17} {statistics.median(walls) if walls else float('nan'):>8.0f}"
            )
        if yardstick is not None:
            room = np.array(yardstick["feedback"]) - np.array(yardstick["constant"])
            head = Summary.of(list(room))
            print(
                f"{world:<9} headroom (feedback − constant) on these episodes: {_ci(head)} ({tune})"
            )


if __name__ == "__main__":
    main()
