"""A richer schedule family than the feedback law: the five gains a clipped linear map of the
drone's whole observation, tuned by random search, judged on fresh seeds against the world's
tuned constant and feedback laws.

The law: gains = lo + (hi − lo) · clip(c + W·o, 0, 1), with o the drone's observation as the
policy sees it (``FlockSim.obs``, already scaled), c the tuned constant law in box units and
W (5 × D) started at 0, so the first candidate *is* the constant law. W and c are tuned by
augmented random search (Mania et al. 2018, the V1-t variant): each round ``--directions``
random directions, each flown at θ ± ν·δ on the tuning seeds (all candidates × seeds in one
batch), a step along the best ``--top`` of them, scaled by their returns' spread. The score
may carry an L2 penalty on W (``--l2``), against the overfitting a first try showed. The
candidate with the best tuning score is flown on ``--fresh`` evaluation seeds beside the
constant and feedback laws of the tune folder given, paired per episode.

    python benchmarks/linear_law.py runs/<study>/tunes/c03_scenario-nofly \\
        --world scenario=nofly --seeds 32,64 --l2 0,0.5 --rounds 40

Prints one row per (tuning seeds, L2) variant: its tuning score against the constant's there,
and on the fresh seeds linear − constant and linear − feedback with 95 % bootstrap intervals.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from flockctl.baselines.constant import tuned_gains
from flockctl.baselines.feedback import to_unit, tuned_law
from flockctl.config import Config, load_config
from flockctl.measure.evaluation import constant, evaluate, seeds_from
from flockctl.measure.stats import Summary
from flockctl.sim import N_GAINS, FlockSim, SimParams
from flockctl.types import FloatArray


def linear_controller(cfg: Config, thetas: FloatArray, per: int):  # type: ignore[no-untyped-def]
    """Flies law ``thetas[c]`` (C, 5 + 5D) on flocks ``c·per … c·per + per − 1``."""
    params = SimParams.from_config(cfg)
    lo, span = params.gain_low, params.gain_high - params.gain_low
    dim = params.obs_dim

    def act(sim: FlockSim) -> FloatArray:
        th = np.repeat(thetas, per, axis=0)[: sim.batch]
        c, w = th[:, :N_GAINS], th[:, N_GAINS:].reshape(-1, N_GAINS, dim)
        u = c[:, None, :] + np.einsum("bnd,bkd->bnk", sim.obs.astype(np.float64), w)
        return lo + span * np.clip(u, 0.0, 1.0)

    return act


def returns(cfg: Config, act, seeds: list[int]) -> np.ndarray:  # type: ignore[no-untyped-def]
    return np.array([r["return"] for r in evaluate(cfg, act, seeds).rows])


def ars(cfg: Config, start: FloatArray, seeds: list[int], args: argparse.Namespace, l2: float):  # type: ignore[no-untyped-def]
    """Augmented random search from ``start``; (best θ, its tuning return, start's)."""
    rng = np.random.default_rng(0)
    theta = start.copy()
    best, best_score, first = start.copy(), -np.inf, None
    k, top = args.directions, args.top
    for _ in range(args.rounds):
        deltas = rng.standard_normal((k, theta.size))
        cands = np.vstack([theta, theta + args.nu * deltas, theta - args.nu * deltas])
        raw = returns(cfg, linear_controller(cfg, cands, len(seeds)), seeds * len(cands))
        raw = raw.reshape(len(cands), len(seeds)).mean(axis=1)
        score = raw - l2 * (cands[:, N_GAINS:] ** 2).sum(axis=1)
        if first is None:
            first = float(raw[0])
        j = int(np.argmax(score))
        if score[j] > best_score:
            best, best_score = cands[j].copy(), float(score[j])
        plus, minus = score[1 : k + 1], score[k + 1 :]
        chosen = np.argsort(np.maximum(plus, minus))[-top:]
        spread = float(np.std(np.concatenate([plus[chosen], minus[chosen]]))) or 1.0
        step = ((plus - minus)[chosen, None] * deltas[chosen]).sum(axis=0)
        theta = theta + args.alpha / (top * spread) * step
    tuned = returns(cfg, linear_controller(cfg, best[None], len(seeds)), seeds).mean()
    return best, float(tuned), first


def paired(a: np.ndarray, b: np.ndarray) -> str:
    s = Summary.of(list(a - b))
    return f"{s.mean:+.2f} [{s.low:+.2f}, {s.high:+.2f}]"


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("tune", type=Path, help="a baseline tune --law feedback run of the world")
    ap.add_argument("--conf", default="conf/study/worlds.yaml")
    ap.add_argument("--world", action="append", default=[], help="an override, e.g. scenario=nofly")
    ap.add_argument("--seeds", default="32", help="tuning seeds per candidate, e.g. 32,64")
    ap.add_argument("--l2", default="0", help="L2 penalties on W, e.g. 0,0.5")
    ap.add_argument("--rounds", type=int, default=40)
    ap.add_argument("--directions", type=int, default=8)
    ap.add_argument("--top", type=int, default=4)
    ap.add_argument("--nu", type=float, default=0.02, help="exploration step, box units")
    ap.add_argument("--alpha", type=float, default=0.01, help="learning rate, box units")
    ap.add_argument("--fresh", type=int, default=100, help="fresh evaluation seeds")
    args = ap.parse_args()
    cfg = load_config(args.conf, args.world)
    gains = tuned_gains(args.tune, cfg)[0]
    found = tuned_law(args.tune, cfg)
    dim = SimParams.from_config(cfg).obs_dim
    start = np.concatenate([to_unit(gains, cfg), np.zeros(N_GAINS * dim)])
    fresh = seeds_from(900_000, args.fresh)
    base = returns(cfg, constant(gains), fresh)
    fb = returns(cfg, found[0].controller(cfg), fresh) if found is not None else None
    print(
        f"{cfg.scenario.name}: linear law of the {dim}-column observation ({start.size} "
        f"parameters), {args.rounds} rounds × {2 * args.directions + 1} candidates; "
        f"{args.fresh} fresh seeds: constant {base.mean():.2f}"
        + (f", feedback {fb.mean():.2f}" if fb is not None else "")
    )
    print(
        "| tuning seeds | L2 | tuning: start → best | linear − constant (fresh) "
        "| linear − feedback (fresh) | wall time |"
    )
    print("|---|---|---|---|---|---|")
    for n_seeds in (int(s) for s in args.seeds.split(",")):
        tuning = seeds_from(cfg.baseline.tune_seed_offset, n_seeds)
        for l2 in (float(x) for x in args.l2.split(",")):
            t0 = time.perf_counter()
            best, tuned, first = ars(cfg, start, tuning, args, l2)
            lin = returns(cfg, linear_controller(cfg, best[None], len(fresh)), fresh)
            vs_fb = paired(lin, fb) if fb is not None else "–"
            print(
                f"| {n_seeds} | {l2:g} | {first:.2f} → {tuned:.2f} | {paired(lin, base)} | "
                f"{vs_fb} | {time.perf_counter() - t0:.0f} s |",
                flush=True,
            )


if __name__ == "__main__":
    main()
