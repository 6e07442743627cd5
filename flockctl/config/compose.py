"""Compose an experiment config with Hydra, validate it against the schema (docs/model.md §9).

Hydra does the composition and the override grammar; the schema is the single source of
defaults. Composition starts from a root node in Hydra's ConfigStore that names every schema
key with the value "unset" (OmegaConf's ``???``), then merges the experiment file (with its
own defaults list of group presets), then the command-line overrides. So struct mode accepts
`reward.k_f=0.3` although no YAML names `k_f`, and keys nobody set are left to the schema's
defaults — which is what lets a group swap (`reward=paper`) drop the keys of the preset it
replaces. A run's saved `config.yaml` composes the same way (`compose_saved`), group swaps
included. Every failure becomes a one-line `ConfigError` before any work starts.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, get_origin

import yaml
from hydra import compose as hydra_compose
from hydra import initialize_config_dir
from hydra.core.config_store import ConfigStore
from hydra.core.global_hydra import GlobalHydra
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.override_parser.types import Override, OverrideType
from hydra.errors import HydraException, MissingConfigException, OverrideParseException
from omegaconf import DictConfig, OmegaConf, open_dict
from omegaconf.errors import OmegaConfBaseException
from pydantic import BaseModel, ValidationError

from flockctl.config.errors import (
    ConfigError,
    free_keys,
    is_known_key,
    sub_models,
    unknown_key_message,
    validation_message,
)
from flockctl.config.schema import SCENARIOS, Config

_ROOT = "_flockctl_root_"
"""ConfigStore name of the composition root; unlikely to clash with a user's file."""
_SAVED = "_flockctl_saved_"
"""ConfigStore name of a run's saved config while it is recomposed."""
UNSET = "???"
"""OmegaConf's missing value: a key no file or override has set; the schema default applies."""


@dataclass(frozen=True)
class ConfigSource:
    """Where a composed config came from."""

    config_dir: Path
    """Absolute folder holding the experiment file and the group folders."""
    experiment: str
    """Name (file stem) of the experiment file."""
    overrides: tuple[str, ...]
    """Command-line overrides as given."""

    @property
    def config_file(self) -> Path:
        """The experiment file."""
        return self.config_dir / f"{self.experiment}.yaml"


def default_config_dir() -> Path:
    """The repository's `conf/`, found next to the package, else `./conf`."""
    repo_conf = Path(__file__).resolve().parents[2] / "conf"
    return repo_conf if repo_conf.is_dir() else Path.cwd() / "conf"


def display_path(path: Path) -> str:
    """A path relative to the working directory when it lies below it."""
    try:
        return str(path.relative_to(Path.cwd()))
    except ValueError:
        return str(path)


def skeleton(model: type[BaseModel]) -> dict[str, Any]:
    """Every key of ``model`` as ``UNSET``, sub-models nested; a tagged union (the reward
    presets) holds the keys of all its members; free dicts (``agent.params``) are empty."""
    out: dict[str, Any] = {}
    for name, field in model.model_fields.items():
        subs = sub_models(field.annotation)
        if subs:
            node: dict[str, Any] = {}
            for sub in subs.values():
                node.update(skeleton(sub))
            out[name] = node
        elif get_origin(field.annotation) is dict:
            out[name] = {}
        else:
            out[name] = UNSET
    return out


def _drop_unset(tree: Any) -> Any:
    """``tree`` without the keys still ``UNSET``, so that pydantic fills in the defaults."""
    if isinstance(tree, dict):
        return {k: _drop_unset(v) for k, v in tree.items() if v != UNSET}
    return tree


def _load_mapping(path: Path) -> dict[str, Any]:
    """A YAML file that must hold a mapping of keys (or be empty)."""
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.MarkedYAMLError as exc:
        line = f", line {exc.problem_mark.line + 1}" if exc.problem_mark else ""
        raise ConfigError(f"invalid YAML in {display_path(path)}{line}: {exc.problem}") from None
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise ConfigError(f"cannot read {display_path(path)}: {exc}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(
            f"{display_path(path)} holds a {type(data).__name__}, not a mapping of config keys"
        )
    return data


