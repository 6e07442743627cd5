"""The per-flock stages of a step (N, …): control, dynamics, reward, observation.

Each works on one flock's arrays; ``flockctl.sim.kernels`` calls them for every flock of a
batch, on one thread or many. The pairwise stages (flockmates, guidance, flocking sums) are
in ``flockctl.sim.pairs``, the obstacles and the wind in ``flockctl.sim.world``. A few sums
are written with the ordered arithmetic of ``pairs`` (``fma``, ``add`` …) so that every
kernel compiles them to the same numbers.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from flockctl.sim import params as P
from flockctl.sim.layout import K_D, K_S, N_GAINS
from flockctl.sim.pairs import FAST, add, div, fma, mul, sub
from flockctl.sim.world import AVO_BEAM, AVO_INSIDE, AVO_NEAR, AVO_X, AVO_Y

EXPLODE = 1e9  # |p| [m] or |v| [m/s] beyond which a state counts as diverged

# Columns of the per-drone reward-term array.
TERM_FLOCK, TERM_ENDPOINT, TERM_ARRIVAL, TERM_TOTAL, TERM_INCURSION, TERM_COLLISION = range(6)
N_TERMS = 6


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
    avo: np.ndarray,
    w_o: float,
    has_obst: bool,
) -> int:
    """(N, 2) ``u_i = K_a V_E + K_s (V_S + w_o V_O) + K_al V_Al + K_c V_C − K_d V_d``,
    saturated (eq. 16, docs/model.md §11.1 for V_O, from ``avo``; without obstacles the
    term is not even added, so the obstacle-free world is §2 to the bit).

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
            gx, gy = v[i, m, 0], v[i, m, 1]
            if has_obst and m == K_S:
                gx += w_o * avo[i, AVO_X]
                gy += w_o * avo[i, AVO_Y]
            ux = fma(sign * g, gx, ux)
            uy = fma(sign * g, gy, uy)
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
    wx: float,
    wy: float,
    windy: bool,
) -> int:
    """Semi-implicit Euler step with landing, in place (docs/model.md §2.5); marks landings in
    ``out_new``.

    ``v ← sat(v + (u + w) dt, v_max)``, ``p ← p + v dt``: the wind ``w`` (docs/model.md
    §11.2) is a disturbance after the control's saturation, added only when ``windy``; a
    drone within ``arrival`` of its destination lands: velocity 0, position frozen. Every
    drone's update reads only its own pre-step state and its ``u`` (computed from the
    pre-step flock), so the update order does not matter. Returns the first drone whose state
    is non-finite or exploding, or −1.
    """
    n = pos.shape[0]
    bad = -1
    for i in range(n):
        out_new[i] = False
        if landed[i]:
            continue
        ax, ay = u[i, 0], u[i, 1]
        if windy:
            ax += wx
            ay += wy
        vx = fma(ax, dt, vel[i, 0])
        vy = fma(ay, dt, vel[i, 1])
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
    avo: np.ndarray,
    has_obst: bool,
    swept: np.ndarray,
) -> tuple[float, float]:
    """Per-drone reward terms of preset ``paper`` or ``delivery`` (docs/model.md §3): (penalty,
    team).

    ``out_terms[i]`` = (r_f, r_e, arrival, total, incursion, collision). ``flock_all`` is Σ
    over all others, ``flock_mates`` Σ over flockmates with ``cnt`` = |F_i|; ``landed`` is
    post-step and ``new`` marks this step's landings, so ``landed & ~new`` were already on the
    ground. A drone airborne during the step and inside an obstacle after it (``avo``, the new
    state's) pays ``reward.incursion_penalty`` under both presets (docs/model.md §11.1). Under
    ``delivery`` an airborne drone pays ``reward.collision_penalty`` for every other airborne
    drone closer than ``env.collision_radius`` (§3.2): the pairs are only visited when that
    penalty is on, so a world without it computes what it did before, bit for bit. The
    guidance's neighbour sweep has counted them into ``swept`` when ``contact_r2`` allows;
    otherwise (a contact distance past r_p) every pair is visited here.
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
    priced = prm[P.COLLISION] > 0.0
    r2 = prm[P.COLLISION_R2]
    by_sweep = contact_r2(prm) >= 0.0
    bonus, w_arrival = prm[P.BONUS], prm[P.W_ARRIVAL]  # read once (see ``observe``)
    incursion_price, collision_price = prm[P.INCURSION], prm[P.COLLISION]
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
                    arrival = bonus
        else:
            total = add(sub(r_f, penalty), r_e)
            if done and landed[i]:
                arrival = w_arrival  # episodic term: mean over drones gives w·(1/N)Σ landed
        total = add(total, arrival)
        incursion = 0.0
        if has_obst and avo[i, AVO_INSIDE] > 0.0 and (new[i] or not landed[i]):
            incursion = incursion_price
            total -= incursion
        collision = 0.0
        if by_sweep and not landed[i]:  # the sweep counted them (contact_r2: priced)
            collision = swept[i] * collision_price
            total -= collision
        elif priced and not landed[i]:
            contacts = 0
            for j in range(n):
                if j != i and not landed[j]:
                    cx = pos[j, 0] - pos[i, 0]
                    cy = pos[j, 1] - pos[i, 1]
                    contacts += cx * cx + cy * cy < r2
            collision = contacts * collision_price
            total -= collision
        out_terms[i, TERM_COLLISION] = collision
        out_terms[i, TERM_INCURSION] = incursion
        out_terms[i, TERM_FLOCK] = r_f
        out_terms[i, TERM_ENDPOINT] = r_e
        out_terms[i, TERM_ARRIVAL] = arrival
        out_terms[i, TERM_TOTAL] = total
        team = add(team, total)  # in drone order (a vectorised sum would regroup it)
    return penalty, mul(team, 1.0 / n)


STALL_BEST, STALL_SINCE = 0, 1
"""Columns of a drone's stall counter (N, 2): the closest it has come to its destination
[m], and the steps since it last came ``stall_margin`` closer than that."""


@nb.njit(inline="always", fastmath=FAST, cache=True)
def progress(
    pos: np.ndarray, dest: np.ndarray, landed: np.ndarray, stall: np.ndarray, margin: float
) -> None:
    """Advance each drone's stall counter after a step (docs/model.md §4.1): a drone at
    least ``margin`` closer to its destination than its closest so far makes progress (its
    closest is now this distance, its count 0); any other counts one more step. A landed
    drone's count stays 0."""
    for i in range(pos.shape[0]):
        if landed[i]:
            stall[i, STALL_SINCE] = 0.0
            continue
        dx = dest[i, 0] - pos[i, 0]
        dy = dest[i, 1] - pos[i, 1]
        d = np.sqrt(fma(dy, dy, dx * dx))
        if d <= stall[i, STALL_BEST] - margin:
            stall[i, STALL_BEST] = d
            stall[i, STALL_SINCE] = 0.0
        else:
            stall[i, STALL_SINCE] += 1.0


