"""Compiled maths of the flock: control, dynamics, reward, observation, the fused step.

Every function here works on one flock's arrays shaped ``(N, ...)`` (the pairwise part,
flockmates, guidance vectors and flocking sums, is in ``flockctl.sim.pairs``); the
``*_batch`` kernels at the bottom loop over the flocks of a ``(B, N, ...)`` batch and call
them, on all of numba's threads (see "which axis runs in parallel" below). The fused
``step_batch`` is the only path the environments take; ``refresh_batch`` recomputes the
guidance after a reset, and both run the very same inner functions.

Why numba: one step of 9 drones is a few hundred flops, so numpy's per-call overhead (about a
microsecond per operation) would dominate; and at N = 1000 the flocking reward is a million
pairwise exponentials per step, which needs a vectorised loop with no temporaries.
"""

from __future__ import annotations

import math
from typing import Any

import numba as nb
import numpy as np
from numba.np.ufunc import parallel as _parallel

from flockctl.sim import params as P
from flockctl.sim.layout import K_D, N_GAINS
from flockctl.sim.pairs import (
    FAST,
    add,
    div,
    exp32,
    flock_sums_all,
    flock_sums_all_split,
    fma,
    guidance,
    guidance_split,
    mul,
    sort_by_x,
    sub,
)

__all__ = [  # re-exported
    "FAST",
    "exp32",
    "flock_sums_all",
    "flock_sums_all_split",
    "guidance",
    "guidance_split",
    "sort_by_x",
]


EXPLODE = 1e9  # |p| [m] or |v| [m/s] beyond which a state counts as diverged
STATUS_OK, STATUS_BAD_ACTION, STATUS_DIVERGED = 0, 1, 2

# Columns of the per-drone reward-term array.
TERM_FLOCK, TERM_ENDPOINT, TERM_ARRIVAL, TERM_TOTAL = 0, 1, 2, 3
N_TERMS = 4


@nb.njit(inline="always", fastmath=FAST, cache=True)
def saturate(x: float, y: float, norm2: float, limit: float) -> tuple[float, float]:
    """The 2-vector (x, y) of squared norm ``norm2`` scaled down to norm ``limit`` if longer,
    direction kept.

    Branch-free (a select, not a jump): with random gains about half the drones saturate,
    and a mispredicted branch here cost a fifth of a 9-drone step. ``limit`` may be inf.
    The caller computes ``norm2`` (its FMA order is part of the numbers, see
    ``pairs.fma``).
    """
    norm = math.sqrt(norm2)
    scale = min(1.0, limit / max(norm, 1e-300))
    return x * scale, y * scale


@nb.njit(inline="always", fastmath=FAST, cache=True)
def control(
    gains: np.ndarray,
    v: np.ndarray,
    landed: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    a_max: float,
    out_gains: np.ndarray,
    out_u: np.ndarray,
) -> int:
    """(N, 2) ``u_i = K_a V_E + K_s V_S + K_al V_Al + K_c V_C − K_d V_d``, saturated (eq. 16).

    Gains are clipped to ``[lo, hi]``; landed drones get zero gains and zero ``u``. Returns
    the index of the first drone whose gains are not finite, or −1.
    """
    n = gains.shape[0]
    bad = -1
    for i in range(n):
        if landed[i]:
            for m in range(N_GAINS):
                out_gains[i, m] = 0.0
            out_u[i, 0] = 0.0
            out_u[i, 1] = 0.0
            continue
        ux = 0.0
        uy = 0.0
        for m in range(N_GAINS):
            g = gains[i, m]
            if not np.isfinite(g):
                bad = i if bad < 0 else bad
                g = 0.0
            g = min(max(g, lo[m]), hi[m])
            out_gains[i, m] = g
            sign = -1.0 if m == K_D else 1.0
            ux = fma(sign * g, v[i, m, 0], ux)
            uy = fma(sign * g, v[i, m, 1], uy)
        ux, uy = saturate(ux, uy, fma(uy, uy, ux * ux), a_max)
        out_u[i, 0] = ux
        out_u[i, 1] = uy
    return bad


