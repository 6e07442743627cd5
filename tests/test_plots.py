"""The figures (flockctl.plots): structure, content, files written, animation.

Traces come from the real simulator (``simulate``), stacked from ``StepFrame``s here; the
step metrics are computed here with plain numpy, only so that the metric panels have data.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from matplotlib.collections import LineCollection
from matplotlib.container import ErrorbarContainer
from matplotlib.figure import Figure
from PIL import Image

import flockctl.plots.run as plot_run_module
from flockctl import plots
from flockctl.config import Config, reward_constants, to_yaml
from flockctl.io import EpisodeWriter
from flockctl.runs import RunError
from flockctl.sim import FlockSim, SimParams
from flockctl.trace import ARRAY_FIELDS, STEP_VECTORS, EpisodeTrace, StepFrame

GAINS = (5.0, 20.0, 1.0, 0.1, 0.25)  # baseline.gains: lands all drones on the default world
MIN_PNG_BYTES = 10_000
FIELDS = (*ARRAY_FIELDS, *STEP_VECTORS)


# --------------------------------------------------------------------------------------------
# helpers


def small_cfg(**reward: Any) -> Config:
    return Config.model_validate({"env": {"n_drones": 3, "t_max": 30}, "reward": reward})


def _metrics(sim: FlockSim) -> dict[str, float]:
    """Step metrics of flock 0 (enough for the panels; flockctl.measure.metrics defines them)."""
    air = ~sim.landed[0]
    p, v = sim.positions[0][air], sim.velocities[0][air]
    speed = np.linalg.norm(v, axis=1).sum()
    d = np.linalg.norm(p[:, None] - p[None], axis=-1)[np.triu_indices(len(p), 1)]
    return {
        "polarisation": float(np.linalg.norm(v.sum(0)) / speed) if speed > 0 else 0.0,
        "mean_flockmates": float(sim.flockmates[0][air].mean()) if air.any() else 0.0,
        "cohesion_radius": float(np.linalg.norm(p - p.mean(0), axis=1).max()) if air.any() else 0.0,
        "min_distance": float(d.min()) if d.size else float("inf"),
        "collisions": 0.0,
    }


def stack(frames: list[StepFrame], metadata: dict[str, str] | None = None) -> EpisodeTrace:
    """An EpisodeTrace from frames (what the MCAP reader returns)."""
    return EpisodeTrace(
        step=np.array([f.step for f in frames], dtype=np.int64),
        time=np.array([f.time for f in frames]),
        arrays={k: np.stack([getattr(f, k) for f in frames]) for k in FIELDS},
        penalty=np.array([f.penalty for f in frames]),
        reward=np.array([f.reward for f in frames]),
        metrics={k: np.array([f.metrics[k] for f in frames]) for k in frames[0].metrics},
        metadata=metadata or {"seed": "0"},
    )


def simulate(
    cfg: Config,
    steps: int | None = None,
    seed: int = 0,
    gains: tuple[float, ...] = GAINS,
    options: dict[str, Any] | None = None,
) -> EpisodeTrace:
    """Run one episode with constant gains until it ends (or ``steps``), as a trace."""
    sim = FlockSim(SimParams.from_config(cfg), batch=1)
    sim.reset([np.random.default_rng(seed)], options=options)
    frames = [StepFrame.from_sim(sim, 0, _metrics(sim))]
    g = np.broadcast_to(np.asarray(gains, dtype=float), (1, sim.n, 5))
    for _ in range(steps or cfg.env.t_max):
        sim.step(g)
        frames.append(StepFrame.from_sim(sim, 0, _metrics(sim)))
        if sim.terminated[0] or sim.truncated[0]:
            break
    return stack(frames, {"seed": str(seed)})


def landing_scene() -> dict[str, np.ndarray]:
    """Three drones 6 m from their destinations: two land within the 30 steps, one cannot."""
    p = np.array([[20.0, 20.0], [30.0, 20.0], [40.0, 20.0]])
    g = p + np.array([[6.0, 0.0], [0.0, 6.0], [60.0, 60.0]])
    return {"positions": p, "destinations": g}


@pytest.fixture(scope="module")
def trace() -> EpisodeTrace:
    return simulate(small_cfg())


@pytest.fixture(scope="module")
def landing_trace() -> EpisodeTrace:
    return simulate(small_cfg(), options=landing_scene())


def assert_png(path: Path) -> None:
    """The file exists, is not tiny, and is not a blank canvas."""
    assert path.is_file()
    assert path.stat().st_size > MIN_PNG_BYTES, path.stat().st_size
    pixels = np.asarray(Image.open(path).convert("RGB"), dtype=np.int64)
    assert pixels.std() > 10.0
    packed = pixels[..., 0] << 16 | pixels[..., 1] << 8 | pixels[..., 2]
    assert len(np.unique(packed)) > 50  # more than a few flat colours


# --------------------------------------------------------------------------------------------
# trajectories


def test_trajectories_draws_each_path_and_markers(trace: EpisodeTrace) -> None:
    fig = plots.trajectories(trace, small_cfg())
    assert isinstance(fig, Figure)
    (ax,) = fig.axes
    paths = [c for c in ax.collections if isinstance(c, LineCollection)]
    assert len(paths) == 1 and len(paths[0].get_segments()) == 3
    np.testing.assert_allclose(paths[0].get_segments()[1], trace.positions[:, 1])
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert {"drone 0", "drone 2", "start", "destination", "landed", "map"} <= set(legend)
    assert any(t.startswith("perception r_p = 25 m") for t in legend)
    assert "0/3 landed (0 %), 30 steps" in ax.get_title()
    assert ax.get_aspect() == 1.0


def test_trajectories_marks_landings_and_stragglers(landing_trace: EpisodeTrace) -> None:
    assert landing_trace.landed[-1].tolist() == [True, True, False]
    fig = plots.trajectories(landing_trace, small_cfg(), label="run x, seed 0")
    ax = fig.axes[0]
    assert ax.get_title().startswith("run x, seed 0\nTrajectories: 2/3 landed")
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "airborne at end" in legend
    offsets = [c.get_offsets() for c in ax.collections]
    land = plots._common.landing_steps(landing_trace)
    landing_points = landing_trace.positions[land[:2], [0, 1]]
    assert any(o.shape == (2, 2) and np.allclose(o, landing_points) for o in offsets)


# --------------------------------------------------------------------------------------------
# reward field and penalty


@pytest.mark.parametrize(
    "reward",
    [
        {"preset": "paper"},
        {"preset": "delivery"},
        {"preset": "paper", "flock_norm": "flockmates"},
        {"preset": "delivery", "flock_weight": 2.0, "endpoint_weight": 0.5},
    ],
)
def test_field_values_match_the_simulator(reward: dict[str, Any]) -> None:
    """The field is the simulator's step reward of drone 0 without r_p, wherever it stands."""
    cfg = Config.model_validate({"env": {"n_drones": 4}, "reward": reward})
    others = np.array([[30.0, 40.0], [45.0, 42.0], [80.0, 10.0]])
    dest = np.array([[90.0, 90.0], [5.0, 5.0], [5.0, 90.0], [95.0, 50.0]])
    probes = np.array([[35.0, 40.0], [60.0, 70.0], [10.0, 95.0], [0.0, 0.0]])
    expected = []
    for probe in probes:
        sim = FlockSim(SimParams.from_config(cfg))
        pos = np.vstack([probe, others])
        sim.reset([np.random.default_rng(0)], options={"positions": pos, "destinations": dest})
        sim.step(np.zeros((1, 4, 5)))  # zero gains and velocity: nobody moves
        np.testing.assert_allclose(sim.positions[0], pos)
        expected.append(sim.terms[0, 0, 3] + sim.penalty[0])
    got = plots.field_values(cfg, probes, others, dest[0])
    np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("preset", ["paper", "delivery"])