def _saved_scenario_keys(saved: dict[str, Any]) -> dict[str, Any]:
    """``saved`` without the keys of other scenarios than its own: run folders written while
    every scenario shared one model saved them all, with no effect. Any other key stays, so
    that a hand-edited typo is still refused."""
    scenario = saved.get("scenario")
    if not isinstance(scenario, dict):
        return saved
    model = SCENARIOS.get(str(scenario.get("name", "uniform")))
    if model is None:
        return saved  # validation names the bad scenario
    others = {k for m in SCENARIOS.values() for k in m.model_fields} - set(model.model_fields)
    return {**saved, "scenario": {k: v for k, v in scenario.items() if k not in others}}


def _saved_map_keys(saved: dict[str, Any]) -> dict[str, Any]:
    """A saved config whose map follows ``env.density``, without the width and height an
    earlier save derived from it for its own N (so the run recomposes at another N)."""
    env = saved.get("env")
    if isinstance(env, dict) and env.get("density") is not None:
        saved = {**saved, "env": {k: v for k, v in env.items() if k not in ("width", "height")}}
    return saved


def _is_config_dir(folder: Path) -> bool:
    """A folder with a ``default.yaml`` and group folders of YAML files beside it."""
    return (folder / "default.yaml").is_file() and any(
        d.is_dir() and any(d.glob("*.yaml")) for d in folder.iterdir()
    )


def _locate(conf: str | Path | None) -> tuple[Path, str]:
    """(config dir, experiment name) of a YAML file, a folder (its default.yaml) or None.

    The config dir is the nearest folder above the file that holds a ``default.yaml`` and
    the group folders, so an experiment in a subfolder — ``conf/study/x.yaml``,
    named ``study/x`` — composes with the same groups; such a file starts with
    ``# @package _global_`` and names its parents absolutely (``- /shared``).
    """
    path = Path(conf) if conf is not None else default_config_dir()
    if path.is_dir():
        path = path / "default.yaml"
    if not path.is_file():
        raise ConfigError(f"config file not found: {path}")
    path = path.resolve()
    root = next((d for d in path.parents if _is_config_dir(d)), path.parent)
    if not path.is_relative_to(root) or len(path.relative_to(root).parts) > 3:
        root = path.parent
    return root, path.relative_to(root).with_suffix("").as_posix()


def _parse_reason(raw: str, exc: OverrideParseException) -> str:
    """The useful line of Hydra's multi-line parse error."""
    lexer = "LexerNoViableAltException: "
    lines = str(exc).splitlines()
    for i, line in enumerate(lines):
        if line.startswith(lexer) and i + 1 < len(lines):
            pos = lines[i + 1].find("^") - len(lexer)
            if 0 <= pos < len(raw):
                return f"unexpected {raw[pos]!r} at position {pos + 1}"
        elif line.strip() and not line.startswith(("Error parsing", "See https://", lexer)):
            return line.strip()
    return "expected key=value"


@dataclass(frozen=True)
class _Override:
    """One checked command-line override."""

    hydra: str
    """The string handed to Hydra (``++key=value`` for free dicts)."""
    key: str | None
    """The dotted key it sets, or None for a group swap."""
    group: str | None = None
    """The group it swaps (``reward=paper``), else None."""
    option: str | None = None
    """The option it swaps in."""


def _parse(raw: str, config_dir: Path) -> _Override:
    """Check one override before Hydra sees it."""
    try:
        ov: Override = OverridesParser.create().parse_overrides([raw])[0]
    except OverrideParseException as exc:
        raise ConfigError(f"malformed override '{raw}': {_parse_reason(raw, exc)}") from None
    if not ov.key_or_group:
        raise ConfigError(f"malformed override '{raw}': missing key before '='")
    key = ov.key_or_group
    if ov.is_sweep_override():
        raise ConfigError(
            f"override '{raw}' is a sweep: run it with flockctl sweep "
            f"(a list value is written {key}=[a,b])"
        )
    group = config_dir / key
    if group.is_dir() and not ov.is_delete() and isinstance(ov.value(), str):
        options = sorted(p.stem for p in group.glob("*.yaml"))
        if ov.value() not in options:
            raise ConfigError(
                f"unknown option '{ov.value()}' for group '{key}' "
                f"(choose from: {', '.join(options)})"
            )
        return _Override(raw, None, key, str(ov.value()))
    if not is_known_key(key):
        raise ConfigError(unknown_key_message(key))
    if ov.type is OverrideType.CHANGE and any(key.startswith(f"{k}.") for k in free_keys()):
        return _Override(f"++{raw}", key)  # free dict (agent.params): add the key or change it
    return _Override(raw, key)


