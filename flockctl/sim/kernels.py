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
from flockctl.sim.cells import (
    flock_sums_cut,
    flock_sums_cut_split,
    guidance_grid,
    guidance_grid_split,
)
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
    TERM_COLLISION,
    TERM_ENDPOINT,
    TERM_FLOCK,
    TERM_INCURSION,
    TERM_TOTAL,
    contact_r2,
    control,
    integrate,
    observe,
    progress,
    rewards,
    saturate,
)
from flockctl.sim.world import avoidance, avoidance_tiled, gust_step

__all__ = [  # re-exported: the stages and the pairwise maths, as the tests and docs name them
    "EXPLODE",
    "FAST",
    "N_TERMS",
    "TERM_ARRIVAL",
    "TERM_COLLISION",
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
    "progress",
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
# work; the split also calls ``_advance`` and ``_conclude`` compiled once (``_advance_alone``,
# ``_conclude_alone``), and the grid's flockmates and cut sum are functions of their own
# (``flockctl.sim.cells``): inlined into the large fused step, their loops ran at half the
# speed they have alone (N = 1,000, benchmarks/swarm.py). ``FlockSim`` passes every array in
# one layout, so each kernel compiles for one signature (tests/test_kernels.py holds it to
# that).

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


# --------------------------------------------------------------------------------------------
# The argument groups
#
# Inside the kernels a batch's arrays travel in five tuples (numba passes a tuple of arrays
# as a struct and unpacks it at no cost; every per-flock function is inlined or compiled
# once for them):
#
#   state  (pos, vel, dest, landed, t, stall)          (B, N, 2) ×3, (B, N) bool, (B,) int,
#                                                      each drone's stall counter (B, N, 2)
#   fields (v, cnt, avo)                               guidance (B, N, 5, 2), flockmates
#                                                      (B, N), obstacles' field (B, N, 4)
#                                                      of one state: the current one, or
#                                                      the new one a step computes
#   work   (order, flock_all, flock_mates, scratch,    sort order, flocking sums, float32
#           contacts, grid)                            positions (B, 2, N), contacts (B, N),
#                                                      the cut sum's grid (B, cells.grid_ints)
#   world  (obst, n_obst, wind, noise)                 (B, M, 5), (B,), (B, 6), (B, T, 2)
#   out    (gains, u, new, terms, penalty, team,       what a step reports, and
#           terminated, truncated, status, obs)        the observation
#
# The two entry points (``step_batch``, ``refresh_batch``) take the arrays one by one and
# build the tuples inside: from Python, six prebuilt tuples cost a call 1.2× the flat list's
# overhead and tuples built per call 1.8× (benchmarks/dispatch.py: ~2 and ~6 µs more, where
# a (9, 1) step takes ~15 µs).
#
# A tuple's arrays are read by constant index (``state[S_POS]``), never unpacked
# (``pos, vel, ... = state``): in a parallel kernel (and what is inlined into one) numba
# 0.68 compiles an unpacked tuple's writes to nothing, silently (tests/test_kernels.py
# holds a probe of it). A tuple built inside a parallel kernel loses them too, which is why
# the tuples are built in the serial entry points.
S_POS, S_VEL, S_DEST, S_LANDED, S_T, S_STALL = range(6)
F_V, F_CNT, F_AVO = range(3)
K_ORDER, K_ALL, K_MATES, K_SCRATCH, K_CONTACTS, K_GRID = range(6)
W_OBST, W_N, W_WIND, W_NOISE = range(4)
O_GAINS, O_U, O_NEW, O_TERMS, O_PENALTY = range(5)
O_TEAM, O_TERMINATED, O_TRUNCATED, O_STATUS, O_OBS = range(5, 10)


@nb.njit(inline="always", fastmath=FAST, cache=True)
def _world(prm: np.ndarray, b: int, state: Any, fields: Any, work: Any, world: Any) -> None:
    """The obstacles' avoidance field of flock b's state, when it has obstacles: on a tiled
    map from the obstacles of the tiles around each drone, sorted in the flock's grid buffer
    (free again once the flocking sums are written)."""
    n_obst = world[W_N]
    tiles_x, tiles_y = int(prm[P.TILES_X]), int(prm[P.TILES_Y])
    if n_obst[b] > 0 and tiles_x * tiles_y > 1:
        avoidance_tiled(
            state[S_POS][b], state[S_DEST][b], state[S_LANDED][b], world[W_OBST][b], n_obst[b],
            prm[P.OBST_RANGE], prm[P.OBST_CIRC], prm[P.OBST_DMIN], fields[F_AVO][b],
            prm[P.OBS_BEAMS] == 1.0, prm[P.TILE_W], prm[P.TILE_H], tiles_x, tiles_y,
            work[K_GRID][b], prm[P.OBST_REACH],
        )  # fmt: skip
    elif n_obst[b] > 0:
        avoidance(
            state[S_POS][b], state[S_DEST][b], state[S_LANDED][b], world[W_OBST][b], n_obst[b],
            prm[P.OBST_RANGE], prm[P.OBST_CIRC], prm[P.OBST_DMIN], fields[F_AVO][b],
            prm[P.OBS_BEAMS] == 1.0,
        )  # fmt: skip


@nb.njit(inline="always", fastmath=FAST, cache=True)
def _positions32(pos: np.ndarray, xy32: np.ndarray) -> None:
    """A flock's positions as float32 rows x, y, for the flocking sums."""
    for i in range(pos.shape[0]):
        xy32[0, i] = pos[i, 0]
        xy32[1, i] = pos[i, 1]


@nb.njit(inline="always", fastmath=FAST, cache=True)
def _observe(prm: np.ndarray, b: int, state: Any, fields: Any, world: Any, obs: np.ndarray) -> None:
    observe(
        prm, state[S_POS][b], state[S_VEL][b], state[S_DEST][b], fields[F_V][b],
        fields[F_CNT][b], obs[b], fields[F_AVO][b], world[W_WIND][b], state[S_STALL][b],
    )  # fmt: skip


@nb.njit(inline="always", fastmath=FAST, cache=True)
def _refresh_one(
    prm: np.ndarray, b: int, state: Any, fields: Any, work: Any, world: Any, obs: np.ndarray
) -> None:
    """Guidance, flockmates, pairwise flocking sums, the obstacles' field and observation of
    flock b's state, into ``fields``."""
    pos = state[S_POS][b]
    scratch = work[K_SCRATCH][b]
    by_mates = prm[P.FLOCK_NORM] == 1.0
    if prm[P.GRID_GUIDANCE] == 1.0:  # flockmates on a grid of r_p cells (env.neighbours)
        guidance_grid(
            pos, state[S_VEL][b], state[S_DEST][b], state[S_LANDED][b], prm[P.R_P],
            prm[P.K_F], by_mates, work[K_GRID][b], scratch, fields[F_V][b], fields[F_CNT][b],
            work[K_MATES][b], contact_r2(prm), work[K_CONTACTS][b],
        )  # fmt: skip
    else:
        guidance(
            pos, state[S_VEL][b], state[S_DEST][b], state[S_LANDED][b], prm[P.R_P],
            prm[P.K_F], by_mates, work[K_ORDER][b], fields[F_V][b], fields[F_CNT][b],
            work[K_MATES][b], contact_r2(prm), work[K_CONTACTS][b],
        )  # fmt: skip
    if not by_mates and prm[P.FLOCK_CUT] > 0.0:  # docs/model.md §3.1, to a tolerance
        flock_sums_cut(pos, prm[P.K_F], prm[P.FLOCK_CUT], work[K_GRID][b], scratch, work[K_ALL][b])
    elif not by_mates:
        _positions32(pos, scratch)
        flock_sums_all(scratch[0], scratch[1], prm[P.K_F], work[K_ALL][b])
    _world(prm, b, state, fields, work, world)
    _observe(prm, b, state, fields, world, obs)


@nb.njit(fastmath=FAST, cache=True)
def _refresh_alone(
    prm: np.ndarray, b: int, state: Any, fields: Any, work: Any, world: Any, obs: np.ndarray
) -> None:
    """``_refresh_one`` compiled once as a function of its own, for the paths where a call
    costs nothing measurable (see "what is inlined where" at the top)."""
    _refresh_one(prm, b, state, fields, work, world, obs)


@nb.njit(fastmath=FAST, cache=True)
def _refresh_split(
    prm: np.ndarray,
    b: int,
    state: Any,
    fields: Any,
    work: Any,
    world: Any,
    obs: np.ndarray,
    parts: int,
) -> None:
    """``_refresh_one`` with the pair loops split over ``parts`` threads (one large flock)."""
    pos = state[S_POS][b]
    scratch = work[K_SCRATCH][b]
    by_mates = prm[P.FLOCK_NORM] == 1.0
    if prm[P.GRID_GUIDANCE] == 1.0:
        guidance_grid_split(
            pos, state[S_VEL][b], state[S_DEST][b], state[S_LANDED][b], prm[P.R_P],
            prm[P.K_F], by_mates, work[K_GRID][b], scratch, fields[F_V][b], fields[F_CNT][b],
            work[K_MATES][b], contact_r2(prm), work[K_CONTACTS][b], parts,
        )  # fmt: skip
    else:
        guidance_split(
            pos, state[S_VEL][b], state[S_DEST][b], state[S_LANDED][b], prm[P.R_P],
            prm[P.K_F], by_mates, work[K_ORDER][b], fields[F_V][b], fields[F_CNT][b],
            work[K_MATES][b], contact_r2(prm), work[K_CONTACTS][b], parts,
        )  # fmt: skip
    if not by_mates and prm[P.FLOCK_CUT] > 0.0:
        flock_sums_cut_split(
            pos, prm[P.K_F], prm[P.FLOCK_CUT], work[K_GRID][b], scratch, work[K_ALL][b], parts
        )
    elif not by_mates:
        _positions32(pos, scratch)
        flock_sums_all_split(scratch[0], scratch[1], prm[P.K_F], work[K_ALL][b])
    _world(prm, b, state, fields, work, world)
    _observe(prm, b, state, fields, world, obs)


@nb.njit(parallel=True, fastmath=FAST, cache=True)
def _refresh_flocks(
    prm: np.ndarray,
    which: np.ndarray,
    state: Any,
    fields: Any,
    work: Any,
    world: Any,
    obs: np.ndarray,
) -> None:
    """``refresh_batch`` with its flocks split over threads."""
    for b in nb.prange(which.shape[0]):
        if which[b]:  # prange's b is unsigned: as int64, _refresh_alone keeps one signature
            _refresh_alone(prm, np.int64(b), state, fields, work, world, obs)  # type: ignore[arg-type]


@nb.njit(fastmath=FAST, cache=True)
def refresh_batch(
    prm: np.ndarray,
    which: np.ndarray,
    pos: np.ndarray,
    vel: np.ndarray,
    dest: np.ndarray,
    landed: np.ndarray,
    t: np.ndarray,
    stall: np.ndarray,
    v: np.ndarray,
    cnt: np.ndarray,
    avo: np.ndarray,
    order: np.ndarray,
    flock_all: np.ndarray,
    flock_mates: np.ndarray,
    scratch: np.ndarray,
    contacts: np.ndarray,
    grid: np.ndarray,
    obst: np.ndarray,
    n_obst: np.ndarray,
    wind: np.ndarray,
    noise: np.ndarray,
    obs: np.ndarray,
) -> None:
    """Recompute guidance and observation of the flocks with ``which[b]`` set (after a reset).

    The arrays are those of the groups above, in their order: state, fields, work, world,
    then the observation.
    """
    state = (pos, vel, dest, landed, t, stall)
    fields = (v, cnt, avo)
    work = (order, flock_all, flock_mates, scratch, contacts, grid)
    world = (obst, n_obst, wind, noise)
    n = pos.shape[1]
    axis = parallel_axis(which.sum(), n)
    if axis == AXIS_FLOCKS:
        _refresh_flocks(prm, which, state, fields, work, world, obs)
        return
    parts = min(num_threads(), n)
    for b in range(which.shape[0]):
        if not which[b]:
            continue
        if axis == AXIS_DRONES:
            _refresh_split(prm, b, state, fields, work, world, obs, parts)
        else:
            _refresh_alone(prm, b, state, fields, work, world, obs)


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
    state: Any,
    now: Any,
    world: Any,
    out: Any,
) -> None:
    """Control from the current guidance and obstacle field (``now``), dynamics with the
    wind, landing and the next gust of flock b; sets its status."""
    landed = state[S_LANDED][b]
    t = state[S_T]
    status = out[O_STATUS][b]
    u = out[O_U][b]
    noise = world[W_NOISE]
    status[0] = STATUS_OK
    status[1] = -1
    bad = control(
        gains[b], now[F_V][b], landed, lo, hi, prm[P.A_MAX], out[O_GAINS][b], u,
        now[F_AVO][b], prm[P.OBST_WEIGHT], world[W_N][b] > 0,
    )  # fmt: skip
    if bad >= 0:
        status[0] = STATUS_BAD_ACTION
        status[1] = bad
    windy = prm[P.WINDY] == 1.0
    w = world[W_WIND][b]
    bad = integrate(
        state[S_POS][b], state[S_VEL][b], state[S_DEST][b], landed, u, prm[P.DT],
        prm[P.V_MAX], prm[P.ARRIVAL], out[O_NEW][b], w[WIND_X], w[WIND_Y], windy,
    )  # fmt: skip
    if windy:
        w[WIND_USED_X], w[WIND_USED_Y] = w[WIND_X], w[WIND_Y]
        if prm[P.GUST_STD] > 0.0:  # past t_max (a flock stepped after it ended) keep the last
            k = min(t[b], noise.shape[1] - 1)
            gust = w[WIND_GX : WIND_GY + 1]
            gust_step(gust, noise[b, k], prm[P.DT], prm[P.GUST_TAU], prm[P.GUST_STD])
        w[WIND_X] = prm[P.WIND_MX] + w[WIND_GX]
        w[WIND_Y] = prm[P.WIND_MY] + w[WIND_GY]
    if bad >= 0 and status[0] == STATUS_OK:
        status[0] = STATUS_DIVERGED
        status[1] = bad
    if prm[P.OBS_STALL] == 1.0:
        progress(state[S_POS][b], state[S_DEST][b], landed, state[S_STALL][b], prm[P.STALL_MARGIN])
    t[b] += 1


