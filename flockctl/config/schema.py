"""Typed config schema (docs/model.md §9.1): defaults and one-line docs live here, YAML holds
presets only.

Every model is frozen and rejects unknown keys. Units are given in brackets in each field's
docstring; pydantic reads these docstrings as the field descriptions.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Annotated, Any, Literal, get_args

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Discriminator,
    Field,
    SerializationInfo,
    SerializerFunctionWrapHandler,
    Tag,
    field_validator,
    model_serializer,
    model_validator,
)
from pydantic_core import PydanticCustomError

GAIN_NAMES: tuple[str, str, str, str, str] = ("K_a", "K_s", "K_al", "K_c", "K_d")
"""Gain order of every action and gain vector (docs/model.md §2.3)."""

Gains = tuple[float, float, float, float, float]
"""Five gains in the order of `GAIN_NAMES`."""

PositiveFloat = Annotated[float, Field(gt=0)]

NAME_PATTERN = r"^[A-Za-z0-9_-][A-Za-z0-9._-]*$"
"""A name that becomes part of a folder name: no separator, no leading dot."""


def _not_bool(value: Any) -> Any:
    # Lax mode would read `env.n_drones=true` as 1.
    if isinstance(value, bool):
        raise PydanticCustomError("int_type", "Input should be a valid integer")
    return value


Int = Annotated[int, BeforeValidator(_not_bool)]
"""An integer that does not accept true/false."""


class Strict(BaseModel):
    """Base of every config model: frozen, unknown keys and non-finite numbers rejected."""

    # strict=False so YAML ints become floats; lax mode still rejects 2.5 or "abc" for an int.
    model_config = ConfigDict(
        extra="forbid",
        frozen=True,
        allow_inf_nan=False,
        strict=False,
        use_attribute_docstrings=True,
    )


class ActionLimits(Strict):
    """Per-gain clipping limits of the action, order K_a, K_s, K_al, K_c, K_d."""

    low: Gains = (0.0, 0.0, 0.0, 0.0, 0.0)
    """Lower gain limits [gain units]."""
    high: Gains = (20.0, 20.0, 20.0, 20.0, 20.0)
    """Upper gain limits [gain units]."""

    @model_validator(mode="after")
    def _low_le_high(self) -> ActionLimits:
        for name, lo, hi in zip(GAIN_NAMES, self.low, self.high, strict=True):
            if lo > hi:
                raise ValueError(f"low > high for {name} ({lo} > {hi})")
        return self


class ObsConfig(Strict):
    """Observation options (docs/model.md §4.1)."""

    normalize: bool = True
    """Scale observations to roughly unit range [-]."""
    frame: Literal["paper", "relative"] = "paper"
    """Observation frame: the paper's layout or positions relative to each drone."""
    obstacles: Literal["auto"] | bool = "auto"
    """Append the obstacle features V_O and the nearest obstacle's distance (docs/model.md
    §11.1): auto = when the world has obstacles, or when a policy being flown expects them."""
    wind: bool = False
    """Append the wind w(t) / a_max (docs/model.md §11.2)."""
    beams: bool = False
    """Append four range readings along +x, +y, −x, −y (the city's streets): the distance to
    the first obstacle on each ray over beam_range, 1 if none (docs/model.md §11.1)."""
    beam_range: float = Field(default=50.0, gt=0, le=1e6)
    """Range of the beams [m]."""
    stall: bool = False
    """Append the steps since the drone last came stall_margin closer to its destination than
    ever before, over stall_window and capped at 1: a memoryless policy's sign that it is
    stuck (docs/model.md §4.1)."""
    stall_window: Int = Field(default=50, ge=1, le=1_000_000)
    """Steps of no progress at which the stall feature reads 1."""
    stall_margin: float = Field(default=0.5, gt=0, le=1e6)
    """Least approach to the destination [m] past the closest so far that counts as progress."""


MAX_WIND = 100.0
"""Bound of each wind component and of the gusts' σ [m/s²], ten times g: far past any
drone's control authority (a wind of 1e308 overflowed the state to a standstill)."""
GUST_MIN_STEPS = 10.0
"""Least gust correlation time in steps (τ / dt): the Euler step of the gusts is unstable
below 2 and its stationary variance is σ² / (1 − dt / 2τ), 5 % high at 10."""


