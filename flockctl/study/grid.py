"""The grid of a study: sweep overrides in Hydra's multirun grammar, expanded.

``'seed=range(5)' env.n_drones=9,25 scenario=uniform,crossing`` is parsed by Hydra's own
override parser (``OverridesParser``) and enumerated as Hydra's basic sweeper does: every
sweep override (``a,b``, ``choice(…)``, ``range(…)``) is a list of values, a plain override a
list of one, and the grid is their Cartesian product in the order given. ``seed`` is the
replicate axis; every other swept key makes a *cell* (the trials that differ only by seed).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.override_parser.types import Override
from hydra.errors import HydraException, OverrideParseException

from flockctl.config import ConfigError

SEED = "seed"
"""The replicate axis."""
UNSWEPT = ("sweep", "experiment")
"""Keys a grid may not vary: the grid itself, and the name that places the study folder."""


@dataclass(frozen=True)
class Axis:
    """One key of the grid and the values it takes (strings as Hydra writes them)."""

    key: str
    values: tuple[str, ...]

    @property
    def swept(self) -> bool:
        """Whether the key takes more than one value."""
        return len(self.values) > 1

    def override(self, value: str) -> str:
        """``key=value``."""
        return f"{self.key}={value}"


@dataclass(frozen=True)
class Point:
    """One trial of the grid: its overrides, and the cell it belongs to."""

    overrides: tuple[str, ...]
    cell: tuple[str, ...]
    """The overrides of the swept keys other than ``seed``; the trials of a cell differ
    only by seed."""
    seed: str | None


def _parse(raw: str) -> Override:
    try:
        return OverridesParser.create().parse_overrides([raw])[0]
    except OverrideParseException as exc:
        first = next((ln for ln in str(exc).splitlines() if ln.strip()), "unparsable")
        raise ConfigError(f"malformed sweep override '{raw}': {first}") from None


def axes(overrides: Sequence[str]) -> list[Axis]:
    """The axes of ``overrides``, later ones replacing earlier ones of the same key."""
    found: dict[str, Axis] = {}
    for raw in overrides:
        ov = _parse(raw)
        key = ov.get_key_element()
        if ov.is_sweep_override():
            if key in UNSWEPT:
                raise ConfigError(f"cannot sweep '{raw}': {key} is not a setting a grid varies")
            try:
                values = tuple(ov.sweep_string_iterator())
            except (HydraException, ValueError) as exc:
                raise ConfigError(
                    f"cannot sweep '{raw}': {exc} (sweep lists a,b, choice(...) or range(...))"
                ) from None
            if not values:
                raise ConfigError(f"sweep '{raw}' has no values")
        else:
            values = (ov.get_value_element_as_str(),)
        found.pop(key, None)  # a later override of the key takes the earlier one's place
        found[key] = Axis(key, values)
    return list(found.values())


def size(overrides: Sequence[str]) -> int:
    """How many trials the grid of ``overrides`` has (without listing them)."""
    return math.prod(len(a.values) for a in axes(overrides))


def expand(overrides: Sequence[str]) -> list[Point]:
    """Every trial of the grid of ``overrides``, in Hydra's order (the last key fastest)."""
    grid = axes(overrides)
    points = []
    for combo in itertools.product(*(a.values for a in grid)):
        pairs = list(zip(grid, combo, strict=True))
        cell = tuple(a.override(v) for a, v in pairs if a.swept and a.key != SEED)
        seed = next((v for a, v in pairs if a.key == SEED), None)
        points.append(Point(tuple(a.override(v) for a, v in pairs), cell, seed))
    return points


def cell_name(cell: Sequence[str]) -> str:
    """A cell's label: its overrides joined (``scenario=crossing env.n_drones=25``), or
    ``all`` when nothing but the seed is swept."""
    return " ".join(cell) if cell else "all"
