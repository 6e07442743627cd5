"""Obstacles and wind (docs/model.md §11): the avoidance field by hand, incursions, scenes,
the gusts' statistics, the checkers in every new world, policies across worlds, MCAP."""

from __future__ import annotations

import json
import math
import shutil
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import SMOKE
from gymnasium.utils.env_checker import check_env as gym_check_env
from reference import make_sim
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from flockctl.baselines.audit import audit
from flockctl.config import load_config
from flockctl.envs import FlockEnv, LearnerView
from flockctl.measure.evaluation import constant, evaluate
from flockctl.sim import FlockSim, SceneError, SimParams, layout
from flockctl.sim import kernels as K
from flockctl.sim.scene import city_blocks, make_scene
from flockctl.sim.world import BOX, CIRCLE, N_AVO, avoidance, beams, nearest

R_O, C, D_MIN = 15.0, 1.0, 0.1
WORLDS = {
    "nofly": ["scenario=nofly"],
    "city": ["scenario=city"],
    "windy": ["env=windy"],
    "windy, sensed": ["env=windy", "env.obs.wind=true"],
}


def field(
    p: tuple[float, float], g: tuple[float, float], rows: list[list[float]], landed: bool = False
) -> np.ndarray:
    """[V_O,x, V_O,y, d_near, inside] of one drone at p flying to g."""
    out = np.zeros((1, N_AVO))
    obst = np.array(rows, dtype=np.float64).reshape(-1, 5)
    avoidance(
        np.array([p], float),
        np.array([g], float),
        np.array([landed]),
        obst,
        len(obst),
        R_O,
        C,
        D_MIN,
        out,
        False,
    )
    return out[0, :4]


def m(d: float) -> float:
    return 1.0 / max(d, D_MIN) - 1.0 / R_O


# --- the avoidance field by hand --------------------------------------------------------------


def test_beside_a_circle() -> None:
    """5 m east of a circle of radius 5 centred at the origin, flying north: n = (1, 0),
    t = (0, 1) points to the destination."""
    vo = field((10.0, 0.0), (10.0, 50.0), [[CIRCLE, 0, 0, 5, 0]])
    assert vo[2] == pytest.approx(5.0) and vo[3] == 0.0
    np.testing.assert_allclose(vo[:2], [m(5.0) * 1.0, m(5.0) * C * 1.0])
    south = field((10.0, 0.0), (10.0, -50.0), [[CIRCLE, 0, 0, 5, 0]])
    np.testing.assert_allclose(south[:2], [m(5.0), -m(5.0)])  # t flipped toward the goal


def test_beside_a_box_face_and_at_a_corner() -> None:
    box = [BOX, 0, 0, 10, 10]
    vo = field((10.0, 5.0 + 0.0), (30.0, 5.0), [box])  # on the +x face: inside (on it)
    assert vo[3] == 1.0 and vo[2] == 0.0
    vo = field((13.0, 5.0), (13.0, 40.0), [box])  # 3 m off the +x face
    np.testing.assert_allclose(vo[:3], [m(3.0), m(3.0) * C, 3.0])
    vo = field((13.0, 14.0), (40.0, 40.0), [box])  # off the corner (10, 10): n = (3, 4)/5
    n = np.array([0.6, 0.8])
    t = np.array([-0.8, 0.6])
    if t @ np.array([27.0, 26.0]) < 0:
        t = -t
    np.testing.assert_allclose(vo[:2], m(5.0) * (n + C * t))
    assert vo[2] == pytest.approx(5.0)


def test_inside_each_and_at_the_exact_centre() -> None:
    circle = [CIRCLE, 0, 0, 5, 0]
    vo = field((0.0, 0.0), (0.0, 50.0), [circle])  # the exact centre: n = (1, 0)
    assert vo[3] == 1.0 and vo[2] == 0.0
    np.testing.assert_allclose(vo[:2], [m(0.0), m(0.0)])  # t = (0, 1) toward the goal
    inside = field((2.0, 0.0), (2.0, 50.0), [circle])
    np.testing.assert_allclose(inside[:2], [m(0.0), m(0.0)])
    box = [BOX, 0, 0, 10, 10]
    d, nx, ny = nearest(np.array(box, float), 2.0, 5.0)  # nearest face −x
    assert (d, nx, ny) == (0.0, -1.0, 0.0)
    d, nx, ny = nearest(np.array(box, float), 5.0, 5.0)  # all faces tie: −x first
    assert (d, nx, ny) == (0.0, -1.0, 0.0)
    d, nx, ny = nearest(np.array(box, float), 5.0, 9.0)  # nearest +y
    assert (nx, ny) == (0.0, 1.0)