class WindConfig(Strict):
    """Prevailing wind and gusts, a disturbance after the control's saturation (§11.2)."""

    mean: tuple[
        Annotated[float, Field(ge=-MAX_WIND, le=MAX_WIND)],
        Annotated[float, Field(ge=-MAX_WIND, le=MAX_WIND)],
    ] = (0.0, 0.0)
    """Mean wind acceleration w̄ [m/s²]."""
    gust_std: float = Field(default=0.0, ge=0, le=MAX_WIND)
    """Stationary standard deviation σ of each gust component (Ornstein–Uhlenbeck) [m/s²]."""
    tau: float = Field(default=5.0, gt=0)
    """Correlation time τ of the gusts [s]."""

    @property
    def on(self) -> bool:
        """Whether any wind blows."""
        return self.gust_std > 0 or self.mean != (0.0, 0.0)


class EnvConfig(Strict):
    """The simulated world (docs/model.md §2)."""

    n_drones: Int = Field(default=9, ge=1, le=1_000_000)
    """Number of drones N [-]."""
    width: float = Field(default=100.0, gt=0)
    """Map width [m]."""
    height: float = Field(default=100.0, gt=0)
    """Map height [m]."""
    dt: float = Field(default=0.1, gt=0, le=10)
    """Integration step [s]."""
    t_max: Int = Field(default=800, ge=1)
    """Episode limit, also the penalty's T_max [steps]."""
    perception_radius: float = Field(default=25.0, ge=0)
    """Perception radius r_p [m]."""
    v_max: PositiveFloat | None = 10.0
    """Speed limit [m/s]; null disables it."""
    a_max: PositiveFloat | None = 10.0
    """Acceleration limit [m/s²]; null disables it."""
    arrival_radius: float = Field(default=2.0, ge=0)
    """Distance to the destination at which a drone lands [m]."""
    margin: float = Field(default=5.0, ge=0)
    """Distance of sampled starts and destinations from the map edge [m] (docs/model.md §2.6)."""
    min_separation: float = Field(default=2.0, ge=0)
    """Minimum distance between sampled starts, and between destinations [m]."""
    min_trip: float = Field(default=0.3, ge=0, lt=1)
    """Minimum start-to-destination distance as a fraction of the map diagonal h [-]."""
    collision_radius: float = Field(default=0.5, ge=0)
    """Distance below which two drones are in contact: the collision metric and, under
    `delivery`, the collision price (docs/model.md §3.2) [m]."""
    control: Literal["central", "shared"] = "central"
    """One policy for the whole flock (central) or one per-drone policy shared by all."""
    action: ActionLimits = Field(default_factory=ActionLimits)
    """Gain limits of the action."""
    obs: ObsConfig = Field(default_factory=ObsConfig)
    """Observation options."""
    obstacle_range: float = Field(default=15.0, gt=0)
    """Range r_o of the obstacles' avoidance field [m] (docs/model.md §11.1)."""
    obstacle_circulation: float = Field(default=1.0, ge=0)
    """Weight c of the tangential part of the avoidance field, turning a drone round an
    obstacle on the side of its destination [-]."""
    obstacle_weight: float = Field(default=4.0, ge=0)
    """Weight w_o of the avoidance field next to separation, under K_s [-]."""
    wind: WindConfig = Field(default_factory=WindConfig)
    """Prevailing wind and gusts."""
    neighbours: Literal["auto", "sweep", "grid"] = "auto"
    """How flockmates are found: sweep and prune along x, or on a grid of cells of side r_p,
    O(N·k) at any N; auto = the grid above 256 drones (docs/model.md §2.2)."""
    density: float | None = Field(default=None, ge=1, le=1e6)
    """Drones per km²: when set, the map is a square of side 1000·sqrt(N/density) m, so a
    swarm keeps this density at any N (the default world's is 900); width and height then
    follow from it (docs/model.md §2.8) [1/km²]."""
    tile: PositiveFloat | None = None
    """Side of the square tiles the map is cut into, the nearest whole number per side: each
    drone's trip is drawn in its own tile with the scenario's regions, and the lengths that
    scale the reward and the observation (h, the flockmate count) are one tile's (docs/model.md
    §2.8); null = the map is one tile [m]."""

    @model_validator(mode="before")
    @classmethod
    def _map_from_density(cls, data: Any) -> Any:
        if not isinstance(data, dict) or data.get("density") is None:
            return data
        try:
            n = data.get("n_drones", cls.model_fields["n_drones"].default)
            density = float(data["density"])
            if not (math.isfinite(density) and 1 <= density <= 1e6):
                return data  # the field's own check names it (not the map it would make)
            side = 1000.0 * math.sqrt(float(n) / density)
        except (TypeError, ValueError, ZeroDivisionError, OverflowError):
            return data  # the fields' own checks name the problem
        for key in ("width", "height"):
            given = data.get(key)
            if given is not None and not (
                isinstance(given, int | float) and math.isclose(given, side, rel_tol=1e-9)
            ):
                raise ValueError(
                    f"{key} = {given} and density = {data['density']} both set the "
                    f"map (density gives a side of {side:.6g} m at N = {n}): "
                    "set one of them"
                )
        return {**data, "width": side, "height": side}

    @model_serializer(mode="wrap")
    def _derived_map_left_out(
        self, handler: SerializerFunctionWrapHandler, info: SerializationInfo
    ) -> dict[str, Any]:
        # Under a density the map follows N: a saved config without width and height
        # recomposes at another N (`flockctl eval RUN env.n_drones=10000`).
        data: dict[str, Any] = handler(self)
        if self.density is not None:
            data.pop("width", None)
            data.pop("height", None)
        return data

    @property
    def tiles(self) -> tuple[int, int]:
        """Tiles across and up the map (1 × 1 when ``tile`` is null)."""
        if self.tile is None:
            return 1, 1
        return max(1, round(self.width / self.tile)), max(1, round(self.height / self.tile))

    @property
    def tile_size(self) -> tuple[float, float]:
        """Width and height of one tile [m]: the reference map of the reward's and the
        observation's length scales."""
        nx, ny = self.tiles
        return self.width / nx, self.height / ny

    @property
    def obstacle_reach(self) -> float:
        """How far an obstacle can matter to a drone: r_o, or the beams' range when they are
        on and longer [m] (docs/model.md §2.8: the tiled field reads every circle within it)."""
        return max(self.obstacle_range, self.obs.beam_range if self.obs.beams else 0.0)

    @property
    def diagonal(self) -> float:
        """The diagonal h of one tile, the map's when untiled: the reward's and the sampled
        trips' length scale (docs/model.md §2.8, §3.1) [m]."""
        return math.hypot(*self.tile_size)

    @property
    def tile_share(self) -> float:
        """Drones per tile, N when untiled: with one drone less, the flockmate count's
        normaliser in the observation (docs/model.md §4.1, §2.8) [-]."""
        nx, ny = self.tiles
        return self.n_drones / (nx * ny)

    @model_validator(mode="after")
    def _margin_fits(self) -> EnvConfig:
        w, h = self.tile_size
        if not (2 * self.margin < w and 2 * self.margin < h):
            where = "width and < height" if self.tile is None else "each tile's side"
            raise ValueError(
                f"2*margin must be < {where} (margin {self.margin}, width {w:g}, height {h:g})"
            )
        return self

    @model_validator(mode="after")
    def _gusts_resolved(self) -> EnvConfig:
        w = self.wind
        if w.gust_std > 0 and w.tau < GUST_MIN_STEPS * self.dt:
            raise ValueError(
                f"wind.tau = {w.tau:g} s is shorter than {GUST_MIN_STEPS:g} steps of dt = "
                f"{self.dt:g} s: the gusts' step is unstable below 2 dt and their variance "
                f"wrong; raise wind.tau to >= {GUST_MIN_STEPS * self.dt:g} or lower dt"
            )
        return self


