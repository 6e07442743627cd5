"""Pairwise maths of one flock (N, …): flockmates and guidance vectors, the flocking sums.

The two O(N²)-looking parts of a step. Flockmates come from sweep and prune over drones
kept sorted by x, so their cost is O(N·k); the flocking reward (eq. 22) really is over all
pairs and runs as a branch-free float32 loop that LLVM vectorises.

Each comes in two forms that run the same inlined code: the serial one (``guidance``,
``flock_sums_all``), which the kernels use when a batch is split over flocks (one flock per
thread), and one split over the drones of a single flock (``guidance_split``,
``flock_sums_all_split``), for a batch of one large flock. Every output element gets the same
operations in the same order in both forms and for any number of threads, so the numbers do
not depend on how the work was split (tests/test_pairs.py, tests/test_threads.py).
"""

from __future__ import annotations

import math
from typing import Any

import numba as nb
import numpy as np
from numba import types
from numba.extending import intrinsic

# fastmath without "nnan"/"ninf": the divergence check of the step relies on isfinite.
FAST = {"nsz", "arcp", "contract", "afn", "reassoc"}

F32 = np.float32
_EXP_CLAMP = F32(-87.0)
_INV64 = F32(1.0 / 64.0)
_C2, _C3, _C4 = F32(1.0 / 2.0), F32(1.0 / 6.0), F32(1.0 / 24.0)
_C5, _C6, _C7 = F32(1.0 / 120.0), F32(1.0 / 720.0), F32(1.0 / 5040.0)
_ONE32 = F32(1.0)
_ZERO32 = F32(0.0)

# Pairs closer than 1 µm count as coincident and add no separation: 1/d² would overflow to
# inf below ~1e-154 m and turn u into NaN through the saturation.
COINCIDENT2 = 1e-12  # [m²]


@nb.njit(inline="always", fastmath=FAST, cache=True)
def exp32(x: np.float32) -> np.float32:
    """exp(x) for x <= 0 in float32 without a libm call, so the pair loop vectorises.

    exp(x) = exp(x/64)^64: a degree-7 Taylor polynomial at x/64 and six squarings. Each
    squaring doubles the float32 rounding error, so the relative error is < 6e-6 on
    [−20, 0] (measured; the range where terms are not negligible) and the absolute error
    < 4e-6 everywhere; x is clamped at −87, where float32 underflows.
    """
    y = (x if x > _EXP_CLAMP else _EXP_CLAMP) * _INV64
    p = _ONE32 + y * (_ONE32 + y * (_C2 + y * (_C3 + y * (_C4 + y * (_C5 + y * (_C6 + y * _C7))))))
    p = p * p
    p = p * p
    p = p * p
    p = p * p
    p = p * p
    return p * p


@nb.njit(inline="always", fastmath=FAST, cache=True)
def _flock_sum(i: int, x32: np.ndarray, y32: np.ndarray, kf: np.float32, n: int) -> np.float32:
    """``Σ_{j≠i} exp(−k_f·||p_i − p_j||)`` of drone i: row i of ``flock_sums_all``."""
    xi = x32[i]
    yi = y32[i]
    s = _ZERO32
    for j in range(n):
        dx = xi - x32[j]
        dy = yi - y32[j]
        s += exp32(-kf * math.sqrt(dx * dx + dy * dy))
    # The j = i term is exactly 1 (sqrt(0) = 0, exp32(0) = 1); removing it afterwards
    # keeps the loop free of a select, which costs 2.5x in throughput.
    return s - _ONE32


@nb.njit(fastmath=FAST, cache=True)
def flock_sums_all(x32: np.ndarray, y32: np.ndarray, k_f: float, out: np.ndarray) -> None:
    """(N,) ``out[i] = Σ_{j≠i} exp(−k_f·||p_i − p_j||)`` over every other drone (eq. 22).

    All N² pairs in float32: a branch-free loop that LLVM vectorises (sqrt and exp32 both
    vectorise). Landed drones count too, as docs/model.md §3.1 says.
    """
    n = out.shape[0]
    kf = F32(k_f)
    for i in range(n):
        out[i] = _flock_sum(i, x32, y32, kf, n)


@nb.njit(parallel=True, fastmath=FAST, cache=True)
def flock_sums_all_split(x32: np.ndarray, y32: np.ndarray, k_f: float, out: np.ndarray) -> None:
    """``flock_sums_all`` with its rows split over numba's threads (one large flock).

    Rows are independent and equally long (all j), so an even split of i balances; each
    row is the same inlined loop as the serial form, hence the same float32 sum.
    """
    n = out.shape[0]
    kf = F32(k_f)
    for i in nb.prange(n):
        out[i] = _flock_sum(i, x32, y32, kf, n)


