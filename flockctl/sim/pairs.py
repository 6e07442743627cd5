"""Pairwise maths of one flock (N, …): flockmates and guidance vectors, the flocking sums.

The two O(N²)-looking parts of a step. Flockmates come from sweep and prune over drones
kept sorted by x, so their cost is O(N·k); the flocking reward (eq. 22) really is over all
pairs and runs as a branch-free float32 loop that LLVM vectorises.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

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


@nb.njit(fastmath=FAST, cache=True)
def flock_sums_all(x32: np.ndarray, y32: np.ndarray, k_f: float, out: np.ndarray) -> None:
    """(N,) ``out[i] = Σ_{j≠i} exp(−k_f·||p_i − p_j||)`` over every other drone (eq. 22).

    All N² pairs in float32: a branch-free loop that LLVM vectorises (sqrt and exp32 both
    vectorise). Landed drones count too, as docs/model.md §3.1 says.
    """
    n = out.shape[0]
    kf = F32(k_f)
    for i in range(n):
        xi = x32[i]
        yi = y32[i]
        s = _ZERO32
        for j in range(n):
            dx = xi - x32[j]
            dy = yi - y32[j]
            s += exp32(-kf * math.sqrt(dx * dx + dy * dy))
        # The j = i term is exactly 1 (sqrt(0) = 0, exp32(0) = 1); removing it afterwards
        # keeps the loop free of a select, which costs 2.5x in throughput.
        out[i] = s - _ONE32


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
) -> None:
    """(N, 5, 2) guidance vectors V_E, V_S, V_Al, V_C, V_d and flockmate counts (docs/model.md
    §2.2-2.3).

    Flockmates are found by sweep and prune over drones sorted by x (``order``, updated in
    place), so the cost is O(N·k) for k candidates in a strip of width 2·r_p rather than
    O(N²). With ``by_mates``, ``out_rfm[i]`` receives ``Σ_{j∈F_i} exp(−k_f d_ij)`` for the
    ``flockmates`` reward normaliser. Coincident drones (closer than 1 µm) are flockmates
    but add no separation (no NaN).
    """
    n = pos.shape[0]
    sort_by_x(pos, order)
    for i in range(n):
        for m in range(1, 4):
            out_v[i, m, 0] = 0.0
            out_v[i, m, 1] = 0.0
        out_cnt[i] = 0.0
        out_rfm[i] = 0.0
    rp2 = r_p * r_p
    for a in range(n):
        i = order[a]
        xi = pos[i, 0]
        yi = pos[i, 1]
        air_i = not landed[i]
        for c in range(a + 1, n):
            j = order[c]
            dx = pos[j, 0] - xi
            if dx > r_p:
                break
            dy = pos[j, 1] - yi
            d2 = dx * dx + dy * dy
            if d2 > rp2:
                continue
            inv = 1.0 / d2 if d2 > COINCIDENT2 else 0.0
            e = math.exp(-k_f * math.sqrt(d2)) if by_mates else 0.0
            if not landed[j]:  # j is a flockmate of i
                out_cnt[i] += 1.0
                out_v[i, 1, 0] -= dx * inv
                out_v[i, 1, 1] -= dy * inv
                out_v[i, 2, 0] += vel[j, 0]
                out_v[i, 2, 1] += vel[j, 1]
                out_v[i, 3, 0] += pos[j, 0]
                out_v[i, 3, 1] += pos[j, 1]
                out_rfm[i] += e
            if air_i:  # i is a flockmate of j
                out_cnt[j] += 1.0
                out_v[j, 1, 0] += dx * inv
                out_v[j, 1, 1] += dy * inv
                out_v[j, 2, 0] += vel[i, 0]
                out_v[j, 2, 1] += vel[i, 1]
                out_v[j, 3, 0] += xi
                out_v[j, 3, 1] += yi
                out_rfm[j] += e
    for i in range(n):
        c = out_cnt[i]
        if c > 0.0:
            # V_Al = mean of mates' velocities − own (eq. 8);
            # V_C = mean position over F_i ∪ {i} − own (eq. 9).
            out_v[i, 2, 0] = out_v[i, 2, 0] / c - vel[i, 0]
            out_v[i, 2, 1] = out_v[i, 2, 1] / c - vel[i, 1]
            out_v[i, 3, 0] = (out_v[i, 3, 0] + pos[i, 0]) / (c + 1.0) - pos[i, 0]
            out_v[i, 3, 1] = (out_v[i, 3, 1] + pos[i, 1]) / (c + 1.0) - pos[i, 1]
        gx = dest[i, 0] - pos[i, 0]
        gy = dest[i, 1] - pos[i, 1]
        gn = math.sqrt(gx * gx + gy * gy)
        inv_g = 1.0 / gn if gn > 0.0 else 0.0
        out_v[i, 0, 0] = gx * inv_g  # V_E, unit vector to the destination (eq. 4)
        out_v[i, 0, 1] = gy * inv_g
        out_v[i, 4, 0] = vel[i, 0]  # V_d = v_i, damped by −K_d (eq. 16)
        out_v[i, 4, 1] = vel[i, 1]
