"""Numeric parameters of the simulator, packed for the compiled kernels.

The kernels take one flat ``float64`` array instead of a dozen scalars: numba's dispatcher
types an array in nanoseconds, a tuple of scalars in microseconds, and the fused step is
called tens of thousands of times per second. The index constants below name every slot;
``SimParams`` is the readable Python view, built from the typed config in one place.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import assert_never

import numpy as np

from flockctl.config import (
    Config,
    EnvConfig,
    PaperReward,
    RewardConfig,
    ScenarioConfig,
    UniformScenario,
)
from flockctl.config.derived import reward_constants
from flockctl.config.schema import CityScenario, CorridorScenario, CrossingScenario, NoflyScenario
from flockctl.sim.layout import observation_columns
from flockctl.sim.scene import obstacle_grid
from flockctl.types import FloatArray

# Slots of the packed parameter vector (see ``SimParams.pack``).
DT = 0  # time step [s]
R_P = 1  # perception radius r_p [m]
V_MAX = 2  # speed limit [m/s], +inf when disabled
A_MAX = 3  # acceleration limit [m/s^2], +inf when disabled
ARRIVAL = 4  # landing distance [m]
T_MAX = 5  # episode limit and penalty horizon [steps]
K_F = 6  # flocking reward constant [1/m]
K_E = 7  # endpoint reward constant [1/m]
PEN_A = 8  # penalty start a
K_P = 9  # penalty growth [1/step]
W_ARRIVAL = 10  # episodic arrival weight (preset paper)
W_F = 11  # flocking weight (preset delivery)
W_E = 12  # endpoint weight (preset delivery)
BONUS = 13  # landing bonus (preset delivery)
PRESET = 14  # 0 = paper, 1 = delivery
FLOCK_NORM = 15  # 0 = others (N - 1), 1 = flockmates |F_i|
NORMALIZE = 16  # 1 = normalised observation
FRAME = 17  # 0 = paper (absolute p, g), 1 = relative (g - p)
WIDTH = 18  # map width [m]
HEIGHT = 19  # map height [m]
H = 20  # map diagonal h [m]
OBS_V = 21  # observation scale of velocities [s/m]
OBS_C = 22  # of the cohesion vector [1/m]
OBS_X = 23  # of x positions [1/m]
OBS_Y = 24  # of y positions [1/m]
OBS_H = 25  # of g − p in the relative frame [1/m]
OBS_N = 26  # of the flockmate count [-]
OBST_RANGE = 27  # range r_o of the avoidance field [m]
OBST_CIRC = 28  # circulation weight c [-]
OBST_WEIGHT = 29  # weight w_o of V_O under K_s [-]
OBST_DMIN = 30  # d_min of the field's 1/d [m]
INCURSION = 31  # penalty per step inside an obstacle [-]
WINDY = 32  # 1 = wind blows (mean or gusts)
WIND_MX = 33  # mean wind x [m/s^2]
WIND_MY = 34  # mean wind y [m/s^2]
GUST_STD = 35  # gust sigma [m/s^2]
GUST_TAU = 36  # gust correlation time [s]
OBS_OBST = 37  # 1 = obstacle features in the observation
OBS_WIND = 38  # 1 = wind features in the observation
OBS_W = 39  # observation scale of the wind [s^2/m] (1/a_max)
COLLISION = 40  # penalty per step and other airborne drone in contact (preset delivery) [-]
COLLISION_R2 = 41  # squared contact distance: env.collision_radius² [m²]
OBS_BEAMS = 42  # 1 = the four range readings in the observation
BEAM_RANGE = 43  # their range [m]
OBS_STALL = 44  # 1 = the stall feature in the observation (and its counter kept)
STALL_WINDOW = 45  # steps of no progress at which it reads 1
STALL_MARGIN = 46  # least new approach to the destination that counts as progress [m]
FLOCK_CUT = 47  # R of the cut flocking sum [m]; 0 = every pair (reward.flock_tolerance 0)
GRID_GUIDANCE = 48  # 1 = flockmates found on a grid of r_p cells (env.neighbours), 0 = sweep
TILES_X = 49  # cells across the obstacles' grid: the map's tiles (env.tile; 1 when untiled)
TILES_Y = 50  # or, in a tiled city, its blocks (scene.obstacle_grid); cells up the map
TILE_W = 51  # a cell's width [m]
TILE_H = 52  # a cell's height [m]
OBST_REACH = 53  # how far an obstacle can matter: r_o, or the beams' range when longer [m]
N_SLOTS = 54

D_MIN = 0.1
"""d_min of the avoidance field [m]: its 1/d stops growing inside 10 cm (docs/model.md §11.1)."""

PRESETS = ("paper", "delivery")
FLOCK_NORMS = ("others", "flockmates")
FRAMES = ("paper", "relative")


def obs_dim(
    frame: str,
    obstacles: bool = False,
    wind: bool = False,
    beams: bool = False,
    stall: bool = False,
) -> int:
    """Length of one drone's observation: 15 in the paper's frame, 13 in the relative one,
    plus 3 obstacle, 4 beam, 2 wind and 1 stall features when on."""
    return len(observation_columns(frame, obstacles, wind, beams, stall))


def cut_radius(tolerance: float, k_f: float) -> float:
    """R past which a pair adds less than ``tolerance`` to the flocking sum: ln(1/ε)/k_f
    (docs/model.md §3.1); 0, no cut, for a tolerance of 0."""
    if tolerance <= 0.0 or k_f <= 0.0:
        return 0.0
    return math.log(1.0 / tolerance) / k_f


GRID_ABOVE = 256
"""``env.neighbours=auto`` finds the flockmates of a flock of more drones than this on a grid."""


def grid_guidance(env: EnvConfig) -> bool:
    """Whether ``env``'s flockmates are found on a grid of r_p cells rather than by sweep."""
    if env.perception_radius <= 0.0 or env.neighbours == "sweep":
        return False
    return env.neighbours == "grid" or env.n_drones > GRID_ABOVE


