"""The fused step of a batch of flocks, and the refresh after a reset.

``step_batch`` and ``refresh_batch`` loop over the flocks of a ``(B, N, ...)`` batch and call
the per-flock stages (``flockctl.sim.stages``: control, dynamics, reward, observation;
``flockctl.sim.pairs``: flockmates, guidance vectors, flocking sums; ``flockctl.sim.world``:
obstacles and wind), on all of numba's threads (see "which axis runs in parallel" below).
``step_batch`` is the only path the environments take, and both run the very same inner
functions.

Why numba: one step of 9 drones is a few hundred flops, so numpy's per-call overhead (about a
microsecond per operation) would dominate; and at N = 1000 the flocking reward is a million
pairwise exponentials per step, which needs a vectorised loop with no temporaries.
"""

from __future__ import annotations

from typing import Any

import numba as nb
import numpy as np
from numba.np.ufunc import parallel as _parallel

from flockctl.sim import params as P
from flockctl.sim.pairs import (
    FAST,
    exp32,
    flock_sums_all,
    flock_sums_all_split,
    guidance,
    guidance_split,
    sort_by_x,
)
from flockctl.sim.stages import (
    EXPLODE,
    N_TERMS,
    TERM_ARRIVAL,
    TERM_ENDPOINT,
    TERM_FLOCK,
    TERM_INCURSION,
    TERM_TOTAL,
    control,
    integrate,
    observe,
    rewards,
    saturate,
)
from flockctl.sim.world import avoidance, gust_step

__all__ = [  # re-exported: the stages and the pairwise maths, as the tests and docs name them
    "EXPLODE",
    "FAST",
    "N_TERMS",
    "TERM_ARRIVAL",
    "TERM_ENDPOINT",
    "TERM_FLOCK",
    "TERM_INCURSION",
    "TERM_TOTAL",
    "control",
    "exp32",
    "flock_sums_all",
    "flock_sums_all_split",
    "guidance",
    "guidance_split",
    "integrate",
    "observe",
    "rewards",
    "saturate",
    "sort_by_x",
]

STATUS_OK, STATUS_BAD_ACTION, STATUS_DIVERGED = 0, 1, 2


# --------------------------------------------------------------------------------------------
# The batch kernels: which axis runs in parallel
#
# A batch of flocks splits over flocks: each flock is independent (its own state, outputs
# and float32 scratch row), so ``prange`` over b needs no synchronisation. A single large
# flock splits over its drones instead: the O(N²) flocking sums over i, the sweep over runs
# of sorted positions (``pairs.flock_sums_all_split``, ``pairs.guidance_split``); its O(N)
# stages stay serial. The two never nest (numba's nested parallelism depends on the
# threading layer: workqueue refuses it, omp and tbb oversubscribe), so each call picks one
# axis up front, from the shapes alone.
#
# Why from the shapes alone: one and many threads then run the very same compiled code, so
# their numbers agree by construction; a rule on the thread count would make them rest on
# the three kernels compiling the shared per-flock functions identically, which the ordered
# arithmetic of ``pairs`` (see ``pairs.fma``) achieves but the compiler does not promise.
# The three kernels do agree with each other (tests/test_threads.py holds them to it), so a
# flock's numbers do not depend on the batch it is stepped in either.
#
# Measured on 2 cores (benchmarks/sim_throughput.py): the prange kernel is also the faster
# one on one thread (numba compiles its body knowing the arrays do not overlap), once a
# batch has a few flocks; a parallel call costs ~1 µs (2-3 µs to wake a second thread),
# more than a 9-drone flock-step, hence the serial path for tiny batches; splitting one
# flock pays from a few hundred drones, below that its extra parallel regions cost more than
# they save.
#
# What is inlined where: numba compiles an ``inline="always"`` function into every caller, and
# the fused step is large (tens of seconds of compiling per copy on these machines). Only the
# prange step over flocks, the path of training and evaluation, inlines the per-flock refresh
# (there numba knows the arrays do not overlap: not inlining it cost (9, 64) about a third
# of its steps per second, benchmarks/sim_throughput.py). The serial step of a few flocks,
# the refresh after a reset and the split over one large flock call ``_refresh_alone`` and
# ``_refresh_split``, compiled once each, where a call costs nothing measurable beside the
# work. ``FlockSim`` passes every array in one layout, so each kernel compiles for one
# signature (tests/test_kernels.py holds it to that).