def _first_line(exc: BaseException) -> str:
    return next((ln.strip() for ln in str(exc).splitlines() if ln.strip()), type(exc).__name__)


def _not_a_mapping(config_dir: Path, exc: Exception) -> ConfigError | None:
    """Hydra's error for a YAML file that is not a mapping, as one line naming the file."""
    text = str(exc)
    if not text.startswith("In '"):
        return None
    name = text[len("In '") :].split("'", 1)[0]
    path = config_dir / f"{name}.yaml"
    if path.is_file():
        try:
            _load_mapping(path)
        except ConfigError as err:
            return err
    return None


_COMPOSED: dict[tuple[Any, ...], tuple[Any, dict[str, str]]] = {}
"""Compositions made in this process, by everything they read (``_composition_key``)."""
_COMPOSED_MAX = 512


def _composition_key(
    config_dir: Path, name: str, overrides: list[str], saved: dict[str, Any] | None
) -> tuple[Any, ...] | None:
    """What a composition reads: the config dir's YAML files (their bytes), the experiment,
    the overrides and a saved config's node; None for a folder that is not a config dir (a
    loose file's folder may hold anything, so it is not read through)."""
    if not _is_config_dir(config_dir):
        return None
    files = tuple(sorted((str(p), p.read_bytes()) for p in config_dir.rglob("*.yaml")))
    node = None if saved is None else yaml.safe_dump(saved, sort_keys=True)
    return str(config_dir), name, tuple(overrides), node, files


def _run_hydra(
    config_dir: Path, name: str, overrides: list[str], saved: dict[str, Any] | None = None
) -> tuple[Any, dict[str, str]]:
    """Compose with Hydra (``name`` from ``config_dir``, or the ``saved`` node of a run's
    config); returns the plain config and the group choices.

    Hydra takes a tenth of a second a composition, and a report or a study composes the same
    configs many times (each trial's for every N, the tasks' keys): a composition is made
    once per process for the same files, overrides and node, and handed out as a copy."""
    key = _composition_key(config_dir, name, overrides, saved)
    if key is not None and key in _COMPOSED:
        plain, choices = _COMPOSED[key]
        return copy.deepcopy(plain), dict(choices)
    plain, choices = _compose_with_hydra(config_dir, name, overrides, saved)
    if key is not None:
        if len(_COMPOSED) >= _COMPOSED_MAX:
            _COMPOSED.pop(next(iter(_COMPOSED)))
        _COMPOSED[key] = (copy.deepcopy(plain), dict(choices))
    return plain, choices


def _compose_with_hydra(
    config_dir: Path, name: str, overrides: list[str], saved: dict[str, Any] | None
) -> tuple[Any, dict[str, str]]:
    """One composition by Hydra, with every failure as a one-line ``ConfigError``."""
    if saved is not None:
        ConfigStore.instance().store(name=_SAVED, node=saved)
    root = {"defaults": ["_self_", name], **skeleton(Config)}
    ConfigStore.instance().store(name=_ROOT, node=root)
    GlobalHydra.instance().clear()
    try:
        with initialize_config_dir(config_dir=str(config_dir), version_base="1.3"):
            cfg = hydra_compose(_ROOT, overrides=overrides, return_hydra_config=True)
    except MissingConfigException as exc:
        group, _, option = (exc.missing_cfg_file or "").rpartition("/")
        if group and exc.options is not None:
            raise ConfigError(
                f"unknown option '{option}' for group '{group}' "
                f"(choose from: {', '.join(sorted(exc.options))})"
            ) from None
        raise ConfigError(_first_line(exc)) from None
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark
        where = (
            f"{display_path(Path(mark.name))}, line {mark.line + 1}" if mark else "a config file"
        )
        raise ConfigError(f"invalid YAML in {where}: {exc.problem}") from None
    except (HydraException, OmegaConfBaseException, yaml.YAMLError) as exc:
        raise _not_a_mapping(config_dir, exc) or ConfigError(_first_line(exc)) from None
    except (ValueError, TypeError, KeyError) as exc:  # Hydra raises some of these on bad input
        raise ConfigError(f"cannot compose the config: {_first_line(exc)}") from exc
    finally:
        GlobalHydra.instance().clear()
    choices = {
        g: str(o)
        for g, o in cfg.hydra.runtime.choices.items()
        if o is not None and not g.startswith("hydra")
    }
    with open_dict(cfg):
        del cfg["hydra"]
    try:
        plain = OmegaConf.to_container(cfg, resolve=True, throw_on_missing=False)
    except OmegaConfBaseException as exc:
        raise ConfigError(_first_line(exc)) from None
    return _drop_unset(plain), choices