def has_obstacles(scenario: ScenarioConfig) -> bool:
    """Whether a scenario's world holds obstacles (fixed ones, or drawn per episode)."""
    match scenario:
        case NoflyScenario(count=count):
            drawn = count > 0
        case CityScenario():
            drawn = True
        case UniformScenario() | CrossingScenario() | CorridorScenario():
            drawn = False
        case _:
            assert_never(scenario)
    return bool(scenario.circles or scenario.boxes or drawn)


def obstacle_features(env: EnvConfig, scenario: ScenarioConfig) -> bool:
    """``env.obs.obstacles`` resolved: ``auto`` means on when the world has obstacles."""
    wanted = env.obs.obstacles
    return has_obstacles(scenario) if wanted == "auto" else bool(wanted)


@dataclass(frozen=True)
class SimParams:
    """Everything the kernels need, derived from ``env`` and ``reward`` config (docs/model.md
    §2-4)."""

    n_drones: int
    env: EnvConfig
    reward: RewardConfig
    scenario: ScenarioConfig
    h: float
    k_f: float
    k_e: float
    k_p: float
    gain_low: FloatArray
    gain_high: FloatArray

    @classmethod
    def from_config(cls, cfg: Config) -> SimParams:
        """Derive the numeric parameters of ``cfg`` (``k_f``, ``k_e``, ``k_p`` per docs/model.md
        §3.1)."""
        return cls.from_parts(cfg.env, cfg.reward, cfg.scenario)

    @classmethod
    def from_parts(
        cls, env: EnvConfig, reward: RewardConfig, scenario: ScenarioConfig | None = None
    ) -> SimParams:
        """Derive the numeric parameters from the config groups the simulator reads."""
        k = reward_constants(env, reward)
        return cls(
            n_drones=env.n_drones,
            env=env,
            reward=reward,
            scenario=scenario or UniformScenario(),
            h=k.h,
            k_f=k.k_f,
            k_e=k.k_e,
            k_p=k.k_p,
            gain_low=np.asarray(env.action.low, dtype=np.float64),
            gain_high=np.asarray(env.action.high, dtype=np.float64),
        )

    @property
    def grid_guidance(self) -> bool:
        """Whether flockmates are found on a grid (``env.neighbours``; docs/model.md §2.2)."""
        return grid_guidance(self.env)

    @property
    def obstacle_features(self) -> bool:
        """Whether the observation carries the obstacle features."""
        return obstacle_features(self.env, self.scenario)

    @property
    def obs_dim(self) -> int:
        """Per-drone observation length."""
        obs = self.env.obs
        return obs_dim(obs.frame, self.obstacle_features, obs.wind, obs.beams, obs.stall)

    def pack(self) -> FloatArray:
        """The flat parameter vector the kernels read, slots named by this module's constants."""
        e, r = self.env, self.reward
        p = np.zeros(N_SLOTS, dtype=np.float64)
        p[DT] = e.dt
        p[R_P] = e.perception_radius
        p[V_MAX] = math.inf if e.v_max is None else e.v_max
        p[A_MAX] = math.inf if e.a_max is None else e.a_max
        p[ARRIVAL] = e.arrival_radius
        p[T_MAX] = e.t_max
        p[K_F] = self.k_f
        p[FLOCK_CUT] = cut_radius(r.flock_tolerance, self.k_f)
        p[GRID_GUIDANCE] = float(self.grid_guidance)
        p[TILES_X], p[TILES_Y], p[TILE_W], p[TILE_H] = obstacle_grid(e, self.scenario)
        p[K_E] = self.k_e
        p[PEN_A] = r.a
        p[K_P] = self.k_p
        if isinstance(r, PaperReward):
            p[W_ARRIVAL] = r.w_arrival
        else:
            p[W_F] = r.flock_weight
            p[W_E] = r.endpoint_weight
            p[BONUS] = r.landing_bonus
            p[COLLISION] = r.collision_penalty
        p[PRESET] = PRESETS.index(r.preset)
        p[FLOCK_NORM] = FLOCK_NORMS.index(r.flock_norm)
        p[NORMALIZE] = float(e.obs.normalize)
        p[FRAME] = FRAMES.index(e.obs.frame)
        p[WIDTH] = e.width
        p[HEIGHT] = e.height
        p[H] = self.h
        p[OBS_V : OBS_N + 1] = self.obs_scales() if e.obs.normalize else 1.0
        p[OBST_RANGE] = e.obstacle_range
        p[OBST_REACH] = e.obstacle_reach
        p[OBST_CIRC] = e.obstacle_circulation
        p[OBST_WEIGHT] = e.obstacle_weight
        p[OBST_DMIN] = D_MIN
        p[INCURSION] = r.incursion_penalty
        p[COLLISION_R2] = e.collision_radius**2
        p[WINDY] = float(e.wind.on)
        p[WIND_MX], p[WIND_MY] = e.wind.mean
        p[GUST_STD] = e.wind.gust_std
        p[GUST_TAU] = e.wind.tau
        p[OBS_OBST] = float(self.obstacle_features)
        p[OBS_WIND] = float(e.obs.wind)
        p[OBS_BEAMS] = float(e.obs.beams)
        p[BEAM_RANGE] = e.obs.beam_range
        p[OBS_STALL] = float(e.obs.stall)
        p[STALL_WINDOW] = e.obs.stall_window
        p[STALL_MARGIN] = e.obs.stall_margin
        p[OBS_W] = self.feature_scales()[2]
        return p

    def obs_scales(self) -> tuple[float, float, float, float, float, float]:
        """Normalising factors (velocity, cohesion, x, y, g − p, count) of docs/model.md §4.1.

        Velocities by v_max (10 m/s, the default limit, when it is off), the cohesion vector
        by r_p, positions by the map width and height, g − p by the diagonal h, the flockmate
        count by N − 1 (on a tiled map h is a tile's and N a tile's share, docs/model.md §2.8).
        """
        e = self.env
        v_ref = 10.0 if e.v_max is None else e.v_max
        r_p = e.perception_radius if e.perception_radius > 0 else 1.0
        per_mate = 1.0 / (e.tile_share - 1) if e.tile_share > 1 else 0.0
        return 1.0 / v_ref, 1.0 / r_p, 1.0 / e.width, 1.0 / e.height, 1.0 / self.h, per_mate

    def column_scales(self) -> dict[str, float]:
        """The factor of every scale name of ``flockctl.sim.layout.SCALES``, as the
        observation applies it (the first six 1 when ``env.obs.normalize`` is off)."""
        main = self.obs_scales() if self.env.obs.normalize else (1.0,) * 6
        names = ("velocity", "cohesion", "x", "y", "diagonal", "count")
        features = dict(
            zip(("range", "beam", "wind", "window"), self.feature_scales(), strict=True)
        )
        return {"one": 1.0, **dict(zip(names, main, strict=True)), **features}

    def feature_scales(self) -> tuple[float, float, float, float]:
        """Factors (range, beam, wind, window) of the obstacle, beam and wind features of
        docs/model.md §11 and of the stall feature (§4.1), applied whether or not the rest is
        normalised: the nearest obstacle's distance by r_o and the beams by their range, the
        wind by a_max (10 m/s² when it is off), the stall count by its window (all but the
        wind then capped at 1)."""
        e = self.env
        wind = 1.0 / (10.0 if e.a_max is None else e.a_max)
        return 1.0 / e.obstacle_range, 1.0 / e.obs.beam_range, wind, 1.0 / e.obs.stall_window