class _ScenarioBase(Strict):
    """What every scenario has: fixed obstacles, and the clearance of starts and destinations
    from every obstacle."""

    name: str = "uniform"
    """Sampling scenario (each scenario narrows it to its own name)."""
    circles: list[tuple[float, float, Annotated[float, Field(gt=0)]]] = Field(default_factory=list)
    """Fixed no-fly zones [x, y, r], in any scenario [m]."""
    boxes: list[tuple[float, float, float, float]] = Field(default_factory=list)
    """Fixed axis-aligned blocks [x0, y0, x1, y1] with x0 < x1, y0 < y1, in any scenario [m]."""
    clearance: float = Field(default=3.0, ge=0)
    """Distance every start and destination keeps from every obstacle [m]."""

    @field_validator("boxes")
    @classmethod
    def _boxes_well_formed(
        cls, boxes: list[tuple[float, float, float, float]]
    ) -> list[tuple[float, float, float, float]]:
        for x0, y0, x1, y1 in boxes:
            if not (x0 < x1 and y0 < y1):
                raise ValueError(f"need x0 < x1 and y0 < y1, got [{x0:g}, {y0:g}, {x1:g}, {y1:g}]")
        return boxes


class UniformScenario(_ScenarioBase):
    """Starts and destinations uniform over the map inside the margin (docs/model.md §2.6)."""

    name: Literal["uniform"] = "uniform"
    """Sampling scenario."""


class CrossingScenario(_ScenarioBase):
    """Two groups start on opposite sides and swap (docs/model.md §2.6)."""

    name: Literal["crossing"] = "crossing"
    """Sampling scenario."""
    spread: float = Field(default=0.15, gt=0, le=1)
    """Size of the start/destination regions [fraction of map side]."""