def test_the_field_is_zero_at_its_range_and_for_landed_drones() -> None:
    circle = [CIRCLE, 0, 0, 5, 0]
    at_range = field((5.0 + R_O, 0.0), (40.0, 40.0), [circle])
    np.testing.assert_array_equal(at_range[:2], [0.0, 0.0])
    just_inside = field((5.0 + R_O - 1e-6, 0.0), (40.0, 40.0), [circle])
    assert 0 < np.hypot(*just_inside[:2]) < 1e-6  # m → 0 continuously at the edge
    landed = field((8.0, 0.0), (40.0, 40.0), [circle], landed=True)
    np.testing.assert_array_equal(landed[:2], [0.0, 0.0])
    assert landed[2] == pytest.approx(3.0)


# --- the step: control, incursion, the obstacle-free world ---------------------------------------


@pytest.mark.parametrize("preset", ["delivery", "paper"])
def test_a_drone_inside_pays_the_incursion_penalty(preset: str) -> None:
    circle = {"circles": [[50.0, 50.0, 8.0]], "clearance": 0.0}
    sim = make_sim(2, reward={"preset": preset}, scenario=circle)
    plain = make_sim(2, reward={"preset": preset})
    p = np.array([[50.0, 50.0], [10.0, 10.0]])
    g = np.array([[90.0, 90.0], [90.0, 10.0]])
    for s in (sim, plain):
        s.reset([np.random.default_rng(0)], options={"positions": p, "destinations": g})
        s.step(np.zeros((1, 2, 5)))
    penalty = sim.params.reward.incursion_penalty
    assert penalty == 50.0
    np.testing.assert_allclose(sim.terms[0, :, K.TERM_INCURSION], [penalty, 0.0])
    np.testing.assert_allclose(sim.drone_rewards[0], plain.drone_rewards[0] - [penalty, 0.0])


def test_k_s_carries_the_avoidance_field() -> None:
    """u = K_s (V_S + w_o V_O) with everything else zero: the drone is pushed off the circle."""
    sim = make_sim(
        1, env={"a_max": None}, scenario={"circles": [[0.0, 0.0, 5.0]], "clearance": 0.0}
    )
    sim.reset(
        [np.random.default_rng(0)],
        options={"positions": [[10.0, 0.0]], "destinations": [[10.0, 50.0]]},
    )
    sim.step(np.array([[[0.0, 2.0, 0.0, 0.0, 0.0]]]))
    w_o = sim.params.env.obstacle_weight
    np.testing.assert_allclose(sim.u[0, 0], 2.0 * w_o * m(5.0) * np.array([1.0, C]))


def test_far_obstacles_and_no_obstacles_fly_alike() -> None:
    """Obstacles out of range change nothing: the same trajectory to the bit."""
    far = {"circles": [[1000.0, 1000.0, 1.0]], "clearance": 0.0}
    a, b = make_sim(5, scenario=far), make_sim(5)
    rng = np.random.default_rng(3)
    for s in (a, b):
        s.reset([np.random.default_rng(1)])
    gains = rng.uniform(0, 20, (60, 1, 5, 5))
    for k in range(60):
        a.step(gains[k])
        b.step(gains[k])
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.reward, b.reward)


# --- scenes -----------------------------------------------------------------------------------


def test_nofly_circles_keep_their_clearance() -> None:
    cfg = load_config(None, ["scenario=nofly"])
    for seed in range(10):
        pos, _, dest, obst = make_scene(np.random.default_rng(seed), cfg.env, cfg.scenario, 141.42)
        assert obst.shape == (4, 5) and (obst[:, 0] == CIRCLE).all()
        assert ((obst[:, 3] >= 5.0) & (obst[:, 3] <= 12.0)).all()
        pts = np.vstack([pos, dest])
        gap = np.hypot(pts[:, None, 0] - obst[None, :, 1], pts[:, None, 1] - obst[None, :, 2])
        assert (gap - obst[None, :, 3] >= cfg.scenario.clearance - 1e-9).all()