AXIS_SERIAL, AXIS_FLOCKS, AXIS_DRONES = 0, 1, 2
PARALLEL_MIN_DRONES = 64
"""B·N below which a call runs serially: (9, 1) … (9, 7), (63, 1)."""
SPLIT_MIN_N = 256
"""N from which a batch of one flock splits over its drones."""


_get_num_threads: Any = _parallel._iget_num_threads


@nb.njit(inline="always", cache=True)
def num_threads() -> int:
    """``numba.get_num_threads()`` inside a kernel, in a form numba can cache.

    The public function reads the threading layer through a ctypes pointer, which makes
    every kernel that calls it uncachable (recompiled, ~10 s, in every process); this is the
    intrinsic numba's own parallel loops use, a call to the layer's ``get_num_threads``
    symbol by name.
    """
    return max(_get_num_threads(), 1)


@nb.njit(inline="always", cache=True)
def parallel_axis(batch: int, n: int) -> int:
    """Which axis a call over ``batch`` flocks of ``n`` drones runs in parallel: serial below
    ``PARALLEL_MIN_DRONES`` drones in all, over the drones for one flock of at least
    ``SPLIT_MIN_N``, over the flocks otherwise. Never on the thread count (see above)."""
    if batch * n < PARALLEL_MIN_DRONES:
        return AXIS_SERIAL
    if batch == 1 and n >= SPLIT_MIN_N:
        return AXIS_DRONES
    return AXIS_FLOCKS


@nb.njit(inline="always", fastmath=FAST, cache=True)
def _world(
    prm: np.ndarray, pos: np.ndarray, dest: np.ndarray, landed: np.ndarray,
    obst: np.ndarray, n_obst: int, avo: np.ndarray,
) -> None:  # fmt: skip
    """The obstacles' avoidance field of a flock's state, when it has obstacles."""
    if n_obst > 0:
        avoidance(pos, dest, landed, obst, n_obst, prm[P.OBST_RANGE], prm[P.OBST_CIRC],
                  prm[P.OBST_DMIN], avo)  # fmt: skip


@nb.njit(inline="always", fastmath=FAST, cache=True)
def _refresh_one(
    prm: np.ndarray,
    pos: np.ndarray,
    vel: np.ndarray,
    dest: np.ndarray,
    landed: np.ndarray,
    order: np.ndarray,
    v: np.ndarray,
    cnt: np.ndarray,
    flock_all: np.ndarray,
    flock_mates: np.ndarray,
    x32: np.ndarray,
    y32: np.ndarray,
    obs: np.ndarray,
    obst: np.ndarray,
    n_obst: int,
    avo: np.ndarray,
    wind: np.ndarray,
) -> None:
    """Guidance, flockmates, pairwise flocking sums, the obstacles' field and observation of
    one flock's state."""
    by_mates = prm[P.FLOCK_NORM] == 1.0
    guidance(pos, vel, dest, landed, prm[P.R_P], prm[P.K_F], by_mates, order, v, cnt, flock_mates)
    if not by_mates:
        for i in range(pos.shape[0]):
            x32[i] = pos[i, 0]
            y32[i] = pos[i, 1]
        flock_sums_all(x32, y32, prm[P.K_F], flock_all)
    _world(prm, pos, dest, landed, obst, n_obst, avo)
    observe(prm, pos, vel, dest, v, cnt, obs, avo, wind)