# --------------------------------------------------------------------------------------------
# Ordered arithmetic
#
# Under fastmath LLVM may fuse ``a·b + c`` into an FMA and regroup chains of additions, and
# what it picks depends on the code around an expression: of ``dx·dx + dy·dy`` it fuses one
# product or the other, ``r_f − r_p + r_e`` it regroups or not, ``x / c`` with c fixed in a
# loop it turns into ``x·(1/c)`` or back. The per-flock maths is inlined into three kernels
# (serial, parallel over flocks, split over drones) and each compiled such spots its own
# way, so a flock's numbers differed in the last bit with the kernel that ran it. Those spots
# (sums of two products, chains of additions, the multiply-adds next to them, divisions by a
# loop constant) are spelled out with the operations below, which LLVM can neither fuse nor
# regroup, in the order the serial kernel had always compiled them to: every kernel gives
# the numbers the serial code gave before the kernels went parallel (tests/test_threads.py
# holds the kernels to each other). The float32 flocking sum keeps its free order, which is
# what lets it vectorise; every kernel runs the same row loop (``_flock_sum``) and they have
# agreed in every test.


def _float_args(*args: Any) -> bool:
    return all(isinstance(a, types.Float) for a in args)


def _fma(typingctx: Any, a: Any, b: Any, c: Any) -> Any:
    if not _float_args(a, b, c):
        return None
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        return builder.fma(*args)

    return sig, codegen


def _add(typingctx: Any, a: Any, b: Any) -> Any:
    if not _float_args(a, b):
        return None
    sig = types.float64(types.float64, types.float64)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        # numba adds its fastmath flags only to operations that carry none: "nsz" alone
        # (signed zeros) keeps "reassoc" and "contract" off this one.
        return builder.fadd(*args, flags=("nsz",))

    return sig, codegen


def _sub(typingctx: Any, a: Any, b: Any) -> Any:
    if not _float_args(a, b):
        return None
    sig = types.float64(types.float64, types.float64)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        return builder.fsub(*args, flags=("nsz",))

    return sig, codegen


def _mul(typingctx: Any, a: Any, b: Any) -> Any:
    if not _float_args(a, b):
        return None
    sig = types.float64(types.float64, types.float64)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        return builder.fmul(*args, flags=("nsz",))

    return sig, codegen


def _div(typingctx: Any, a: Any, b: Any) -> Any:
    if not _float_args(a, b):
        return None
    sig = types.float64(types.float64, types.float64)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        return builder.fdiv(*args, flags=("nsz",))

    return sig, codegen


# Typed as Any: to mypy an intrinsic's call signature is its typing function's.
fma: Any = intrinsic(_fma)
"""``fma(a, b, c)``: ``a·b + c`` rounded once (``llvm.fma``, one instruction on FMA hardware)."""
add: Any = intrinsic(_add)
"""``add(a, b)``: ``a + b``, not regrouped with neighbouring additions nor fused."""
sub: Any = intrinsic(_sub)
"""``sub(a, b)``: ``a − b``, not regrouped with neighbouring additions nor fused."""
mul: Any = intrinsic(_mul)
"""``mul(a, b)``: ``a·b``, not fused nor turned with a reciprocal into a division."""
div: Any = intrinsic(_div)
"""``div(a, b)``: ``a / b``, not turned into a multiplication by a hoisted reciprocal."""


@nb.njit(inline="always", fastmath=FAST, cache=True)
def sort_by_x(pos: np.ndarray, order: np.ndarray) -> None:
    """Insertion-sort ``order`` (N,) by x; O(N) per step because drones move little."""
    n = pos.shape[0]
    for a in range(1, n):
        k = order[a]
        xk = pos[k, 0]
        c = a - 1
        while c >= 0 and pos[order[c], 0] > xk:
            order[c + 1] = order[c]
            c -= 1
        order[c + 1] = k


