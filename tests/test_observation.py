"""Tests of the observation writer, ``kernels.observe``, and of the layout table it follows.

The writer against hand-computed rows on a posed scene (docs/model.md §4.1), and against the table
of
``flockctl.sim.layout.observation_columns``: a numpy oracle (``reference.observation``) builds
every column from its name and scale, and the compiled writer must agree with it column by
column on random flocks; ``obs_dim`` is the number of columns; every column stays inside
``layout.observation_bounds``; ``FlockEnv``'s space and docstring come from the same table.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from reference import (
    OBS_G,
    OBS_P,
    OBS_V,
    hand_obs_rows,
    make_cfg,
    make_sim,
    observation,
    pose,
    scale_factors,
)

from flockctl.envs import FlockEnv
from flockctl.sim import FlockSim, SimParams, layout
from flockctl.sim import kernels as K
from flockctl.sim import params as P

FRAMES = ("paper", "relative")

# --------------------------------------------------------------------------------------------
# hand-computed rows (docs/model.md §4.1)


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
    K.observe(
        prm,
        OBS_P,
        OBS_V,
        OBS_G,
        hand_obs_rows(),
        np.array([1.0, 1.0, 0.0]),
        out,
        np.zeros((3, 4)),
        np.zeros(6),
        np.zeros((3, 2)),
    )
    np.testing.assert_allclose(out, sim.obs[0], rtol=1e-6, atol=1e-7)


# --------------------------------------------------------------------------------------------
# the layout table drives the writer, obs_dim and the bounds (flockctl/sim/layout.py)


def sim_of(n: int, batch: int, env: dict[str, Any], scenario: dict[str, Any]) -> FlockSim:
    """A ``batch``-flock simulator of ``n`` drones."""
    cfg = make_cfg(n, env=env, scenario=scenario)
    return FlockSim(SimParams.from_config(cfg), batch=batch)


def reset_done(sim: FlockSim, seed: int) -> bool:
    """Start new episodes in the flocks that ended; True if any did."""
    done = np.flatnonzero(sim.terminated | sim.truncated)
    if done.size:
        sim.reset([np.random.default_rng([seed, b]) for b in done], which=done.tolist())
    return bool(done.size)


def assert_writer_follows_table(
    sim: FlockSim, columns: tuple[layout.ObsColumn, ...], when: str
) -> None:
    """Every flock's ``obs`` equals the table oracle on its state, to float32 precision."""
    scales = scale_factors(sim.params)
    for b in range(sim.batch):
        expect = observation(
            columns,
            scales,
            sim.positions[b],
            sim.velocities[b],
            sim.destinations[b],
            sim.guidance[b],
            sim.flockmates[b],
            sim.avoidance[b],
            sim.wind[b],
            sim.stall[b],
        )
        ok = np.isclose(sim.obs[b], expect, rtol=1e-6, atol=1e-7).all(axis=0)
        bad = [c.name for c, good in zip(columns, ok, strict=True) if not good]
        np.testing.assert_allclose(
            sim.obs[b], expect, rtol=1e-6, atol=1e-7, err_msg=f"{when}, flock {b}: {bad}"
        )


@pytest.mark.parametrize("frame", FRAMES)
def test_obs_dim_is_the_number_of_columns(frame: str) -> None:
    cols = layout.observation_columns(frame)
    assert P.obs_dim(frame) == len(cols) == {"paper": 15, "relative": 13}[frame]
    assert len({c.name for c in cols}) == len(cols)
    assert {c.scale for c in cols} <= set(layout.SCALES)
    assert {c.bound for c in cols} <= set(layout.BOUNDS)
    sim = make_sim(4, env={"obs": {"frame": frame}})
    assert sim.params.obs_dim == len(cols)
    assert sim.obs.shape == (1, 4, len(cols))
    assert set(scale_factors(sim.params)) == set(layout.SCALES)  # every scale has its factor
    lo, hi = layout.observation_bounds(sim.params.env, 4)
    assert lo.shape == hi.shape == (len(cols),)
    assert lo.dtype == hi.dtype == np.float32
    assert (lo <= hi).all()


