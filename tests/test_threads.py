"""The simulator on one thread and on several: the same numbers, exactly.

``step_batch`` and ``refresh_batch`` split a batch over flocks, or one large flock over its
drones, and ``metrics.pair_stats`` over flocks or rows; ``flockctl.sim.core.set_threads``
(``numba.set_num_threads``) pins the count. Every comparison below is exact equality: the
state, rewards, observations and ``EpisodeMetrics`` rows after 50 random steps with one
thread and with two, and one flock stepped alone against the same flock inside a batch
(the serial, parallel-over-flocks and split-over-drones kernels against each other).
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numba
import numpy as np
import pytest
from reference import make_cfg

from flockctl.measure.metrics import EpisodeMetrics, pair_stats
from flockctl.sim import FlockSim, SimParams
from flockctl.sim import kernels as K
from flockctl.sim.core import set_threads

POOL = int(numba.config.NUMBA_NUM_THREADS)
needs_two = pytest.mark.skipif(POOL < 2, reason="needs NUMBA_NUM_THREADS >= 2")

STATE = (
    "positions",
    "velocities",
    "destinations",
    "landed",
    "t",
    "stall",
    "obs",
    "reward",
    "terms",
    "penalty",
    "guidance",
    "flockmates",
    "gains",
    "u",
    "new_landed",
    "terminated",
    "truncated",
)
STEPS = 50

# A busy world: a wide landing disc and a short episode, so that within 50 steps episodes
# truncate and (on the 9-drone map) drones land and are paid their arrival terms.
BUSY = {"arrival_radius": 40.0, "t_max": 40}


@pytest.fixture
def restore_threads() -> Iterator[None]:
    before = numba.get_num_threads()
    yield
    numba.set_num_threads(before)


def world(n: int, env: dict[str, Any] | None = None, reward: dict[str, Any] | None = None) -> Any:
    """The default world scaled to n drones at its density (as benchmarks/sim_throughput.py)."""
    side = 100.0 * (n / 9) ** 0.5
    return make_cfg(n, env={"width": side, "height": side, **(env or {})}, reward=reward)


def run(cfg: Any, batch: int, threads: int, seeds: list[int] | None = None) -> dict[str, Any]:
    """Reset ``batch`` flocks, take ``STEPS`` random steps on ``threads`` threads; the state
    and the episode metric rows at the end."""
    numba.set_num_threads(threads)
    seeds = list(range(batch)) if seeds is None else seeds
    sim = FlockSim(SimParams.from_config(cfg), batch=batch)
    sim.reset([np.random.default_rng(s) for s in seeds])
    acc = EpisodeMetrics(sim, cfg)
    acc.start()
    rng = np.random.default_rng(7)
    lo, hi = sim.params.gain_low, sim.params.gain_high
    live = np.ones(batch, dtype=np.bool_)
    for _ in range(STEPS):
        sim.step(lo + rng.random((batch, sim.n, 5)) * (hi - lo))
        acc.update(live)
    out: dict[str, Any] = {k: np.array(getattr(sim, k)) for k in STATE}
    out["rows"] = acc.rows(seeds)
    return out


def assert_identical(a: dict[str, Any], b: dict[str, Any]) -> None:
    for k in STATE:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k, strict=True)
    assert repr(a["rows"]) == repr(b["rows"])  # repr: exact floats, and NaN equals NaN


@needs_two
@pytest.mark.parametrize(
    ("n", "batch", "env", "reward"),
    [
        (3, 1, None, None),
        (9, 64, None, None),
        (9, 64, BUSY, None),
        (9, 64, {**BUSY, "obs": {"frame": "relative"}}, {"preset": "paper"}),
        (9, 16, {"v_max": None, "a_max": None}, {"flock_norm": "flockmates"}),
        (200, 4, None, None),
        (300, 1, BUSY, {"flock_norm": "flockmates"}),
        (1000, 1, None, None),
        (1000, 1, None, {"flock_tolerance": 1e-6, "k_f": 0.106}),  # the cut sum, split
        (200, 4, {"obs": {"stall": True}}, {"flock_tolerance": 1e-3}),  # over flocks
    ],
)
def test_one_and_two_threads_give_the_same_numbers(
    restore_threads: None, n: int, batch: int, env: Any, reward: Any
) -> None:
    cfg = world(n, env, reward)
    one = run(cfg, batch, 1)
    two = run(cfg, batch, 2)
    assert_identical(one, two)
    if env is BUSY:  # the busy world is busy
        assert one["truncated"].all() and (n > 9 or one["landed"].any())


def flock(out: dict[str, Any], b: int) -> dict[str, Any]:
    """Flock b of a run's result, as a batch of one."""
    one = {k: v[b : b + 1] for k, v in out.items() if k != "rows"}
    one["rows"] = [out["rows"][b]]
    return one


