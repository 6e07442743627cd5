"""The reward landscape: the per-step reward over the map (paper figure 16) and the time
penalty r_p(t) (figure 17), both from the configured preset and derived constants (docs/model.md
§3)."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure
from numpy.typing import ArrayLike

from flockctl.config import Config, reward_constants
from flockctl.plots._common import draw_map, draw_obstacles, fit_view, new_figure, obstacles_of
from flockctl.sim.params import cut_radius
from flockctl.trace import EpisodeTrace
from flockctl.types import FloatArray

GRID = 201
"""Grid points per map side of the reward field."""
CHUNK = 1 << 21
"""Point-drone pairs per block in ``field_values`` (16 MB of float64 distances)."""


def field_values(
    cfg: Config, points: FloatArray, others: FloatArray, dest: FloatArray
) -> FloatArray:
    """(M,) step reward without the time penalty of an airborne drone at each of ``points``.

    ``points`` (M, 2), the other drones ``others`` (N−1, 2), all airborne, the drone's
    destination ``dest`` (2,). Preset ``paper``: r_f + r_e; ``delivery``:
    w_f·r_f + w_e·r_e − (w_f + w_e). r_f, r_e as eqs. 22–23 with docs/model.md §3.1 constants.
    """
    r = cfg.reward
    k = reward_constants(cfg.env, r)
    r_f = np.zeros(len(points))
    # Under a flocking tolerance the sum keeps, for each block of points, the others within
    # the cut radius R of the block's bounds, as the simulator's cut sum does (§3.1).
    cut = cut_radius(r.flock_tolerance, k.k_f) if r.flock_norm == "others" else 0.0
    # Blocks of points keep the (block, N−1) distance matrix small for large flocks.
    block = max(1, CHUNK // max(len(others), 1))
    for a in range(0, len(points) if len(others) else 0, block):
        chunk = points[a : a + block]
        near = others
        if cut > 0:
            lo, hi = chunk.min(axis=0) - cut, chunk.max(axis=0) + cut
            near = others[((others >= lo) & (others <= hi)).all(axis=1)]
        d = np.linalg.norm(chunk[:, None, :] - near[None, :, :], axis=-1)
        pair = np.exp(-k.k_f * d)
        if r.flock_norm == "flockmates":
            mates = d <= cfg.env.perception_radius
            count = mates.sum(axis=1)
            total = np.where(mates, pair, 0.0).sum(axis=1)
            r_f[a : a + block] = np.divide(total, count, out=np.zeros(len(d)), where=count > 0)
        else:
            r_f[a : a + block] = pair.sum(axis=1) / len(others)  # 1/(N−1) Σ_j (§3.1)
    r_e = np.exp(-k.k_e * np.linalg.norm(points - dest, axis=-1))
    if r.preset == "delivery":
        w_f, w_e = r.flock_weight, r.endpoint_weight
        return w_f * r_f + w_e * r_e - (w_f + w_e)
    return r_f + r_e


def field_formula(cfg: Config) -> str:
    """The plotted expression of the configured preset, for titles."""
    r = cfg.reward
    if r.preset == "delivery":
        return (
            f"delivery: {r.flock_weight:g}·r_f + {r.endpoint_weight:g}·r_e "
            f"− {r.flock_weight + r.endpoint_weight:g} (time penalty r_p not included)"
        )
    return "paper: r_f + r_e (time penalty r_p not included)"


def default_scene(cfg: Config) -> tuple[FloatArray, FloatArray]:
    """(others (N−1, 2), destination (2,)): N−1 drones on a ring at the map centre, radius
    0.15 of the shorter side, and a destination at 80 % of the way to the top-right corner."""
    e = cfg.env
    m = e.n_drones - 1
    angle = 2.0 * np.pi * np.arange(m) / max(m, 1)
    centre = np.array([0.5 * e.width, 0.5 * e.height])
    ring = centre + 0.15 * min(e.width, e.height) * np.stack([np.cos(angle), np.sin(angle)], 1)
    return ring, np.array([0.8 * e.width, 0.8 * e.height])


def scene_from_trace(
    trace: EpisodeTrace, drone: int = 0, step: int = 0
) -> tuple[FloatArray, FloatArray]:
    """(others, destination) of ``drone`` at recorded step index ``step`` of an episode."""
    pos = np.asarray(trace.positions[step], dtype=np.float64)
    others = np.delete(pos, drone, axis=0)
    return others, np.asarray(trace.destinations[step][drone], dtype=np.float64)


def reward_field(
    cfg: Config,
    positions: FloatArray | None = None,
    destination: FloatArray | None = None,
    grid: int = GRID,
    label: str | None = None,
    obstacles: FloatArray | None = None,
) -> Figure:
    """Figure 16: the reward a drone would earn at each map point, the others posed at
    ``positions`` (N−1, 2), its destination ``destination`` (2,); default ``default_scene``.
    ``label`` (e.g. which drone of which episode) heads the title."""
    if positions is None or destination is None:
        positions, destination = default_scene(cfg)
    others = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
    dest = np.asarray(destination, dtype=np.float64).reshape(2)
    e = cfg.env
    # The grid spans the map and every posed point: drones may leave the map (docs/model.md §2).
    pts = np.vstack([others, dest[None]])
    lo = np.minimum(pts.min(axis=0), 0.0)
    hi = np.maximum(pts.max(axis=0), [e.width, e.height])
    xs, ys = np.linspace(lo[0], hi[0], grid), np.linspace(lo[1], hi[1], grid)
    gx, gy = np.meshgrid(xs, ys)
    values = field_values(cfg, np.stack([gx.ravel(), gy.ravel()], 1), others, dest)
    z = values.reshape(gx.shape)
    fig = new_figure(7.5, 6.2, square=True)
    ax = fig.subplots()
    mesh = ax.pcolormesh(gx, gy, z, shading="auto", cmap="viridis")
    ax.contour(
        gx,
        gy,
        z,
        levels=10,
        colors="white",
        linewidths=0.5,
        alpha=0.6,
        negative_linestyles="solid",
    )
    fig.colorbar(mesh, ax=ax, label="step reward of the drone at (x, y) [-]")
    if (lo < 0).any() or (hi > [e.width, e.height]).any():  # else the map is the plot's frame
        draw_map(ax, e)
    # Obstacles outlined: inside one a drone pays reward.incursion_penalty per step on top.
    draw_obstacles(ax, obstacles_of(None, cfg) if obstacles is None else obstacles)
    ax.scatter(
        others[:, 0],
        others[:, 1],
        s=40,
        c="white",
        edgecolors="black",
        zorder=3,
        label=f"other drones ({len(others)})",
    )
    ax.scatter(
        dest[0], dest[1], s=90, marker="x", c="red", linewidths=2.5, zorder=3, label="destination"
    )
    fit_view(ax, e, pts, pad=0.0)
    ax.legend(loc="lower left", fontsize=8, framealpha=0.8)
    head = f"{label}\n" if label else ""
    ax.set_title(f"{head}Reward field, N = {len(others) + 1}\n{field_formula(cfg)}", fontsize=10)
    return fig


def penalty_curve(cfg: Config) -> Figure:
    """Figure 17: r_p(t) = a·exp(k_p·t) for t = 1..T_max, start a and end value 2 marked."""
    a = cfg.reward.a
    t_max = cfg.env.t_max
    k_p = reward_constants(cfg.env, cfg.reward).k_p
    t = np.arange(1, t_max + 1)
    r_p = a * np.exp(k_p * t)
    fig = new_figure(7.0, 4.2)
    ax = fig.subplots()
    ax.plot(t, r_p, color="C3", lw=2, label=r"$r_p(t) = a\,e^{k_p t}$")
    ax.axhline(2.0, color="0.4", ls=":", lw=1, label="2 = max of r_f + r_e")
    ax.plot([1, t_max], [r_p[0], r_p[-1]], "o", color="C3")
    ax.annotate(
        f"start: r_p(1) = {r_p[0]:.4g} ≈ a = {a:g}",
        (1, r_p[0]),
        xytext=(0.08, 0.25),
        textcoords="axes fraction",
        arrowprops={"arrowstyle": "->", "color": "0.3"},
    )
    ax.annotate(
        f"end: r_p(T_max = {t_max}) = {r_p[-1]:.3g}",
        (t_max, r_p[-1]),
        xytext=(0.35, 0.8),
        textcoords="axes fraction",
        arrowprops={"arrowstyle": "->", "color": "0.3"},
    )
    ax.set_xlim(0, t_max * 1.02)
    ax.set_ylim(-0.04, 2.15)  # the start marker at a ≈ 0.01 stays visible
    ax.set_xlabel("step t [steps]")
    dt = cfg.env.dt

    def to_s(steps: ArrayLike) -> ArrayLike:
        return np.asarray(steps) * dt

    def to_steps(seconds: ArrayLike) -> ArrayLike:
        return np.asarray(seconds) / dt

    top = ax.secondary_xaxis("top", functions=(to_s, to_steps))
    top.set_xlabel("time [s]")
    ax.set_ylabel("penalty r_p [-]")
    ax.legend(loc="upper left", fontsize=9)
    ax.set_title(
        f"Time penalty (preset {cfg.reward.preset}), k_p = ln(2/a)/T_max = {k_p:.4g} /step"
    )
    return fig