def test_reward_field_figure(preset: str) -> None:
    cfg = Config.model_validate({"reward": {"preset": preset}})
    fig = plots.reward_field(cfg)
    ax, _colorbar = fig.axes
    assert preset in ax.get_title() and "penalty r_p not included" in ax.get_title()
    assert "N = 9\n" in ax.get_title()
    others, dest = plots.default_scene(cfg)
    assert others.shape == (8, 2)
    z = np.asarray(ax.collections[0].get_array())
    if preset == "delivery":
        assert z.max() < 0.0  # an airborne step always costs (docs/model.md §3.2)
    else:
        assert z.min() > 0.0 and z.max() <= 2.0
    # The field peaks near the destination, not far from it.
    k = reward_constants(cfg.env, cfg.reward)
    assert k.k_e > 0
    near = plots.field_values(cfg, dest[None], others, dest)[0]
    far = plots.field_values(cfg, np.array([[0.0, 0.0]]), others, dest)[0]
    assert near > far


def test_reward_field_from_a_trace(trace: EpisodeTrace) -> None:
    others, dest = plots.scene_from_trace(trace, drone=1)
    np.testing.assert_array_equal(others, trace.positions[0][[0, 2]])
    np.testing.assert_array_equal(dest, trace.destinations[0][1])
    fig = plots.reward_field(small_cfg(), others, dest, grid=41)
    assert "N = 3\n" in fig.axes[0].get_title()