class CorridorScenario(_ScenarioBase):
    """Every drone flies one way along the map (docs/model.md §2.6)."""

    name: Literal["corridor"] = "corridor"
    """Sampling scenario."""
    spread: float = Field(default=0.15, gt=0, le=1)
    """Size of the start/destination regions [fraction of map side]."""


class NoflyScenario(_ScenarioBase):
    """Uniform starts and destinations among random no-fly circles (docs/model.md §11.1)."""

    name: Literal["nofly"] = "nofly"
    """Sampling scenario."""
    count: Int = Field(default=4, ge=0, le=64)
    """Random no-fly circles per episode [-]."""
    radius: tuple[PositiveFloat, PositiveFloat] = (5.0, 12.0)
    """Radius range of the circles [m]."""

    @field_validator("radius")
    @classmethod
    def _radius_ordered(cls, radius: tuple[float, float]) -> tuple[float, float]:
        if radius[0] > radius[1]:
            raise ValueError(f"low > high ({radius[0]:g} > {radius[1]:g})")
        return radius


class CityScenario(_ScenarioBase):
    """Equal blocks filling the map, starts and destinations in the streets (§11.1)."""

    name: Literal["city"] = "city"
    """Sampling scenario."""
    blocks: tuple[Annotated[Int, Field(ge=1)], Annotated[Int, Field(ge=1)]] = (3, 3)
    """Blocks along x and y [-]."""
    street: float = Field(default=12.0, gt=0)
    """Street width between blocks [m]."""


class _RewardBase(Strict):
    """What both reward presets share (docs/model.md §3); k_f, k_e, k_p are derived in
    `derived.py`."""

    r_t: float = Field(default=0.05, gt=0, lt=1)
    """Threshold value of the exponential terms at the reference distance [-]."""
    flock_frac: float = Field(default=0.2, gt=0)
    """Flocking reference distance as a fraction of the map diagonal h [-]."""
    endpoint_frac: float = Field(default=0.6, gt=0)
    """Endpoint reference distance as a fraction of the map diagonal h [-]."""
    k_f: PositiveFloat | None = None
    """Flocking decay constant [1/m]; null derives it from r_t and flock_frac."""
    k_e: PositiveFloat | None = None
    """Endpoint decay constant [1/m]; null derives it from r_t and endpoint_frac."""
    a: float = Field(default=0.01, gt=0, lt=2)
    """Penalty at t = 0; the penalty grows to 2 at t_max [-]."""
    flock_norm: Literal["others", "flockmates"] = "others"
    """Normaliser of the flocking term: N−1 others, or the drone's flockmates."""
    flock_tolerance: float = Field(default=0.0, ge=0, lt=1)
    """ε of the flocking sum under `others`: pairs farther than ln(1/ε)/k_f, which add less
    than ε each, may be left out, so each r_f moves by less than ε; 0 sums every pair
    (docs/model.md §3.1). The `flockmates` sum is local already: refused there."""
    credit_lambda: float = Field(default=1.0, ge=0, le=1)
    """Decentralised credit λ in λ·r_i + (1−λ)·mean_j r_j [-] (docs/model.md §3.3)."""
    incursion_penalty: float = Field(default=50.0, ge=0)
    """Subtracted from a drone's reward on every step it spends inside an obstacle
    (docs/model.md §11.1) [-]."""

    @model_validator(mode="after")
    def _tolerance_under_others(self) -> _RewardBase:
        if self.flock_tolerance > 0 and self.flock_norm != "others":
            raise ValueError(
                "flock_tolerance cuts the sum over all others; under flock_norm=flockmates "
                "the sum is over flockmates within r_p already: leave it at 0"
            )
        return self


class PaperReward(_RewardBase):
    """The paper's reward with its constants corrected (docs/model.md §3.1); it pays for
    loitering (§3.2)."""

    preset: Literal["paper"] = "paper"
    """Reward preset."""
    w_arrival: float = Field(default=1.0, ge=0)
    """Weight of the episodic arrival reward [-]."""


class DeliveryReward(_RewardBase):
    """Every airborne step costs, landing pays a bonus: arriving earlier is never worse
    (docs/model.md §3.2)."""

    preset: Literal["delivery"] = "delivery"
    """Reward preset."""
    flock_weight: float = Field(default=1.0, ge=0)
    """Flocking weight w_f [-]."""
    endpoint_weight: float = Field(default=1.0, ge=0)
    """Endpoint weight w_e [-]."""
    landing_bonus: float = Field(default=10.0, ge=0)
    """Reward on a drone's landing step [-]."""
    collision_penalty: float = Field(default=1.0, ge=0)
    """Subtracted from an airborne drone's reward on every step, for every other airborne
    drone closer than env.collision_radius; at w_f or more a contact costs more than the
    flocking term can pay for it at any N (docs/model.md §3.2) [-]."""