@nb.njit(inline="always", fastmath=FAST, cache=True)
def contact_r2(prm: np.ndarray) -> float:
    """The squared contact distance the guidance's neighbour sweep counts contacts within:
    ``env.collision_radius²`` when the collision price is on and that radius is within r_p
    (so the sweep visits every pair in contact), else −1 (none counted there)."""
    r2 = prm[P.COLLISION_R2]
    if prm[P.COLLISION] > 0.0 and r2 <= prm[P.R_P] * prm[P.R_P]:
        return r2
    return -1.0


@nb.njit(inline="always", fastmath=FAST, cache=True)
def observe(
    prm: np.ndarray,
    pos: np.ndarray,
    vel: np.ndarray,
    dest: np.ndarray,
    v: np.ndarray,
    cnt: np.ndarray,
    out: np.ndarray,
    avo: np.ndarray,
    wind: np.ndarray,
    stall: np.ndarray,
) -> None:
    """(N, 15) or (N, 13) float32 observation in the paper's layout (docs/model.md §4.1),
    then the obstacle features (V_O, nearest distance / r_o capped at 1), the beams, the
    wind w / a_max (docs/model.md §11) and the stall count / window capped at 1 when they
    are on, as ``flockctl.sim.layout`` lists them.

    Paper frame: ``[V_Ex V_Sx V_Alx V_Cx v_x p_x g_x, (same for y), |F_i|]``; relative frame
    replaces ``p, g`` by ``g − p``. The scales come from ``SimParams.pack`` (all 1 when not
    normalised): V_E and V_S as they are (unit vector, 1/m), V_Al and v by ``v_max`` (10 m/s
    when off), V_C by ``r_p``, p and g by the map width (x) and height (y), g − p by the
    diagonal h, |F_i| by N − 1. Written out element by element, each store indexed by drone
    and column: the indexed loop over components was four times slower, and a row view
    (``o = out[i]``) costs numba a reference count per view and drone, which it does not
    always prune: 4× the cost of the stores at N = 1,000.
    """
    s_v, s_c, s_n = prm[P.OBS_V], prm[P.OBS_C], prm[P.OBS_N]
    s_x, s_y, s_h = prm[P.OBS_X], prm[P.OBS_Y], prm[P.OBS_H]
    relative = prm[P.FRAME] == 1.0
    # Every switch and scale read once: read in the loop, each store to ``out`` (which numba
    # cannot tell apart from ``prm``) reloaded them, 4× the cost of the loop at N = 1000.
    obst, o_range = prm[P.OBS_OBST] == 1.0, prm[P.OBST_RANGE]
    beams, reach = prm[P.OBS_BEAMS] == 1.0, prm[P.BEAM_RANGE]
    windy, s_w = prm[P.OBS_WIND] == 1.0, prm[P.OBS_W]
    stalls, window = prm[P.OBS_STALL] == 1.0, prm[P.STALL_WINDOW]
    for i in range(pos.shape[0]):
        out[i, 0] = v[i, 0, 0]
        out[i, 1] = v[i, 1, 0]
        out[i, 2] = v[i, 2, 0] * s_v
        out[i, 3] = v[i, 3, 0] * s_c
        out[i, 4] = vel[i, 0] * s_v
        if relative:
            out[i, 5] = (dest[i, 0] - pos[i, 0]) * s_h
            out[i, 6] = v[i, 0, 1]
            out[i, 7] = v[i, 1, 1]
            out[i, 8] = v[i, 2, 1] * s_v
            out[i, 9] = v[i, 3, 1] * s_c
            out[i, 10] = vel[i, 1] * s_v
            out[i, 11] = (dest[i, 1] - pos[i, 1]) * s_h
            out[i, 12] = cnt[i] * s_n
        else:
            out[i, 5] = pos[i, 0] * s_x
            out[i, 6] = dest[i, 0] * s_x
            out[i, 7] = v[i, 0, 1]
            out[i, 8] = v[i, 1, 1]
            out[i, 9] = v[i, 2, 1] * s_v
            out[i, 10] = v[i, 3, 1] * s_c
            out[i, 11] = vel[i, 1] * s_v
            out[i, 12] = pos[i, 1] * s_y
            out[i, 13] = dest[i, 1] * s_y
            out[i, 14] = cnt[i] * s_n
        k = 13 if relative else 15
        if obst:
            out[i, k] = avo[i, AVO_X]
            out[i, k + 1] = avo[i, AVO_Y]
            out[i, k + 2] = min(avo[i, AVO_NEAR] / o_range, 1.0)
            k += 3
        if beams:
            out[i, k] = min(avo[i, AVO_BEAM] / reach, 1.0)
            out[i, k + 1] = min(avo[i, AVO_BEAM + 1] / reach, 1.0)
            out[i, k + 2] = min(avo[i, AVO_BEAM + 2] / reach, 1.0)
            out[i, k + 3] = min(avo[i, AVO_BEAM + 3] / reach, 1.0)
            k += 4
        if windy:
            out[i, k] = wind[2] * s_w
            out[i, k + 1] = wind[3] * s_w
            k += 2
        if stalls:
            out[i, k] = min(stall[i, STALL_SINCE] / window, 1.0)