def test_reward_field_of_a_lone_drone_is_the_endpoint_term() -> None:
    cfg = Config.model_validate({"env": {"n_drones": 1}, "reward": {"preset": "paper"}})
    others, dest = plots.default_scene(cfg)
    assert others.shape == (0, 2)
    k_e = reward_constants(cfg.env, cfg.reward).k_e
    points = np.array([[0.0, 0.0], dest])
    expected = np.exp(-k_e * np.linalg.norm(points - dest, axis=1))
    np.testing.assert_allclose(plots.field_values(cfg, points, others, dest), expected)
    assert "N = 1\n" in plots.reward_field(cfg, grid=21).axes[0].get_title()


def test_field_values_in_blocks_equal_one_pass(monkeypatch: pytest.MonkeyPatch) -> None:
    cfg = Config()
    rng = np.random.default_rng(1)
    points, others = rng.uniform(0, 100, (50, 2)), rng.uniform(0, 100, (8, 2))
    whole = plots.field_values(cfg, points, others, np.array([50.0, 50.0]))
    monkeypatch.setattr(plots.reward, "CHUNK", 24)  # blocks of 3 points
    np.testing.assert_array_equal(
        plots.field_values(cfg, points, others, np.array([50.0, 50.0])), whole
    )


def test_penalty_curve_runs_from_a_to_two() -> None:
    cfg = Config()
    fig = plots.penalty_curve(cfg)
    (ax,) = fig.axes
    x, y = ax.lines[0].get_data()
    assert x[0] == 1 and x[-1] == cfg.env.t_max
    k_p = reward_constants(cfg.env, cfg.reward).k_p
    np.testing.assert_allclose(y[0], cfg.reward.a * np.exp(k_p))
    np.testing.assert_allclose(y[-1], 2.0)
    notes = " ".join(t.get_text() for t in ax.texts)
    assert "a = 0.01" in notes and "= 2" in notes


# --------------------------------------------------------------------------------------------
# time series