@nb.njit(inline="always", fastmath=FAST, cache=True)
def integrate(
    pos: np.ndarray,
    vel: np.ndarray,
    dest: np.ndarray,
    landed: np.ndarray,
    u: np.ndarray,
    dt: float,
    v_max: float,
    arrival: float,
    out_new: np.ndarray,
) -> int:
    """Semi-implicit Euler step with landing, in place (docs/model.md §2.5); marks landings in
    ``out_new``.

    ``v ← sat(v + u dt, v_max)``, ``p ← p + v dt``; a drone within ``arrival`` of its
    destination lands: velocity 0, position frozen. Every drone's update reads only its own
    pre-step state and its ``u`` (computed from the pre-step flock), so the update order does
    not matter. Returns the first drone whose state is non-finite or exploding, or −1.
    """
    n = pos.shape[0]
    bad = -1
    for i in range(n):
        out_new[i] = False
        if landed[i]:
            continue
        vx = fma(u[i, 0], dt, vel[i, 0])
        vy = fma(u[i, 1], dt, vel[i, 1])
        vx, vy = saturate(vx, vy, fma(vx, vx, vy * vy), v_max)
        px = fma(vx, dt, pos[i, 0])
        py = fma(vy, dt, pos[i, 1])
        if not (
            abs(px) < EXPLODE and abs(py) < EXPLODE and abs(vx) < EXPLODE and abs(vy) < EXPLODE
        ):  # also catches NaN
            bad = i if bad < 0 else bad
        dx = px - dest[i, 0]
        dy = py - dest[i, 1]
        pos[i, 0] = px
        pos[i, 1] = py
        if fma(dy, dy, dx * dx) <= arrival * arrival:
            landed[i] = True
            out_new[i] = True
            vx = 0.0
            vy = 0.0
        vel[i, 0] = vx
        vel[i, 1] = vy
    return bad


@nb.njit(inline="always", fastmath=FAST, cache=True)
def rewards(
    prm: np.ndarray,
    pos: np.ndarray,
    dest: np.ndarray,
    landed: np.ndarray,
    new: np.ndarray,
    flock_all: np.ndarray,
    flock_mates: np.ndarray,
    cnt: np.ndarray,
    t: int,
    done: bool,
    out_terms: np.ndarray,
) -> tuple[float, float]:
    """Per-drone reward terms of preset ``paper`` or ``delivery`` (docs/model.md §3): (penalty,
    team).

    ``out_terms[i]`` = (r_f, r_e, arrival, total). ``flock_all`` is Σ over all others,
    ``flock_mates`` Σ over flockmates with ``cnt`` = |F_i|; ``landed`` is post-step and
    ``new`` marks this step's landings, so ``landed & ~new`` were already on the ground.
    """
    n = pos.shape[0]
    penalty = prm[P.PEN_A] * math.exp(prm[P.K_P] * t)  # r_p(t) = a·exp(k_p t), t ≥ 1
    k_e = prm[P.K_E]
    delivery = prm[P.PRESET] == 1.0
    by_mates = prm[P.FLOCK_NORM] == 1.0
    w_f = prm[P.W_F]
    w_e = prm[P.W_E]
    offset = sub(sub(-penalty, w_f), w_e)
    n_others = float(n - 1)
    team = 0.0
    for i in range(n):
        if by_mates:
            r_f = flock_mates[i] / cnt[i] if cnt[i] > 0.0 else 0.0
        else:
            r_f = div(flock_all[i], n_others) if n > 1 else 0.0
        dx = pos[i, 0] - dest[i, 0]
        dy = pos[i, 1] - dest[i, 1]
        r_e = math.exp(-k_e * math.sqrt(fma(dy, dy, dx * dx)))
        arrival = 0.0
        if delivery:
            if landed[i] and not new[i]:
                total = 0.0  # on the ground: no cost, no reward
            else:
                # w_f r_f + w_e r_e − r_p − (w_f + w_e), always < 0
                total = fma(w_e, r_e, fma(w_f, r_f, offset))
                if new[i]:
                    arrival = prm[P.BONUS]
        else:
            total = add(sub(r_f, penalty), r_e)
            if done and landed[i]:
                arrival = prm[P.W_ARRIVAL]  # episodic term: mean over drones gives w·(1/N)Σ landed
        total = add(total, arrival)
        out_terms[i, TERM_FLOCK] = r_f
        out_terms[i, TERM_ENDPOINT] = r_e
        out_terms[i, TERM_ARRIVAL] = arrival
        out_terms[i, TERM_TOTAL] = total
        team = add(team, total)  # in drone order (a vectorised sum would regroup it)
    return penalty, mul(team, 1.0 / n)