UNION_TAGS = {"reward": "preset", "scenario": "name"}
"""The field that picks the member of each tagged union of config models, by config key."""


def _tag_of(field: str, default: str) -> Callable[[Any], str]:
    """A discriminator reading ``field`` of a dict or a model; a value without it is the
    default member's (composition leaves unset keys out)."""

    def tag(value: Any) -> str:
        if isinstance(value, dict):
            return str(value.get(field, default))
        return str(getattr(value, field, default))

    return tag


RewardConfig = Annotated[
    Annotated[PaperReward, Tag("paper")] | Annotated[DeliveryReward, Tag("delivery")],
    Discriminator(_tag_of("preset", "delivery")),
]
"""The reward preset and its constants: `PaperReward` or `DeliveryReward`, chosen by
`preset`; a key of the other preset is an error, not a silent no-op."""

ScenarioConfig = Annotated[
    Annotated[UniformScenario, Tag("uniform")]
    | Annotated[CrossingScenario, Tag("crossing")]
    | Annotated[CorridorScenario, Tag("corridor")]
    | Annotated[NoflyScenario, Tag("nofly")]
    | Annotated[CityScenario, Tag("city")],
    Discriminator(_tag_of("name", "uniform")),
]
"""How starts, destinations and obstacles are sampled (docs/model.md §2.6, §11.1): one model
per scenario, chosen by `name`; a key of another scenario (`scenario=uniform
scenario.blocks=[4,4]`) is an error, not a silent no-op."""

SCENARIOS: dict[str, type[_ScenarioBase]] = {
    model.model_fields["name"].default: model
    for model in (get_args(option)[0] for option in get_args(get_args(ScenarioConfig)[0]))
}
"""Scenarios by name, read off ``ScenarioConfig``'s union: the options of `scenario.name`."""


AgentParam = int | float | str | bool | None


@dataclass(frozen=True)
class Algorithm:
    """What the tool needs to know of a learner, in one place (every check and branch on an
    algorithm reads it)."""

    on_policy: bool
    """Learns from rollouts it just flew (a critic phase, ``SquashedPolicy``, the start
    fitted to the feedback law)."""
    squashes: bool
    """Always tanh-squashes its actions."""
    log_std: bool
    """Has a state-independent exploration scale (``agent.log_std_init``)."""


ALGORITHMS: dict[str, Algorithm] = {
    "ppo": Algorithm(on_policy=True, squashes=False, log_std=True),
    "a2c": Algorithm(on_policy=True, squashes=False, log_std=True),
    "sac": Algorithm(on_policy=False, squashes=True, log_std=True),
    "td3": Algorithm(on_policy=False, squashes=True, log_std=False),
}
"""The learners by ``agent.algo`` (docs/extending.md)."""