def test_gains_over_time(landing_trace: EpisodeTrace) -> None:
    cfg = small_cfg()
    fig = plots.gains_over_time(landing_trace, cfg)
    assert len(fig.axes) == 5
    for k, ax in enumerate(fig.axes):
        assert len(ax.lines) == 3 + 2  # one per drone, two limit lines
        x, y = ax.lines[2].get_data()  # the drone that never lands flies the whole episode
        np.testing.assert_allclose(x, landing_trace.time[1:])
        np.testing.assert_allclose(y, GAINS[k])
        assert [line.get_ydata()[0] for line in ax.lines[3:]] == [0.0, 20.0]  # the limits
        y_lo, y_hi = ax.get_ylim()
        assert y_lo < GAINS[k] < y_hi
        assert (
            ax.get_title(loc="right")
            == f"mean {GAINS[k]:.3g}, range [{GAINS[k]:.3g}, {GAINS[k]:.3g}]"
        )
    # A gain at or near a limit shows the limit; one far from both is fitted on its own.
    assert fig.axes[1].get_ylim()[1] > 20.0 and fig.axes[3].get_ylim()[0] < 0.0
    assert 4.0 < fig.axes[0].get_ylim()[0] < 5.0 < fig.axes[0].get_ylim()[1] < 6.0
    # A landed drone's gains are ignored (docs/model.md §2.5): its line stops at the landing.
    land = plots._common.landing_steps(landing_trace)[0]
    y0 = np.asarray(fig.axes[0].lines[0].get_ydata())
    assert np.isfinite(y0[:land]).all() and np.isnan(y0[land:]).all()
    assert "K_a" in fig.axes[0].get_ylabel() and "K_d" in fig.axes[4].get_ylabel()
    assert len(plots.gains_over_time(landing_trace).axes[0].lines) == 3


def test_metric_series(trace: EpisodeTrace) -> None:
    fig = plots.metric_series(trace, small_cfg())
    titles = [ax.get_title() for ax in fig.axes]
    assert len(fig.axes) == len(trace.metrics) + 2
    assert titles[0].startswith("polarisation") and titles[-1].startswith("cumulative return")
    _, cum = fig.axes[-1].lines[0].get_data()
    np.testing.assert_allclose(cum[-1], trace.reward[1:].sum())
    mind = fig.axes[titles.index("min. pair distance [m]")]
    assert len(mind.lines) == 2  # the series and the collision radius


# --------------------------------------------------------------------------------------------
# comparison and run folders


def fake_metrics(label: str, ret: float) -> dict[str, Any]:
    rets = [ret - 1.0, ret, ret + 1.0]
    episodes = [
        {
            "seed": s,
            "return": r,
            "arrival_fraction": 1.0,
            "steps": 240,
            "collisions": 0,
            "polarisation": 0.8,
        }
        for s, r in enumerate(rets)
    ]
    agg = {
        k: {
            "mean": float(np.mean([e[k] for e in episodes])),
            "iqm": 0.0,
            "std": 1.0,
            "ci_low": float(np.mean([e[k] for e in episodes])) - 2.5,
            "ci_high": float(np.mean([e[k] for e in episodes])) + 2.5,
            "n": 3,
        }
        for k in ("return", "arrival_fraction", "steps", "collisions", "polarisation")
    }
    return {
        "kind": "baseline",
        "label": label,
        "ci": "student-t 95%",
        "episodes": episodes,
        "aggregates": agg,
    }


def test_compare_runs_draws_mean_and_ci() -> None:
    a, b = fake_metrics("const", 148.0), fake_metrics("ppo", 200.0)
    del b["aggregates"]["collisions"]
    fig = plots.compare_runs([("const", a), ("ppo", b)])
    assert len(fig.axes) == len(plots.COMPARE_KEYS)
    ret = fig.axes[0]
    bars = [c for c in ret.containers if isinstance(c, ErrorbarContainer)]
    assert len(bars) == 2
    _, y = bars[1].lines[0].get_data()
    assert y[0] == 200.0
    segments = bars[1].lines[2][0].get_segments()
    np.testing.assert_allclose(segments[0][:, 1], [197.5, 202.5])  # the CI
    collisions = fig.axes[plots.COMPARE_KEYS.index("collisions")]
    assert any("no data: ppo" in t.get_text() for t in collisions.texts)