@nb.njit(inline="always", fastmath=FAST, cache=True)
def _sweep(
    pos: np.ndarray,
    vel: np.ndarray,
    dest: np.ndarray,
    landed: np.ndarray,
    r_p: float,
    k_f: float,
    by_mates: bool,
    order: np.ndarray,
    lo: int,
    hi: int,
    out_v: np.ndarray,
    out_cnt: np.ndarray,
    out_rfm: np.ndarray,
    acc_v: np.ndarray,
    acc_cnt: np.ndarray,
    acc_rfm: np.ndarray,
    by_position: bool,
    rc2: float,
    out_con: np.ndarray,
    acc_con: np.ndarray,
) -> None:
    """Guidance of the drones at sorted positions ``lo <= a < hi`` (``order`` already sorted);
    writes those drones only.

    The sweep visits pair (a, c), a < c, from the left drone's turn and adds to both drones.
    Drone q at position p therefore receives, in this order: the pairs with partners left of
    p (in the order of their positions), then those right of p. A part ``[lo, hi)`` repeats
    that exactly for its own drones: it starts the sweep at the first position whose strip
    reaches ``lo`` (a pair across the boundary is visited by both parts, each adding to its
    own drone), so any split gives every drone the very additions of the whole sweep.

    The sums build up in ``acc_*``: the outputs themselves, indexed by drone, or with
    ``by_position`` buffers indexed by sorted position, so that a part's running sums are
    one block of memory (by drone they interleave with the other parts' and the threads
    fight over cache lines: no speed-up at all); the last loop writes the outputs.

    With ``rc2 >= 0`` (a squared contact distance no larger than ``r_p²``) the same visit
    counts each airborne drone's airborne neighbours closer than ``sqrt(rc2)`` into
    ``out_con``: the contacts the collision price needs (docs/model.md §3.2), at no extra
    pair pass.
    """
    contacts = rc2 >= 0.0
    n = pos.shape[0]
    if lo >= hi:
        return
    for a in range(lo, hi):
        s = a if by_position else order[a]
        for m in range(1, 4):
            acc_v[s, m, 0] = 0.0
            acc_v[s, m, 1] = 0.0
        acc_cnt[s] = 0.0
        acc_rfm[s] = 0.0
        if contacts:
            acc_con[s] = 0.0
    # Positions left of lo whose strip reaches lo (x sorted: the first one out ends it).
    x_lo = pos[order[lo], 0]
    a0 = lo
    while a0 > 0 and x_lo - pos[order[a0 - 1], 0] <= r_p:
        a0 -= 1
    rp2 = r_p * r_p
    for a in range(a0, hi):
        i = order[a]
        si = a if by_position else i
        xi = pos[i, 0]
        yi = pos[i, 1]
        own_i = a >= lo
        air_i = not landed[i]
        for c in range(max(a + 1, lo), n):
            j = order[c]
            dx = pos[j, 0] - xi
            if dx > r_p:
                break
            dy = pos[j, 1] - yi
            d2 = fma(dy, dy, dx * dx)
            if d2 > rp2:
                continue
            inv = 1.0 / d2 if d2 > COINCIDENT2 else 0.0
            e = math.exp(-k_f * math.sqrt(d2)) if by_mates else 0.0
            if own_i and not landed[j]:  # j is a flockmate of i
                acc_cnt[si] += 1.0
                acc_v[si, 1, 0] = fma(-dx, inv, acc_v[si, 1, 0])  # V_S −= (p_j − p_i)/d²
                acc_v[si, 1, 1] = fma(-dy, inv, acc_v[si, 1, 1])
                acc_v[si, 2, 0] += vel[j, 0]
                acc_v[si, 2, 1] += vel[j, 1]
                acc_v[si, 3, 0] += pos[j, 0]
                acc_v[si, 3, 1] += pos[j, 1]
                acc_rfm[si] += e
                if contacts and air_i and d2 < rc2:
                    acc_con[si] += 1.0
            if air_i and c < hi:  # i is a flockmate of j
                sj = c if by_position else j
                if contacts and not landed[j] and d2 < rc2:
                    acc_con[sj] += 1.0
                acc_cnt[sj] += 1.0
                acc_v[sj, 1, 0] = fma(dx, inv, acc_v[sj, 1, 0])
                acc_v[sj, 1, 1] = fma(dy, inv, acc_v[sj, 1, 1])
                acc_v[sj, 2, 0] += vel[i, 0]
                acc_v[sj, 2, 1] += vel[i, 1]
                acc_v[sj, 3, 0] += xi
                acc_v[sj, 3, 1] += yi
                acc_rfm[sj] += e
    for a in range(lo, hi):
        i = order[a]
        s = a if by_position else i
        out_rfm[i] = acc_rfm[s]
        if contacts:
            out_con[i] = acc_con[s]
        finish_guidance(i, pos, vel, dest, acc_cnt[s], acc_v[s, 1, 0], acc_v[s, 1, 1],
                        acc_v[s, 2, 0], acc_v[s, 2, 1], acc_v[s, 3, 0], acc_v[s, 3, 1],
                        out_v, out_cnt)  # fmt: skip


