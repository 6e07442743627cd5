"""Tests of flockctl/sim/scene.py: sampled and posed starting scenes (docs/model.md §2.6).

Reset constraints (margin, separation, trip length), reproducibility per seed, the scenario
regions, infeasible scenes, and malformed or partial ``reset`` options.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from reference import H_DEFAULT, make_cfg, make_sim, pairwise_min

from flockctl.config import ConfigError, load_config
from flockctl.sim import FlockSim, SceneError, SimParams
from flockctl.sim.layout import observation_bounds
from flockctl.sim.scene import regions

# --------------------------------------------------------------------------------------------
# reset (docs/model.md §2.6)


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
    sim = FlockSim(SimParams.from_config(cfg))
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


# --------------------------------------------------------------------------------------------
# a swarm at any N: density and tiles (docs/model.md §2.8)


@pytest.mark.parametrize(("n", "scenario"), [(100, "uniform"), (2_000, "crossing")])
def test_tiled_trips_stay_in_their_tile(n: int, scenario: str) -> None:
    cfg = load_config(None, ["env=swarm", f"env.n_drones={n}", f"scenario={scenario}"])
    e = cfg.env
    assert e.width == e.height == pytest.approx(1000 * (n / 900) ** 0.5)
    nx, ny = e.tiles
    w, h = e.tile_size
    assert nx == ny == round(e.width / 100) and w == pytest.approx(e.width / nx)
    params = SimParams.from_config(cfg)
    assert params.h == pytest.approx(math.hypot(w, h))  # the tile's diagonal sets the scales
    sim = FlockSim(params)
    sim.reset([np.random.default_rng(3)])
    tile = np.arange(n) % (nx * ny)
    for pts in (sim.positions[0], sim.destinations[0]):
        local = pts - np.stack([(tile % nx) * w, (tile // nx) * h], axis=1)
        assert (local >= e.margin).all() and (local[:, 0] <= w - e.margin).all()
        assert (local[:, 1] <= h - e.margin).all()
    trips = np.linalg.norm(sim.destinations[0] - sim.positions[0], axis=1)
    assert (trips >= e.min_trip * params.h).all() and trips.max() < math.hypot(w, h)
    if scenario == "crossing":  # even drones cross their tile left to right
        start, dest = regions(e, cfg.scenario)
        np.testing.assert_allclose(
            dest[0, 0, 0] - start[0, 1, 0], w - 2 * e.margin - 2 * 0.15 * (w - 2 * e.margin)
        )


def test_swarm_at_nine_drones_is_the_default_world() -> None:
    """One tile of 100 m: the same scenes, the same reward constants."""
    swarm = SimParams.from_config(load_config(None, ["env=swarm"]))
    plain = SimParams.from_config(load_config(None, []))
    assert swarm.env.tiles == (1, 1)
    assert (swarm.h, swarm.k_f, swarm.k_e) == (plain.h, plain.k_f, plain.k_e)
    assert swarm.obs_scales() == plain.obs_scales()
    a, b = FlockSim(swarm), FlockSim(plain)
    a.reset([np.random.default_rng(7)])
    b.reset([np.random.default_rng(7)])
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.destinations, b.destinations)


def test_tiled_count_scale_and_bound() -> None:
    """The flockmate count is scaled by a tile's share of the drones less one, and its space
    bound holds whatever a drone sees."""
    cfg = load_config(None, ["env=swarm", "env.n_drones=900", "env.control=shared"])
    params = SimParams.from_config(cfg)
    assert params.obs_scales()[5] == pytest.approx(1 / 8)
    lo, hi = observation_bounds(cfg.env, 900)
    assert hi[-1] == pytest.approx(899 / 8) and lo[-1] == 0


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["env.density=900", "env.width=50"], "width = 50 and density = 900 both set"),
        (
            ["env=swarm", "scenario=city", "env.n_drones=100", "env.obstacle_range=150"],
            "feel blocks past the tiles",
        ),
        (
            ["env=swarm", "scenario=nofly", "env.n_drones=100", "scenario.radius=[5,99]"],
            "exceeds a tile's side 111.111 m",
        ),
        (
            ["env=swarm", "scenario=nofly", "env.n_drones=100", "scenario.circles=[[50,50,5]]"],
            "placed in map coordinates",
        ),
        (["env.tile=8"], "2\\*margin must be < each tile's side"),
        (["env.density=0"], "density"),
        # a density that would make an absurd map is named itself, not by the map's size
        (["env.density=1e-300"], "env.density: must be >= 1"),
        (["env.density=nan"], "env.density: must be a finite number"),
        (["env.density=inf"], "env.density: must be a finite number"),
    ],
)
def test_swarm_settings_refused(overrides: list[str], message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        load_config(None, overrides)


def test_a_saved_swarm_config_recomposes_at_another_n(tmp_path: Path) -> None:
    """Under a density the saved config leaves the map out, so a run trained at N = 9 is
    flown at N = 10^4 (`flockctl eval RUN env.n_drones=10000`); a save that kept the map
    derived for its own N recomposes too."""
    import yaml

    from flockctl.config import to_yaml
    from flockctl.config.compose import compose_saved

    text = to_yaml(load_config(None, ["env=swarm"]))
    assert "width" not in yaml.safe_load(text)["env"]
    older = yaml.safe_load(text)
    older["env"] |= {"width": 100.0, "height": 100.0}
    for i, saved in enumerate((yaml.safe_load(text), older)):
        path = tmp_path / f"c{i}" / "config.yaml"
        path.parent.mkdir()
        path.write_text(yaml.safe_dump(saved))
        cfg = compose_saved(path, ["env.n_drones=10000"])[0]
        assert cfg.env.width == pytest.approx(1000 * (10000 / 900) ** 0.5)


def test_an_impossible_scene_is_refused_by_the_packing_bound() -> None:
    """Oler's bound by hand: points 2 m apart in an 18 m × 18 m box number at most
    (2/√3)·324/4 + 36/2 + 1 = 112.5; past ``RANDOM_COVER`` random placement is refused too;
    the corridor's drones share one start box, so the bound is that box's."""
    from flockctl.config import load_config
    from flockctl.sim.scene import check, packing_problem

    def world(n: int, *more: str) -> Any:
        cfg = load_config(None, [f"env.n_drones={n}", "env.width=20", "env.height=20",
                                 "env.margin=1", *more])  # fmt: skip
        return cfg.env, cfg.scenario

    assert "can never fit (at most 112 do)" in str(packing_problem(*world(113)))
    # 60 discs of 2 m cover 47 % of the 20 m × 20 m the centres' box grows to
    assert "would cover 47% of it, beyond the 45%" in str(packing_problem(*world(60)))
    assert packing_problem(*world(50)) is None
    check(*world(50))  # and it is drawn
    with pytest.raises(SceneError, match=r"1,000,000 starts 2 m apart .* can never fit"):
        check(*world(1_000_000))  # at once: nothing is drawn
    corridor = load_config(None, ["scenario=corridor", "env.n_drones=200"])
    assert "200 starts 2 m apart in a 13.5 m × 13.5 m box" in str(
        packing_problem(corridor.env, corridor.scenario)
    )