def make_run(root: Path, name: str, cfg: Config, metrics: dict[str, Any] | None) -> Path:
    run = root / name
    (run / "episodes").mkdir(parents=True)
    (run / "config.yaml").write_text(to_yaml(cfg))
    (run / "run.json").write_text(json.dumps({"kind": "baseline", "label": name, "seed": 0}))
    if metrics is not None:
        (run / "metrics.json").write_text(json.dumps(metrics))
    return run


def test_plot_runs_without_episodes_warns_and_skips(tmp_path: Path) -> None:
    cfg = small_cfg(preset="paper")
    a = make_run(tmp_path, "a", cfg, fake_metrics("a", 1.0))
    b = make_run(tmp_path, "b", cfg, fake_metrics("b", 2.0))
    warnings: list[str] = []
    written = plots.plot_runs([a, b], warn=warnings.append)
    names = sorted(str(p.relative_to(tmp_path)) for p in written)
    assert names == [
        "a/plots/compare.png",
        "a/plots/penalty.png",
        "a/plots/reward_field.png",
        "b/plots/penalty.png",
        "b/plots/reward_field.png",
    ]
    assert len(warnings) == 6 and all("\n" not in w for w in warnings)
    assert all("no episodes" in w for w in warnings)
    for p in written:
        assert_png(p)


def test_plot_runs_with_episodes(
    tmp_path: Path, landing_trace: EpisodeTrace, monkeypatch: pytest.MonkeyPatch
) -> None:
    run = make_run(tmp_path, "r", small_cfg(), None)
    for seed in (2, 1):
        (run / "episodes" / f"seed_{seed:06d}.mcap").write_bytes(b"")
    read: list[Path] = []

    def reader(path: Path) -> EpisodeTrace:
        read.append(path)
        return landing_trace

    monkeypatch.setattr(plot_run_module, "read_episode", reader)
    warnings: list[str] = []
    written = plots.plot_runs([run], warn=warnings.append)
    per_run = [p for p in plots.RUN_PLOTS if p.name != "training"]  # not a training run
    assert [p.name for p in written] == [f"{p.name}.png" for p in per_run]
    assert read == [run / "episodes" / "seed_000001.mcap"]  # first by name, read once
    assert warnings == []
    for p in written:
        assert_png(p)


def test_plot_runs_rejects_a_folder_that_is_not_a_run(tmp_path: Path) -> None:
    with pytest.raises(RunError, match=r"run\.json not found"):
        plots.plot_runs([tmp_path])
    make_run(tmp_path, "bad", small_cfg(), None)
    (tmp_path / "bad" / "config.yaml").write_text("env:\n  n_drones: -3\n")
    with pytest.raises(RunError, match="n_drones"):
        plots.plot_runs([tmp_path / "bad"])


def test_plot_runs_reads_real_mcap_episodes(tmp_path: Path) -> None:
    cfg = small_cfg()
    run = make_run(tmp_path, "r", cfg, None)
    sim = FlockSim(SimParams.from_config(cfg))
    sim.reset([np.random.default_rng(0)])
    meta = {"seed": "0", "config": to_yaml(cfg)}
    with EpisodeWriter(run / "episodes" / "seed_000000.mcap", meta) as w:
        w.write(StepFrame.from_sim(sim, 0, _metrics(sim)))
        for _ in range(10):
            sim.step(np.broadcast_to(np.asarray(GAINS), (1, 3, 5)))
            w.write(StepFrame.from_sim(sim, 0, _metrics(sim)))
    warnings: list[str] = []
    written = plots.plot_runs([run], warn=warnings.append)
    assert warnings == [] and len(written) == len(plots.RUN_PLOTS) - 1  # no training curves


def test_a_broken_episode_skips_its_plots_only(tmp_path: Path) -> None:
    run = make_run(tmp_path, "r", small_cfg(), None)
    (run / "episodes" / "seed_000000.mcap").write_bytes(b"not an mcap file")
    warnings: list[str] = []
    written = plots.plot_runs([run], warn=warnings.append)
    assert [p.name for p in written] == ["reward_field.png", "penalty.png"]
    assert len(warnings) == 3
    assert all("cannot read seed_000000.mcap" in w and "\n" not in w for w in warnings)


