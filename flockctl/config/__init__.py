"""Typed config: schema, Hydra composition with overrides, derived constants (SPEC §9)."""

from flockctl.config.compose import (
    ConfigSource,
    compose,
    default_config_dir,
    display_path,
    load_config,
    to_yaml,
)
from flockctl.config.derived import RewardConstants, reward_constants
from flockctl.config.errors import ConfigError
from flockctl.config.schema import (
    GAIN_NAMES,
    ActionLimits,
    AgentConfig,
    AuditConfig,
    BaselineConfig,
    Config,
    EnvConfig,
    EvalConfig,
    Gains,
    ObsConfig,
    RewardConfig,
    ScenarioConfig,
    Strict,
    TrainConfig,
)

__all__ = [
    "GAIN_NAMES",
    "ActionLimits",
    "AgentConfig",
    "AuditConfig",
    "BaselineConfig",
    "Config",
    "ConfigError",
    "ConfigSource",
    "EnvConfig",
    "EvalConfig",
    "Gains",
    "ObsConfig",
    "RewardConfig",
    "RewardConstants",
    "ScenarioConfig",
    "Strict",
    "TrainConfig",
    "compose",
    "default_config_dir",
    "display_path",
    "load_config",
    "reward_constants",
    "to_yaml",
]
