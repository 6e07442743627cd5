"""The untrained policy flown the two ways: the law PPO's rollouts fly beside the one judged.

For each world, the default experiment's policy at step 0 (``agent.init_gains: reference``,
so its mean action is exactly ``baseline.gains``) flies the same seeds as the constant
gains, once with its mean action (what ``eval`` flies) and once sampled (what training's
rollouts fly), for every variant of the action distribution: SB3's Gaussian clipped to the
gain box, the tanh-squashed Gaussian (``agent.distribution=squashed``, docs/model.md §5.1),
gSDE. A distribution without a clip bias keeps the sampled row near the mean row; the
target is within 5 % of the return in every world.

    python benchmarks/exploration.py                     # every world, 100 seeds
    python benchmarks/exploration.py --worlds nofly --episodes 30 \
        --variants "agent.distribution=squashed agent.log_std_init=-1"

Extra arguments are config overrides applied to every variant.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from flockctl.config import load_config
from flockctl.envs.vec import make_vec_env
from flockctl.learn.agents import build_model, controller
from flockctl.measure.evaluation import constant, evaluate, seeds_from
from flockctl.sim import GAIN_NAMES

WORLDS = {
    "uniform": [],
    "crossing": ["scenario=crossing"],
    "corridor": ["scenario=corridor"],
    "nofly": ["scenario=nofly"],
    "city": ["scenario=city"],
    "windy": ["env=windy"],
}
SEED_OFFSET = 60_000  # apart from every seed range the tool uses


def _row(name: str, rows: list[dict[str, object]], base: float | None) -> str:
    def mean(key: str) -> float:
        return float(np.mean([float(r[key]) for r in rows]))  # type: ignore[arg-type]

    ret = mean("return")
    rel = "" if base is None else f"{100 * (ret - base) / abs(base):+.1f} %"
    gains = ", ".join(f"{mean(f'gain_mean_{g}'):.2f}" for g in GAIN_NAMES)
    return (
        f"  {name:<32} {ret:>9.1f} {rel:>9} {mean('arrival_fraction'):>8.2f} "
        f"{mean('steps'):>6.0f}   [{gains}]"
    )


VARIANTS = (
    "agent.distribution=gaussian agent.log_std_init=-1",
    "agent.distribution=squashed agent.log_std_init=-1",
    "agent.distribution=squashed agent.log_std_init=-1.5",
    "agent.distribution=squashed agent.log_std_init=-2",
    "agent.distribution=gaussian agent.params.use_sde=true agent.log_std_init=-3",
)
"""Each a set of overrides; the shipped default (conf/agent/ppo.yaml) is among them."""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--worlds", default=",".join(WORLDS))
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--variants", nargs="*", default=list(VARIANTS))
    ap.add_argument("overrides", nargs="*")
    args = ap.parse_args()
    seeds = seeds_from(SEED_OFFSET, args.episodes)
    print(f"  {'controller':<32} {'return':>9} {'vs const':>9} {'arrival':>8} {'steps':>6}   "
          f"mean applied gains [{', '.join(GAIN_NAMES)}]")  # fmt: skip
    for world in args.worlds.split(","):
        base_cfg = load_config(None, [*WORLDS[world], *args.overrides])
        print(f"{world} ({args.episodes} seeds)")
        base_rows = evaluate(base_cfg, constant(base_cfg.baseline.gains), seeds).rows
        base = float(np.mean([r["return"] for r in base_rows]))
        print(_row(f"constant {list(base_cfg.baseline.gains)}", base_rows, None))
        for variant in args.variants:
            cfg = load_config(None, [*WORLDS[world], *variant.split(), *args.overrides])
            model = build_model(cfg, make_vec_env(cfg, n_flocks=1))
            print(f"  {variant}")
            mean_rows = evaluate(cfg, controller(model, cfg, True), seeds).rows
            print(_row("  step-0 policy, mean action", mean_rows, base))
            torch.manual_seed(0)
            sampled = evaluate(cfg, controller(model, cfg, False), seeds).rows
            print(_row("  step-0 policy, sampled", sampled, base), flush=True)


if __name__ == "__main__":
    main()