# --------------------------------------------------------------------------------------------
# saving, animation, headless


def test_saved_figures_are_not_blank(tmp_path: Path, trace: EpisodeTrace) -> None:
    cfg = small_cfg()
    figs = {
        "trajectories": plots.trajectories(trace, cfg),
        "gains": plots.gains_over_time(trace, cfg),
        "metrics": plots.metric_series(trace, cfg),
        "field": plots.reward_field(cfg, *plots.scene_from_trace(trace)),
        "penalty": plots.penalty_curve(cfg),
        "compare": plots.compare_runs([("a", fake_metrics("a", 1.0))]),
    }
    for name, fig in figs.items():
        assert_png(plots.save(fig, tmp_path / "sub" / f"{name}.png"))


def test_frame_steps_subsample_long_episodes() -> None:
    assert plots.frame_steps(5) == [0, 1, 2, 3, 4]
    steps = plots.frame_steps(801)
    assert len(steps) <= 301 and steps[0] == 0 and steps[-1] == 800
    assert plots.frame_steps(801, max_frames=10)[-1] == 800


def test_gif_renders_its_frames(tmp_path: Path, landing_trace: EpisodeTrace) -> None:
    calls: list[tuple[int, int]] = []
    out = plots.render_animation(
        landing_trace,
        tmp_path / "ep.gif",
        fps=10,
        progress=lambda i, n: calls.append((i, n)),
        cfg=small_cfg(),
        max_frames=8,
        dpi=50,
    )
    frames = len(plots.frame_steps(landing_trace.n_steps, 8))
    assert frames <= 10
    with Image.open(out) as gif:
        assert gif.n_frames == frames
        gif.seek(frames - 1)
        last = np.asarray(gif.convert("RGB"), dtype=np.int64)
    assert last.std() > 10.0
    assert calls[-1] == (frames, frames)


def test_animation_formats(
    tmp_path: Path, trace: EpisodeTrace, monkeypatch: pytest.MonkeyPatch
) -> None:
    with pytest.raises(plots.AnimationError, match=r"\.gif or \.mp4"):
        plots.render_animation(trace, tmp_path / "ep.avi")
    monkeypatch.setattr(plots.animate.FFMpegWriter, "isAvailable", classmethod(lambda c: False))
    with pytest.raises(plots.AnimationError, match=r"ffmpeg not found.*ep\.gif"):
        plots.render_animation(trace, tmp_path / "ep.mp4")
    assert not (tmp_path / "ep.mp4").exists()


def test_plots_do_not_touch_pyplot() -> None:
    code = "import sys, flockctl.plots; print('matplotlib.pyplot' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_run_plots_are_extensible(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A new plot is one RunPlot: skipped silently where ``when`` is false, warned about
    when its data is missing, written otherwise."""

    def curves(run: plots.RunData) -> Figure:
        raise plots.MissingData("no logs/progress.csv")

    extra = (
        plots.RunPlot(
            "training", curves, "training curves", when=lambda r: r.info["kind"] == "train"
        ),
        plots.RunPlot("penalty_again", lambda r: plots.penalty_curve(r.config), "test"),
    )
    monkeypatch.setattr(plot_run_module, "RUN_PLOTS", extra)
    run = make_run(tmp_path, "r", small_cfg(), None)
    warnings: list[str] = []
    assert [p.name for p in plots.plot_runs([run], warn=warnings.append)] == ["penalty_again.png"]
    assert warnings == []
    (run / "run.json").write_text(json.dumps({"kind": "train", "label": "r"}))
    plots.plot_runs([run], warn=warnings.append)
    assert warnings == ["r: skipped training.png: no logs/progress.csv"]


# --- swarms: thousands of drones as points ------------------------------------------------


@pytest.fixture(scope="module")
def swarm_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A recorded constant-gain episode of 1,200 drones in the swarm world (swarm layout)."""
    from flockctl.config import load_config
    from flockctl.measure.evaluation import constant, evaluate

    cfg = load_config(None, ["env=swarm", "env.n_drones=1200", "env.t_max=60"])
    folder = tmp_path_factory.mktemp("swarm")
    meta = {"config": to_yaml(cfg)}
    result = evaluate(cfg, constant(cfg.baseline.gains), [3], record_dir=folder, metadata=meta)
    return result.files[0]


