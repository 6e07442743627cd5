"""Where the laws sit in the gain box: the tuned constant law, the tuned feedback law and the
learned policies of a world, per gain, as the share of airborne drone-steps at the box's
lower edge, at its upper edge and inside it.

A tuned constant law often sits on an edge (K_c = 0, K_a = 20). The squashed policy reaches an
edge only in the limit (its mean action is ``tanh`` of a finite number), so the table also
says how close the learner gets: a gain counts as *at* an edge within ``--tol`` of the box's
span (default 0.5 %), for every law alike.

    python benchmarks/box_edges.py runs/<study>/tunes/c03_scenario-nofly \\
        runs/<study>/trials/003_scenario-nofly_s*  --episodes 20

The first folder is a ``baseline tune --law feedback`` run; the rest are training runs of
the same world (their ``best.zip`` is flown; ``run.json``'s ``start_fit`` gives how closely
the fitted start followed the feedback law).
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from flockctl.baselines.constant import tuned_gains
from flockctl.baselines.feedback import tuned_law
from flockctl.config import Config
from flockctl.learn.agents import controller
from flockctl.learn.policy import load_policy
from flockctl.measure.evaluation import constant, eval_seeds
from flockctl.runs import Run
from flockctl.sim import GAIN_NAMES, FlockSim, SimParams


def shares(
    cfg: Config, act: Callable[[FlockSim], np.ndarray], seeds: list[int], tol: float
) -> np.ndarray:
    """(5, 3) per gain: the share of airborne drone-steps at the lower edge, the upper edge,
    inside, over episodes of ``seeds`` flown by ``act``."""
    lo = np.asarray(cfg.env.action.low, dtype=np.float64)
    hi = np.asarray(cfg.env.action.high, dtype=np.float64)
    band = tol * (hi - lo)
    sim = FlockSim(SimParams.from_config(cfg), batch=len(seeds))
    sim.reset([np.random.default_rng(s) for s in seeds])
    counts = np.zeros((len(lo), 3))
    live = np.ones(len(seeds), dtype=bool)
    while live.any():
        gains = np.asarray(act(sim), dtype=np.float64).reshape(len(seeds), -1, len(lo))
        flying = live[:, None] & ~sim.landed
        g = gains[flying]
        low, high = g <= lo + band, g >= hi - band
        counts += np.stack([low.sum(0), high.sum(0), (~low & ~high).sum(0)], axis=1)
        sim.step(gains)
        live &= ~(sim.terminated | sim.truncated)
    return counts / counts.sum(axis=1, keepdims=True)


def row(name: str, s: np.ndarray) -> str:
    cells = [f"{100 * a:.0f} / {100 * b:.0f} / {100 * c:.0f}" for a, b, c in s]
    return f"| {name} | " + " | ".join(cells) + " |"


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("tune", type=Path, help="a baseline tune --law feedback run folder")
    ap.add_argument("runs", type=Path, nargs="*", help="training runs of the same world")
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument(
        "--tol", type=float, default=0.005, help="'at an edge' within this share of the span"
    )
    args = ap.parse_args()
    cfg = Run.open(args.tune).config([f"eval.episodes={args.episodes}"])
    seeds = eval_seeds(cfg)
    gains = tuned_gains(args.tune, cfg)[0]
    found = tuned_law(args.tune, cfg)
    lines = [
        f"{cfg.scenario.name}: share of airborne drone-steps at the lower edge / upper edge / "
        f"inside the box, per gain ({args.episodes} episodes, edge within {args.tol:.1%} of "
        "the span)",
        "",
        "| law | " + " | ".join(GAIN_NAMES) + " |",
        "|---|" + "---|" * len(GAIN_NAMES),
        row(
            f"tuned constant {[round(g, 3) for g in gains]}",
            shares(cfg, constant(gains), seeds, args.tol),
        ),
    ]
    if found is not None:
        law, _ = found
        lines.append(row("tuned feedback law", shares(cfg, law.controller(cfg), seeds, args.tol)))
    for run in args.runs:
        own, model = load_policy(
            Run.open(run).config([f"eval.episodes={args.episodes}"]), run / "best.zip"
        )
        fit = json.loads((run / "run.json").read_text()).get("start_fit", {}).get("rms_gain_error")
        label = f"learned {run.name}" + (
            f" (start fit RMS {np.round(fit, 2).tolist()})" if fit else ""
        )
        lines.append(row(label, shares(own, controller(model, own, True), seeds, args.tol)))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
