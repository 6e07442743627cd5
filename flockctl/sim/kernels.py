"""Compiled maths of the flock: control, dynamics, reward, observation, the fused step.

Every function here works on one flock's arrays shaped ``(N, ...)`` (the pairwise part,
flockmates, guidance vectors and flocking sums, is in ``flockctl.sim.pairs``); the
``*_batch`` kernels at the bottom loop over the flocks of a ``(B, N, ...)`` batch and call
them. The fused
``step_batch`` is the only path the environments take; the other batch kernels exist so that
each stage can be called and tested on its own, and they run the very same inner functions.

Why numba: one step of 9 drones is a few hundred flops, so numpy's per-call overhead (about a
microsecond per operation) would dominate; and at N = 1000 the flocking reward is a million
pairwise exponentials per step, which needs a vectorised loop with no temporaries.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from flockctl.sim import params as P
from flockctl.sim.layout import K_D, N_GAINS
from flockctl.sim.pairs import FAST, exp32, flock_sums_all, guidance, sort_by_x

__all__ = ["FAST", "exp32", "flock_sums_all", "guidance", "sort_by_x"]  # re-exported


EXPLODE = 1e9  # |p| [m] or |v| [m/s] beyond which a state counts as diverged
STATUS_OK, STATUS_BAD_ACTION, STATUS_DIVERGED = 0, 1, 2

# Columns of the per-drone reward-term array.
TERM_FLOCK, TERM_ENDPOINT, TERM_ARRIVAL, TERM_TOTAL = 0, 1, 2, 3
N_TERMS = 4


@nb.njit(inline="always", fastmath=FAST, cache=True)
def saturate(x: float, y: float, limit: float) -> tuple[float, float]:
    """The 2-vector (x, y) scaled down to norm ``limit`` if longer, direction kept.

    Branch-free (a select, not a jump): with random gains about half the drones saturate,
    and a mispredicted branch here cost a fifth of a 9-drone step. ``limit`` may be inf.
    """
    norm = math.sqrt(x * x + y * y)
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
            ux += sign * g * v[i, m, 0]
            uy += sign * g * v[i, m, 1]
        ux, uy = saturate(ux, uy, a_max)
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
        vx = vel[i, 0] + u[i, 0] * dt
        vy = vel[i, 1] + u[i, 1] * dt
        vx, vy = saturate(vx, vy, v_max)
        px = pos[i, 0] + vx * dt
        py = pos[i, 1] + vy * dt
        if not (
            abs(px) < EXPLODE and abs(py) < EXPLODE and abs(vx) < EXPLODE and abs(vy) < EXPLODE
        ):  # also catches NaN
            bad = i if bad < 0 else bad
        dx = px - dest[i, 0]
        dy = py - dest[i, 1]
        pos[i, 0] = px
        pos[i, 1] = py
        if dx * dx + dy * dy <= arrival * arrival:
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
    team = 0.0
    for i in range(n):
        if by_mates:
            r_f = flock_mates[i] / cnt[i] if cnt[i] > 0.0 else 0.0
        else:
            r_f = flock_all[i] / (n - 1) if n > 1 else 0.0
        dx = pos[i, 0] - dest[i, 0]
        dy = pos[i, 1] - dest[i, 1]
        r_e = math.exp(-k_e * math.sqrt(dx * dx + dy * dy))
        arrival = 0.0
        if delivery:
            if landed[i] and not new[i]:
                total = 0.0  # on the ground: no cost, no reward
            else:
                total = w_f * r_f + w_e * r_e - penalty - (w_f + w_e)  # always < 0
                if new[i]:
                    arrival = prm[P.BONUS]
        else:
            total = r_f + r_e - penalty
            if done and landed[i]:
                arrival = prm[P.W_ARRIVAL]  # episodic term: mean over drones gives w·(1/N)Σ landed
        total += arrival
        out_terms[i, TERM_FLOCK] = r_f
        out_terms[i, TERM_ENDPOINT] = r_e
        out_terms[i, TERM_ARRIVAL] = arrival
        out_terms[i, TERM_TOTAL] = total
        team += total
    return penalty, team / n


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
    """Recompute guidance and observation of the flocks with ``which[b]`` set (after a reset)."""
    for b in range(pos.shape[0]):
        if which[b]:
            _refresh_one(
                prm, pos[b], vel[b], dest[b], landed[b], order[b], v[b], cnt[b],
                flock_all[b], flock_mates[b], scratch[0], scratch[1], obs[b],
            )  # fmt: skip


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
) -> None:
    """One step of B flocks (B, N, ...): control, dynamics, landing, reward, observation.

    ``v``/``cnt`` hold the guidance of the current state (it drives this step's control);
    the guidance of the new state goes to ``v_new``/``cnt_new`` (the caller swaps the two
    buffers, so nothing is copied). The pairwise pass over the new state serves the reward
    of this step and the control of the next, so it runs once per step.
    ``status[b] = (code, drone)`` flags a non-finite action or a diverged state; the caller
    raises.
    """
    n_max = prm[P.T_MAX]
    for b in range(pos.shape[0]):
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
        _refresh_one(
            prm, pos[b], vel[b], dest[b], landed[b], order[b], v_new[b], cnt_new[b],
            flock_all[b], flock_mates[b], scratch[0], scratch[1], obs[b],
        )  # fmt: skip
        terminated[b] = landed[b].all()
        truncated[b] = t[b] >= n_max  # docs/model.md §2.7; may coincide with terminated
        penalty[b], team[b] = rewards(
            prm, pos[b], dest[b], landed[b], new[b], flock_all[b], flock_mates[b], cnt_new[b],
            t[b], terminated[b] or truncated[b], terms[b],
        )  # fmt: skip