@nb.njit(inline="always", fastmath=FAST, cache=True)
def finish_guidance(
    i: int,
    pos: np.ndarray,
    vel: np.ndarray,
    dest: np.ndarray,
    c: float,
    sx: float,
    sy: float,
    alx: float,
    aly: float,
    cox: float,
    coy: float,
    out_v: np.ndarray,
    out_cnt: np.ndarray,
) -> None:
    """Drone i's guidance vectors from its sums over its ``c`` flockmates: separation
    (``sx, sy``), their velocities (``alx, aly``) and positions (``cox, coy``)."""
    if c > 0.0:
        # V_Al = mean of mates' velocities − own (eq. 8);
        # V_C = mean position over F_i ∪ {i} − own (eq. 9).
        inv_c = 1.0 / c
        alx = fma(alx, inv_c, -vel[i, 0])
        aly = fma(aly, inv_c, -vel[i, 1])
        inv_c1 = 1.0 / (c + 1.0)
        cox = fma(cox + pos[i, 0], inv_c1, -pos[i, 0])
        coy = fma(coy + pos[i, 1], inv_c1, -pos[i, 1])
    out_cnt[i] = c
    out_v[i, 1, 0] = sx
    out_v[i, 1, 1] = sy
    out_v[i, 2, 0] = alx
    out_v[i, 2, 1] = aly
    out_v[i, 3, 0] = cox
    out_v[i, 3, 1] = coy
    gx = dest[i, 0] - pos[i, 0]
    gy = dest[i, 1] - pos[i, 1]
    gn = math.sqrt(fma(gy, gy, gx * gx))
    inv_g = 1.0 / gn if gn > 0.0 else 0.0
    out_v[i, 0, 0] = gx * inv_g  # V_E, unit vector to the destination (eq. 4)
    out_v[i, 0, 1] = gy * inv_g
    out_v[i, 4, 0] = vel[i, 0]  # V_d = v_i, damped by −K_d (eq. 16)
    out_v[i, 4, 1] = vel[i, 1]


@nb.njit(inline="always", fastmath=FAST, cache=True)
def guidance(
    pos: np.ndarray,
    vel: np.ndarray,
    dest: np.ndarray,
    landed: np.ndarray,
    r_p: float,
    k_f: float,
    by_mates: bool,
    order: np.ndarray,
    out_v: np.ndarray,
    out_cnt: np.ndarray,
    out_rfm: np.ndarray,
    rc2: float,
    out_con: np.ndarray,
) -> None:
    """(N, 5, 2) guidance vectors V_E, V_S, V_Al, V_C, V_d and flockmate counts (docs/model.md
    §2.2-2.3); with ``rc2 >= 0`` each drone's contacts too (see ``_sweep``).

    Flockmates are found by sweep and prune over drones sorted by x (``order``, updated in
    place), so the cost is O(N·k) for k candidates in a strip of width 2·r_p rather than
    O(N²). With ``by_mates``, ``out_rfm[i]`` receives ``Σ_{j∈F_i} exp(−k_f d_ij)`` for the
    ``flockmates`` reward normaliser. Coincident drones (closer than 1 µm) are flockmates
    but add no separation (no NaN).
    """
    sort_by_x(pos, order)
    _sweep(pos, vel, dest, landed, r_p, k_f, by_mates, order, 0, pos.shape[0],
           out_v, out_cnt, out_rfm, out_v, out_cnt, out_rfm, False, rc2, out_con,
           out_con)  # fmt: skip


@nb.njit(parallel=True, fastmath=FAST, cache=True)
def guidance_split(
    pos: np.ndarray,
    vel: np.ndarray,
    dest: np.ndarray,
    landed: np.ndarray,
    r_p: float,
    k_f: float,
    by_mates: bool,
    order: np.ndarray,
    out_v: np.ndarray,
    out_cnt: np.ndarray,
    out_rfm: np.ndarray,
    rc2: float,
    out_con: np.ndarray,
    parts: int,
) -> None:
    """``guidance`` with the sweep split into ``parts`` runs of sorted positions, one per
    thread (one large flock); the same numbers for any ``parts`` (see ``_sweep``).

    The sweep adds to both drones of a pair, so it cannot simply run over i in parallel;
    instead each part owns a run of sorted positions and writes only its own drones. The
    insertion sort stays serial: it is O(N) and a small share of the step.
    """
    n = pos.shape[0]
    sort_by_x(pos, order)
    acc_v = np.empty((n, 4, 2))
    acc_cnt = np.empty(n)
    acc_rfm = np.empty(n)
    acc_con = np.empty(n)
    for k in nb.prange(parts):
        _sweep(pos, vel, dest, landed, r_p, k_f, by_mates, order, k * n // parts,
               (k + 1) * n // parts, out_v, out_cnt, out_rfm, acc_v, acc_cnt, acc_rfm,
               True, rc2, out_con, acc_con)  # fmt: skip