def test_tiled_nofly_draws_its_circles_per_tile() -> None:
    """On a tiled map every tile holds ``count`` circles inside its margin, each clear of
    every start and destination; at N = 9 (one tile) the scene is the untiled one."""
    cfg = load_config(None, ["env=swarm", "scenario=nofly", "env.n_drones=900"])
    e = cfg.env
    (nx, ny), (w, h) = e.tiles, e.tile_size
    assert (nx, ny) == (10, 10)
    pos, _, dest, obst = make_scene(np.random.default_rng(1), e, cfg.scenario, e.diagonal)
    assert obst.shape == (4 * 100, 5) and (obst[:, 0] == CIRCLE).all()
    tile = (obst[:, 2] // h).astype(int) * nx + (obst[:, 1] // w).astype(int)
    assert (np.bincount(tile, minlength=100) == 4).all()
    local = obst[:, 1:3] - np.stack([(tile % nx) * w, (tile // nx) * h], axis=1)
    assert (local >= e.margin).all() and (local[:, 0] <= w - e.margin).all()
    pts = np.vstack([pos, dest])
    gap = np.hypot(pts[:, None, 0] - obst[None, :, 1], pts[:, None, 1] - obst[None, :, 2])
    assert (gap - obst[None, :, 3] >= cfg.scenario.clearance - 1e-9).all()
    swarm = load_config(None, ["env=swarm", "scenario=nofly"])
    plain = load_config(None, ["scenario=nofly"])
    for a, b in zip(
        make_scene(np.random.default_rng(4), swarm.env, swarm.scenario, swarm.env.diagonal),
        make_scene(np.random.default_rng(4), plain.env, plain.scenario, plain.env.diagonal),
        strict=True,
    ):
        np.testing.assert_array_equal(a, b)


def _tiled_against_every(
    obst: np.ndarray, side: float, tiles: int, reach: float, inside: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``avoidance_tiled`` against ``avoidance`` over every obstacle (beams on, r_o 15 m) for
    3,000 drones all over and off a ``tiles`` × ``tiles`` map, ``inside`` (50, 2) of them
    placed in obstacles: the same field (to the sum's rounding), inside flags, beams within
    their range and nearest distance within ``reach``. Returns (every, tiled)."""
    from flockctl.sim.world import AVO_BEAM, AVO_INSIDE, AVO_NEAR, avoidance_tiled, tiled_ints

    rng = np.random.default_rng(8)
    r_o, n = 15.0, 3000
    pos = rng.uniform(-150, side * tiles + 150, (n, 2))  # some off the map
    pos[: len(inside)] = inside
    dest = rng.uniform(0, side * tiles, (n, 2))
    landed = rng.random(n) < 0.1
    every, tiled = np.zeros((n, N_AVO)), np.zeros((n, N_AVO))
    avoidance(pos, dest, landed, obst, len(obst), r_o, 1.0, 0.1, every, True)
    buf = np.zeros(tiled_ints(len(obst), tiles * tiles), dtype=np.int64)
    avoidance_tiled(pos, dest, landed, obst, len(obst), r_o, 1.0, 0.1, tiled, True,
                    side, side, tiles, tiles, buf, reach)  # fmt: skip
    np.testing.assert_allclose(tiled[:, :2], every[:, :2], rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(tiled[:, AVO_INSIDE], every[:, AVO_INSIDE])
    assert every[:, AVO_INSIDE].sum() >= len(inside) and np.abs(every[:, :2]).max() > 0
    within = every[:, AVO_NEAR] < reach
    np.testing.assert_array_equal(tiled[within, AVO_NEAR], every[within, AVO_NEAR])
    assert np.isinf(tiled[~within, AVO_NEAR]).all()
    beam = np.minimum(every[:, AVO_BEAM:] / reach, 1.0)
    np.testing.assert_array_equal(np.minimum(tiled[:, AVO_BEAM:] / reach, 1.0), beam)
    return every, tiled


def test_the_tiled_field_is_every_circles() -> None:
    """A 10 × 10-tile map with 6 circles a tile (``_tiled_against_every``)."""
    from flockctl.sim.world import AVO_NEAR

    rng = np.random.default_rng(8)
    side, tiles, count, reach = 100.0, 10, 6, 50.0
    centres = (rng.random((tiles * tiles * count, 2)) * 0.8 + 0.1) * side * tiles
    obst = np.zeros((len(centres), 5))
    obst[:, 0], obst[:, 1:3], obst[:, 3] = CIRCLE, centres, rng.uniform(5, 12, len(centres))
    every, _ = _tiled_against_every(obst, side, tiles, reach, obst[:50, 1:3] + 0.5)
    assert (every[:, AVO_NEAR] < reach).mean() > 0.3


@pytest.mark.parametrize(("drones", "margin", "reach"), [(900, 5.0, 50.0), (5000, 0.0, 90.0)])
def test_the_tiled_field_is_every_blocks(drones: int, margin: float, reach: float) -> None:
    """The city laid out in every tile (``_tiled_against_every``), in the streets and inside
    blocks; also with blocks on the tiles' edges (no margin, where x0 / tile side may round
    below its tile) and beams reaching most of a tile."""
    from flockctl.sim.world import AVO_BEAM

    cfg = load_config(
        None, ["env=swarm", "scenario=city", f"env.n_drones={drones}", f"env.margin={margin}"]
    )
    (tiles, _), (side, _) = cfg.env.tiles, cfg.env.tile_size
    obst = city_blocks(cfg.env, cfg.scenario)
    assert obst.shape == (9 * tiles * tiles, 5) and (obst[:, 0] == BOX).all()
    inside = obst[::18][:50, 1:3] + 1.0
    every, _ = _tiled_against_every(obst, side, tiles, reach, inside)
    assert (every[:, AVO_BEAM:] < reach).mean() > 0.3  # the beams see the next tiles' blocks
    # on the finer grid the simulator takes at the default reach (one cell per block)
    from flockctl.sim.scene import obstacle_grid

    cells, _, cell, _ = obstacle_grid(cfg.env, cfg.scenario)
    assert cells == 3 * tiles and cfg.env.obstacle_reach == 15.0
    _tiled_against_every(obst, cell, cells, 15.0, inside)


@pytest.mark.parametrize(
    ("scenario", "n", "batch", "extra"),
    [
        ("nofly", 900, 1, []),
        ("nofly", 100, 3, ["reward.flock_tolerance=0", "env.neighbours=sweep"]),
        ("city", 900, 1, []),  # on a grid of one cell per block (scene.obstacle_grid)
        ("city", 900, 1, ["env.obs.beams=true"]),  # on the tiles: the beams reach farther
    ],
)
def test_a_tiled_sim_feels_every_obstacle(
    scenario: str, n: int, batch: int, extra: list[str]
) -> None:
    """A swarm among its per-tile circles or blocks, split over its drones (900, the cut
    sum's grid buffer reused) and a batch of small tiled flocks with no grid of their own
    (100 drones, all pairs): after a reset and 30 steps each flock's field is that of every
    obstacle."""
    cfg = load_config(None, ["env=swarm", f"scenario={scenario}", f"env.n_drones={n}", *extra])
    from flockctl.sim.scene import obstacle_grid

    per_axis = 3 if scenario == "city" and not cfg.env.obs.beams else 1
    tx, ty = cfg.env.tiles
    assert obstacle_grid(cfg.env, cfg.scenario)[:2] == (tx * per_axis, ty * per_axis)
    params = SimParams.from_config(cfg)
    sim = FlockSim(params, batch=batch)
    sim.reset([np.random.default_rng(2 + b) for b in range(batch)])
    gains = np.tile(np.array(cfg.baseline.gains), (batch, n, 1))
    for _ in range(30):
        sim.step(gains)
    nx, ny = cfg.env.tiles
    per_tile = 4 if scenario == "nofly" else 9
    for b in range(batch):
        m = int(sim.n_obstacles[b])
        assert m == per_tile * nx * ny
        every = np.zeros((n, N_AVO))
        e = cfg.env
        avoidance(sim.positions[b], sim.destinations[b], sim.landed[b], sim.obstacles[b], m,
                  e.obstacle_range, e.obstacle_circulation, 0.1, every, False)  # fmt: skip
        field = sim.avoidance[b]
        np.testing.assert_allclose(field[:, :2], every[:, :2], rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(field[:, 3], every[:, 3])
    assert np.abs(every[:, :2]).max() > 0


@pytest.mark.parametrize(("scenario", "per_tile"), [("nofly", 4), ("city", 9)])
def test_a_tiled_world_env_passes_the_checkers(scenario: str, per_tile: int) -> None:
    """Gymnasium's and SB3's checkers on a 100-drone swarm among per-tile obstacles."""
    overrides = ["env=swarm", f"scenario={scenario}", "env.n_drones=100", "env.t_max=20"]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gym_check_env(FlockEnv(overrides=overrides), skip_render_check=True)
        sb3_check_env(LearnerView(FlockEnv(overrides=overrides)), warn=True)
    env = FlockEnv(overrides=overrides)
    env.reset(seed=0)
    assert env.unwrapped.sim.n_obstacles[0] == per_tile * 9  # 3 × 3 tiles


def test_city_blocks_and_streets() -> None:
    cfg = load_config(None, ["scenario=city"])
    blocks = city_blocks(cfg.env, cfg.scenario)
    assert blocks.shape == (9, 5)
    np.testing.assert_allclose(blocks[0, 1:], [5.0, 5.0, 27.0, 27.0])  # (100 − 10 − 24) / 3
    np.testing.assert_allclose(blocks[1, 1] - blocks[0, 3], 12.0)  # a street between
    from flockctl.sim.world import distances

    pos, _, dest, obst = make_scene(np.random.default_rng(0), cfg.env, cfg.scenario, 141.42)
    assert (distances(np.vstack([pos, dest]), obst) >= 3.0).all()
    with pytest.raises(SceneError, match=r"do not fit the map"):
        bad = load_config(None, ["scenario=city", "scenario.street=45"])
        make_scene(np.random.default_rng(0), bad.env, bad.scenario, 141.42)


# --- wind ---------------------------------------------------------------------------------------


def test_the_gusts_have_their_stationary_variance_and_correlation_time() -> None:
    """One flock over 200,000 steps: the OU gusts' variance is σ² (the discrete process's
    σ²/(1 − dt/2τ)) and their autocorrelation at lag τ is e^(−1) (here (1 − dt/τ)^(τ/dt))."""
    steps, sigma, tau, dt = 200_000, 1.5, 5.0, 0.1
    sim = make_sim(1, env={"t_max": steps, "wind": {"gust_std": sigma, "tau": tau}})
    sim.reset(
        [np.random.default_rng(7)],
        options={"positions": [[0.0, 0.0]], "destinations": [[1e6, 0.0]]},
    )
    gusts = np.empty((steps, 2))
    zero = np.zeros((1, 1, 5))
    for k in range(steps):
        sim.step(zero)
        gusts[k] = sim.wind[0, K.WIND_USED_X : K.WIND_USED_Y + 1]
    var = gusts.var(axis=0)
    np.testing.assert_allclose(var, sigma**2 / (1 - dt / (2 * tau)), rtol=0.06)
    lag = round(tau / dt)
    g = gusts - gusts.mean(axis=0)
    rho = (g[:-lag] * g[lag:]).mean(axis=0) / g.var(axis=0)
    np.testing.assert_allclose(rho, (1 - dt / tau) ** lag, atol=0.04)
    assert abs(rho.mean() - math.exp(-1)) < 0.05


def test_wind_is_a_disturbance_after_saturation() -> None:
    """A hovering drone (zero gains) drifts with the mean wind: v = w t."""
    sim = make_sim(1, env={"wind": {"mean": [-2.0, 1.0]}})
    sim.reset(
        [np.random.default_rng(0)],
        options={"positions": [[50.0, 50.0]], "destinations": [[90.0, 90.0]]},
    )
    for _ in range(10):
        sim.step(np.zeros((1, 1, 5)))
    np.testing.assert_allclose(sim.velocities[0, 0], [-2.0, 1.0])  # 10 steps × 0.1 s
    calm = make_sim(1)
    assert not calm.params.env.wind.on and calm._noise.shape[1] == 1


def test_same_seed_same_wind() -> None:
    def run(seed: int) -> np.ndarray:
        sim = make_sim(3, env={"wind": {"gust_std": 1.0}})
        sim.reset([np.random.default_rng(seed)])
        out = []
        for _ in range(30):
            sim.step(np.full((1, 3, 5), 5.0))
            out.append(sim.wind[0].copy())
        return np.array(out)

    np.testing.assert_array_equal(run(4), run(4))
    assert not np.array_equal(run(4), run(5))


# --- the envs in every new world ------------------------------------------------------------------


@pytest.mark.parametrize("world", list(WORLDS))
def test_checkers_in_every_new_world(world: str) -> None:
    overrides = ["env.n_drones=4", *WORLDS[world]]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gym_check_env(FlockEnv(overrides=overrides), skip_render_check=True)
        sb3_check_env(LearnerView(FlockEnv(overrides=overrides)), warn=True)
    env = FlockEnv(overrides=overrides)
    extra = (3 if world in ("nofly", "city") else 0) + (2 if "sensed" in world else 0)
    assert env.observation_space.shape == (4, 15 + extra)
    env.reset(seed=0)
    _, _, _, _, info = env.step(env.action_space.sample())
    assert info["obstacle_vector"].shape == (4, 2) and info["wind"].shape == (2,)
    assert "incursion" in info["reward_terms"]


def test_the_audit_makes_going_round_pay() -> None:
    cfg = load_config(None, ["scenario=nofly", "audit.episodes=6"])
    rows = {r.strategy: r for r in audit(cfg)}
    assert rows["through"].mean_return < rows["straight"].mean_return
    assert rows["straight"].mean_return > rows["loiter"].mean_return > rows["never"].mean_return


def test_metrics_count_incursions_and_clearance() -> None:
    cfg = load_config(None, ["scenario=nofly", "baseline.gains=[5,0,1,0.1,0.25]"])
    rows = evaluate(cfg, constant(cfg.baseline.gains), [10000, 10001, 10002]).rows
    assert sum(r["incursions"] for r in rows) > 0  # K_s = 0: nothing steers round them
    for r in rows:
        assert r["incursion_drones"] <= 9 and (r["incursions"] > 0) == (r["incursion_drones"] > 0)
        assert r["min_clearance"] == 0.0 or r["incursions"] == 0
    open_rows = evaluate(load_config(None), constant(cfg.baseline.gains), [10000]).rows
    assert open_rows[0]["incursions"] == 0 and open_rows[0]["min_clearance"] is None


# --- policies across worlds, and MCAP ---------------------------------------------------------


def test_a_policy_with_obstacle_features_flies_an_open_world(
    tmp_path: Path, trained: dict[str, Path]
) -> None:
    from flockctl.learn import training
    from flockctl.learn.checkpoint import LayoutMismatch
    from flockctl.learn.policy import evaluate_run

    cfg = load_config(
        SMOKE,
        ["env.control=shared", "scenario=nofly", "train.progress=false", "eval.record_mcap=false"],
    )
    run = training.new_run(cfg, root=tmp_path)
    training.start(cfg, run)
    ev = evaluate_run(run, ["scenario=uniform", "eval.episodes=1"])  # features read "none"
    assert ev.config.env.obs.obstacles is True and ev.result.rows[0]["incursions"] == 0
    old = Path(shutil.copytree(trained["shared"], tmp_path / "old"))  # no obstacle features
    assert evaluate_run(old, ["eval.episodes=1"]).result.rows  # an open world: flies
    for explicit in ([], ["env.obs.obstacles=true"]):  # never flown blind unasked
        with pytest.raises(LayoutMismatch) as info:
            evaluate_run(old, ["scenario=nofly", *explicit, "eval.episodes=1"])
        assert "observation paper-15;" in str(info.value)
        assert "observation paper-15+obstacles" in str(info.value)
    blind = evaluate_run(old, ["scenario=nofly", "env.obs.obstacles=false", "eval.episodes=1"])
    assert blind.result.rows  # asked for: flies without the features


def test_mcap_carries_the_obstacles_and_the_wind(tmp_path: Path) -> None:
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    from flockctl.io import read_episode

    cfg = load_config(None, ["scenario=city", "env=windy", "env.n_drones=3"])
    res = evaluate(cfg, constant(cfg.baseline.gains), [3], record_dir=tmp_path)
    trace = read_episode(res.files[0])
    assert len(json.loads(trace.metadata["obstacles"])) == 9
    assert trace.wind.shape == (trace.n_steps, 2) and np.abs(trace.wind[1:]).max() > 0
    with res.files[0].open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        first: Any = next(m for _, _, _, m in reader.iter_decoded_messages(topics=["/scene"]))
    obstacles = next(e for e in first.entities if e.id == "obstacles")
    assert len(obstacles.cubes) == 9 and len(obstacles.cylinders) == 0


def test_the_budget_counts_obstacle_worlds_too() -> None:
    sim = FlockSim(SimParams.from_config(load_config(None, ["scenario=nofly"])), batch=2)
    assert sim.obstacles.shape == (2, 4, 5)


# --- the worlds from the command line ---------------------------------------------------------


@pytest.mark.e2e
def test_the_worlds_from_the_cli(cli: Any, runs: Path, tmp_path: Path) -> None:
    """The issue's done-means: baselines in each new world, training in the city, its replay."""
    for world in (["scenario=city"], ["scenario=nofly"], ["env=windy"]):
        res = cli("baseline", "constant-gains", *world, "--episodes", "2", "--json")
        assert res.code == 0, res.output
        assert "incursions" in json.loads(res.out)["metrics"]
    res = cli("train", SMOKE, "scenario=city", "env.control=shared", "env.t_max=40")
    assert res.code == 0, res.output
    run = Path(res.out.splitlines()[0].removeprefix("run folder: "))
    res = cli("eval", str(run), "--episodes", "1")
    assert res.code == 0, res.output
    episode = sorted((run / "episodes").glob("seed_*.mcap"))[0]
    gif = tmp_path / "city.gif"
    res = cli("replay", str(episode), "--out", str(gif), "--fps", "5")
    assert res.code == 0, res.output
    assert gif.stat().st_size > 10_000


# --- beams: range readings along the axes (env.obs.beams) ----------------------------------------


def test_beams_by_hand() -> None:
    """Distances along +x, +y, −x, −y to a box and a circle, worked out on paper: the near
    face of a box, the chord of a circle at the ray's offset, inf for a ray that misses, 0
    from inside."""
    box = np.array([BOX, 10.0, 20.0, 30.0, 40.0])  # x in [10, 30], y in [20, 40]
    assert beams(box, 0.0, 30.0) == (10.0, np.inf, np.inf, np.inf)  # left of it, level
    assert beams(box, 20.0, 50.0) == (np.inf, np.inf, np.inf, 10.0)  # above it
    assert beams(box, 35.0, 20.0) == (np.inf, np.inf, 5.0, np.inf)  # right, on its edge line
    assert beams(box, 20.0, 30.0) == (0.0, 0.0, 0.0, 0.0)  # inside
    circle = np.array([CIRCLE, 50.0, 50.0, 5.0, 0.0])
    # 3 above the centre the chord spans x in [46, 54]: 6 m to go along +x
    assert beams(circle, 40.0, 53.0) == (pytest.approx(6.0), np.inf, np.inf, np.inf)
    assert beams(circle, 50.0, 30.0)[1] == pytest.approx(15.0)  # straight below: +y
    assert beams(circle, 50.0, 58.0) == (np.inf, np.inf, np.inf, pytest.approx(3.0))
    assert beams(circle, 40.0, 56.0) == (np.inf,) * 4  # passes above the circle


def test_the_beams_in_the_observation_are_the_nearest_hit_over_range() -> None:
    """Two blocks either side of a drone and the map's open sky above: the observation's
    four beam columns are min(distance / env.obs.beam_range, 1)."""
    scenario = {"boxes": [[0.0, 40.0, 20.0, 60.0], [35.0, 0.0, 60.0, 45.0]], "clearance": 0.0}
    env = {"obs": {"beams": True, "beam_range": 40.0}}
    sim = make_sim(1, env=env, scenario=scenario)
    sim.reset(
        [np.random.default_rng(0)],
        options={"positions": [[30.0, 50.0]], "destinations": [[90.0, 90.0]]},
    )
    cols = [c.name for c in layout.observation_columns("paper", True, False, True)]
    assert sim.obs.shape[-1] == len(cols) == 22
    got = dict(zip(cols, sim.obs[0, 0].tolist(), strict=True))
    # −x: the first block's face at x = 20 (10 m); +x passes above the second block (its
    # y ≤ 45), −y passes left of it (its x ≥ 35), +y is open sky.
    assert got["beam.-x"] == pytest.approx(10.0 / 40.0)
    assert got["beam.+x"] == 1.0 and got["beam.+y"] == 1.0 and got["beam.-y"] == 1.0
    sim.reset(
        [np.random.default_rng(0)],
        options={"positions": [[40.0, 70.0]], "destinations": [[90.0, 90.0]]},
    )
    got = dict(zip(cols, sim.obs[0, 0].tolist(), strict=True))
    assert got["beam.-y"] == pytest.approx(25.0 / 40.0)  # down onto the second block's top
    assert got["beam.-x"] == 1.0  # the first block ends at y = 60


def test_beams_are_off_by_default_and_cost_no_column() -> None:
    sim = make_sim(3, scenario={"name": "city"})
    assert sim.obs.shape[-1] == 18  # paper-15 + obstacles
    assert layout.layout_name("paper", True, False, True) == "paper-15+obstacles+beams"
