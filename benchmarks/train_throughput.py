"""Where a training timestep goes: PPO's phases timed inside ``model.learn``, per configuration.

Each case trains a fresh agent of the shared experiment (``conf/shared.yaml``, plus the
case's overrides) for ``--rollouts`` PPO iterations after a warm-up one, outside any
evaluation or checkpointing, in a fresh child process pinned to one CPU with torch held at
one thread (``TorchThreads``, as training holds it). The time splits into:

- **collect** (SB3's ``collect_rollouts``): of which the simulator (the VecEnv's step), the
  policy's forward and sampling, and the rollout buffer's writes; the rest is SB3's loop
  (observation to tensor, action post-processing, callbacks);
- **update** (SB3's ``train``): of which the networks' forward (``mlp_extractor`` and the
  action and value heads), the squashed Gaussian's log-probability (and entropy, where it has
  one), the backward, and the optimiser step; the rest is the loss arithmetic, gradient
  clipping and minibatch sampling;
- **rest**: what ``learn`` does besides (the reward normaliser, logging, its bookkeeping).

``--state busy`` keeps every other CPU spinning for the whole measurement; ``--state both``
alternates idle and busy repeat by repeat, so a machine that slows down slows both alike.
Figures are medians over ``--repeats`` processes; timesteps count drone-steps (one slot per
drone under ``shared``).

    python benchmarks/train_throughput.py                   # the default cases, idle and busy
    python benchmarks/train_throughput.py --case "narrow:agent.net_arch=[32,32]"
    python benchmarks/train_throughput.py --json
    python benchmarks/train_throughput.py --tree main:../flockctl-main   # beside a worktree
"""

from __future__ import annotations

import argparse
import functools
import json
import multiprocessing as mp
import os
import statistics
import subprocess
import sys
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

CASES = {
    "default": [],
    "32 flocks × 32 steps": ["train.n_envs=32", "agent.params.n_steps=32"],
    "minibatches of 4,608, 2 epochs": ["agent.params.batch_size=4608", "agent.params.n_epochs=2"],
    "net_arch [32, 32]": ["agent.net_arch=[32,32]"],
}
"""Cases measured without ``--case``: label → overrides of the shared experiment."""

PARTS = {
    "collect": ("simulator", "policy", "buffer"),
    "update": ("forward", "log-prob", "backward", "optimiser"),
}


class Clock:
    """Seconds spent inside wrapped callables, by label. A part given ``within`` counts only
    while that phase runs (the networks' forward runs in the rollout's policy call too)."""

    def __init__(self) -> None:
        self.spent: dict[str, float] = defaultdict(float)
        self.running: set[str] = set()

    def wrap(self, owner: Any, name: str, label: str, within: str | None = None) -> None:
        inner: Callable[..., Any] = getattr(owner, name)

        @functools.wraps(inner)
        def timed(*args: Any, **kwargs: Any) -> Any:
            if within is not None and within not in self.running:
                return inner(*args, **kwargs)
            self.running.add(label)
            t0 = time.perf_counter()
            try:
                return inner(*args, **kwargs)
            finally:
                self.spent[label] += time.perf_counter() - t0
                self.running.discard(label)

        setattr(owner, name, timed)


def child(overrides: list[str], rollouts: int, cpu: int) -> dict[str, Any]:
    """Measure one case in this process (pinned to ``cpu``); its total and split."""
    os.sched_setaffinity(0, {cpu})
    import numba
    import torch
    from stable_baselines3.common.callbacks import BaseCallback

    from flockctl.config import load_config
    from flockctl.learn.agents import build_model
    from flockctl.learn.training import _vec_env

    class Threads(BaseCallback):
        """Torch held at one thread (what ``TorchThreads`` does, for trees without it)."""

        def _on_step(self) -> bool:
            torch.set_num_threads(1)
            return True

        def _on_rollout_end(self) -> None:
            torch.set_num_threads(1)

    numba.set_num_threads(1)
    cfg = load_config("conf/shared.yaml", [*overrides, "train.progress=false"])
    model = build_model(cfg, _vec_env(cfg))
    per_rollout = model.n_steps * model.env.num_envs
    threads = Threads()
    model.learn(per_rollout, callback=threads)  # warm-up: kernels, first allocations

    clock, policy = Clock(), model.policy
    inner = model.env
    while hasattr(inner, "venv"):  # under the reward normaliser: the project's VecEnv
        inner = inner.venv
    clock.wrap(model, "collect_rollouts", "collect")
    clock.wrap(model, "train", "update")
    clock.wrap(inner, "step_wait", "simulator", within="collect")
    clock.wrap(policy, "forward", "policy", within="collect")
    clock.wrap(model.rollout_buffer, "add", "buffer", within="collect")
    for net in (policy.mlp_extractor, policy.action_net, policy.value_net):
        clock.wrap(net, "forward", "forward", within="update")
    for method in ("proba_distribution", "log_prob", "entropy"):
        clock.wrap(policy.action_dist, method, "log-prob", within="update")
    if hasattr(policy, "_log_prob"):  # the project's own squashed log-probability
        clock.wrap(policy, "_log_prob", "log-prob", within="update")
    clock.wrap(policy.optimizer, "step", "optimiser", within="update")
    backward = torch.Tensor.backward
    clock.wrap(torch.Tensor, "backward", "backward", within="update")
    t0 = time.perf_counter()
    try:
        model.learn(per_rollout * rollouts, callback=threads, reset_num_timesteps=False)
    finally:
        torch.Tensor.backward = backward  # type: ignore[method-assign]
    total = time.perf_counter() - t0
    return {"total": total, "timesteps": per_rollout * rollouts, "spent": dict(clock.spent)}