class AgentConfig(Strict):
    """The learning algorithm and its policy network."""

    algo: Literal["ppo", "a2c", "sac", "td3"] = "ppo"
    """Stable-Baselines3 algorithm."""
    learning_rate: float = Field(default=3e-4, gt=0)
    """Optimiser learning rate [-]."""
    lr_schedule: Literal["constant", "linear"] = "constant"
    """``learning_rate`` throughout, or ``linear``: from ``learning_rate`` at step 0 down to 0
    at ``train.total_timesteps`` (the cap, also when the run plateaus first or resumes)."""
    gamma: float = Field(default=0.99, gt=0, le=1)
    """Discount factor γ [-]."""
    net_arch: list[Annotated[Int, Field(ge=1)]] = Field(default_factory=lambda: [64, 64])
    """Hidden layer widths of the policy and value networks [units]."""
    activation: Literal["tanh", "relu", "sigmoid"] = "tanh"
    """Hidden layer activation."""
    torch_threads: Int = Field(default=1, ge=1)
    """Torch intra-op threads [-]."""
    params: dict[str, AgentParam] = Field(default_factory=dict)
    """Extra keyword arguments of the SB3 algorithm constructor (e.g. n_steps)."""
    init_gains: Literal["baseline", "center", "reference", "feedback"] = "baseline"
    """Initial mean action: baseline.gains (a schedule that starts at the classical law, the
    output layer's weights at 1 %), the centre of the gain box, or ``reference``: exactly the
    gains the run is compared with (the tune given by ``train --against``, a sweep cell's
    tune, else baseline.gains), the output layer's weights at zero, so the start is the
    static law itself for every observation; or ``feedback``: the actor fitted to the
    feedback law of the tune given by ``train --against`` (``baseline tune --law feedback``,
    docs/model.md §5), by regression on the law's own states."""
    log_std_init: float | None = Field(default=-1.0, ge=-10, le=2)
    """Initial log standard deviation of the Gaussian policy (PPO, A2C, SAC) [-]; null keeps
    the algorithm's default."""
    distribution: Literal["gaussian", "squashed"] | None = None
    """PPO's and A2C's action distribution: ``gaussian`` (SB3's, clipped to the gain box, so
    a mean near an edge is pushed inward on average) or ``squashed``: tanh of a Gaussian with
    the log-prob correction, whose samples stay inside the box and whose median is the mean
    action (docs/model.md §5.1). Null: the algorithm's own (gaussian for PPO and A2C; SAC and
    TD3 always squash)."""

    @property
    def spec(self) -> Algorithm:
        """``ALGORITHMS[algo]``: what this learner is."""
        return ALGORITHMS[self.algo]

    @model_validator(mode="after")
    def _distribution_fits(self) -> AgentConfig:
        if self.spec.squashes and self.distribution == "gaussian":
            raise ValueError(
                f"distribution: {self.algo} always squashes its actions (squashed or null)"
            )
        return self

    @property
    def squashed(self) -> bool:
        """Whether the policy's actions are tanh-squashed."""
        return self.spec.squashes or self.distribution == "squashed"


class TrainConfig(Strict):
    """Training budget and its periodic side jobs."""

    total_timesteps: Int = Field(default=200_000, ge=1)
    """Training budget [env steps, summed over parallel flocks]; the cap under ``until:
    plateau``."""
    until: Literal["budget", "plateau"] = "budget"
    """When training stops: at ``total_timesteps`` (``budget``), or at the first periodic
    evaluation where the best evaluation so far has gained less than ``plateau_tolerance``
    over the last ``plateau_patience`` evaluations (``plateau``), ``total_timesteps`` then
    being the cap (``flockctl.learn.stopping``)."""
    plateau_patience: Int = Field(default=4, ge=1)
    """Periodic evaluations over which the best must rise by ``plateau_tolerance`` [-]."""
    plateau_tolerance: float = Field(default=0.5, ge=0)
    """Least rise of the best periodic evaluation's mean return over ``plateau_patience``
    evaluations that counts as still improving [return]."""
    critic_warmup: Int = Field(default=0, ge=0)
    """PPO and A2C: the first timesteps train the critic alone, the actor held where it
    started (a start fitted to a law is not pulled about by a critic that knows nothing
    yet) [timesteps]."""
    n_envs: Int = Field(default=8, ge=1)
    """Parallel flocks B [-]."""
    eval_every: Int = Field(default=20_000, ge=1)
    """Evaluation period [timesteps]."""
    eval_episodes: Int = Field(default=30, ge=1)
    """Episodes per periodic evaluation, the same seeds each time, step 0 included [-]."""
    eval_record_episodes: Int = Field(default=5, ge=1)
    """Episodes of a periodic evaluation recorded to MCAP (kept for the best), the first
    seeds [-]."""
    eval_seed_offset: Int = Field(default=40_000, ge=0)
    """First seed of the periodic evaluations, apart from the final evaluation's [-]."""
    normalize_reward: bool = True
    """Scale training rewards by a running estimate of the return's spread (SB3's VecNormalize,
    rewards only); evaluation always reports the raw reward."""
    checkpoint_every: Int = Field(default=20_000, ge=1)
    """Checkpoint period [timesteps]."""
    keep_checkpoints: Int = Field(default=3, ge=1)
    """Periodic checkpoints kept, newest first; best.zip and final.zip are kept besides [-]."""
    progress: bool = True
    """Show a progress bar."""
    tensorboard: bool = False
    """Also write TensorBoard logs."""
    final_checkpoint: Literal["best", "final"] = "best"
    """Which policy the final evaluation measures: best.zip, chosen by the periodic
    evaluations (seeds train.eval_seed_offset + k, apart from the evaluation seeds), or the
    last weights (final.zip)."""