@pytest.mark.parametrize(
    ("n", "batch", "env"),
    [(9, 64, BUSY), (9, 8, None), (300, 2, BUSY), (1000, 2, None), (400, 2, "cut")],
)
def test_a_flock_steps_the_same_alone_and_in_a_batch(
    restore_threads: None, n: int, batch: int, env: Any
) -> None:
    """Alone, a flock runs in the serial or the split-over-drones kernel; in a batch, in the
    parallel-over-flocks one: the same numbers. The random gains of flock 0 are those of
    the batch of one (both runs draw from the same generator, flock 0 first). ``cut``: the
    flocking sum to a tolerance, with the stall count."""
    cut = env == "cut"
    reward = {"flock_tolerance": 1e-5, "k_f": 0.106} if cut else None
    cfg = world(n, {"obs": {"stall": True}} if cut else env, reward)
    alone = run(cfg, 1, POOL, seeds=[0])
    assert K.parallel_axis(1, n) == (K.AXIS_SERIAL if n == 9 else K.AXIS_DRONES)
    assert K.parallel_axis(batch, n) == K.AXIS_FLOCKS
    numba.set_num_threads(POOL)
    sim = FlockSim(SimParams.from_config(cfg), batch=batch)
    sim.reset([np.random.default_rng(s) for s in range(batch)])
    acc = EpisodeMetrics(sim, cfg)
    acc.start()
    rng = np.random.default_rng(7)
    lo, hi = sim.params.gain_low, sim.params.gain_high
    live = np.ones(batch, dtype=np.bool_)
    for _ in range(STEPS):
        gains = np.empty((batch, n, 5))
        gains[0] = lo + rng.random((1, n, 5))[0] * (hi - lo)
        gains[1:] = lo + np.random.default_rng(1).random((batch - 1, n, 5)) * (hi - lo)
        sim.step(gains)
        acc.update(live)
    together: dict[str, Any] = {k: np.array(getattr(sim, k)) for k in STATE}
    together["rows"] = acc.rows(list(range(batch)))
    assert_identical(alone, flock(together, 0))


@needs_two
@pytest.mark.parametrize(("n", "batch"), [(9, 64), (100, 8), (300, 1), (257, 1)])
def test_pair_stats_on_one_and_two_threads(restore_threads: None, n: int, batch: int) -> None:
    """Serially, (9, 64); over flocks, (100, 8); over rows, (300, 1) and (257, 1) (odd N:
    the middle row pairs with itself)."""
    side = 3.0 * n**0.5
    results = []
    for threads in (1, 2):
        numba.set_num_threads(threads)
        close = np.zeros((batch, n, n), dtype=np.bool_)
        steps = []
        for k in range(5):
            pos = np.random.default_rng(k).uniform(0, side, (batch, n, 2))
            air = np.random.default_rng(100 + k).random((batch, n)) > 0.1
            d, ev = pair_stats(pos, air, 1.0, close)
            steps.append((d.copy(), ev.copy(), close.copy()))
        results.append(steps)
    for (d1, e1, c1), (d2, e2, c2) in zip(*results, strict=True):
        np.testing.assert_array_equal(d1, d2)
        np.testing.assert_array_equal(e1, e2)
        np.testing.assert_array_equal(c1, c2)
    assert sum(int(e.sum()) for _, e, _ in results[0]) > 0  # collisions were counted


def test_set_threads_pins_and_restores(restore_threads: None) -> None:
    previous = set_threads(1)
    assert numba.get_num_threads() == 1
    assert set_threads() == 1
    assert numba.get_num_threads() == POOL
    set_threads(previous)
    for bad in (0, POOL + 1):
        with pytest.raises(ValueError, match="NUMBA_NUM_THREADS"):
            set_threads(bad)