def split(result: dict[str, Any]) -> dict[str, float]:
    """Shares of the total wall time (per cent), the phases and their parts."""
    s, total = result["spent"], result["total"]
    collect, update = s.get("collect", 0.0), s.get("update", 0.0)
    row = {"timesteps/s": result["timesteps"] / total}
    row["collect %"] = 100 * collect / total
    for part in PARTS["collect"]:
        row[f"  {part} %"] = 100 * s.get(part, 0.0) / total
    row["  loop %"] = 100 * (collect - sum(s.get(p, 0.0) for p in PARTS["collect"])) / total
    row["update %"] = 100 * update / total
    inside = {p: s.get(p, 0.0) for p in PARTS["update"]}
    for part, sec in inside.items():
        row[f"  {part} %"] = 100 * sec / total
    row["  loss, clip, sampling %"] = 100 * (update - sum(inside.values())) / total
    row["rest %"] = 100 * (total - collect - update) / total
    return row


def _spin() -> None:
    while True:
        pass


def measure(overrides: list[str], rollouts: int, busy: bool, tree: Path) -> dict[str, Any]:
    """One case in a fresh process of ``tree`` on CPU 0; the other CPUs spinning when
    ``busy``."""
    spinners = []
    if busy:
        ctx = mp.get_context("spawn")
        for cpu in sorted(os.sched_getaffinity(0) - {0}):
            p = ctx.Process(target=_pinned_spin, args=(cpu,), daemon=True)
            p.start()
            spinners.append(p)
    spec = json.dumps({"overrides": overrides, "rollouts": rollouts})
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", spec]
    env = {**os.environ, "PYTHONPATH": str(tree)}
    try:
        out = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True, check=True)
    finally:
        for p in spinners:
            p.terminate()
    result: dict[str, Any] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


def _pinned_spin(cpu: int) -> None:
    os.sched_setaffinity(0, {cpu})
    _spin()


def main() -> None:
    """Measure the cases in the requested states and print the split (or JSON)."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument(
        "--case", action="append", default=[], help="LABEL:OVERRIDE[ OVERRIDE...] (repeatable)"
    )
    ap.add_argument("--state", choices=("idle", "busy", "both"), default="both")
    ap.add_argument("--repeats", type=int, default=3, help="processes per case and state")
    ap.add_argument("--rollouts", type=int, default=6, help="timed PPO iterations per process")
    ap.add_argument("--json", action="store_true", help="print JSON rows")
    ap.add_argument(
        "--tree",
        action="append",
        default=[],
        help="LABEL:PATH of another source tree (a git worktree) whose default case runs too",
    )
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        spec = json.loads(args.child)
        print(json.dumps(child(spec["overrides"], spec["rollouts"], 0)))
        return
    cases = dict(CASES)
    if args.case:
        cases = {}
        for text in args.case:
            label, _, rest = text.partition(":")
            cases[label] = rest.split()
    here = Path(__file__).resolve().parents[1]
    trees = {label: here for label in cases}
    for text in args.tree:
        label, _, path = text.partition(":")
        cases[label], trees[label] = [], Path(path).resolve()
    states = ["idle", "busy"] if args.state == "both" else [args.state]
    runs: dict[tuple[str, str], list[dict[str, float]]] = defaultdict(list)
    for _ in range(max(1, args.repeats)):  # repeat by repeat: drift slows every column alike
        for label, overrides in cases.items():
            for state in states:
                busy = state == "busy"
                row = split(measure(overrides, args.rollouts, busy, trees[label]))
                runs[(label, state)].append(row)
                print(f"  {label}, {state}: {row['timesteps/s']:,.0f} timesteps/s", file=sys.stderr)
    table = []
    for (label, state), rows in runs.items():
        median = {k: statistics.median(r[k] for r in rows) for k in rows[0]}
        table.append({"case": label, "state": state, **median})
    if args.json:
        print(json.dumps(table, indent=2))
        return
    from flockctl.runs import git_commit

    print(
        f"commit {git_commit()}, {time.strftime('%Y-%m-%d')}, medians of {args.repeats} processes,"
    )
    print(f"{args.rollouts} rollouts each, one CPU, torch on one thread; shares of wall time")
    keys = [k for k in table[0] if k not in ("case", "state")]
    heads = [f"{r['case']} ({r['state']})" for r in table]
    width = max(len(k) for k in keys)
    print(f"| {'':{width}} | " + " | ".join(heads) + " |")
    print(f"|{'-' * (width + 2)}|" + "|".join("-" * (len(h) + 2) for h in heads) + "|")
    for k in keys:
        cells = [
            f"{r[k]:,.0f}".rjust(len(h)) if k == "timesteps/s" else f"{r[k]:.1f}".rjust(len(h))
            for r, h in zip(table, heads, strict=True)
        ]
        print(f"| {k:{width}} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
