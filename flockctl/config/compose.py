"""Compose an experiment config with Hydra, validate it against the schema (SPEC §9).

Hydra does the composition and the override grammar; the schema is the single source of
defaults. Composition starts from a root node in Hydra's ConfigStore that holds the schema
defaults, then merges the experiment file (with its own defaults list of group presets), then
the command-line overrides. So struct mode accepts `reward.k_f=0.3` although no YAML names
`k_f`. Every failure becomes a one-line `ConfigError` before any work starts.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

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
from pydantic import ValidationError

from flockctl.config.errors import (
    ConfigError,
    free_keys,
    is_known_key,
    unknown_key_message,
    validation_message,
)
from flockctl.config.schema import Config

_ROOT = "_flockctl_root_"
"""ConfigStore name of the composition root; unlikely to clash with a user's file."""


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


def _locate(conf: str | Path | None) -> tuple[Path, str]:
    """(config dir, experiment name) of a YAML file, a folder (its default.yaml) or None."""
    path = Path(conf) if conf is not None else default_config_dir()
    if path.is_dir():
        path = path / "default.yaml"
    if not path.is_file():
        raise ConfigError(f"config file not found: {path}")
    path = path.resolve()
    return path.parent, path.stem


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


def _parse(raw: str, config_dir: Path) -> tuple[str, str | None]:
    """Check one override before Hydra sees it: (string for Hydra, key it sets or None)."""
    try:
        ov: Override = OverridesParser.create().parse_overrides([raw])[0]
    except OverrideParseException as exc:
        raise ConfigError(f"malformed override '{raw}': {_parse_reason(raw, exc)}") from None
    if not ov.key_or_group:
        raise ConfigError(f"malformed override '{raw}': missing key before '='")
    key = ov.key_or_group
    if ov.is_sweep_override():
        raise ConfigError(f"override '{raw}' is a sweep; write a list as {key}=[a,b]")
    group = config_dir / key
    if group.is_dir() and not ov.is_delete() and isinstance(ov.value(), str):
        options = sorted(p.stem for p in group.glob("*.yaml"))
        if ov.value() not in options:
            raise ConfigError(
                f"unknown option '{ov.value()}' for group '{key}' "
                f"(choose from: {', '.join(options)})"
            )
        return raw, None
    if not is_known_key(key):
        raise ConfigError(unknown_key_message(key))
    if ov.type is OverrideType.CHANGE and any(key.startswith(f"{k}.") for k in free_keys()):
        return f"++{raw}", key  # free dict (agent.params): add the key or change it
    return raw, key


def _first_line(exc: BaseException) -> str:
    return next((ln.strip() for ln in str(exc).splitlines() if ln.strip()), type(exc).__name__)


def _run_hydra(config_dir: Path, name: str, overrides: list[str]) -> tuple[Any, dict[str, str]]:
    """Compose with Hydra; returns the plain config and the group choices."""
    root = {"defaults": ["_self_", name], **Config().model_dump(mode="json")}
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
        raise ConfigError(_first_line(exc)) from None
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
        return OmegaConf.to_container(cfg, resolve=True), choices
    except OmegaConfBaseException as exc:
        raise ConfigError(_first_line(exc)) from None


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
    raw_cfg, choices = _run_hydra(config_dir, name, [h for h, _ in parsed])
    try:
        return Config.model_validate(raw_cfg), source
    except ValidationError as exc:
        set_keys = [k for _, k in parsed if k is not None]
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