def test_the_axis_depends_on_shapes_only() -> None:
    """The same compiled kernel for every thread count: that is what makes the numbers of
    one and many threads identical by construction."""
    assert K.parallel_axis(1, 9) == K.AXIS_SERIAL
    assert K.parallel_axis(7, 9) == K.AXIS_SERIAL
    assert K.parallel_axis(8, 9) == K.AXIS_FLOCKS
    assert K.parallel_axis(64, 9) == K.AXIS_FLOCKS
    assert K.parallel_axis(1, 200) == K.AXIS_FLOCKS
    assert K.parallel_axis(1, 1000) == K.AXIS_DRONES
    assert K.parallel_axis(2, 1000) == K.AXIS_FLOCKS


# --- a machine that is not idle ---------------------------------------------------------------


def test_openmp_workers_sleep_unless_told_otherwise() -> None:
    """Importing flockctl sets OMP_WAIT_POLICY=PASSIVE before any OpenMP runtime loads, and
    leaves an explicit setting alone (benchmarks/busy.py: spinning workers on a busy
    machine made training 5–9× slower)."""
    import os
    import subprocess
    import sys

    probe = "import flockctl, os; print(os.environ.get('OMP_WAIT_POLICY'))"
    clean = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT")}
    for extra, expected in (
        ({}, "PASSIVE"),
        ({"OMP_WAIT_POLICY": "ACTIVE"}, "ACTIVE"),
        ({"GOMP_SPINCOUNT": "1000"}, "None"),
    ):
        out = subprocess.run(
            [sys.executable, "-c", probe],
            env={**clean, **extra},
            capture_output=True,
            text=True,
            check=True,
        ).stdout
        assert out.strip() == expected


@needs_two
def test_a_small_batch_steps_on_one_thread(
    restore_threads: None, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Below ``THREADED_MIN_DRONES`` drones a step runs on one thread (training's 8 × 9),
    and the caller's thread count is back afterwards; a larger batch uses the threads."""
    from flockctl.sim.core import THREADED_MIN_DRONES

    step = K.step_batch
    seen: list[int] = []

    def spy(*args: Any) -> Any:
        seen.append(numba.get_num_threads())
        return step(*args)

    monkeypatch.setattr(K, "step_batch", spy)
    gains = np.array([5.0, 20.0, 1.0, 0.1, 0.25])
    for batch, threads in ((8, 1), (THREADED_MIN_DRONES // 9 + 1, POOL)):
        numba.set_num_threads(POOL)
        sim = FlockSim(SimParams.from_config(make_cfg(9)), batch=batch)
        sim.reset([np.random.default_rng(s) for s in range(batch)])
        seen.clear()
        sim.step(np.tile(gains, (batch, 9, 1)))
        assert seen == [threads]
        assert numba.get_num_threads() == POOL


HOLD_CHILD = """
import torch
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from flockctl.config import load_config
from flockctl.learn.agents import build_model
from flockctl.learn.callbacks import TorchThreads
from flockctl.learn.training import _vec_env

cfg = load_config(None, ["agent.params.n_steps=8"])  # 8 flocks: the reset runs threaded
model = build_model(cfg, _vec_env(cfg))
seen = []

class Watch(BaseCallback):
    def _on_step(self):
        seen.append(torch.get_num_threads())
        return True

    def _on_rollout_end(self):
        seen.append(torch.get_num_threads())

held = "held" in __import__("sys").argv
model.learn(1152, callback=CallbackList([TorchThreads(1), Watch()]) if held else Watch())
print(sorted(set(seen)))
"""


@needs_two
def test_training_holds_torch_at_its_configured_threads_past_the_simulators_kernels() -> None:
    """numba's OpenMP layer resets the thread count torch reads at the first parallel kernel
    of a process; TorchThreads sets it back at every step and before every update, so PPO's
    update runs on agent.torch_threads (1) and not on every core. Fresh processes: this
    one's kernels ran long ago."""
    import subprocess
    import sys

    def seen(*args: str) -> str:
        cmd = [sys.executable, "-c", HOLD_CHILD, *args]
        return subprocess.run(cmd, capture_output=True, text=True, check=True).stdout.strip()

    assert seen() == f"[{POOL}]"  # what it holds against: the kernels' count, unheld
    assert seen("held") == "[1]"
