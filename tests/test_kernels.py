"""Tests of flockctl/sim/kernels.py: control, integrate and the fused step.

The control law with clipping, saturation, landed drones and non-finite gains; semi-implicit
Euler dynamics with the speed limit and landing; the update reading only the pre-step state;
termination and truncation; the divergence errors ``FlockSim.step`` raises from the kernel's
status. The kernels are called directly where that isolates one stage, and through
``FlockSim`` otherwise.
"""

from __future__ import annotations

import math
from typing import Any

import numba as nb
import numpy as np
import pytest
from reference import make_cfg, make_sim, pose, zero_gains

from flockctl.sim import FlockSim, SimParams, SimulationDiverged
from flockctl.sim import kernels as K

# --------------------------------------------------------------------------------------------
# control (docs/model.md §2.4)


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
        np.zeros((n, 4)),  # no obstacles: no avoidance field
        4.0,
        False,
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
# dynamics (docs/model.md §2.5)


def run_integrate(
    pos: Any, vel: Any, dest: Any, u: Any, landed: Any = None, v_max: float = math.inf
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    pos = np.array(pos, dtype=float)
    vel = np.array(vel, dtype=float)
    n = pos.shape[0]
    landed = np.zeros(n, np.bool_) if landed is None else np.array(landed, np.bool_)
    new = np.ones(n, dtype=np.bool_)
    bad = K.integrate(
        pos,
        vel,
        np.array(dest, float),
        landed,
        np.array(u, float),
        0.1,
        v_max,
        2.0,
        new,
        0.0,
        0.0,
        False,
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
# termination (docs/model.md §2.7)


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


def test_every_caller_compiles_the_same_step() -> None:
    """Constant gains (a read-only broadcast), a C array and float32 actions all reach the
    kernel in one layout: a second signature would compile the fused step again."""
    sim = make_sim(3)
    pose(sim, [(10, 10), (50, 50), (90, 10)], [(90, 90)] * 3)
    sim.step(np.broadcast_to(np.ones(5), (1, 3, 5)))
    sim.step(np.ones((1, 3, 5)))
    sim.step(np.ones((1, 3, 5), dtype=np.float32))
    sim.step(np.ones((1, 5, 3)).transpose(0, 2, 1))
    assert len(K.step_batch.signatures) == 1
    sim = FlockSim(SimParams.from_config(make_cfg(9)), batch=64)  # the refresh over flocks
    sim.reset([np.random.default_rng(k) for k in range(64)])
    for kernel in (K._refresh_alone, K._refresh_split):  # called from several kernels
        try:
            cached = kernel._cache._cache_file._load_index()  # numba internals
        except AttributeError:
            continue
        assert len(cached) == 1, [key[0] for key in cached]


@nb.njit(inline="always", cache=True)
def _bump_indexed(b: int, group: Any) -> None:
    group[0][b] += 1.0
    t = group[1]
    t[b] += 1


@nb.njit(inline="always", cache=True)
def _bump_unpacked(b: int, group: Any) -> None:
    x, t = group
    x[b] += 1.0
    t[b] += 1


@nb.njit(parallel=True, cache=True)
def _bump_all(group: Any, unpacked: bool) -> None:
    for b in nb.prange(group[0].shape[0]):
        if unpacked:
            _bump_unpacked(b, group)
        else:
            _bump_indexed(b, group)


@pytest.mark.parametrize(
    "unpacked",
    [
        False,
        pytest.param(
            True,
            marks=pytest.mark.xfail(
                strict=False, reason="numba 0.68 drops an unpacked tuple's writes under prange"
            ),
        ),
    ],
)
def test_a_tuple_of_arrays_is_written_through_in_a_parallel_kernel(unpacked: bool) -> None:
    """The kernels pass their arrays in tuples read by constant index (kernels.py, "the
    argument groups"): the writes land. Unpacked, they do not on numba 0.68."""
    group = (np.zeros(8), np.zeros(8, dtype=np.int64))
    _bump_all(group, unpacked)
    np.testing.assert_array_equal(group[0], 1.0)
    np.testing.assert_array_equal(group[1], 1)


def test_the_kernels_compile_ahead_in_two_processes() -> None:
    """``python -m flockctl.warm`` leaves the fused step in the cache (here it was
    already: the run is two processes loading it), and refuses a part it does not know."""
    from flockctl import warm
    from flockctl.sim.core import compiled

    assert warm.warm(quiet=True) == [0, 0]
    assert compiled()
    with pytest.raises(SystemExit, match=r"usage: python -m flockctl\.warm"):
        warm.main(["bogus"])


def test_cache_is_dropped_when_an_inlined_source_changes(tmp_path, monkeypatch):
    """numba keys a cached kernel on its own file only; ``sim.freshness`` keys the whole cache
    on every file the kernels are compiled from, so an edit to an inlined stage (here: a stored
    hash that no longer matches) deletes the cached kernels of those files, and only those."""
    from flockctl.sim import freshness

    monkeypatch.setattr(nb.config, "CACHE_DIR", str(tmp_path))
    folder = freshness.cache_dir(freshness.sources()[0].parent)
    assert folder.parent == tmp_path and folder.name.startswith("sim_")
    assert freshness.invalidate_stale() is False  # nothing cached yet: the hash is stored
    stamp = folder / freshness.STAMP
    assert stamp.read_text().strip() == freshness.digest(freshness.sources())

    cached = folder / "stages.guidance-1.py311.nbi"
    other = folder / "core.helper-1.py311.nbi"  # not compiled from a hashed source: kept
    for path in (cached, other):
        path.write_bytes(b"machine code")
    assert freshness.invalidate_stale() is False and cached.exists()  # sources unchanged

    stamp.write_text("the hash of yesterday's stages.py\n")
    assert freshness.invalidate_stale() is True
    assert not cached.exists() and other.exists()
    assert stamp.read_text().strip() == freshness.digest(freshness.sources())


def test_source_hash_covers_the_inlined_modules():
    from flockctl.sim import freshness

    names = {(p.parent.name, p.name) for p in freshness.sources()}
    for name in ("kernels.py", "stages.py", "pairs.py", "cells.py", "world.py", "params.py"):
        assert ("sim", name) in names
    assert ("measure", "kernels.py") in names and ("sim", "freshness.py") not in names