@nb.njit(inline="always", fastmath=FAST, cache=True)
def observe(
    prm: np.ndarray,
    pos: np.ndarray,
    vel: np.ndarray,
    dest: np.ndarray,
    v: np.ndarray,
    cnt: np.ndarray,
    out: np.ndarray,
) -> None:
    """(N, 15) or (N, 13) float32 observation in the paper's layout (docs/model.md §4.1).

    Paper frame: ``[V_Ex V_Sx V_Alx V_Cx v_x p_x g_x, (same for y), |F_i|]``; relative frame
    replaces ``p, g`` by ``g − p``. The scales come from ``SimParams.pack`` (all 1 when not
    normalised): V_E and V_S as they are (unit vector, 1/m), V_Al and v by ``v_max`` (10 m/s
    when off), V_C by ``r_p``, p and g by the map width (x) and height (y), g − p by the
    diagonal h, |F_i| by N − 1. Written out element by element through row views: the
    indexed loop over components was four times slower.
    """
    s_v, s_c, s_n = prm[P.OBS_V], prm[P.OBS_C], prm[P.OBS_N]
    s_x, s_y, s_h = prm[P.OBS_X], prm[P.OBS_Y], prm[P.OBS_H]
    relative = prm[P.FRAME] == 1.0
    for i in range(pos.shape[0]):
        o = out[i]
        vi = v[i]
        o[0] = vi[0, 0]
        o[1] = vi[1, 0]
        o[2] = vi[2, 0] * s_v
        o[3] = vi[3, 0] * s_c
        o[4] = vel[i, 0] * s_v
        if relative:
            o[5] = (dest[i, 0] - pos[i, 0]) * s_h
            o[6] = vi[0, 1]
            o[7] = vi[1, 1]
            o[8] = vi[2, 1] * s_v
            o[9] = vi[3, 1] * s_c
            o[10] = vel[i, 1] * s_v
            o[11] = (dest[i, 1] - pos[i, 1]) * s_h
            o[12] = cnt[i] * s_n
        else:
            o[5] = pos[i, 0] * s_x
            o[6] = dest[i, 0] * s_x
            o[7] = vi[0, 1]
            o[8] = vi[1, 1]
            o[9] = vi[2, 1] * s_v
            o[10] = vi[3, 1] * s_c
            o[11] = vel[i, 1] * s_v
            o[12] = pos[i, 1] * s_y
            o[13] = dest[i, 1] * s_y
            o[14] = cnt[i] * s_n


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
) -> None:
    """Guidance, flockmates, pairwise flocking sums and observation of one flock's state."""
    by_mates = prm[P.FLOCK_NORM] == 1.0
    guidance(pos, vel, dest, landed, prm[P.R_P], prm[P.K_F], by_mates, order, v, cnt, flock_mates)
    if not by_mates:
        for i in range(pos.shape[0]):
            x32[i] = pos[i, 0]
            y32[i] = pos[i, 1]
        flock_sums_all(x32, y32, prm[P.K_F], flock_all)
    observe(prm, pos, vel, dest, v, cnt, obs)


