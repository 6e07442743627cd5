"""The state-feedback law (docs/model.md §6.1): five gains as an affine function of a few
per-drone features, clipped to the gain box.

A learned schedule can only beat the constant law where the best gains depend on the state.
This law is the simplest such schedule, and a yardstick above the constant one: tuned by the
same CMA-ES (``flockctl.baselines.tuner``), started at the tuned constant law (weights 0), it
says how much any schedule of this family gains in a world. Every feature is computed from the
drone's own observation (§4.1), so the learned policy always sees at least as much.

In box units (``c`` the constant, ``W`` one row of weights per gain):

    K_i = lo + (hi − lo) · clip(c + W · f_i, 0, 1)

with ``f_i`` the drone's features, each in [0, 1] (``FEATURES``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numba as nb
import numpy as np

from flockctl.config import Config
from flockctl.errors import UserError
from flockctl.measure.evaluation import Controller, EvalResult, Reference
from flockctl.sim import N_GAINS, FlockSim, SimParams
from flockctl.sim.layout import layout_name, observation_columns
from flockctl.types import FloatArray

VERSION = 1
"""Format of ``feedback.json``; a file of another version is refused."""

FEATURES = ("distance", "speed", "mates", "spacing", "obstacle")
"""The features, each in [0, 1]: distance to the destination over the map's diagonal h; speed
over v_ref; flockmates within r_p over the count's normaliser (N − 1); spacing, 1/(r_p·|V_S|)
(the nearest flockmate's distance over r_p when it is the only one; 1 with none); and, in a
world whose observation has the obstacle features, the nearest obstacle's distance over r_o."""


class FeedbackError(UserError):
    """A feedback law that cannot serve here (its file, its layout, its numbers)."""


def features_of(params: SimParams) -> tuple[str, ...]:
    """The features a world's observation offers: all but ``obstacle`` without obstacle
    features."""
    return FEATURES if params.obstacle_features else FEATURES[:-1]


def n_params(n_features: int) -> int:
    """Parameters of a law on ``n_features`` features: five constants and 5 × F weights."""
    return N_GAINS * (1 + n_features)


class Features:
    """Computes the features (B, N, F) from a simulator's observation (B, N, D)."""

    def __init__(self, params: SimParams) -> None:
        obs = params.env.obs
        cols = observation_columns(
            obs.frame, params.obstacle_features, obs.wind, obs.beams, obs.stall
        )
        self.names = features_of(params)
        self.index = {c.name: i for i, c in enumerate(cols)}
        scale = params.column_scales()
        self.unscale = {c.name: 1.0 / scale[c.scale] for c in cols}
        e = params.env
        self.relative = obs.frame == "relative"
        self.h = params.h
        self.v_ref = 10.0 if e.v_max is None else e.v_max
        self.per_mate = 1.0 / (e.tile_share - 1) if e.tile_share > 1 else 0.0
        self.r_p = e.perception_radius

    def _raw(self, obs: np.ndarray, name: str) -> np.ndarray:
        return obs[..., self.index[name]].astype(np.float64) * self.unscale[name]

    def __call__(self, obs: np.ndarray) -> FloatArray:
        """(…, F) features of observations (…, D)."""
        if self.relative:
            dx, dy = self._raw(obs, "(g-p).x"), self._raw(obs, "(g-p).y")
        else:
            dx = self._raw(obs, "g.x") - self._raw(obs, "p.x")
            dy = self._raw(obs, "g.y") - self._raw(obs, "p.y")
        out = [
            np.minimum(np.hypot(dx, dy) / self.h, 1.0),
            np.minimum(np.hypot(self._raw(obs, "v.x"), self._raw(obs, "v.y")) / self.v_ref, 1.0),
            np.minimum(self._raw(obs, "|F|") * self.per_mate, 1.0),
        ]
        sep = np.hypot(self._raw(obs, "V_S.x"), self._raw(obs, "V_S.y")) * self.r_p
        out.append(np.minimum(1.0 / np.maximum(sep, 1e-12), 1.0))
        if "obstacle" in self.names:
            out.append(np.minimum(obs[..., self.index["d_near"]].astype(np.float64), 1.0))
        return np.stack(out, axis=-1)

    def packed(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """What ``_fly`` reads: the columns (g.x or (g−p).x, p.x or −1, g.y …, p.y …, v.x,
        v.y, |F|, V_S.x, V_S.y, d_near or −1), their unscaling factors, and the norms
        (h, v_ref, the count's normaliser, r_p)."""
        names: tuple[str | None, ...] = (
            ("(g-p).x", None, "(g-p).y", None) if self.relative else ("g.x", "p.x", "g.y", "p.y")
        )
        names += ("v.x", "v.y", "|F|", "V_S.x", "V_S.y")
        names += ("d_near",) if "obstacle" in self.names else (None,)
        cols = np.array([self.index[n] if n else -1 for n in names], dtype=np.int64)
        unscale = np.array([self.unscale[n] if n else 0.0 for n in names])
        unscale[-1] = 1.0  # d_near is read as it is
        norms = np.array([self.h, self.v_ref, self.per_mate, self.r_p])
        return cols, unscale, norms


@nb.njit(cache=True, fastmath=True)
def _fly(
    obs: np.ndarray,
    x: np.ndarray,
    cols: np.ndarray,
    unscale: np.ndarray,
    norms: np.ndarray,
    lo: np.ndarray,
    span: np.ndarray,
    out: np.ndarray,
) -> None:
    """``law_gains(x, Features(obs))`` in one compiled pass (the tune flies it every step of
    every candidate; in NumPy it cost more than the simulator)."""
    n_flocks, n_drones = obs.shape[0], obs.shape[1]
    nf = x.shape[1] // 5 - 1
    f = np.empty(nf)
    for b in range(n_flocks):
        for i in range(n_drones):
            o = obs[b, i]
            dx = o[cols[0]] * unscale[0]
            dy = o[cols[2]] * unscale[2]
            if cols[1] >= 0:
                dx -= o[cols[1]] * unscale[1]
                dy -= o[cols[3]] * unscale[3]
            f[0] = min(math.sqrt(dx * dx + dy * dy) / norms[0], 1.0)
            vx, vy = o[cols[4]] * unscale[4], o[cols[5]] * unscale[5]
            f[1] = min(math.sqrt(vx * vx + vy * vy) / norms[1], 1.0)
            f[2] = min(o[cols[6]] * unscale[6] * norms[2], 1.0)
            sx, sy = o[cols[7]] * unscale[7], o[cols[8]] * unscale[8]
            sep = math.sqrt(sx * sx + sy * sy) * norms[3]
            f[3] = min(1.0 / max(sep, 1e-12), 1.0)
            if nf > 4:
                f[4] = min(o[cols[9]], 1.0)
            for k in range(5):
                s = x[b, k]
                for j in range(nf):
                    s += x[b, 5 + k * nf + j] * f[j]
                out[b, i, k] = lo[k] + min(max(s, 0.0), 1.0) * span[k]


def law_gains(x: FloatArray, feats: FloatArray, low: FloatArray, high: FloatArray) -> FloatArray:
    """(B, N, 5) gains of flock b's law ``x[b]`` (B, 5 + 5F) on its drones' features (B, N, F)."""
    f = feats.shape[-1]
    c = x[:, :N_GAINS]
    w = x[:, N_GAINS:].reshape(-1, N_GAINS, f)
    unit = np.clip(c[:, None, :] + np.einsum("bkf,bnf->bnk", w, feats), 0.0, 1.0)
    return low + unit * (high - low)


def per_flock_law(cfg: Config, x: FloatArray) -> Controller:
    """Controller flying law ``x[b]`` (B, 5 + 5F) in flock b (a tune's candidates × seeds),
    or one law ``x`` (1, 5 + 5F) in every flock."""
    params = SimParams.from_config(cfg)
    cols, unscale, norms = Features(params).packed()
    x = np.ascontiguousarray(x, dtype=np.float64)
    lo, span = params.gain_low, params.gain_high - params.gain_low

    def act(sim: FlockSim) -> FloatArray:
        out = np.empty((sim.batch, sim.n, N_GAINS))
        rows = x if len(x) == sim.batch else np.broadcast_to(x[:1], (sim.batch, x.shape[1]))
        _fly(sim.obs, np.ascontiguousarray(rows), cols, unscale, norms, lo, span, out)
        return out

    return act


def to_unit(gains: Sequence[float], cfg: Config) -> FloatArray:
    """Gains (5,) in box units [0, 1]^5."""
    lo = np.asarray(cfg.env.action.low, dtype=np.float64)
    hi = np.asarray(cfg.env.action.high, dtype=np.float64)
    return (np.clip(np.asarray(gains, dtype=np.float64), lo, hi) - lo) / np.maximum(hi - lo, 1e-12)


@dataclass(frozen=True)
class FeedbackLaw:
    """A tuned law: constants ``c`` and weights ``W`` in box units, on ``features``, for an
    observation ``layout``."""

    constant: tuple[float, ...]
    """c, (5,) in box units [0, 1]."""
    weights: tuple[tuple[float, ...], ...]
    """W, one row of F weights per gain."""
    features: tuple[str, ...]
    layout: str
    """The observation layout the features are read from (``layout_name``)."""

    @classmethod
    def start(cls, cfg: Config, gains: Sequence[float]) -> FeedbackLaw:
        """The law with weights 0 at constant ``gains``: the constant law itself."""
        names = features_of(SimParams.from_config(cfg))
        zero = tuple((0.0,) * len(names) for _ in range(N_GAINS))
        return cls(tuple(map(float, to_unit(gains, cfg))), zero, names, layout_of(cfg))

    @classmethod
    def from_vector(cls, cfg: Config, x: Sequence[float]) -> FeedbackLaw:
        names = features_of(SimParams.from_config(cfg))
        v = np.asarray(x, dtype=np.float64)
        w = v[N_GAINS:].reshape(N_GAINS, len(names))
        c = np.clip(v[:N_GAINS], 0.0, 1.0)
        return cls(
            tuple(map(float, c)), tuple(tuple(map(float, r)) for r in w), names, layout_of(cfg)
        )

    @property
    def vector(self) -> FloatArray:
        """(5 + 5F,) the parameters as the search sees them."""
        return np.concatenate([self.constant, np.asarray(self.weights).reshape(-1)])

    def constant_gains(self, cfg: Config) -> tuple[float, ...]:
        """The law at weights 0, in gain units (the constant it started from when untuned)."""
        lo = np.asarray(cfg.env.action.low, dtype=np.float64)
        hi = np.asarray(cfg.env.action.high, dtype=np.float64)
        return tuple(map(float, lo + np.asarray(self.constant) * (hi - lo)))

    def controller(self, cfg: Config) -> Controller:
        """The law for ``evaluate``: every drone of every flock."""
        return per_flock_law(cfg, self.vector[None, :])

    def as_dict(self) -> dict[str, Any]:
        """``feedback.json``'s law."""
        return {
            "law": "feedback",
            "version": VERSION,
            "layout": self.layout,
            "features": list(self.features),
            "constant": list(self.constant),
            "weights": [list(r) for r in self.weights],
        }

    @classmethod
    def read(cls, file: Path, cfg: Config) -> FeedbackLaw:
        """The law of ``feedback.json``, checked against the world of ``cfg`` (its features
        and observation layout, finite numbers of the right shape) before anything flies it."""
        from flockctl.runs import read_json

        data = read_json(file)
        if not isinstance(data, dict) or data.get("law") != "feedback":
            raise FeedbackError(f"{file} holds no feedback law (baseline tune --law feedback)")
        if data.get("version") != VERSION:
            raise FeedbackError(
                f"{file} is feedback law version {data.get('version')!r}, this flockctl reads "
                f"{VERSION}: tune it again"
            )
        names = features_of(SimParams.from_config(cfg))
        if tuple(data.get("features") or ()) != names or data.get("layout") != layout_of(cfg):
            raise FeedbackError(
                f"{file} reads features {data.get('features')} of layout {data.get('layout')!r}; "
                f"this world observes {list(names)} in {layout_of(cfg)!r}"
            )
        c: Any = data.get("constant")
        w: Any = data.get("weights")
        if not (_numbers(c, N_GAINS) and isinstance(w, list) and len(w) == N_GAINS):
            raise FeedbackError(f"{file}: 'constant' must be 5 numbers, 'weights' 5 rows")
        if not all(_numbers(r, len(names)) for r in w):
            raise FeedbackError(f"{file}: every row of 'weights' must be {len(names)} numbers")
        if not all(0.0 <= v <= 1.0 for v in c):
            raise FeedbackError(f"{file}: 'constant' must lie in [0, 1] (box units)")
        return cls(
            tuple(map(float, c)), tuple(tuple(map(float, r)) for r in w), names, layout_of(cfg)
        )


def _numbers(v: object, n: int) -> bool:
    return (
        isinstance(v, list)
        and len(v) == n
        and all(isinstance(x, int | float) and not isinstance(x, bool) for x in v)
        and all(math.isfinite(x) for x in v)
    )


def layout_of(cfg: Config) -> str:
    """The observation layout name of ``cfg``'s world."""
    params = SimParams.from_config(cfg)
    obs = cfg.env.obs
    return layout_name(obs.frame, params.obstacle_features, obs.wind, obs.beams, obs.stall)


def tuned_law(path: Path, cfg: Config) -> tuple[FeedbackLaw, str] | None:
    """The feedback law of a tune run folder (its ``feedback.json``) and where it came from;
    None for a folder without one or a bare ``best_gains.json`` (a constant tune). The world
    is checked by ``tuned_gains`` on the same folder; here the layout and the numbers."""
    file = path / "feedback.json"
    if not (path.is_dir() and file.exists()):
        return None
    return FeedbackLaw.read(file, cfg), str(file)


def feedback_reference(cfg: Config, result: EvalResult, path: Path | None) -> Reference | None:
    """The feedback law of tune run ``path`` on the seeds of ``result`` (an ``EvalResult``),
    paired with it; None without a law there."""
    from flockctl.measure.evaluation import reference

    found = tuned_law(path, cfg) if path is not None else None
    if found is None:
        return None
    law, source = found
    return reference(
        cfg, result, law.constant_gains(cfg), source, (law.controller(cfg), law.as_dict())
    )