@nb.njit(fastmath=FAST, cache=True)
def _refresh_alone(
    prm: np.ndarray,
    pos: np.ndarray,
    vel: np.ndarray,
    dest: np.ndarray,
    landed: np.ndarray,
    order: np.ndarray,
    v: np.ndarray,
    cnt: np.ndarray,
    flock_all: np.ndarray,
    flock_mates: np.ndarray,
    x32: np.ndarray,
    y32: np.ndarray,
    obs: np.ndarray,
    obst: np.ndarray,
    n_obst: int,
    avo: np.ndarray,
    wind: np.ndarray,
) -> None:
    """``_refresh_one`` compiled once as a function of its own, for the paths where a call
    costs nothing measurable (see "what is inlined where" at the top)."""
    _refresh_one(prm, pos, vel, dest, landed, order, v, cnt, flock_all, flock_mates, x32, y32,
                 obs, obst, n_obst, avo, wind)  # fmt: skip


@nb.njit(fastmath=FAST, cache=True)
def _refresh_split(
    prm: np.ndarray,
    pos: np.ndarray,
    vel: np.ndarray,
    dest: np.ndarray,
    landed: np.ndarray,
    order: np.ndarray,
    v: np.ndarray,
    cnt: np.ndarray,
    flock_all: np.ndarray,
    flock_mates: np.ndarray,
    x32: np.ndarray,
    y32: np.ndarray,
    obs: np.ndarray,
    obst: np.ndarray,
    n_obst: int,
    avo: np.ndarray,
    wind: np.ndarray,
    parts: int,
) -> None:
    """``_refresh_one`` with the pair loops split over ``parts`` threads (one large flock)."""
    by_mates = prm[P.FLOCK_NORM] == 1.0
    guidance_split(pos, vel, dest, landed, prm[P.R_P], prm[P.K_F], by_mates, order, v, cnt,
                   flock_mates, parts)  # fmt: skip
    if not by_mates:
        for i in range(pos.shape[0]):
            x32[i] = pos[i, 0]
            y32[i] = pos[i, 1]
        flock_sums_all_split(x32, y32, prm[P.K_F], flock_all)
    _world(prm, pos, dest, landed, obst, n_obst, avo)
    observe(prm, pos, vel, dest, v, cnt, obs, avo, wind)


@nb.njit(parallel=True, fastmath=FAST, cache=True)
def _refresh_flocks(
    prm: np.ndarray,
    which: np.ndarray,
    pos: np.ndarray,
    vel: np.ndarray,
    dest: np.ndarray,
    landed: np.ndarray,
    order: np.ndarray,
    v: np.ndarray,
    cnt: np.ndarray,
    flock_all: np.ndarray,
    flock_mates: np.ndarray,
    scratch: np.ndarray,
    obs: np.ndarray,
    obst: np.ndarray,
    n_obst: np.ndarray,
    avo: np.ndarray,
    wind: np.ndarray,
) -> None:
    """``refresh_batch`` with its flocks split over threads."""
    for b in nb.prange(pos.shape[0]):
        if which[b]:
            _refresh_alone(
                prm, pos[b], vel[b], dest[b], landed[b], order[b], v[b], cnt[b],
                flock_all[b], flock_mates[b], scratch[b, 0], scratch[b, 1], obs[b],
                obst[b], n_obst[b], avo[b], wind[b],
            )  # fmt: skip


