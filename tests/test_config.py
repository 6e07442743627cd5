"""Config layer: every YAML composes, defaults match docs/model.md §9.1, overrides and one-line
errors."""

from __future__ import annotations

import math
import shutil
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st
from pydantic import ValidationError

from flockctl.config import (
    Config,
    ConfigError,
    DeliveryReward,
    EnvConfig,
    PaperReward,
    compose,
    compose_saved,
    load_config,
    reward_constants,
    to_yaml,
)
from flockctl.config.errors import sub_models, validation_message

CONF = Path(__file__).resolve().parents[1] / "conf"
EXPERIMENTS = sorted(p.stem for p in CONF.glob("*.yaml"))
GROUP_OPTIONS = sorted(
    (group.name, option.stem)
    for group in CONF.iterdir()
    if group.is_dir() and group.name != "study"  # studies are experiments, not a group
    for option in group.glob("*.yaml")
)
STUDIES = sorted(p.stem for p in (CONF / "study").glob("*.yaml"))


def _leaves(tree: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in tree.items():
        if isinstance(value, dict) and value:
            out.update(_leaves(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def _get(cfg: Config, dotted: str) -> Any:
    node: Any = cfg.model_dump(mode="json")
    for part in dotted.split("."):
        node = node[part]
    return node


@pytest.fixture
def conf_copy(tmp_path: Path) -> Path:
    """A writable copy of the repository's conf/."""
    return Path(shutil.copytree(CONF, tmp_path / "conf"))


# --- every YAML composes -------------------------------------------------------------------


def test_conf_has_the_expected_files() -> None:
    assert {"default", "paper", "shared", "smoke"} <= set(EXPERIMENTS)
    assert ("reward", "paper") in GROUP_OPTIONS
    assert ("agent", "td3") in GROUP_OPTIONS


@pytest.mark.parametrize("name", STUDIES)
def test_every_study_composes_with_its_sweep(name: str) -> None:
    from flockctl.study.grid import expand

    cfg, source = compose(CONF / "study" / f"{name}.yaml")
    assert source.config_dir == CONF and source.experiment == f"study/{name}"
    assert cfg.sweep and cfg.experiment.startswith("study")
    points = expand(cfg.sweep)
    assert len({p.seed for p in points}) >= 2  # replicated over training seeds
    for p in points[:4]:
        compose(CONF / "study" / f"{name}.yaml", p.overrides)


@pytest.mark.parametrize("name", EXPERIMENTS)
def test_every_experiment_composes(name: str) -> None:
    cfg, source = compose(CONF / f"{name}.yaml")
    assert cfg.experiment == name
    assert source.experiment == name
    assert source.config_dir == CONF
    assert source.config_file == CONF / f"{name}.yaml"


@pytest.mark.parametrize(("group", "option"), GROUP_OPTIONS)
def test_every_group_option_swaps_into_default(group: str, option: str) -> None:
    cfg = load_config(CONF, [f"{group}={option}"])
    text = (CONF / group / f"{option}.yaml").read_text()
    preset = yaml.safe_load(text) or {}
    prefix = "" if "# @package _global_" in text else f"{group}."  # a preset of several groups
    # Keys the default experiment's own file sets win over any group option (its _self_ comes
    # last), e.g. conf/shared.yaml's agent.init_gains.
    own = yaml.safe_load((CONF / "shared.yaml").read_text())
    own = _leaves({k: v for k, v in own.items() if k not in ("defaults", "experiment")}, "")
    for key, value in _leaves(preset, prefix).items():
        if key not in own:
            assert _get(cfg, key) == pytest.approx(value), key


def test_experiment_presets() -> None:
    paper = load_config(CONF / "paper.yaml")
    assert (paper.reward.preset, paper.agent.algo, paper.agent.activation) == (
        "paper",
        "a2c",
        "sigmoid",
    )
    assert paper.env.control == "central"
    assert load_config(CONF / "shared.yaml").env.control == "shared"
    smoke = load_config(CONF / "smoke.yaml")
    assert smoke.train.total_timesteps <= 1000
    assert smoke.audit.loiter_until < smoke.env.t_max


# --- defaults -----------------------------------------------------------------------------

MODEL_DEFAULTS = {
    "env.n_drones": 9,
    "env.width": 100,
    "env.height": 100,
    "env.dt": 0.1,
    "env.t_max": 800,
    "env.perception_radius": 25,
    "env.v_max": 10,
    "env.a_max": 10,
    "env.arrival_radius": 2,
    "env.margin": 5,
    "env.min_separation": 2,
    "env.min_trip": 0.3,
    "env.collision_radius": 0.5,
    "env.action.low": [0, 0, 0, 0, 0],
    "env.action.high": [20, 20, 20, 20, 20],
    "env.obs.normalize": True,
    "env.obs.frame": "paper",
    "reward.preset": "delivery",
    "reward.r_t": 0.05,
    "reward.flock_frac": 0.2,
    "reward.endpoint_frac": 0.6,
    "reward.k_f": None,
    "reward.k_e": None,
    "reward.a": 0.01,
    "reward.flock_norm": "others",
    "reward.flock_weight": 1,
    "reward.endpoint_weight": 1,
    "reward.landing_bonus": 10,
    "baseline.gains": [5, 20, 1, 0.1, 0.25],
    "seed": 0,
}


@pytest.mark.parametrize("cfg", [Config(), load_config()], ids=["schema", "conf/default.yaml"])
def test_defaults_match_spec(cfg: Config) -> None:
    for key, value in MODEL_DEFAULTS.items():
        assert _get(cfg, key) == value, key


def test_paper_preset_defaults() -> None:
    reward = load_config(None, ["reward=paper"]).reward
    assert isinstance(reward, PaperReward)
    assert (reward.w_arrival, reward.r_t, reward.a) == (1.0, 0.05, 0.01)
    assert not hasattr(reward, "landing_bonus")


def test_default_yaml_is_the_recommended_experiment() -> None:
    """conf/default.yaml is conf/shared.yaml (shared PPO under delivery) named `default`."""
    composed = load_config().model_dump(exclude={"experiment"})
    assert composed == load_config(CONF / "shared.yaml").model_dump(exclude={"experiment"})
    assert load_config().env.control == "shared" and load_config().reward.preset == "delivery"


def test_every_field_is_documented() -> None:
    def models(model: type[Any]) -> list[type[Any]]:
        nested = [m for f in model.model_fields.values() for m in sub_models(f.annotation).values()]
        return [model, *(m for sub in nested for m in models(sub))]

    assert PaperReward in models(Config) and DeliveryReward in models(Config)
    for model in models(Config):
        for name, field in model.model_fields.items():
            assert field.description, f"{model.__name__}.{name}"


def test_config_is_frozen() -> None:
    cfg = Config()
    with pytest.raises(ValidationError):
        cfg.env.n_drones = 3


# --- derived constants --------------------------------------------------------------------


def test_derived_constants_of_the_default_world() -> None:
    cfg = load_config()
    c = reward_constants(cfg.env, cfg.reward)
    h = 100 * math.sqrt(2)
    assert c.h == pytest.approx(h)
    assert c.k_f == pytest.approx(math.log(20) / (0.2 * h))
    assert c.k_e == pytest.approx(math.log(20) / (0.6 * h))
    assert c.k_p == pytest.approx(math.log(200) / 800)
    assert cfg.reward.k_f is None  # not written back


def test_explicit_decay_constants_win() -> None:
    c = reward_constants(EnvConfig(), DeliveryReward(k_f=0.3, k_e=0.02))
    assert (c.k_f, c.k_e) == (0.3, 0.02)


# --- overrides ----------------------------------------------------------------------------


def test_overrides() -> None:
    cfg, source = compose(
        None,
        [
            "reward=paper",
            "reward.k_f=0.3",  # named by no YAML file: the schema supplies the key
            "env.v_max=null",
            "env.action.low=[0,0,0,0,0.2]",
            "reward.a=1e-2",
            "env.n_drones=3",
            "agent.params.n_steps=64",
            "agent.params.new_kwarg=true",
        ],
    )
    assert cfg.reward.preset == "paper"
    assert cfg.reward.k_f == 0.3
    assert cfg.env.v_max is None
    assert cfg.env.action.low == (0, 0, 0, 0, 0.2)
    assert cfg.reward.a == 0.01
    assert isinstance(cfg.reward.a, float)
    assert cfg.env.n_drones == 3
    assert cfg.agent.params["n_steps"] == 64
    assert cfg.agent.params["new_kwarg"] is True
    assert source.overrides[0] == "reward=paper"


def test_ints_become_floats() -> None:
    cfg = load_config(None, ["env.width=50", "env.dt=1"])
    assert isinstance(cfg.env.width, float)
    assert cfg.env.dt == 1.0


def test_numeric_experiment_name_is_a_string() -> None:
    assert load_config(None, ["experiment=2024"]).experiment == "2024"


def test_to_yaml_round_trips(tmp_path: Path) -> None:
    cfg = load_config(CONF / "paper.yaml", ["env.v_max=null", "agent.params.n_steps=16"])
    file = tmp_path / "resolved.yaml"
    file.write_text(to_yaml(cfg))
    assert load_config(file) == cfg


# --- errors -------------------------------------------------------------------------------

ERRORS = [
    (["reward.k_ff=1"], ["unknown key 'reward.k_ff'", "did you mean 'reward.k_f'?"]),
    (["+reward.k_ff=1"], ["unknown key 'reward.k_ff'"]),
    (["reward.zzzz=1"], ["unknown key 'reward.zzzz'"]),
    (["env.n_drones=abc"], ["env.n_drones: expected an integer, got 'abc'"]),
    (["env.n_drones=2.5"], ["env.n_drones: expected an integer, got 2.5"]),
    (["env.n_drones=true"], ["env.n_drones: expected an integer, got true"]),
    (["env.n_drones=-3"], ["env.n_drones", ">= 1 and <= 1000000", "-3"]),
    (["env.dt=0"], ["env.dt", "> 0 and <= 10", "got 0"]),
    (["env.dt=nan"], ["env.dt", "finite", "> 0 and <= 10", "nan"]),
    (["env.dt=inf"], ["env.dt", "finite"]),
    (["env.v_max=-1"], ["env.v_max", "> 0", "null", "-1"]),
    (["env.min_trip=1"], ["env.min_trip", ">= 0 and < 1"]),
    (["scenario.name=ring"], ["scenario.name", "uniform, crossing, corridor", "'ring'"]),
    (["env.obs.normalize=maybe"], ["env.obs.normalize", "true or false"]),
    (["env.action.low=[1,2]"], ["env.action.low", "5 values"]),
    (["agent.params.x=[1]"], ["agent.params.x"]),
    (
        ["env.action.low=[0,5,0,0,0]", "env.action.high=[1,1,1,1,1]"],
        ["env.action: low > high for K_s (5.0 > 1.0)"],
    ),
    (["env.margin=60"], ["env", "2*margin"]),
    (["reward=foo"], ["unknown option 'foo' for group 'reward' (choose from: delivery, paper)"]),
    (["env.n_drones"], ["malformed override 'env.n_drones'"]),
    (["env.n_drones=[1,"], ["malformed override"]),
    (["=3"], ["malformed override '=3'"]),
    (["env.dt=1,2"], ["sweep"]),
    (
        ["reward=paper", "reward.landing_bonus=5"],
        ["reward.landing_bonus: not a setting of reward preset 'paper' (it belongs to delivery)"],
    ),
    (["reward.w_arrival=2"], ["reward.w_arrival", "preset 'delivery'", "belongs to paper"]),
    (["reward.preset=pap"], ["reward.preset: expected one of: paper, delivery; got 'pap'"]),
    (["experiment=/../../escaped"], ["experiment: must be a name", "'/../../escaped'"]),
    (["experiment=.hidden"], ["experiment: must be a name"]),
    (["experiment=a/b"], ["experiment: must be a name"]),
    (
        ["baseline.gains=[5,20,1,0.1,99]"],
        ["baseline.gains: K_d = 99 is outside env.action [0, 20]", "not clipped"],
    ),
    (["env.action.low=[0,0,0,0,1]"], ["baseline.gains: K_d = 0.25 is outside env.action [1, 20]"]),
    (["train.keep_checkpoints=0"], ["train.keep_checkpoints", ">= 1"]),
]


@pytest.mark.parametrize(("overrides", "parts"), ERRORS, ids=[" ".join(e[0]) for e in ERRORS])
def test_errors_are_one_line_and_name_the_key(overrides: list[str], parts: list[str]) -> None:
    with pytest.raises(ConfigError) as info:
        load_config(None, overrides)
    msg = str(info.value)
    assert "\n" not in msg
    for part in parts:
        assert part in msg


def test_missing_config_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"config file not found: .*nope\.yaml"):
        load_config(tmp_path / "nope.yaml")
    with pytest.raises(ConfigError, match=r"config file not found: .*default\.yaml"):
        load_config(tmp_path)  # a folder without default.yaml


def test_unknown_key_in_group_file_names_the_file(conf_copy: Path) -> None:
    with (conf_copy / "reward" / "paper.yaml").open("a") as f:
        f.write("k_ff: 3\n")
    with pytest.raises(ConfigError) as info:
        load_config(conf_copy / "paper.yaml")
    msg = str(info.value)
    assert "unknown key 'reward.k_ff'" in msg
    assert str(Path("reward") / "paper.yaml") in msg
    assert "did you mean 'reward.k_f'?" in msg


def test_unknown_key_in_experiment_file_names_the_file(conf_copy: Path) -> None:
    text = (conf_copy / "shared.yaml").read_text()
    (conf_copy / "shared.yaml").write_text(text.replace("control: shared", "contrl: shared"))
    with pytest.raises(ConfigError) as info:
        load_config(conf_copy / "shared.yaml")
    assert "unknown key 'env.contrl' in" in str(info.value)
    assert "shared.yaml" in str(info.value)
    assert "did you mean 'env.control'?" in str(info.value)


def test_bad_value_in_file_names_the_file_but_not_when_overridden(conf_copy: Path) -> None:
    (conf_copy / "train" / "smoke.yaml").write_text("n_envs: 0\n")
    with pytest.raises(ConfigError, match=r"train\.n_envs: must be >= 1, got 0 \(in .*smoke"):
        load_config(conf_copy / "smoke.yaml")
    with pytest.raises(ConfigError) as info:
        load_config(conf_copy, ["train.n_envs=0"])
    assert "(in " not in str(info.value)


@pytest.mark.parametrize("where", ["experiment", "group"])
def test_a_yaml_list_is_named_not_a_mapping(conf_copy: Path, where: str) -> None:
    target = conf_copy / ("smoke.yaml" if where == "experiment" else "scenario/uniform.yaml")
    target.write_text("- a\n- b\n")
    with pytest.raises(ConfigError) as info:
        load_config(conf_copy / "smoke.yaml")
    assert str(info.value) == f"{target} holds a list, not a mapping of config keys"


def test_saved_config_takes_group_swaps_as_a_fresh_one(tmp_path: Path) -> None:
    """A run's resolved config.yaml composes again, and `group=option` swaps the group."""
    saved = tmp_path / "config.yaml"
    cfg = load_config(CONF / "smoke.yaml", ["reward.landing_bonus=3", "env.n_drones=4"])
    saved.write_text(to_yaml(cfg))
    assert compose_saved(saved)[0] == cfg
    for swap in (["scenario=corridor"], ["reward=paper"], ["agent=sac"]):
        # Swapping the reward group drops the delivery preset's landing_bonus with it.
        kept = ["env.n_drones=4"] + (["reward.landing_bonus=3"] if swap != ["reward=paper"] else [])
        assert compose_saved(saved, swap)[0] == load_config(CONF / "smoke.yaml", kept + swap), swap
    swapped = compose_saved(saved, ["reward=paper", "reward.w_arrival=2"])[0]
    assert isinstance(swapped.reward, PaperReward) and swapped.reward.w_arrival == 2
    with pytest.raises(ConfigError, match="not a setting of reward preset 'paper'"):
        compose_saved(saved, ["reward=paper", "reward.landing_bonus=1"])
    with pytest.raises(ConfigError, match="unknown option 'nope' for group 'scenario'"):
        compose_saved(saved, ["scenario=nope"])


def test_a_composition_made_again_reads_the_files_as_they_are_now(
    conf_copy: Path, tmp_path: Path
) -> None:
    """Compositions are made once per process for the same inputs: an edit to a group file
    (of the same length, in the same instant) or to a saved config is composed afresh."""
    reward = conf_copy / "reward" / "delivery.yaml"
    first = load_config(conf_copy / "smoke.yaml", ["seed=3"])
    assert load_config(conf_copy / "smoke.yaml", ["seed=3"]) == first
    assert load_config(conf_copy / "smoke.yaml", ["seed=4"]).seed == 4
    text = reward.read_text()
    assert "landing_bonus: 0.5" not in text
    reward.write_text(text + "landing_bonus: 0.5\n")
    assert load_config(conf_copy / "smoke.yaml", ["seed=3"]).reward.landing_bonus == 0.5
    reward.write_text(text + "landing_bonus: 0.7\n")  # the same size
    assert load_config(conf_copy / "smoke.yaml", ["seed=3"]).reward.landing_bonus == 0.7
    saved = tmp_path / "config.yaml"
    saved.write_text(to_yaml(first))
    assert compose_saved(saved, groups_dir=conf_copy)[0] == first
    saved.write_text(to_yaml(first).replace("seed: 3", "seed: 5"))
    assert compose_saved(saved, groups_dir=conf_copy)[0].seed == 5


def test_invalid_yaml_is_one_line(conf_copy: Path) -> None:
    (conf_copy / "eval" / "default.yaml").write_text("episodes: [1\n")
    with pytest.raises(ConfigError, match=r"invalid YAML in .*default\.yaml") as info:
        load_config(conf_copy)
    assert "\n" not in str(info.value)


@given(st.floats(allow_nan=True, allow_infinity=True))
def test_dt_is_accepted_exactly_in_range(dt: float) -> None:
    try:
        Config.model_validate({"env": {"dt": dt}})
    except ValidationError as exc:
        assert not 0 < dt <= 10
        assert validation_message(exc, lambda key: None).startswith("env.dt: must be")
    else:
        assert 0 < dt <= 10


# --- scenarios: one model each ---------------------------------------------------------------


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (
            ["scenario=uniform", "scenario.blocks=[4,4]"],
            "scenario.blocks: not a setting of scenario name 'uniform' (it belongs to city)",
        ),
        (
            ["scenario=city", "scenario.count=3"],
            "scenario.count: not a setting of scenario name 'city' (it belongs to nofly)",
        ),
        (
            ["scenario.spread=0.2"],
            "scenario.spread: not a setting of scenario name 'uniform' (it belongs to crossing, "
            "corridor)",
        ),
        (["scenario.name=ring"], "scenario.name: expected one of"),
    ],
)
def test_a_key_of_another_scenario_is_refused(overrides: list[str], message: str) -> None:
    with pytest.raises(ConfigError) as err:
        load_config(None, overrides)
    assert str(err.value).startswith(message)


def test_a_run_saved_before_scenarios_had_models_of_their_own_loads(tmp_path: Path) -> None:
    """Run folders of the shared scenario model saved every scenario's keys; they load, and a
    key no scenario has is still refused."""
    data = yaml.safe_load(to_yaml(load_config(None, ["scenario=crossing"])))
    data["scenario"] |= {"count": 4, "radius": [5.0, 12.0], "blocks": [3, 3], "street": 12.0}
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(data))
    cfg, _ = compose_saved(tmp_path / "config.yaml")
    assert cfg.scenario.name == "crossing" and cfg.scenario.spread == 0.15
    data["scenario"]["blockz"] = 1
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError, match=r"did you mean 'scenario\.blocks'"):
        compose_saved(tmp_path / "config.yaml")


def test_the_scenarios_are_the_unions_and_each_has_its_option_file() -> None:
    from flockctl.config.schema import SCENARIOS

    assert set(SCENARIOS) == {p.stem for p in (CONF / "scenario").glob("*.yaml")}
    assert all(model.model_fields["name"].default == name for name, model in SCENARIOS.items())