class EvalConfig(Strict):
    """Evaluation of a trained model."""

    episodes: Int = Field(default=10, ge=1)
    """Evaluation episodes [-]."""
    seed_offset: Int = Field(default=10_000, ge=0)
    """Episode k (k = 0..episodes−1) is reset with seed seed_offset + k [-]."""
    deterministic: bool = True
    """Use the policy's deterministic action."""
    record_mcap: bool = True
    """Record evaluation episodes as MCAP files."""
    record_episodes: Int | None = Field(default=10, ge=1)
    """Episodes of an evaluation recorded to MCAP, the first seeds; null records all [-]."""
    record_layout: Literal["auto", "full", "swarm"] = "auto"
    """MCAP layout: full (every channel and the /scene drawing at each frame) or swarm (the
    flock as one point cloud at every step, the frames every record_every steps); auto =
    swarm above 256 drones (docs/model.md §8)."""
    record_every: Int | None = Field(default=None, ge=1)
    """Steps between recorded frames (the episode's last step is always one); null = 1 in
    the full layout, 100 in the swarm layout [steps]."""


class BaselineConfig(Strict):
    """Constant-gain baseline."""

    gains: Gains = (5.0, 20.0, 1.0, 0.1, 0.25)
    """Constant gains K_a, K_s, K_al, K_c, K_d that land all drones on the default world."""
    tune_budget: Int = Field(default=3072, ge=1, le=1_000_000)
    """Tuning: candidate gain vectors evaluated at most (CMA-ES rounds it up to whole rounds,
    and stops sooner once it has converged; the per-world tunes converged within 25–84
    rounds of 32, the windy world's the slowest) [-]."""
    tuner: Literal["cmaes", "ce"] = "cmaes"
    """Tuning: the search, CMA-ES (the ``cmaes`` package, restarted from random points of the
    box once a run converges) or the cross-entropy method."""
    tune_population: Int = Field(default=32, ge=2)
    """Tuning: candidates per round of the search, batched together [-]."""
    tune_elite_frac: float = Field(default=0.25, gt=0, lt=1)
    """Tuning, cross-entropy: share of a round's best candidates that shapes the next [-]."""
    tune_patience: Int = Field(default=5, ge=1)
    """Tuning, CMA-ES: a run has converged when its best gained less than tune_tolerance in
    this many rounds (or CMA-ES's own criteria stop it); then a restart from a random point
    of the box checks it (tune_confirm) [-]."""
    tune_tolerance: float = Field(default=0.1, ge=0)
    """Tuning, CMA-ES: the least gain in mean return over tune_patience rounds that counts
    as progress [return]."""
    tune_confirm: Int = Field(default=1, ge=0)
    """Tuning, CMA-ES: the search has converged, and stops before its budget, once the run
    that found the best stopped on its criterion and this many restarts after it stopped on
    theirs without beating it [-]."""
    tune_seeds: Int = Field(default=32, ge=1)
    """Tuning: episodes per candidate (seeds tune_seed_offset + k) [-]."""
    tune_seed_offset: Int = Field(default=30_000, ge=0)
    """Tuning: first seed of the tuning episodes, apart from the evaluation seeds [-]."""
    law: Literal["constant", "feedback"] = "constant"
    """What ``baseline tune`` tunes: the constant gains, or after them the state-feedback law
    (gains affine in a few per-drone features, docs/model.md §6.1) started at them."""
    feedback_budget: Int = Field(default=640, ge=1, le=1_000_000)
    """Tuning, feedback law: laws evaluated in all (rounded up to whole rounds) [-]."""
    feedback_population: Int = Field(default=16, ge=2)
    """Tuning, feedback law: laws per round of CMA-ES, batched together [-]."""
    feedback_patience: Int = Field(default=10, ge=1)
    """Tuning, feedback law: a run has converged when its best gained less than
    tune_tolerance in this many rounds (30 parameters move slower than 5) [-]."""


class AuditConfig(Strict):
    """Reward audit of scripted strategies (docs/model.md §3.2).

    `loiter_until` is not checked against `env.t_max`: with `loiter_until >= t_max` the
    loitering strategy simply never lands.
    """

    episodes: Int = Field(default=10, ge=1)
    """Episodes per strategy [-]."""
    seed_offset: Int = Field(default=20_000, ge=0)
    """Episode k is reset with seed seed_offset + k [-]."""
    loiter_until: Int = Field(default=720, ge=1)
    """Step at which loitering drones go in to land [steps]."""
    loiter_distance: float = Field(default=4.0, gt=0)
    """Hover distance of loitering drones from their destination [m]."""
    pack_cohesion: float = Field(default=2.0, ge=0)
    """K_c of the ``pack`` strategy (K_s at its lower limit): a flock that flies in contact
    [gain units]."""