@nb.njit(inline="always", fastmath=FAST, cache=True)
def _conclude(
    b: int, prm: np.ndarray, state: Any, fields: Any, work: Any, world: Any, out: Any
) -> None:
    """End of flock b's step: termination, truncation and rewards of the new state
    (``fields``)."""
    landed = state[S_LANDED][b]
    t = state[S_T][b]
    terminated = out[O_TERMINATED]
    truncated = out[O_TRUNCATED]
    terminated[b] = landed.all()
    truncated[b] = t >= prm[P.T_MAX]  # docs/model.md §2.7; may coincide with terminated
    out[O_PENALTY][b], out[O_TEAM][b] = rewards(
        prm, state[S_POS][b], state[S_DEST][b], landed, out[O_NEW][b], work[K_ALL][b],
        work[K_MATES][b], fields[F_CNT][b], t, terminated[b] or truncated[b],
        out[O_TERMS][b], fields[F_AVO][b], world[W_N][b] > 0, work[K_CONTACTS][b],
    )  # fmt: skip


@nb.njit(fastmath=FAST, cache=True)
def _advance_alone(
    b: int,
    prm: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    gains: np.ndarray,
    state: Any,
    now: Any,
    world: Any,
    out: Any,
) -> None:
    """``_advance`` compiled once as a function of its own, for the split over one large
    flock: inlined into ``step_batch`` beside everything else, its loops and ``_conclude``'s
    ran at half the speed they have compiled alone (a step of N = 1,000 took 2× as long)."""
    _advance(b, prm, lo, hi, gains, state, now, world, out)