@nb.njit(fastmath=FAST, cache=True)
def refresh_batch(
    prm: np.ndarray,
    which: np.ndarray,
    pos: np.ndarray,
    vel: np.ndarray,
    dest: np.ndarray,
    landed: np.ndarray,
    order: np.ndarray,
    v: np.ndarray,
    cnt: np.ndarray,
    flock_all: np.ndarray,
    flock_mates: np.ndarray,
    scratch: np.ndarray,
    obs: np.ndarray,
    obst: np.ndarray,
    n_obst: np.ndarray,
    avo: np.ndarray,
    wind: np.ndarray,
) -> None:
    """Recompute guidance and observation of the flocks with ``which[b]`` set (after a reset).

    ``scratch`` (B, 2, N) float32 holds each flock's positions for the flocking sums;
    ``obst`` (B, M, 5) and ``n_obst`` (B,) the obstacles, ``avo`` (B, N, 4) receives their
    field (``flockctl.sim.world``), ``wind`` (B, 6) is each flock's wind state.
    """
    n = pos.shape[1]
    axis = parallel_axis(which.sum(), n)
    parts = min(num_threads(), n)
    if axis == AXIS_FLOCKS:
        _refresh_flocks(prm, which, pos, vel, dest, landed, order, v, cnt, flock_all,
                        flock_mates, scratch, obs, obst, n_obst, avo, wind)  # fmt: skip
        return
    for b in range(pos.shape[0]):
        if not which[b]:
            continue
        if axis == AXIS_DRONES:
            _refresh_split(
                prm, pos[b], vel[b], dest[b], landed[b], order[b], v[b], cnt[b],
                flock_all[b], flock_mates[b], scratch[b, 0], scratch[b, 1], obs[b],
                obst[b], n_obst[b], avo[b], wind[b], parts,
            )  # fmt: skip
        else:
            _refresh_alone(
                prm, pos[b], vel[b], dest[b], landed[b], order[b], v[b], cnt[b],
                flock_all[b], flock_mates[b], scratch[b, 0], scratch[b, 1], obs[b],
                obst[b], n_obst[b], avo[b], wind[b],
            )  # fmt: skip


# Columns of a flock's wind state (B, 6): the gust g, the wind w = w̄ + g that acts on the
# next step, and the wind that acted on the last one (info["wind"]).
WIND_GX, WIND_GY, WIND_X, WIND_Y, WIND_USED_X, WIND_USED_Y = range(6)
N_WIND = 6


@nb.njit(inline="always", fastmath=FAST, cache=True)
def _advance(
    b: int,
    prm: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    gains: np.ndarray,
    pos: np.ndarray,
    vel: np.ndarray,
    dest: np.ndarray,
    landed: np.ndarray,
    t: np.ndarray,
    v: np.ndarray,
    out_gains: np.ndarray,
    out_u: np.ndarray,
    new: np.ndarray,
    status: np.ndarray,
    n_obst: np.ndarray,
    avo: np.ndarray,
    wind: np.ndarray,
    noise: np.ndarray,
) -> None:
    """Control from the current guidance and obstacle field, dynamics with the wind, landing
    and the next gust of flock b; sets its status."""
    status[b, 0] = STATUS_OK
    status[b, 1] = -1
    bad = control(gains[b], v[b], landed[b], lo, hi, prm[P.A_MAX], out_gains[b], out_u[b],
                  avo[b], prm[P.OBST_WEIGHT], n_obst[b] > 0)  # fmt: skip
    if bad >= 0:
        status[b, 0] = STATUS_BAD_ACTION
        status[b, 1] = bad
    windy = prm[P.WINDY] == 1.0
    w = wind[b]
    bad = integrate(
        pos[b], vel[b], dest[b], landed[b], out_u[b],
        prm[P.DT], prm[P.V_MAX], prm[P.ARRIVAL], new[b], w[WIND_X], w[WIND_Y], windy,
    )  # fmt: skip
    if windy:
        w[WIND_USED_X], w[WIND_USED_Y] = w[WIND_X], w[WIND_Y]
        if prm[P.GUST_STD] > 0.0:  # past t_max (a flock stepped after it ended) keep the last
            k = min(t[b], noise.shape[1] - 1)
            gust_step(w[WIND_GX : WIND_GY + 1], noise[b, k], prm[P.DT], prm[P.GUST_TAU],
                      prm[P.GUST_STD])  # fmt: skip
        w[WIND_X] = prm[P.WIND_MX] + w[WIND_GX]
        w[WIND_Y] = prm[P.WIND_MY] + w[WIND_GY]
    if bad >= 0 and status[b, 0] == STATUS_OK:
        status[b, 0] = STATUS_DIVERGED
        status[b, 1] = bad
    t[b] += 1