WRITER_ENVS = {
    # a tight flock: most drones are mates
    "corridor": ({}, {"name": "corridor", "spread": 0.3}),
    # no speed limit (velocity scale 10 m/s), a map whose x and y scales differ
    "no-v-max": (
        {"v_max": None, "width": 200.0, "height": 50.0, "perception_radius": 30.0},
        {"name": "uniform"},
    ),
}


@pytest.mark.parametrize("normalize", [False, True])
@pytest.mark.parametrize("frame", FRAMES)
@pytest.mark.parametrize("n", [1, 2, 9, 40])
@pytest.mark.parametrize("world", list(WRITER_ENVS))
def test_writer_matches_the_table(world: str, n: int, frame: str, normalize: bool) -> None:
    env, scenario = WRITER_ENVS[world]
    env = {**env, "t_max": 40, "obs": {"normalize": normalize, "frame": frame}}
    sim = sim_of(n, 3, env, scenario)
    cols = layout.observation_columns(frame)
    assert sim.obs.shape == (3, n, len(cols)) and sim.obs.dtype == np.float32
    sim.reset([np.random.default_rng([n, b]) for b in range(3)])
    assert_writer_follows_table(sim, cols, "after reset")
    rng = np.random.default_rng(n)
    lo, hi = sim.params.gain_low, sim.params.gain_high
    for t in range(1, 101):
        sim.step(rng.uniform(lo, hi, (3, n, 5)))
        assert_writer_follows_table(sim, cols, f"after step {t}")
        if reset_done(sim, t):
            assert_writer_follows_table(sim, cols, f"after a reset at step {t}")


@pytest.mark.parametrize("batch", [3, 16])  # serial, and prange over flocks (B·N ≥ 64)
@pytest.mark.parametrize("scenario", ["city", "nofly"])
def test_writer_matches_the_table_with_obstacles_and_beams(scenario: str, batch: int) -> None:
    env = {"t_max": 60, "obs": {"beams": True, "beam_range": 30.0, "wind": True}}
    sim = sim_of(9, batch, env, {"name": scenario})
    cols = layout.observation_columns("paper", True, True, True)
    assert sim.obs.shape == (batch, 9, 15 + 3 + 4 + 2)
    sim.reset([np.random.default_rng([9, b]) for b in range(batch)])
    assert_writer_follows_table(sim, cols, "after reset")
    rng = np.random.default_rng(9)
    for t in range(1, 61):
        sim.step(rng.uniform(sim.params.gain_low, sim.params.gain_high, (batch, 9, 5)))
        assert_writer_follows_table(sim, cols, f"after step {t}")
        reset_done(sim, t)
    beam = sim.obs[..., 18:22]
    assert (beam >= 0).all() and (beam <= 1).all() and (beam < 1).any()


@pytest.mark.parametrize("batch", [1, 16])  # the serial path, and prange over flocks
def test_the_stall_count_follows_each_drones_closest_approach(batch: int) -> None:
    """The stall column against a recomputation from the positions alone (docs/model.md
    §4.1): a drone that comes ``stall_margin`` closer than ever resets its count, any other
    step adds one, a landed drone reads 0; the writer follows the table."""
    env = {"t_max": 120, "obs": {"stall": True, "stall_window": 40, "stall_margin": 0.5}}
    sim = sim_of(5, batch, env, {"name": "city"})
    cols = layout.observation_columns("paper", True, False, False, True)
    assert sim.obs.shape == (batch, 5, 15 + 3 + 1)
    sim.reset([np.random.default_rng([4, b]) for b in range(batch)])
    best = np.linalg.norm(sim.destinations - sim.positions, axis=-1)
    since = np.zeros((batch, 5))
    assert_writer_follows_table(sim, cols, "after reset")
    rng = np.random.default_rng(4)
    seen = np.zeros(2, dtype=bool)  # a progress step, a stalled one
    for t in range(1, 121):
        # a mix of gains that approach, stall and wander
        sim.step(rng.uniform(sim.params.gain_low, sim.params.gain_high, (batch, 5, 5)) * 0.3)
        d = np.linalg.norm(sim.destinations - sim.positions, axis=-1)
        closer = d <= best - 0.5
        best = np.where(closer & ~sim.landed, d, best)
        since = np.where(closer | sim.landed, 0.0, since + 1.0)
        seen |= [(closer & ~sim.landed).any(), (since > 0).any()]
        np.testing.assert_allclose(sim.stall[..., 1], since, err_msg=f"step {t}")
        np.testing.assert_allclose(sim.obs[..., -1], np.minimum(since / 40, 1.0), rtol=1e-6)
        assert_writer_follows_table(sim, cols, f"after step {t}")
        if sim.truncated.any() or sim.terminated.any():
            break
    assert seen.all()  # both kinds of step were seen