def _setter(
    key: str, set_keys: Sequence[str], source: ConfigSource, choices: dict[str, str]
) -> str | None:
    """The YAML file that sets `key`, or None if an override (of `set_keys`) or no file does."""
    if any(key == k or key.startswith(f"{k}.") or k.startswith(f"{key}.") for k in set_keys):
        return None
    candidates = [(source.config_file, "")]
    candidates += [(source.config_dir / g / f"{o}.yaml", g) for g, o in reversed(choices.items())]
    for file, package in candidates:
        rel = key.removeprefix(f"{package}.") if package else key
        if (package and rel == key) or not file.is_file():
            continue
        loaded = OmegaConf.load(file)
        if isinstance(loaded, DictConfig) and OmegaConf.select(loaded, rel, default=_ROOT) != _ROOT:
            return display_path(file)
    return None


def compose(
    conf: str | Path | None = None, overrides: Sequence[str] = ()
) -> tuple[Config, ConfigSource]:
    """Compose experiment `conf` (file, folder or None for the default) with `overrides`.

    Raises ConfigError with a one-line message on any unknown key, bad value or syntax error.
    """
    config_dir, name = _locate(conf)
    source = ConfigSource(config_dir, name, tuple(overrides))
    parsed = [_parse(raw, config_dir) for raw in overrides]
    raw_cfg, choices = _run_hydra(config_dir, name, [p.hydra for p in parsed])
    return _validate(raw_cfg, parsed, source, choices), source


def compose_saved(
    path: Path, overrides: Sequence[str] = (), groups_dir: Path | None = None
) -> tuple[Config, ConfigSource]:
    """A run's saved ``config.yaml`` with ``overrides``, composed as a fresh config would be.

    ``key=value`` changes a key; ``group=option`` (``scenario=corridor``, ``reward=paper``)
    replaces the whole group by that option of ``groups_dir`` (default the repository's
    ``conf/``) and the schema defaults, exactly as the group swap does on a fresh config.
    """
    groups_dir = default_config_dir() if groups_dir is None else groups_dir
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file not found: {path}")
    saved = _saved_map_keys(_saved_scenario_keys(_load_mapping(path)))
    source = ConfigSource(path.resolve().parent, path.stem, tuple(overrides))
    parsed = [_parse(raw, groups_dir) for raw in overrides]
    swaps = {p.group: p.option for p in parsed if p.group is not None}
    node = {k: v for k, v in saved.items() if k not in swaps}
    node["defaults"] = [{g: o} for g, o in swaps.items()] + ["_self_"]
    keys = [p.hydra for p in parsed if p.group is None]
    raw_cfg, choices = _run_hydra(groups_dir, _SAVED, keys, saved=node)
    return _validate(raw_cfg, parsed, source, choices), source


def _validate(
    raw_cfg: Any, parsed: Sequence[_Override], source: ConfigSource, choices: dict[str, str]
) -> Config:
    """The schema's verdict on a composed config, as one ``ConfigError`` line."""
    try:
        return Config.model_validate(raw_cfg)
    except ValidationError as exc:
        set_keys = [p.key for p in parsed if p.key is not None]
        msg = validation_message(exc, lambda key: _setter(key, set_keys, source, choices))
        raise ConfigError(msg) from None


class _Dumper(yaml.SafeDumper):
    """Block mappings, flow lists: `low: [0.0, 0.0, 0.0, 0.0, 0.0]`."""


def _flow_list(dumper: yaml.SafeDumper, data: list[Any]) -> yaml.Node:
    return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=True)


_Dumper.add_representer(list, _flow_list)


def to_yaml(data: Config | dict[str, Any]) -> str:
    """A config (or plain mapping) as YAML; composing a config's YAML again gives it back."""
    tree = data.model_dump(mode="json") if isinstance(data, Config) else data
    return yaml.dump(tree, Dumper=_Dumper, sort_keys=False, allow_unicode=True)


def load_config(conf: str | Path | None = None, overrides: Sequence[str] = ()) -> Config:
    """The validated config of `compose(conf, overrides)`."""
    return compose(conf, overrides)[0]
