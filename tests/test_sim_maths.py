"""The simulator's maths against hand-computed values (SPEC §2-4).

Scenes of two or three drones are posed with ``reset(options=...)`` so every number below can
be worked out on paper; the compiled kernels are also called directly where that isolates one
stage. The float32 pairwise flocking pass is accurate to ~1e-6 relative, hence rtol 1e-5 on
``r_f``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flockctl.config import Config
from flockctl.sim import FlockSim, SceneError, SimParams, SimulationDiverged, pairs
from flockctl.sim import kernels as K
from flockctl.sim import params as P
from flockctl.sim.scene import regions

RTOL_F32 = 1e-5  # the float32 pair pass of r_f
H_DEFAULT = math.hypot(100.0, 100.0)
LN20 = math.log(1.0 / 0.05)


# --------------------------------------------------------------------------------------------
# helpers


def make_cfg(
    n: int,
    env: dict[str, Any] | None = None,
    reward: dict[str, Any] | None = None,
    scenario: dict[str, Any] | None = None,
) -> Config:
    return Config.model_validate(
        {
            "env": {"n_drones": n, **(env or {})},
            "reward": reward or {},
            "scenario": scenario or {},
        }
    )


def make_sim(n: int, **sections: dict[str, Any]) -> FlockSim:
    cfg = make_cfg(n, **sections)
    return FlockSim(SimParams.from_config(cfg), batch=1, scenario=cfg.scenario)


def pose(sim: FlockSim, p: Any, g: Any, v: Any = None) -> None:
    p = np.asarray(p, dtype=float)
    v = np.zeros_like(p) if v is None else np.asarray(v, dtype=float)
    sim.reset(
        [np.random.default_rng(0)],
        options={"positions": p, "velocities": v, "destinations": np.asarray(g, dtype=float)},
    )


def zero_gains(sim: FlockSim) -> np.ndarray:
    return np.zeros((1, sim.n, 5))


def run_guidance(
    p: Any, v: Any, g: Any, landed: Any = None, r_p: float = 25.0
) -> tuple[np.ndarray, np.ndarray]:
    """The guidance kernel on one flock: (N, 5, 2) vectors and (N,) flockmate counts."""
    p = np.asarray(p, dtype=float)
    n = p.shape[0]
    v = np.asarray(v, dtype=float)
    g = np.asarray(g, dtype=float)
    landed = np.zeros(n, dtype=np.bool_) if landed is None else np.asarray(landed, np.bool_)
    out_v = np.full((n, 5, 2), np.nan)
    cnt = np.full(n, np.nan)
    rfm = np.full(n, np.nan)
    pairs.guidance(p, v, g, landed, r_p, 0.1, False, np.arange(n, dtype=np.int64), out_v, cnt, rfm)
    return out_v, cnt


def ref_guidance(
    p: np.ndarray, v: np.ndarray, g: np.ndarray, landed: np.ndarray, r_p: float
) -> tuple[np.ndarray, np.ndarray]:
    """Brute-force SPEC §2.2-2.3, written independently of the kernel."""
    n = p.shape[0]
    out = np.zeros((n, 5, 2))
    cnt = np.zeros(n)
    for i in range(n):
        mates = [
            j for j in range(n) if j != i and not landed[j] and np.linalg.norm(p[j] - p[i]) <= r_p
        ]
        to_goal = g[i] - p[i]
        dist = np.linalg.norm(to_goal)
        out[i, 0] = to_goal / dist if dist > 0 else 0.0
        if mates:
            for j in mates:
                away = p[i] - p[j]
                d2 = away @ away
                if d2 > 0:
                    out[i, 1] += away / d2
            out[i, 2] = v[mates].mean(axis=0) - v[i]
            out[i, 3] = np.vstack([p[mates], p[i : i + 1]]).mean(axis=0) - p[i]
        out[i, 4] = v[i]
        cnt[i] = len(mates)
    return out, cnt


# --------------------------------------------------------------------------------------------
# guidance (SPEC §2.2-2.3)


def test_guidance_two_mates_and_a_loner() -> None:
    p = [(0, 0), (3, 4), (40, 0)]
    v = [(1, 0), (0, 2), (-1, -1)]
    g = [(0, 50), (6, 8), (40, -30)]
    out, cnt = run_guidance(p, v, g)
    np.testing.assert_array_equal(cnt, [1, 1, 0])
    # V_E: unit vectors to the destinations
    np.testing.assert_allclose(out[:, 0], [(0, 1), (0.6, 0.8), (0, -1)], atol=1e-15)
    # V_S = (p_i - p_j) / d^2, magnitude 1/d = 0.2
    np.testing.assert_allclose(out[:, 1], [(-0.12, -0.16), (0.12, 0.16), (0, 0)], atol=1e-15)
    assert np.linalg.norm(out[0, 1]) == pytest.approx(1 / 5)
    # V_Al = mean of mates' velocities - own
    np.testing.assert_allclose(out[:, 2], [(-1, 2), (1, -2), (0, 0)], atol=1e-15)
    # V_C = mean over mates and self - own
    np.testing.assert_allclose(out[:, 3], [(1.5, 2), (-1.5, -2), (0, 0)], atol=1e-15)
    # V_d = v
    np.testing.assert_allclose(out[:, 4], v, atol=0)


def test_guidance_three_mutual_mates() -> None:
    p = [(0, 0), (4, 0), (0, 2)]
    v = [(0, 0), (2, 0), (0, 4)]
    g = [(50, 50)] * 3
    out, cnt = run_guidance(p, v, g)
    np.testing.assert_array_equal(cnt, [2, 2, 2])
    np.testing.assert_allclose(out[:, 1], [(-0.25, -0.5), (0.45, -0.1), (-0.2, 0.6)], atol=1e-15)
    np.testing.assert_allclose(out[:, 2], [(1, 2), (-2, 2), (1, -4)], atol=1e-15)
    np.testing.assert_allclose(
        out[:, 3], [(4 / 3, 2 / 3), (-8 / 3, 2 / 3), (4 / 3, -4 / 3)], atol=1e-14
    )


def test_guidance_zero_without_flockmates() -> None:
    p = [(0, 0), (30, 0), (0, 30)]
    v = [(1, 2), (3, 4), (5, 6)]
    out, cnt = run_guidance(p, v, [(10, 10)] * 3)
    np.testing.assert_array_equal(cnt, 0)
    np.testing.assert_array_equal(out[:, 1:4], 0.0)
    np.testing.assert_array_equal(out[:, 4], v)


def test_guidance_matches_brute_force_on_random_flocks() -> None:
    rng = np.random.default_rng(1)
    for n in (2, 5, 40):
        p = rng.uniform(0, 60, (n, 2))
        v = rng.uniform(-5, 5, (n, 2))
        g = rng.uniform(0, 60, (n, 2))
        landed = rng.random(n) < 0.2
        out, cnt = run_guidance(p, v, g, landed)
        ref, ref_cnt = ref_guidance(p, v, g, landed, 25.0)
        np.testing.assert_array_equal(cnt, ref_cnt)
        np.testing.assert_allclose(out, ref, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize(
    ("p1", "mates"),
    [
        ((15.0, 20.0), 1),  # d = 25 exactly
        ((15.0, 20.000001), 0),  # a hair beyond r_p
        ((25.0, 0.0), 1),  # d = 25 along the sweep axis
        ((25.000001, 0.0), 0),
        ((-25.0, 0.0), 1),  # other order along x
        ((0.0, -25.0), 1),
    ],
)
def test_perception_radius_boundary(p1: tuple[float, float], mates: int) -> None:
    out, cnt = run_guidance([(0, 0), p1], [(0, 0), (1, 1)], [(50, 50)] * 2)
    np.testing.assert_array_equal(cnt, [mates, mates])
    if mates:
        d = math.hypot(*p1)
        assert np.linalg.norm(out[0, 1]) == pytest.approx(1 / d)
    else:
        np.testing.assert_array_equal(out[:, 1:4], 0.0)


def test_perception_boundary_in_sim() -> None:
    sim = make_sim(3)
    pose(sim, [(10, 10), (25, 30), (10, 35.0001)], [(90, 90)] * 3)
    # d01 = 25 (mates), d02 = 25.0001 (not), d12 = hypot(15, 5) (mates)
    np.testing.assert_array_equal(sim.flockmates[0], [1, 2, 1])


def test_landed_drones_are_not_flockmates() -> None:
    p = [(0, 0), (1, 0), (2, 0)]
    v = [(1, 0), (7, 7), (0, 1)]
    out, cnt = run_guidance(p, v, [(50, 50)] * 3, landed=[False, True, False])
    # F_0 = {2}, F_1 = {0, 2} (its own flag does not matter), F_2 = {0}
    np.testing.assert_array_equal(cnt, [1, 2, 1])
    np.testing.assert_allclose(out[0, 1], (-0.5, 0))  # only drone 2: (p0 − p2)/d² at d = 2
    np.testing.assert_allclose(out[0, 2], (-1, 1))  # v_2 - v_0, drone 1 ignored
    np.testing.assert_allclose(out[0, 3], (1, 0))  # mean(p0, p2) - p0
    np.testing.assert_allclose(out[2, 2], (1, -1))


def test_landed_drone_leaves_the_flock_in_sim() -> None:
    sim = make_sim(3)
    # drone 0 starts on its destination: lands on the first step
    pose(sim, [(10, 10), (12, 10), (10, 13)], [(10, 10), (90, 90), (90, 10)])
    np.testing.assert_array_equal(sim.flockmates[0], [2, 2, 2])
    sim.step(zero_gains(sim))
    assert sim.landed[0].tolist() == [True, False, False]
    np.testing.assert_array_equal(sim.flockmates[0], [2, 1, 1])
    np.testing.assert_allclose(sim.guidance[0, 1, 1], (2, -3) / np.float64(13))
    # this step's control came from the pre-step state, where drone 0 was airborne
    np.testing.assert_array_equal(sim.flockmates_prev[0], [2, 2, 2])


def test_coincident_drones_are_finite_mates_without_separation() -> None:
    p = [(5, 5), (5, 5), (8, 9)]
    v = [(1, 0), (0, 1), (0, 0)]
    out, cnt = run_guidance(p, v, [(50, 50)] * 3)
    assert np.isfinite(out).all()
    np.testing.assert_array_equal(cnt, [2, 2, 2])
    np.testing.assert_allclose(out[0, 1], (-3 / 25, -4 / 25))  # only drone 2 separates
    np.testing.assert_allclose(out[1, 1], (-3 / 25, -4 / 25))
    np.testing.assert_allclose(out[2, 1], 2 * np.array([3, 4]) / 25)
    np.testing.assert_allclose(out[0, 3], (1, 4 / 3))

    out, cnt = run_guidance([(5, 5), (5, 5)], [(1, 0), (0, 1)], [(5, 5), (9, 9)])
    assert np.isfinite(out).all()
    np.testing.assert_array_equal(cnt, [1, 1])
    np.testing.assert_array_equal(out[:, 1], 0.0)
    np.testing.assert_array_equal(out[:, 3], 0.0)
    np.testing.assert_array_equal(out[0, 0], 0.0)  # at its destination: V_E = 0, no NaN


def test_coincident_drones_in_sim_stay_finite() -> None:
    sim = make_sim(2)
    pose(sim, [(20, 20), (20, 20)], [(80, 80), (80, 20)])
    sim.step(np.full((1, 2, 5), 20.0))
    assert np.isfinite(sim.positions).all() and np.isfinite(sim.obs).all()
    assert np.isfinite(sim.terms).all()


# --------------------------------------------------------------------------------------------
# control (SPEC §2.4)


def guidance_rows() -> np.ndarray:
    one = np.array([(1, 0), (0, 0.5), (-1, 1), (2, -1), (0.5, 0.5)], dtype=float)
    return np.stack([one, one])


def run_control(
    gains: Any, landed: Any = (False, False), a_max: float = math.inf, lo: Any = 0, hi: Any = 20
) -> tuple[np.ndarray, np.ndarray, int]:
    gains = np.asarray(gains, dtype=float)
    n = gains.shape[0]
    out_g = np.full((n, 5), np.nan)
    out_u = np.full((n, 2), np.nan)
    bad = K.control(
        gains,
        guidance_rows()[:n],
        np.asarray(landed, dtype=np.bool_),
        np.full(5, float(lo)) if np.isscalar(lo) else np.asarray(lo, float),
        np.full(5, float(hi)) if np.isscalar(hi) else np.asarray(hi, float),
        a_max,
        out_g,
        out_u,
    )
    return out_g, out_u, bad


def test_control_law() -> None:
    gains = [(1, 2, 3, 4, 5), (0, 0, 0, 0, 1)]
    out_g, u, bad = run_control(gains)
    assert bad == -1
    np.testing.assert_array_equal(out_g, gains)
    # 1·(1,0) + 2·(0,.5) + 3·(-1,1) + 4·(2,-1) - 5·(.5,.5)
    np.testing.assert_allclose(u[0], (3.5, -2.5), atol=1e-15)
    np.testing.assert_allclose(u[1], (-0.5, -0.5), atol=1e-15)


def test_control_gains_are_clipped() -> None:
    out_g, u, _ = run_control([(-5, 30, 3, 4, 5), (1, 2, 3, 4, 5)], lo=(1, 0, 0, 0, 0), hi=10)
    np.testing.assert_array_equal(out_g, [(1, 10, 3, 4, 5), (1, 2, 3, 4, 5)])
    np.testing.assert_allclose(u[0], (3.5, 1.5), atol=1e-15)  # K_s 10 instead of 2


def test_control_saturation_keeps_direction() -> None:
    _, u_free, _ = run_control([(1, 2, 3, 4, 5)] * 2)
    _, u_sat, _ = run_control([(1, 2, 3, 4, 5)] * 2, a_max=2.0)
    assert np.linalg.norm(u_sat[0]) == pytest.approx(2.0)
    np.testing.assert_allclose(u_sat[0], u_free[0] * 2.0 / np.linalg.norm(u_free[0]))
    _, u_loose, _ = run_control([(1, 2, 3, 4, 5)] * 2, a_max=100.0)
    np.testing.assert_array_equal(u_loose, u_free)  # below the limit: untouched


def test_control_landed_gets_zero() -> None:
    out_g, u, _ = run_control([(1, 2, 3, 4, 5)] * 2, landed=(True, False))
    np.testing.assert_array_equal(out_g[0], 0.0)
    np.testing.assert_array_equal(u[0], 0.0)
    np.testing.assert_allclose(u[1], (3.5, -2.5))


def test_control_reports_non_finite_gain() -> None:
    _, u, bad = run_control([(1, 2, 3, 4, 5), (1, np.nan, 3, 4, 5)])
    assert bad == 1
    assert np.isfinite(u).all()


def test_control_in_sim_with_and_without_a_max() -> None:
    p = [(10, 10), (13, 14)]
    g = [(10, 60), (13, 14 - 50)]
    v = [(1, 0), (0, 0)]
    expect_u0 = (
        5 * np.array([0, 1])
        + 2 * np.array([-3, -4]) / 25
        + 3 * (np.array([0, 0]) - [1, 0])
        + 4 * np.array([1.5, 2])
        - 1 * np.array([1, 0])
    )
    gains = np.array([[[5, 2, 3, 4, 1], [5, 2, 3, 4, 1]]], dtype=float)

    sim = make_sim(2, env={"a_max": None})
    pose(sim, p, g, v)
    sim.step(gains)
    np.testing.assert_allclose(sim.u[0, 0], expect_u0, atol=1e-12)
    np.testing.assert_array_equal(sim.gains[0], gains[0])

    sim = make_sim(2, env={"a_max": 3.0})
    pose(sim, p, g, v)
    sim.step(gains)
    np.testing.assert_allclose(sim.u[0, 0], expect_u0 * 3.0 / np.linalg.norm(expect_u0), atol=1e-12)


# --------------------------------------------------------------------------------------------
# dynamics (SPEC §2.5)


def run_integrate(
    pos: Any, vel: Any, dest: Any, u: Any, landed: Any = None, v_max: float = math.inf
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    pos = np.array(pos, dtype=float)
    vel = np.array(vel, dtype=float)
    n = pos.shape[0]
    landed = np.zeros(n, np.bool_) if landed is None else np.array(landed, np.bool_)
    new = np.ones(n, dtype=np.bool_)
    bad = K.integrate(
        pos, vel, np.array(dest, float), landed, np.array(u, float), 0.1, v_max, 2.0, new
    )
    return pos, vel, landed, new, bad


def test_integrate_semi_implicit_euler() -> None:
    pos, vel, landed, new, bad = run_integrate([(0, 0)], [(1, 2)], [(50, 50)], [(3, -4)])
    assert bad == -1
    np.testing.assert_allclose(vel[0], (1.3, 1.6))
    np.testing.assert_allclose(pos[0], (0.13, 0.16))  # uses the new velocity
    assert not landed[0] and not new[0]


def test_integrate_speed_limit() -> None:
    pos, vel, *_ = run_integrate([(0, 0)], [(1, 2)], [(50, 50)], [(3, -4)], v_max=1.0)
    v_free = np.array([1.3, 1.6])
    np.testing.assert_allclose(vel[0], v_free / np.linalg.norm(v_free))
    np.testing.assert_allclose(pos[0], 0.1 * v_free / np.linalg.norm(v_free))


def test_integrate_landing() -> None:
    # drone 0 ends 2 m from its destination (lands); drone 1 ends 2.01 m away (does not)
    pos, vel, landed, new, _ = run_integrate(
        [(0, 0), (0, 0)], [(10, 0), (10, 0)], [(3, 0), (3.01, 0)], [(0, 0), (0, 0)]
    )
    np.testing.assert_allclose(pos, [(1, 0), (1, 0)])
    assert landed.tolist() == [True, False] and new.tolist() == [True, False]
    np.testing.assert_array_equal(vel[0], 0.0)
    np.testing.assert_array_equal(vel[1], (10, 0))
    # a landed drone is frozen and no longer "new"
    pos2, vel2, landed2, new2, _ = run_integrate(
        pos, [(5, 5), (10, 0)], [(3, 0), (9, 9)], [(9, 9), (0, 0)], landed
    )
    np.testing.assert_array_equal(pos2[0], pos[0])
    np.testing.assert_array_equal(vel2[0], (5, 5))  # untouched: integrate skips it
    assert landed2[0] and not new2[0]


def test_step_dynamics_and_landing_in_sim() -> None:
    sim = make_sim(2, env={"v_max": None, "a_max": None})
    p = np.array([(10.0, 10.0), (50.0, 50.0)])
    v = np.array([(2.0, 0.0), (0.0, -1.0)])
    g = np.array([(10.0 + 2.2 + 1.5, 10.0), (50.0, 10.0)])
    pose(sim, p, g, v)
    guid = sim.guidance[0].copy()
    gains = np.array([[[1, 0, 0, 0, 0.5], [2, 0, 0, 0, 0]]], dtype=float)
    sim.step(gains)
    u = np.array([guid[0, 0] - 0.5 * v[0], 2 * guid[1, 0]])
    np.testing.assert_allclose(sim.u[0], u)
    v_new = v + 0.1 * u
    p_new = p + 0.1 * v_new
    np.testing.assert_allclose(sim.positions[0], p_new)
    # drone 0: v = 2 + 0.1·(1 − 1) = 2, p_x = 10.2, 3.5 m from its goal: airborne
    assert not sim.landed[0].any()
    np.testing.assert_allclose(sim.velocities[0], v_new)

    # fly drone 0 in: it lands where it is, velocity 0, and ignores later actions
    steps = 0
    while not sim.landed[0, 0]:
        sim.step(gains)
        steps += 1
        assert steps < 50
    assert np.linalg.norm(sim.positions[0, 0] - g[0]) <= 2.0
    np.testing.assert_array_equal(sim.velocities[0, 0], 0.0)
    frozen = sim.positions[0, 0].copy()
    for _ in range(3):
        sim.step(np.full((1, 2, 5), 20.0))
        np.testing.assert_array_equal(sim.positions[0, 0], frozen)
        np.testing.assert_array_equal(sim.velocities[0, 0], 0.0)
        np.testing.assert_array_equal(sim.gains[0, 0], 0.0)
        np.testing.assert_array_equal(sim.u[0, 0], 0.0)
        assert sim.landed[0, 0]


def test_update_reads_pre_step_state_only() -> None:
    """Drone order does not matter: swapping the drones swaps the result exactly."""
    p = np.array([(10.0, 10.0), (14.0, 13.0), (11.0, 18.0)])
    v = np.array([(1.0, 0.0), (0.0, 2.0), (-1.0, 0.5)])
    g = np.array([(90.0, 90.0), (10.0, 90.0), (90.0, 10.0)])
    gains = np.array([[[3, 10, 2, 1, 0.5], [1, 2, 3, 4, 5], [5, 4, 3, 2, 1]]], dtype=float)
    perm = [2, 0, 1]
    a, b = make_sim(3), make_sim(3)
    pose(a, p, g, v)
    pose(b, p[perm], g[perm], v[perm])
    for _ in range(5):
        a.step(gains)
        b.step(gains[:, perm])
        np.testing.assert_allclose(b.positions[0], a.positions[0][perm], rtol=0, atol=1e-12)
        np.testing.assert_allclose(b.velocities[0], a.velocities[0][perm], rtol=0, atol=1e-12)


# --------------------------------------------------------------------------------------------
# reward (SPEC §3)


def test_reward_constants() -> None:
    sim = make_sim(3)
    h = H_DEFAULT
    assert sim.params.h == pytest.approx(h)
    assert sim.params.k_f == pytest.approx(LN20 / (0.2 * h), rel=1e-12)
    assert sim.params.k_e == pytest.approx(LN20 / (0.6 * h), rel=1e-12)
    assert sim.params.k_p == pytest.approx(math.log(2 / 0.01) / 800, rel=1e-12)
    # numerically: the corrected constants are positive
    assert sim.params.k_f == pytest.approx(0.10591513, rel=1e-7)
    assert sim.params.k_e == pytest.approx(0.0353052, rel=1e-5)
    assert sim.params.k_p == pytest.approx(0.00662290, rel=1e-5)

    sim = make_sim(3, env={"width": 60, "height": 80, "t_max": 50}, reward={"r_t": 0.1, "a": 0.5})
    assert sim.params.h == pytest.approx(100.0)
    assert sim.params.k_f == pytest.approx(math.log(10) / 20)
    assert sim.params.k_e == pytest.approx(math.log(10) / 60)
    assert sim.params.k_p == pytest.approx(math.log(4) / 50)

    sim = make_sim(3, reward={"k_f": 0.3, "k_e": 0.02})
    assert (sim.params.k_f, sim.params.k_e) == (0.3, 0.02)


REWARD_P = np.array([(10.0, 10.0), (20.0, 10.0), (10.0, 50.0)])
REWARD_G = np.array([(90.0, 90.0), (10.0, 90.0), (90.0, 10.0)])


def hand_terms(
    p: np.ndarray, g: np.ndarray, k_f: float, k_e: float
) -> tuple[np.ndarray, np.ndarray]:
    n = p.shape[0]
    d = np.linalg.norm(p[:, None] - p[None], axis=-1)
    e = np.exp(-k_f * d)
    r_f = (e.sum(axis=1) - 1.0) / (n - 1) if n > 1 else np.zeros(n)
    r_e = np.exp(-k_e * np.linalg.norm(p - g, axis=1))
    return r_f, r_e


def test_paper_reward_by_hand() -> None:
    sim = make_sim(3, reward={"preset": "paper"})
    pose(sim, REWARD_P, REWARD_G)
    sim.step(zero_gains(sim))  # nobody moves
    np.testing.assert_array_equal(sim.positions[0], REWARD_P)
    k_f, k_e = LN20 / (0.2 * H_DEFAULT), LN20 / (0.6 * H_DEFAULT)
    d12 = math.hypot(10, 40)
    r_f = np.array(
        [
            (math.exp(-k_f * 10) + math.exp(-k_f * 40)) / 2,
            (math.exp(-k_f * 10) + math.exp(-k_f * d12)) / 2,
            (math.exp(-k_f * 40) + math.exp(-k_f * d12)) / 2,
        ]
    )
    r_e = np.exp(-k_e * np.array([math.hypot(80, 80), math.hypot(10, 80), math.hypot(80, 40)]))
    pen = 0.01 * math.exp(math.log(200) / 800 * 1)
    assert sim.penalty[0] == pytest.approx(pen, rel=1e-12)
    assert pen == pytest.approx(0.0100664, rel=1e-5)
    terms = sim.terms[0]
    np.testing.assert_allclose(terms[:, K.TERM_FLOCK], r_f, rtol=RTOL_F32)
    np.testing.assert_allclose(terms[:, K.TERM_ENDPOINT], r_e, rtol=1e-12)
    np.testing.assert_array_equal(terms[:, K.TERM_ARRIVAL], 0.0)
    np.testing.assert_allclose(terms[:, K.TERM_TOTAL], r_f + r_e - pen, rtol=RTOL_F32)
    assert sim.reward[0] == pytest.approx(np.mean(r_f + r_e - pen), rel=RTOL_F32)
    assert sim.reward[0] == pytest.approx(terms[:, K.TERM_TOTAL].mean(), rel=1e-12)


def test_penalty_schedule_reaches_two_at_t_max() -> None:
    sim = make_sim(2, env={"t_max": 7}, reward={"a": 0.05})
    pose(sim, [(10, 10), (20, 20)], [(90, 90), (90, 10)])
    k_p = math.log(2 / 0.05) / 7
    for t in range(1, 8):
        sim.step(zero_gains(sim))
        assert sim.t[0] == t
        assert sim.penalty[0] == pytest.approx(0.05 * math.exp(k_p * t), rel=1e-12)
    assert sim.penalty[0] == pytest.approx(2.0, rel=1e-12)


def test_single_drone_has_no_flocking_reward() -> None:
    sim = make_sim(1, reward={"preset": "paper"})
    pose(sim, [(10, 10)], [(90, 90)])
    sim.step(zero_gains(sim))
    assert sim.terms[0, 0, K.TERM_FLOCK] == 0.0
    r_e = math.exp(-LN20 / (0.6 * H_DEFAULT) * math.hypot(80, 80))
    assert sim.terms[0, 0, K.TERM_TOTAL] == pytest.approx(r_e - sim.penalty[0], rel=1e-12)


def test_paper_episodic_arrival_only_on_last_step() -> None:
    sim = make_sim(3, env={"t_max": 3}, reward={"preset": "paper", "w_arrival": 0.7})
    g = REWARD_G.copy()
    g[0] = REWARD_P[0]  # drone 0 lands on step 1
    pose(sim, REWARD_P, g)
    k_f, k_e = LN20 / (0.2 * H_DEFAULT), LN20 / (0.6 * H_DEFAULT)
    r_f, r_e = hand_terms(REWARD_P, g, k_f, k_e)
    assert r_e[0] == 1.0
    for t in (1, 2, 3):
        sim.step(zero_gains(sim))
        assert sim.landed[0].tolist() == [True, False, False]
        pen = 0.01 * math.exp(math.log(200) / 3 * t)
        last = t == 3
        assert bool(sim.truncated[0]) is last and not sim.terminated[0]
        arrival = np.array([0.7, 0, 0]) if last else np.zeros(3)
        terms = sim.terms[0]
        np.testing.assert_array_equal(terms[:, K.TERM_ARRIVAL], arrival)
        # every drone, landed or not, earns r_f + r_e − r_p
        np.testing.assert_allclose(terms[:, K.TERM_FLOCK], r_f, rtol=RTOL_F32)
        np.testing.assert_allclose(terms[:, K.TERM_ENDPOINT], r_e, rtol=1e-12)
        total = r_f + r_e - pen + arrival
        # atol: near t_max the total crosses 0, where the float32 r_f error is absolute
        np.testing.assert_allclose(terms[:, K.TERM_TOTAL], total, rtol=RTOL_F32, atol=1e-6)
        # team: mean of totals = mean(r) + w·(1/N)·Σ landed on the last step
        assert sim.reward[0] == pytest.approx(
            np.mean(r_f + r_e - pen) + (0.7 / 3 if last else 0.0), rel=RTOL_F32
        )


def test_paper_episodic_arrival_on_termination() -> None:
    sim = make_sim(2, reward={"preset": "paper", "w_arrival": 0.7})
    p = [(10, 10), (60, 60)]
    pose(sim, p, p)
    sim.step(zero_gains(sim))
    assert sim.terminated[0] and not sim.truncated[0]
    np.testing.assert_array_equal(sim.terms[0, :, K.TERM_ARRIVAL], [0.7, 0.7])


def test_delivery_reward_by_hand() -> None:
    w_f, w_e, bonus = 0.5, 2.0, 3.0
    sim = make_sim(3, reward={"flock_weight": w_f, "endpoint_weight": w_e, "landing_bonus": bonus})
    assert sim.params.reward.preset == "delivery"  # the default
    g = REWARD_G.copy()
    g[0] = REWARD_P[0] + (1.0, 1.0)  # within 2 m: drone 0 lands on step 1
    pose(sim, REWARD_P, g)
    k_f, k_e = LN20 / (0.2 * H_DEFAULT), LN20 / (0.6 * H_DEFAULT)
    r_f, r_e = hand_terms(REWARD_P, g, k_f, k_e)
    for t in (1, 2, 3):
        sim.step(zero_gains(sim))
        pen = 0.01 * math.exp(math.log(200) / 800 * t)
        cost = w_f * r_f + w_e * r_e - pen - (w_f + w_e)
        assert (cost < 0).all()
        terms = sim.terms[0]
        if t == 1:
            arrival = np.array([bonus, 0, 0])
            total = cost + arrival  # the landing step pays its cost and earns the bonus
        else:
            arrival = np.zeros(3)
            total = np.array([0.0, cost[1], cost[2]])  # on the ground: exactly 0
            assert terms[0, K.TERM_TOTAL] == 0.0
        np.testing.assert_array_equal(terms[:, K.TERM_ARRIVAL], arrival)
        np.testing.assert_allclose(terms[:, K.TERM_TOTAL], total, rtol=RTOL_F32, atol=1e-12)
        assert sim.reward[0] == pytest.approx(total.mean(), rel=RTOL_F32)
        assert not sim.terminated[0] and not sim.truncated[0]


def test_delivery_has_no_end_of_episode_term() -> None:
    sim = make_sim(2, env={"t_max": 2})
    pose(sim, [(10, 10), (60, 60)], [(10, 11), (90, 10)])
    sim.step(zero_gains(sim))
    np.testing.assert_array_equal(sim.terms[0, :, K.TERM_ARRIVAL], [10.0, 0.0])
    sim.step(zero_gains(sim))
    assert sim.truncated[0]
    np.testing.assert_array_equal(sim.terms[0, :, K.TERM_ARRIVAL], 0.0)
    assert sim.terms[0, 0, K.TERM_TOTAL] == 0.0


def test_flock_norm_flockmates() -> None:
    p = np.array([(10.0, 10.0), (20.0, 10.0), (10.0, 50.0)])  # 0-1 mates, 2 alone
    k_f = LN20 / (0.2 * H_DEFAULT)
    sim = make_sim(3, reward={"preset": "paper", "flock_norm": "flockmates"})
    pose(sim, p, REWARD_G)
    sim.step(zero_gains(sim))
    np.testing.assert_array_equal(sim.flockmates[0], [1, 1, 0])
    e = math.exp(-k_f * 10)
    np.testing.assert_allclose(sim.terms[0, :, K.TERM_FLOCK], [e, e, 0.0], rtol=1e-12)

    # three mutual mates: mean over the two mates each
    p3 = np.array([(10.0, 10.0), (20.0, 10.0), (10.0, 25.0)])
    pose(sim, p3, REWARD_G)
    sim.step(zero_gains(sim))
    d = np.linalg.norm(p3[:, None] - p3[None], axis=-1)
    expect = (np.exp(-k_f * d).sum(axis=1) - 1) / 2
    np.testing.assert_allclose(sim.terms[0, :, K.TERM_FLOCK], expect, rtol=1e-12)


def test_flock_sums_all_matches_float64() -> None:
    rng = np.random.default_rng(3)
    for n in (2, 3, 17, 200):
        p = rng.uniform(0, 100, (n, 2))
        out = np.full(n, np.nan)
        pairs.flock_sums_all(p[:, 0].astype(np.float32), p[:, 1].astype(np.float32), 0.1, out)
        d = np.linalg.norm(p[:, None] - p[None], axis=-1)
        ref = np.exp(-0.1 * d).sum(axis=1) - 1.0
        np.testing.assert_allclose(out, ref, rtol=RTOL_F32, atol=1e-6)


def test_exp32_relative_error() -> None:
    """Documented in ``pairs.exp32``: relative error < 6e-6 on [-20, 0], absolute < 4e-6."""
    xs = np.linspace(-20.0, 0.0, 20001).astype(np.float32)
    got = np.array([pairs.exp32(x) for x in xs])
    ref = np.array([math.exp(float(x)) for x in xs])
    rel = np.abs(got / ref - 1.0)
    assert rel.max() < 6e-6, f"max relative error {rel.max():.3g} at x = {xs[rel.argmax()]}"
    assert np.abs(got - ref).max() < 4e-6


def test_exp32_float64_argument_and_tail() -> None:
    xs = np.linspace(-20.0, 0.0, 2001)
    got = np.array([pairs.exp32(float(x)) for x in xs])
    ref = np.array([math.exp(x) for x in xs])
    assert np.max(np.abs(got / ref - 1.0)) < 1e-6
    assert pairs.exp32(np.float32(0.0)) == 1.0
    tail = np.linspace(-200.0, -20.0, 1001).astype(np.float32)
    got = np.array([pairs.exp32(x) for x in tail])
    ref = np.array([math.exp(float(x)) for x in tail])
    assert np.max(np.abs(got - ref)) < 1e-9
    assert (got >= 0).all()


# --------------------------------------------------------------------------------------------
# termination (SPEC §2.7)


def test_terminated_when_all_landed() -> None:
    sim = make_sim(2)
    pose(sim, [(10, 10), (60, 60)], [(10, 10), (90, 10)])
    sim.step(zero_gains(sim))
    assert not sim.terminated[0] and not sim.truncated[0]
    sim.reset(
        [np.random.default_rng(0)],
        options={"positions": [(10, 10), (60, 60)], "destinations": [(10, 10), (61, 60)]},
    )
    sim.step(zero_gains(sim))
    assert sim.terminated[0] and not sim.truncated[0]


def test_truncated_exactly_at_t_max() -> None:
    sim = make_sim(2, env={"t_max": 5})
    pose(sim, [(10, 10), (60, 60)], [(90, 90), (90, 10)])
    for t in range(1, 6):
        sim.step(zero_gains(sim))
        assert sim.t[0] == t
        assert bool(sim.truncated[0]) is (t == 5)
        assert not sim.terminated[0]


# --------------------------------------------------------------------------------------------
# observation (SPEC §4.1)

OBS_P = np.array([(0.0, 0.0), (3.0, 4.0), (40.0, 0.0)])
OBS_V = np.array([(1.0, 0.0), (0.0, 2.0), (-1.0, -1.0)])
OBS_G = np.array([(0.0, 50.0), (6.0, 8.0), (40.0, -30.0)])


def hand_obs_rows() -> np.ndarray:
    """(N, 5, 2) guidance of the OBS scene (test_guidance_two_mates_and_a_loner)."""
    return np.array(
        [
            [(0, 1), (-0.12, -0.16), (-1, 2), (1.5, 2), (1, 0)],
            [(0.6, 0.8), (0.12, 0.16), (1, -2), (-1.5, -2), (0, 2)],
            [(0, -1), (0, 0), (0, 0), (0, 0), (-1, -1)],
        ]
    )


def test_observation_raw_layout() -> None:
    sim = make_sim(3, env={"obs": {"normalize": False}})
    pose(sim, OBS_P, OBS_G, OBS_V)
    gv = hand_obs_rows()
    cnt = [1, 1, 0]
    # [V_Ex V_Sx V_Alx V_Cx v_x p_x g_x, V_Ey V_Sy V_Aly V_Cy v_y p_y g_y, |F_i|]
    rows = []
    for i in range(3):
        x = [*gv[i, :4, 0], OBS_V[i, 0], OBS_P[i, 0], OBS_G[i, 0]]
        y = [*gv[i, :4, 1], OBS_V[i, 1], OBS_P[i, 1], OBS_G[i, 1]]
        rows.append([*x, *y, cnt[i]])
    expect = np.array(rows)
    assert sim.obs.shape == (1, 3, 15) and sim.obs.dtype == np.float32
    np.testing.assert_allclose(sim.obs[0], expect, rtol=1e-6, atol=1e-7)


def test_observation_normalised_scales() -> None:
    w, h_map, v_max, r_p = 100.0, 50.0, 5.0, 25.0
    sim = make_sim(3, env={"width": w, "height": h_map, "v_max": v_max, "margin": 2})
    pose(sim, OBS_P, OBS_G, OBS_V)
    gv = hand_obs_rows()
    cnt = np.array([1, 1, 0]) / 2  # by N − 1
    scale = np.array([1, 1, 1 / v_max, 1 / r_p, 1 / v_max])
    rows = []
    for i in range(3):
        x = [*(gv[i, :, 0] * scale), OBS_P[i, 0] / w, OBS_G[i, 0] / w]
        y = [*(gv[i, :, 1] * scale), OBS_P[i, 1] / h_map, OBS_G[i, 1] / h_map]
        rows.append(x + y + [cnt[i]])
    np.testing.assert_allclose(sim.obs[0], np.array(rows), rtol=1e-6, atol=1e-7)


def test_observation_velocity_scale_without_speed_limit() -> None:
    sim = make_sim(3, env={"v_max": None})
    pose(sim, OBS_P, OBS_G, OBS_V)
    np.testing.assert_allclose(sim.obs[0, :, 4], OBS_V[:, 0] / 10.0, rtol=1e-6)
    np.testing.assert_allclose(sim.obs[0, :, 2], hand_obs_rows()[:, 2, 0] / 10.0, rtol=1e-6)


@pytest.mark.parametrize("normalize", [False, True])
def test_observation_relative_frame(normalize: bool) -> None:
    w, h_map = 100.0, 50.0
    sim = make_sim(
        3,
        env={
            "width": w,
            "height": h_map,
            "margin": 2,
            "obs": {"normalize": normalize, "frame": "relative"},
        },
    )
    pose(sim, OBS_P, OBS_G, OBS_V)
    assert sim.obs.shape == (1, 3, 13)
    gv = hand_obs_rows()
    s = np.array([1, 1, 0.1, 1 / 25, 0.1]) if normalize else np.ones(5)
    s_h = 1 / math.hypot(w, h_map) if normalize else 1.0
    cnt = np.array([1, 1, 0]) * (0.5 if normalize else 1.0)
    rel = OBS_G - OBS_P
    expect = np.array(
        [
            [*(gv[i, :, 0] * s), rel[i, 0] * s_h, *(gv[i, :, 1] * s), rel[i, 1] * s_h, cnt[i]]
            for i in range(3)
        ]
    )
    np.testing.assert_allclose(sim.obs[0], expect, rtol=1e-6, atol=1e-7)


def test_observe_kernel_matches_sim() -> None:
    sim = make_sim(3, env={"obs": {"normalize": False}})
    pose(sim, OBS_P, OBS_G, OBS_V)
    prm = sim.params.pack()
    assert prm[P.NORMALIZE] == 0.0
    out = np.zeros((3, 15), dtype=np.float32)
    K.observe(prm, OBS_P, OBS_V, OBS_G, hand_obs_rows(), np.array([1.0, 1.0, 0.0]), out)
    np.testing.assert_allclose(out, sim.obs[0], rtol=1e-6, atol=1e-7)


# --------------------------------------------------------------------------------------------
# divergence


def test_divergence_raises_with_step_and_drone() -> None:
    sim = make_sim(3, env={"v_max": None, "a_max": None, "dt": 1.0})
    pose(sim, [(10, 10), (50, 50), (90, 10)], [(90, 90)] * 3, [(0, 0), (1, 0), (0, 0)])
    gains = np.zeros((1, 3, 5))
    gains[..., 4] = 20.0  # v ← v − 20·v·1 = −19 v: grows without bound
    # the step at which |p| or |v| of drone 1 first exceeds the kernel's limit
    p, v, expect = 50.0, 1.0, 0
    while max(abs(p), abs(v)) < K.EXPLODE:
        v *= -19.0
        p += v
        expect += 1
    with pytest.raises(SimulationDiverged) as err:
        for _ in range(100):
            sim.step(gains)
    msg = str(err.value)
    assert f"step {expect}," in msg
    assert "drone 1" in msg
    assert "gain × dt" in msg


def test_divergence_with_huge_cohesion() -> None:
    sim = make_sim(
        2,
        env={
            "v_max": None,
            "a_max": None,
            "perception_radius": 1e15,
            "action": {"high": [20, 20, 20, 1e6, 20]},
        },
    )
    pose(sim, [(10, 10), (20, 10)], [(90, 90), (90, 10)])
    gains = np.array([[[0, 0, 0, 1e6, 0]] * 2])
    with pytest.raises(SimulationDiverged, match=r"step \d+, flock 0, drone [01].*gain × dt"):
        for _ in range(100):
            sim.step(gains)


def test_nan_gain_raises_naming_the_drone() -> None:
    sim = make_sim(3)
    pose(sim, [(10, 10), (50, 50), (90, 10)], [(90, 90)] * 3)
    gains = np.ones((1, 3, 5))
    gains[0, 2, 1] = np.nan
    with pytest.raises(SimulationDiverged, match=r"non-finite gains at step 1, flock 0, drone 2"):
        sim.step(gains)


# --------------------------------------------------------------------------------------------
# property: under delivery, flying costs and the ground is free (SPEC §3.2)

_SIMS: dict[int, FlockSim] = {}


@st.composite
def delivery_scene(draw: st.DrawFn) -> tuple[np.ndarray, ...]:
    n = draw(st.integers(2, 6))
    coord = st.floats(0.0, 100.0, allow_nan=False)
    speed = st.floats(-10.0, 10.0, allow_nan=False)
    p = np.array(draw(st.lists(st.tuples(coord, coord), min_size=n, max_size=n)))
    v = np.array(draw(st.lists(st.tuples(speed, speed), min_size=n, max_size=n)))
    near = st.tuples(st.floats(-3.0, 3.0), st.floats(-3.0, 3.0))
    g = np.array(
        [
            p[i] + draw(near) if draw(st.booleans()) else draw(st.tuples(coord, coord))
            for i in range(n)
        ]
    )
    gain = st.floats(0.0, 20.0, allow_nan=False)
    k = np.array(draw(st.lists(st.tuples(*[gain] * 5), min_size=n, max_size=n)))
    return p, v, g, k


@settings(max_examples=60, deadline=None)
@given(delivery_scene())
def test_delivery_airborne_costs_landed_free(scene: tuple[np.ndarray, ...]) -> None:
    p, v, g, k = scene
    n = p.shape[0]
    if n not in _SIMS:
        _SIMS[n] = make_sim(n, env={"t_max": 1000})
    sim = _SIMS[n]
    pose(sim, p, g, v)
    bonus = sim.params.reward.landing_bonus
    for _ in range(6):
        before = sim.landed[0].copy()
        sim.step(k[None])
        terms = sim.terms[0]
        new = sim.landed[0] & ~before
        for i in range(n):
            total = terms[i, K.TERM_TOTAL]
            if before[i]:
                assert total == 0.0
                assert terms[i, K.TERM_ARRIVAL] == 0.0
            elif new[i]:
                assert terms[i, K.TERM_ARRIVAL] == bonus
                assert total - bonus < 0.0
            else:
                assert terms[i, K.TERM_ARRIVAL] == 0.0
                assert total < 0.0
        if sim.terminated[0]:
            break


# --------------------------------------------------------------------------------------------
# reset (SPEC §2.6)


def pairwise_min(x: np.ndarray) -> float:
    d = np.linalg.norm(x[:, None] - x[None], axis=-1)
    return float(d[np.triu_indices(len(x), 1)].min())


@pytest.mark.parametrize(
    ("n", "env"),
    [
        (9, {}),
        (60, {"min_separation": 6.0}),
        (5, {"width": 200, "height": 40, "margin": 10, "min_trip": 0.4}),
    ],
)
def test_reset_constraints(n: int, env: dict[str, Any]) -> None:
    sim = make_sim(n, env=env)
    e = sim.params.env
    for seed in range(10):
        sim.reset([np.random.default_rng(seed)])
        p, g = sim.positions[0], sim.destinations[0]
        assert pairwise_min(p) >= e.min_separation
        assert pairwise_min(g) >= e.min_separation
        assert (np.linalg.norm(g - p, axis=1) >= e.min_trip * sim.params.h).all()
        np.testing.assert_array_equal(sim.velocities[0], 0.0)
        assert not sim.landed[0].any() and sim.t[0] == 0
        for pts in (p, g):
            assert (pts[:, 0] >= e.margin).all() and (pts[:, 0] <= e.width - e.margin).all()
            assert (pts[:, 1] >= e.margin).all() and (pts[:, 1] <= e.height - e.margin).all()


def test_reset_is_reproducible() -> None:
    a, b = make_sim(9), make_sim(9)
    a.reset([np.random.default_rng(42)])
    b.reset([np.random.default_rng(42)])
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.destinations, b.destinations)
    b.reset([np.random.default_rng(43)])
    assert not np.array_equal(a.positions, b.positions)


@pytest.mark.parametrize("name", ["crossing", "corridor"])
def test_scenario_regions(name: str) -> None:
    cfg = make_cfg(9, scenario={"name": name})
    sim = FlockSim(SimParams.from_config(cfg), scenario=cfg.scenario)
    start, dest = regions(cfg.env, cfg.scenario)
    for seed in range(5):
        sim.reset([np.random.default_rng(seed)])
        p, g = sim.positions[0], sim.destinations[0]
        assert ((p >= start[:, 0]) & (p <= start[:, 1])).all()
        assert ((g >= dest[:, 0]) & (g <= dest[:, 1])).all()
        assert pairwise_min(p) >= 2.0 and pairwise_min(g) >= 2.0
    # the regions are what the scenario says (spread 0.15 of the 90 m sampling area)
    side = 0.15 * 90
    if name == "corridor":
        assert (p[:, 0] <= 5 + side).all() and (g[:, 0] >= 95 - side).all()
        assert (np.abs(p[:, 1] - 50) <= side / 2).all()
    else:
        assert (p[0::2, 0] <= 5 + side).all() and (g[0::2, 0] >= 95 - side).all()
        assert (p[1::2, 1] <= 5 + side).all() and (g[1::2, 1] >= 95 - side).all()


def test_infeasible_scene_raises() -> None:
    sim = make_sim(500, env={"min_separation": 50})
    with pytest.raises(SceneError, match="could not place"):
        sim.reset([np.random.default_rng(0)])


@pytest.mark.parametrize(
    "options",
    [
        {"positions": np.zeros((4, 2))},
        {"destinations": np.zeros((3, 3))},
        {"velocities": [(0, 0), (np.nan, 0), (0, 0)]},
        {"positions": [(0, 0), (1, np.inf), (2, 2)]},
        {"landed": [True, False, False]},
    ],
)
def test_malformed_options_raise(options: dict[str, Any]) -> None:
    sim = make_sim(3)
    with pytest.raises(SceneError):
        sim.reset([np.random.default_rng(0)], options=options)


def test_partial_options_sample_the_rest() -> None:
    sim = make_sim(3)
    p = np.array([(10.0, 10.0), (50.0, 50.0), (90.0, 90.0)])
    sim.reset([np.random.default_rng(0)], options={"positions": p})
    np.testing.assert_array_equal(sim.positions[0], p)
    g = sim.destinations[0]
    assert (np.linalg.norm(g - p, axis=1) >= 0.3 * H_DEFAULT).all()
    np.testing.assert_array_equal(sim.velocities[0], 0.0)