@nb.njit(fastmath=FAST, cache=True)
def _conclude_alone(
    b: int, prm: np.ndarray, state: Any, fields: Any, work: Any, world: Any, out: Any
) -> None:
    """``_conclude`` compiled once (see ``_advance_alone``)."""
    _conclude(b, prm, state, fields, work, world, out)


@nb.njit(parallel=True, fastmath=FAST, cache=True)
def _step_flocks(
    prm: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    gains: np.ndarray,
    state: Any,
    now: Any,
    nxt: Any,
    work: Any,
    world: Any,
    out: Any,
) -> None:
    """``step_batch`` with its flocks split over threads: the serial loop's body under prange."""
    obs = out[O_OBS]
    for b in nb.prange(gains.shape[0]):
        _advance(b, prm, lo, hi, gains, state, now, world, out)
        _refresh_one(prm, b, state, nxt, work, world, obs)
        _conclude(b, prm, state, nxt, work, world, out)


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
    stall: np.ndarray,
    v: np.ndarray,
    cnt: np.ndarray,
    avo: np.ndarray,
    v_new: np.ndarray,
    cnt_new: np.ndarray,
    avo_new: np.ndarray,
    order: np.ndarray,
    flock_all: np.ndarray,
    flock_mates: np.ndarray,
    scratch: np.ndarray,
    contacts: np.ndarray,
    grid: np.ndarray,
    obst: np.ndarray,
    n_obst: np.ndarray,
    wind: np.ndarray,
    noise: np.ndarray,
    out_gains: np.ndarray,
    out_u: np.ndarray,
    new: np.ndarray,
    terms: np.ndarray,
    penalty: np.ndarray,
    team: np.ndarray,
    terminated: np.ndarray,
    truncated: np.ndarray,
    status: np.ndarray,
    obs: np.ndarray,
) -> bool:
    """One step of B flocks (B, N, ...): control, dynamics, landing, reward, observation.

    The arrays after ``gains`` are those of the groups above, in their order: state, the
    fields of the current state (they drive this step's control), the buffers for the fields
    of the new state (the caller swaps the two, so nothing is copied), work, world, out. The
    pairwise pass over the new state serves the reward of this step and the control of the
    next, so it runs once per step. ``noise`` (B, T, 2) holds the standard normal draws of
    each flock's gusts (docs/model.md §11.2). ``status[b] = (code, drone)`` flags a
    non-finite action or a diverged state; returns whether any flock is flagged (the caller
    raises; cheaper than a numpy ``any`` at N = 9).

    Runs on ``numba.get_num_threads()`` threads, split over flocks or over the drones of one
    flock as ``parallel_axis`` decides; the numbers do not depend on either.
    """
    state = (pos, vel, dest, landed, t, stall)
    now = (v, cnt, avo)
    nxt = (v_new, cnt_new, avo_new)
    work = (order, flock_all, flock_mates, scratch, contacts, grid)
    world = (obst, n_obst, wind, noise)
    out = (out_gains, out_u, new, terms, penalty, team, terminated, truncated, status, obs)
    n = pos.shape[1]
    axis = parallel_axis(pos.shape[0], n)
    if axis == AXIS_FLOCKS:
        _step_flocks(prm, lo, hi, gains, state, now, nxt, work, world, out)
    elif axis == AXIS_DRONES:
        parts = min(num_threads(), n)
        for b in range(pos.shape[0]):
            _advance_alone(b, prm, lo, hi, gains, state, now, world, out)
            _refresh_split(prm, b, state, nxt, work, world, obs, parts)
            _conclude_alone(b, prm, state, nxt, work, world, out)
    else:
        # _conclude spelled out: through it this loop ran 10 % slower per flock, for no
        # reason found in the generated code (in the prange kernel it costs nothing).
        n_max = prm[P.T_MAX]
        for b in range(pos.shape[0]):
            _advance(b, prm, lo, hi, gains, state, now, world, out)
            _refresh_alone(prm, b, state, nxt, work, world, obs)
            terminated[b] = landed[b].all()
            truncated[b] = t[b] >= n_max  # docs/model.md §2.7; may coincide with terminated
            penalty[b], team[b] = rewards(
                prm, pos[b], dest[b], landed[b], new[b], flock_all[b], flock_mates[b],
                cnt_new[b], t[b], terminated[b] or truncated[b], terms[b], avo_new[b],
                n_obst[b] > 0, contacts[b],
            )  # fmt: skip
    for b in range(pos.shape[0]):  # noqa: SIM110 (numba compiles no generator expressions)
        if status[b, 0] != STATUS_OK:
            return True
    return False