@nb.njit(inline="always", fastmath=FAST, cache=True)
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
    observe(prm, pos, vel, dest, v, cnt, obs)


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
) -> None:
    """``refresh_batch`` with its flocks split over threads."""
    for b in nb.prange(pos.shape[0]):
        if which[b]:
            _refresh_one(
                prm, pos[b], vel[b], dest[b], landed[b], order[b], v[b], cnt[b],
                flock_all[b], flock_mates[b], scratch[b, 0], scratch[b, 1], obs[b],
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
) -> None:
    """Recompute guidance and observation of the flocks with ``which[b]`` set (after a reset).

    ``scratch`` (B, 2, N) float32 holds each flock's positions for the flocking sums.
    """
    n = pos.shape[1]
    axis = parallel_axis(which.sum(), n)
    parts = min(num_threads(), n)
    if axis == AXIS_FLOCKS:
        _refresh_flocks(prm, which, pos, vel, dest, landed, order, v, cnt, flock_all,
                        flock_mates, scratch, obs)  # fmt: skip
        return
    for b in range(pos.shape[0]):
        if not which[b]:
            continue
        if axis == AXIS_DRONES:
            _refresh_split(
                prm, pos[b], vel[b], dest[b], landed[b], order[b], v[b], cnt[b],
                flock_all[b], flock_mates[b], scratch[b, 0], scratch[b, 1], obs[b], parts,
            )  # fmt: skip
        else:
            _refresh_one(
                prm, pos[b], vel[b], dest[b], landed[b], order[b], v[b], cnt[b],
                flock_all[b], flock_mates[b], scratch[b, 0], scratch[b, 1], obs[b],
            )  # fmt: skip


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
) -> None:
    """Control from the current guidance, dynamics and landing of flock b; sets its status."""
    status[b, 0] = STATUS_OK
    status[b, 1] = -1
    bad = control(gains[b], v[b], landed[b], lo, hi, prm[P.A_MAX], out_gains[b], out_u[b])
    if bad >= 0:
        status[b, 0] = STATUS_BAD_ACTION
        status[b, 1] = bad
    bad = integrate(
        pos[b], vel[b], dest[b], landed[b], out_u[b],
        prm[P.DT], prm[P.V_MAX], prm[P.ARRIVAL], new[b],
    )  # fmt: skip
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
) -> None:
    """End of flock b's step: termination, truncation and rewards of the new state."""
    terminated[b] = landed[b].all()
    truncated[b] = t[b] >= prm[P.T_MAX]  # docs/model.md §2.7; may coincide with terminated
    penalty[b], team[b] = rewards(
        prm, pos[b], dest[b], landed[b], new[b], flock_all[b], flock_mates[b], cnt[b],
        t[b], terminated[b] or truncated[b], terms[b],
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
) -> None:
    """``step_batch`` with its flocks split over threads: the serial loop's body under prange."""
    for b in nb.prange(pos.shape[0]):
        _advance(b, prm, lo, hi, gains, pos, vel, dest, landed, t, v, out_gains, out_u, new,
                 status)  # fmt: skip
        _refresh_one(
            prm, pos[b], vel[b], dest[b], landed[b], order[b], v_new[b], cnt_new[b],
            flock_all[b], flock_mates[b], scratch[b, 0], scratch[b, 1], obs[b],
        )  # fmt: skip
        _conclude(b, prm, pos, dest, landed, t, new, flock_all, flock_mates, cnt_new, terms,
                  penalty, team, terminated, truncated)  # fmt: skip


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
) -> bool:
    """One step of B flocks (B, N, ...): control, dynamics, landing, reward, observation.

    ``v``/``cnt`` hold the guidance of the current state (it drives this step's control);
    the guidance of the new state goes to ``v_new``/``cnt_new`` (the caller swaps the two
    buffers, so nothing is copied). The pairwise pass over the new state serves the reward
    of this step and the control of the next, so it runs once per step.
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
            truncated, status, scratch, obs,
        )  # fmt: skip
    elif axis == AXIS_DRONES:
        parts = min(num_threads(), n)
        for b in range(pos.shape[0]):
            _advance(b, prm, lo, hi, gains, pos, vel, dest, landed, t, v, out_gains, out_u,
                     new, status)  # fmt: skip
            _refresh_split(
                prm, pos[b], vel[b], dest[b], landed[b], order[b], v_new[b], cnt_new[b],
                flock_all[b], flock_mates[b], scratch[b, 0], scratch[b, 1], obs[b], parts,
            )  # fmt: skip
            _conclude(b, prm, pos, dest, landed, t, new, flock_all, flock_mates, cnt_new,
                      terms, penalty, team, terminated, truncated)  # fmt: skip
    else:
        # _conclude spelled out: through it this loop ran 10 % slower per flock, for no
        # reason found in the generated code (in the prange kernel it costs nothing).
        n_max = prm[P.T_MAX]
        for b in range(pos.shape[0]):
            _advance(b, prm, lo, hi, gains, pos, vel, dest, landed, t, v, out_gains, out_u,
                     new, status)  # fmt: skip
            _refresh_one(
                prm, pos[b], vel[b], dest[b], landed[b], order[b], v_new[b], cnt_new[b],
                flock_all[b], flock_mates[b], scratch[b, 0], scratch[b, 1], obs[b],
            )  # fmt: skip
            terminated[b] = landed[b].all()
            truncated[b] = t[b] >= n_max  # docs/model.md §2.7; may coincide with terminated
            penalty[b], team[b] = rewards(
                prm, pos[b], dest[b], landed[b], new[b], flock_all[b], flock_mates[b],
                cnt_new[b], t[b], terminated[b] or truncated[b], terms[b],
            )  # fmt: skip
    for b in range(pos.shape[0]):  # noqa: SIM110 (numba compiles no generator expressions)
        if status[b, 0] != STATUS_OK:
            return True
    return False