def test_swarm_trajectories_shade_density_and_sample_paths(swarm_run: Path) -> None:
    from flockctl.io import read_episode
    from flockctl.plots._common import trace_config
    from flockctl.plots.swarm import SAMPLE, as_swarm

    trace = read_episode(swarm_run)
    assert as_swarm(trace) and trace.track is not None and trace.n_steps == 2  # steps 0, 60
    cfg = trace_config(trace)
    assert cfg is not None
    fig = plots.trajectories(trace, cfg)
    ax = fig.axes[0]
    assert "Swarm of 1,200" in ax.get_title()
    paths = [c for c in ax.collections if isinstance(c, LineCollection)]
    assert len(paths[0].get_segments()) == SAMPLE
    gains = plots.gains_over_time(trace, cfg)
    assert any("median" in t.get_text() for a in gains.axes for t in a.get_legend().get_texts())


def test_swarm_replay_moves_points_at_every_step(tmp_path: Path, swarm_run: Path) -> None:
    from flockctl.io import read_episode
    from flockctl.plots.animate import animation_steps

    trace = read_episode(swarm_run)
    steps = animation_steps(trace, max_frames=1000)
    assert len(steps) == 61  # the track, not the two frames
    out = plots.render_animation(trace, tmp_path / "swarm.gif", max_frames=6, dpi=40)
    with Image.open(out) as gif:
        assert gif.n_frames == len(animation_steps(trace, 6))
        gif.seek(gif.n_frames - 1)
        assert np.asarray(gif.convert("RGB"), dtype=np.int64).std() > 5.0


def test_field_values_under_a_flocking_tolerance_stay_within_it(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """With reward.flock_tolerance, the field keeps the others within the cut radius of each
    block of points: it moves by at most ε from the all-pairs field."""
    monkeypatch.setattr(plots.reward, "CHUNK", 2999 * 10)  # blocks of 10 points
    rng = np.random.default_rng(2)
    cut = Config.model_validate({"env": {"n_drones": 3000}, "reward": {"flock_tolerance": 1e-6}})
    exact = Config.model_validate({"env": {"n_drones": 3000}})
    others = rng.uniform(0, 3000, (2999, 2))
    points = others[rng.permutation(2999)[:500]] + rng.normal(0, 5, (500, 2))
    points = points[np.argsort(points[:, 1])]  # blocks of nearby points, as a grid's rows
    dest = np.array([100.0, 100.0])
    a, b = (plots.field_values(c, points, others, dest) for c in (cut, exact))
    assert np.abs(a - b).max() <= 1e-6 and not np.array_equal(a, b)


def test_many_obstacles_are_one_collection() -> None:
    """A few obstacles are hatched patches, the first labelled for the legend; a swarm's
    thousands of no-fly circles are one collection, every circle in it."""
    from matplotlib.collections import PatchCollection

    from flockctl.plots._common import MANY_OBSTACLES, draw_obstacles

    rows = np.zeros((MANY_OBSTACLES + 1, 5))
    rows[:, 1:4] = np.random.default_rng(0).uniform(5, 50, (len(rows), 3))
    few = Figure().subplots()
    draw_obstacles(few, rows[:4])
    assert len(few.patches) == 4 and few.patches[0].get_label() == "obstacles"
    assert few.patches[0].get_hatch() == "//"
    many = Figure().subplots()
    draw_obstacles(many, rows)
    (collection,) = [c for c in many.collections if isinstance(c, PatchCollection)]
    assert len(collection.get_paths()) == len(rows) and not many.patches