@nb.njit(inline="always", fastmath=FAST, cache=True)
def _conclude(
    b: int,
    prm: np.ndarray,
    pos: np.ndarray,
    dest: np.ndarray,
    landed: np.ndarray,
    t: np.ndarray,
    new: np.ndarray,
    flock_all: np.ndarray,
    flock_mates: np.ndarray,
    cnt: np.ndarray,
    terms: np.ndarray,
    penalty: np.ndarray,
    team: np.ndarray,
    terminated: np.ndarray,
    truncated: np.ndarray,
    n_obst: np.ndarray,
    avo: np.ndarray,
) -> None:
    """End of flock b's step: termination, truncation and rewards of the new state."""
    terminated[b] = landed[b].all()
    truncated[b] = t[b] >= prm[P.T_MAX]  # docs/model.md §2.7; may coincide with terminated
    penalty[b], team[b] = rewards(
        prm, pos[b], dest[b], landed[b], new[b], flock_all[b], flock_mates[b], cnt[b],
        t[b], terminated[b] or truncated[b], terms[b], avo[b], n_obst[b] > 0,
    )  # fmt: skip


@nb.njit(parallel=True, fastmath=FAST, cache=True)
def _step_flocks(
    prm: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    gains: np.ndarray,
    pos: np.ndarray,
    vel: np.ndarray,
    dest: np.ndarray,
    landed: np.ndarray,
    t: np.ndarray,
    order: np.ndarray,
    v: np.ndarray,
    cnt: np.ndarray,
    v_new: np.ndarray,
    cnt_new: np.ndarray,
    flock_all: np.ndarray,
    flock_mates: np.ndarray,
    out_gains: np.ndarray,
    out_u: np.ndarray,
    new: np.ndarray,
    terms: np.ndarray,
    penalty: np.ndarray,
    team: np.ndarray,
    terminated: np.ndarray,
    truncated: np.ndarray,
    status: np.ndarray,
    scratch: np.ndarray,
    obs: np.ndarray,
    obst: np.ndarray,
    n_obst: np.ndarray,
    avo: np.ndarray,
    avo_new: np.ndarray,
    wind: np.ndarray,
    noise: np.ndarray,
) -> None:
    """``step_batch`` with its flocks split over threads: the serial loop's body under prange."""
    for b in nb.prange(pos.shape[0]):
        _advance(b, prm, lo, hi, gains, pos, vel, dest, landed, t, v, out_gains, out_u, new,
                 status, n_obst, avo, wind, noise)  # fmt: skip
        _refresh_one(
            prm, pos[b], vel[b], dest[b], landed[b], order[b], v_new[b], cnt_new[b],
            flock_all[b], flock_mates[b], scratch[b, 0], scratch[b, 1], obs[b],
            obst[b], n_obst[b], avo_new[b], wind[b],
        )  # fmt: skip
        _conclude(b, prm, pos, dest, landed, t, new, flock_all, flock_mates, cnt_new, terms,
                  penalty, team, terminated, truncated, n_obst, avo_new)  # fmt: skip


