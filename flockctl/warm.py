"""Compile the simulator's kernels ahead of their first use, in two processes at once.

numba compiles a kernel on its first call and keeps the machine code in its cache on disk
(``__pycache__`` beside the source), where every later process finds it. On a fresh
install, or after the kernels changed, that first call costs about two minutes on one core
of these machines, most of it in two independent halves: the fused step over flocks
(``kernels._step_flocks``) and the per-flock refresh with the metrics. This compiles the
two halves in two processes from the kernels' signatures (nothing is run), then the entry
point ``step_batch`` here, whose callees are then in the cache: the wait is the longer half
and ``step_batch``'s own compile. No kernel is compiled by both processes (numba's cache
index of a kernel is read, changed and written back, so two writers could lose an entry). A
kernel already in the cache is only loaded.

    python -m flockctl.warm          # `make train` and `make test` run it first

and every command that steps the simulator runs it when the cache is cold
(``cli._common.announce_compilation``).

Types are the only input: every caller passes the kernels one layout
(``FlockSim``), so one signature per kernel is all there is to compile.
"""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Callable
from typing import Any

PARTS = ("step", "refresh")


def _sim() -> Any:
    """A 9-drone, 2-flock ``FlockSim`` whose arrays give the kernels' argument types."""
    from flockctl.config import Config
    from flockctl.sim.core import FlockSim
    from flockctl.sim.params import SimParams

    return FlockSim(SimParams.from_config(Config.model_validate({})), batch=2)


def _compile(kernel: Any, *args: Any) -> None:
    """Compile ``kernel`` for the types of ``args`` (or load it from the cache)."""
    import numba

    # Loading a parallel kernel from the cache links it against the threading layer's
    # scheduler, which exists once the layer started: without this, LLVM aborts the process
    # ("Symbol not found: allocate_sched"). get_num_threads starts it.
    numba.get_num_threads()
    kernel.compile(tuple(numba.typeof(a) for a in args))


def _step() -> None:
    from flockctl.sim import kernels as K

    sim = _sim()
    state, now, nxt, work, world, out = sim._groups
    gains = sim.gains.copy()
    _compile(K._step_flocks, sim._prm, sim._lo, sim._hi, gains, state, now, nxt, work, world, out)


def _entry() -> None:
    """``step_batch``, once both halves are in the cache."""
    from flockctl.sim import kernels as K

    sim = _sim()
    _compile(K.step_batch, sim._prm, sim._lo, sim._hi, sim.gains.copy(), *sim._step_args[0])


def _refresh() -> None:
    import numpy as np

    from flockctl.config import Config
    from flockctl.measure.metrics import EpisodeMetrics
    from flockctl.sim import kernels as K

    sim = _sim()
    state, now, _, work, world, out = sim._groups
    obs = out[K.O_OBS]
    _compile(K._refresh_alone, sim._prm, 0, state, now, work, world, obs)
    _compile(K._refresh_split, sim._prm, 0, state, now, work, world, obs, 2)
    which = np.ones(sim.batch, dtype=np.bool_)
    _compile(K._refresh_flocks, sim._prm, which, state, now, work, world, obs)
    _compile(K.refresh_batch, sim._prm, which, *sim._refresh_args[0])
    # The metrics' kernels and the scene sampler's, by running them on a fresh episode.
    sim.reset([np.random.default_rng(b) for b in range(sim.batch)])
    metrics = EpisodeMetrics(sim, Config.model_validate({}))
    metrics.start()
    metrics.update(which)


WORK: dict[str, Callable[[], None]] = {"step": _step, "refresh": _refresh}


def warm(quiet: bool = False) -> list[int]:
    """Compile every kernel, the two halves in two processes, then ``step_batch`` here;
    returns the halves' exit codes."""
    t0 = time.perf_counter()
    procs = [subprocess.Popen([sys.executable, "-m", "flockctl.warm", part]) for part in PARTS]
    codes = [p.wait() for p in procs]
    if any(codes):  # what did not compile here compiles on first use, as without this
        print(f"warning: compiling the kernels ahead failed (exit {codes})", file=sys.stderr)
    else:
        _entry()
    if not quiet:
        took = time.perf_counter() - t0
        print(f"simulator kernels compiled or loaded in {took:.0f} s", file=sys.stderr)
    return codes


def main(argv: list[str]) -> None:
    if not argv:
        warm()
    elif len(argv) == 1 and argv[0] in WORK:
        WORK[argv[0]]()
    else:
        raise SystemExit(f"usage: python -m flockctl.warm [{'|'.join(PARTS)}]")


if __name__ == "__main__":
    main(sys.argv[1:])