def test_a_hovering_drone_stalls_and_an_approaching_one_does_not() -> None:
    """Two drones 100 m from their goals: one held still (no gains) counts every step, the
    other flies straight at its goal (1 m per step at v_max) and never counts."""
    env = {"t_max": 100, "a_max": None, "obs": {"stall": True, "stall_window": 10}}
    sim = sim_of(2, 1, env, {"name": "uniform"})
    pos = np.array([[0.0, 0.0], [0.0, 500.0]])
    dest = pos + np.array([100.0, 0.0])
    sim.reset([np.random.default_rng(0)], options={"positions": pos, "destinations": dest})
    gains = np.zeros((1, 2, 5))
    gains[0, 1, 0] = 20.0  # K_a on the second drone only
    for t in range(1, 31):
        sim.step(gains)
        assert sim.stall[0, 0, 1] == t
        assert sim.obs[0, 0, -1] == pytest.approx(min(t / 10, 1.0))
    assert sim.stall[0, 1, 1] <= 1  # the first step is spent gathering speed
    assert sim.obs[0, 1, -1] <= 0.1
    assert layout.layout_name("paper", stall=True) == "paper-15+stall"


@pytest.mark.parametrize("policy", ["high", "no-damping", "random", "extremes"])
@pytest.mark.parametrize("normalize", [False, True])
@pytest.mark.parametrize("frame", FRAMES)
def test_observations_stay_inside_the_bounds(frame: str, normalize: bool, policy: str) -> None:
    """Two crossing groups: speeds reach v_max, counts reach N − 1, the flock splits."""
    n, batch = 9, 4
    env = {"t_max": 300, "obs": {"normalize": normalize, "frame": frame}}
    sim = sim_of(n, batch, env, {"name": "crossing"})
    cols = layout.observation_columns(frame)
    lo, hi = layout.observation_bounds(sim.params.env, n)
    g_lo, g_hi = sim.params.gain_low, sim.params.gain_high
    undamped = np.where(np.arange(5) == layout.K_D, g_lo, g_hi)
    rng = np.random.default_rng(17)
    sim.reset([np.random.default_rng([17, b]) for b in range(batch)])
    resets = 0
    for t in range(901):
        obs = sim.obs
        assert np.isfinite(obs).all()
        outside = ((obs < lo) | (obs > hi)).any(axis=(0, 1))
        bad = {
            c.name: (float(obs[..., k].min()), float(obs[..., k].max()), float(lo[k]), float(hi[k]))
            for k, c in enumerate(cols)
            if outside[k]
        }
        assert not bad, f"step {t}: (min, max, low, high) {bad}"
        if policy == "high":  # the largest gains
            gains = np.broadcast_to(g_hi, (batch, n, 5))
        elif policy == "no-damping":  # the largest gains but K_d at its low: top speed
            gains = np.broadcast_to(undamped, (batch, n, 5))
        elif policy == "random":
            gains = rng.uniform(g_lo, g_hi, (batch, n, 5))
        else:  # each gain at one of its limits
            gains = np.where(rng.random((batch, n, 5)) < 0.5, g_lo, g_hi)
        sim.step(gains)
        resets += reset_done(sim, t)
    assert resets >= 2  # episodes ended and restarted


@pytest.mark.parametrize("frame", FRAMES)
def test_env_space_and_docstring_come_from_the_table(frame: str) -> None:
    n = 5
    env = FlockEnv(overrides=[f"env.n_drones={n}", f"env.obs.frame={frame}"])
    lo, hi = layout.observation_bounds(env.config.env, n)
    assert env.observation_space.shape == (n, P.obs_dim(frame))
    np.testing.assert_array_equal(env.observation_space.low, np.tile(lo, (n, 1)))
    np.testing.assert_array_equal(env.observation_space.high, np.tile(hi, (n, 1)))
    doc = FlockEnv.__doc__ or ""
    assert layout.describe(frame, "        ") in doc
    assert "{paper}" not in doc and "{relative}" not in doc