@nb.njit(fastmath=FAST, cache=True)
def step_batch(
    prm: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    gains: np.ndarray,
    pos: np.ndarray,
    vel: np.ndarray,
    dest: np.ndarray,
    landed: np.ndarray,
    t: np.ndarray,
    order: np.ndarray,
    v: np.ndarray,
    cnt: np.ndarray,
    v_new: np.ndarray,
    cnt_new: np.ndarray,
    flock_all: np.ndarray,
    flock_mates: np.ndarray,
    out_gains: np.ndarray,
    out_u: np.ndarray,
    new: np.ndarray,
    terms: np.ndarray,
    penalty: np.ndarray,
    team: np.ndarray,
    terminated: np.ndarray,
    truncated: np.ndarray,
    status: np.ndarray,
    scratch: np.ndarray,
    obs: np.ndarray,
    obst: np.ndarray,
    n_obst: np.ndarray,
    avo: np.ndarray,
    avo_new: np.ndarray,
    wind: np.ndarray,
    noise: np.ndarray,
) -> bool:
    """One step of B flocks (B, N, ...): control, dynamics, landing, reward, observation.

    ``v``/``cnt`` hold the guidance of the current state (it drives this step's control);
    the guidance of the new state goes to ``v_new``/``cnt_new`` (the caller swaps the two
    buffers, so nothing is copied); the obstacles' field likewise in ``avo``/``avo_new``.
    The pairwise pass over the new state serves the reward of this step and the control of
    the next, so it runs once per step. ``wind`` (B, 6) holds each flock's wind state and
    ``noise`` (B, T, 2) the standard normal draws of its gusts (docs/model.md §11.2).
    ``status[b] = (code, drone)`` flags a non-finite action or a diverged state; returns
    whether any flock is flagged (the caller raises; cheaper than a numpy ``any`` at N = 9).
    ``scratch`` (B, 2, N) float32 holds each flock's positions for the flocking sums (one
    per flock, so that flocks can run on different threads).

    Runs on ``numba.get_num_threads()`` threads, split over flocks or over the drones of one
    flock as ``parallel_axis`` decides; the numbers do not depend on either.
    """
    n = pos.shape[1]
    axis = parallel_axis(pos.shape[0], n)
    if axis == AXIS_FLOCKS:
        _step_flocks(
            prm, lo, hi, gains, pos, vel, dest, landed, t, order, v, cnt, v_new, cnt_new,
            flock_all, flock_mates, out_gains, out_u, new, terms, penalty, team, terminated,
            truncated, status, scratch, obs, obst, n_obst, avo, avo_new, wind, noise,
        )  # fmt: skip
    elif axis == AXIS_DRONES:
        parts = min(num_threads(), n)
        for b in range(pos.shape[0]):
            _advance(b, prm, lo, hi, gains, pos, vel, dest, landed, t, v, out_gains, out_u,
                     new, status, n_obst, avo, wind, noise)  # fmt: skip
            _refresh_split(
                prm, pos[b], vel[b], dest[b], landed[b], order[b], v_new[b], cnt_new[b],
                flock_all[b], flock_mates[b], scratch[b, 0], scratch[b, 1], obs[b],
                obst[b], n_obst[b], avo_new[b], wind[b], parts,
            )  # fmt: skip
            _conclude(b, prm, pos, dest, landed, t, new, flock_all, flock_mates, cnt_new,
                      terms, penalty, team, terminated, truncated, n_obst, avo_new)  # fmt: skip
    else:
        # _conclude spelled out: through it this loop ran 10 % slower per flock, for no
        # reason found in the generated code (in the prange kernel it costs nothing).
        n_max = prm[P.T_MAX]
        for b in range(pos.shape[0]):
            _advance(b, prm, lo, hi, gains, pos, vel, dest, landed, t, v, out_gains, out_u,
                     new, status, n_obst, avo, wind, noise)  # fmt: skip
            _refresh_alone(
                prm, pos[b], vel[b], dest[b], landed[b], order[b], v_new[b], cnt_new[b],
                flock_all[b], flock_mates[b], scratch[b, 0], scratch[b, 1], obs[b],
                obst[b], n_obst[b], avo_new[b], wind[b],
            )  # fmt: skip
            terminated[b] = landed[b].all()
            truncated[b] = t[b] >= n_max  # docs/model.md §2.7; may coincide with terminated
            penalty[b], team[b] = rewards(
                prm, pos[b], dest[b], landed[b], new[b], flock_all[b], flock_mates[b],
                cnt_new[b], t[b], terminated[b] or truncated[b], terms[b], avo_new[b],
                n_obst[b] > 0,
            )  # fmt: skip
    for b in range(pos.shape[0]):  # noqa: SIM110 (numba compiles no generator expressions)
        if status[b, 0] != STATUS_OK:
            return True
    return False