class Config(Strict):
    """Root of the experiment config."""

    # Lets `experiment=123` on the command line mean the name "123".
    model_config = ConfigDict(coerce_numbers_to_str=True)

    experiment: str = Field(default="default", pattern=NAME_PATTERN, max_length=80)
    """Experiment name, used to name run folders: letters, digits, '.', '_' and '-', not
    starting with '.' (so a name can never leave the runs root)."""
    seed: Int = Field(default=0, ge=0)
    """Base random seed [-]."""
    env: EnvConfig = Field(default_factory=EnvConfig)
    """The simulated world."""
    scenario: ScenarioConfig = Field(default_factory=UniformScenario)
    """Start and destination sampling."""
    reward: RewardConfig = Field(default_factory=DeliveryReward)
    """Reward preset and constants."""
    agent: AgentConfig = Field(default_factory=AgentConfig)
    """Learning algorithm."""
    train: TrainConfig = Field(default_factory=TrainConfig)
    """Training budget."""
    eval: EvalConfig = Field(default_factory=EvalConfig)
    """Evaluation."""
    baseline: BaselineConfig = Field(default_factory=BaselineConfig)
    """Constant-gain baseline."""
    audit: AuditConfig = Field(default_factory=AuditConfig)
    """Reward audit."""
    sweep: tuple[str, ...] = ()
    """Sweep overrides in Hydra's multirun grammar (``seed=range(5)``, ``scenario=a,b``) that
    ``flockctl sweep`` expands into a grid; ignored by every other command."""

    @model_validator(mode="after")
    def _gains_within_limits(self) -> Config:
        # Refuse rather than clip: a baseline whose gains are silently clipped is not the
        # baseline the user named, and the policy's initial action would differ too.
        problem = gains_problem(self.baseline.gains, self.env.action)
        if problem:
            raise ValueError(f"baseline.gains: {problem}")
        return self

    @model_validator(mode="after")
    def _plateau_testable(self) -> Config:
        # A cap below one evaluation would stop every run at the cap before the rule could
        # read a single evaluation after step 0's.
        t = self.train
        if t.until == "plateau" and t.total_timesteps < t.eval_every:
            raise ValueError(
                f"train.total_timesteps: {t.total_timesteps:,} is below one periodic "
                f"evaluation (train.eval_every={t.eval_every:,}), so train.until=plateau "
                "could never stop a run; raise it or use train.until=budget"
            )
        return self

    @model_validator(mode="after")
    def _scenario_tiles(self) -> Config:
        """On a tiled map: no fixed obstacles (they are in map coordinates), and no-fly
        circles small enough, and an obstacles' reach short enough, that the tiles around a
        drone hold every obstacle within its reach (docs/model.md §2.8); the city's blocks
        are drawn in each tile."""
        if self.env.tiles == (1, 1):
            return self
        sc = self.scenario
        reach, side = self.env.obstacle_reach, min(self.env.tile_size)
        if isinstance(sc, CityScenario) and reach > side:
            raise ValueError(
                f"the obstacles' reach {reach:g} m (env.obstacle_range, or env.obs.beam_range "
                f"with the beams) exceeds a tile's side {side:g} m: a drone would feel blocks "
                "past the tiles around it; use a shorter range or larger tiles (env.tile)"
            )
        if sc.circles or sc.boxes:
            raise ValueError(
                "scenario.circles and scenario.boxes are placed in map coordinates, not per "
                "tile: on a tiled map (env.tile) leave them empty"
            )
        if isinstance(sc, NoflyScenario) and sc.count and sc.radius[1] + reach > side:
            raise ValueError(
                f"scenario.radius up to {sc.radius[1]:g} m plus the obstacles' reach "
                f"{reach:g} m (env.obstacle_range, or env.obs.beam_range with the beams) "
                f"exceeds a tile's side {side:g} m: a drone would feel circles past the "
                "tiles around it; use smaller circles or larger tiles (env.tile)"
            )
        return self


def gains_problem(gains: Sequence[object], action: ActionLimits) -> str | None:
    """What is wrong with ``gains`` as constant gains under ``action``'s limits (not five
    finite numbers, or one outside its limit), or None."""
    if len(gains) != len(GAIN_NAMES):
        return f"expected {len(GAIN_NAMES)} gains ({', '.join(GAIN_NAMES)}), got {len(gains)}"
    for name, g, lo, hi in zip(GAIN_NAMES, gains, action.low, action.high, strict=True):
        if isinstance(g, bool) or not isinstance(g, int | float):
            return f"{name} = {g!r} is not a number"
        if not math.isfinite(g):
            return f"{name} = {g} is not finite"
        if not lo <= g <= hi:
            return (
                f"{name} = {g:g} is outside env.action [{lo:g}, {hi:g}] "
                "(gains are not clipped; change the gain or the limits)"
            )
    return None
