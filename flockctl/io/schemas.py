"""Channels of an episode file (docs/model.md §8): topics, schema names and their schemas.

The ``/flock/*`` channels carry the raw arrays of ``flockctl.trace.StepFrame`` as JSON nested
lists (a number that is not finite is written as ``null``), each described by a JSON Schema
(draft 2020-12) built below; ``flockctl.io.reader`` reads them back. ``/scene`` is protobuf
``foxglove.SceneUpdate``, so the file opens in Foxglove's 3D panel as a moving flock; its
schema is the one foxglove-sdk ships (``flockctl.io.scene.scene_schema``), not a copy here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from flockctl.trace import ARRAY_FIELDS, OPTIONAL_FIELDS, STEP_VECTORS

JsonSchema = dict[str, Any]

DRAFT = "https://json-schema.org/draft/2020-12/schema"
SCHEMA_ENCODING = "jsonschema"  # MCAP well-known schema encoding of /flock/*
MESSAGE_ENCODING = "json"  # MCAP well-known message encoding of /flock/*
SCENE_ENCODING = "protobuf"  # MCAP well-known schema and message encoding of /scene
PROFILE = ""  # no well-known MCAP profile applies
METADATA_NAME = "flockctl"  # the metadata record holding config, seed, versions
FRAME_ID = "world"  # coordinate frame of every scene entity

SCENE_TOPIC = "/scene"
POINTS_TOPIC = "/flock/points"
STATE_TOPIC = "/flock/state"
CONTROL_TOPIC = "/flock/control"
REWARD_TOPIC = "/flock/reward"
METRICS_TOPIC = "/flock/metrics"

SCENE_SCHEMA = "foxglove.SceneUpdate"
POINTS_SCHEMA = "foxglove.PointCloud"
LAYOUTS = ("full", "swarm")
"""``full``: every channel at every recorded frame, ``/scene`` drawing each drone. ``swarm``:
``/flock/points`` at every step, the ``/flock/*`` frames every few steps, no ``/scene``."""
STATE_SCHEMA = "flockctl.FlockState"
CONTROL_SCHEMA = "flockctl.FlockControl"
REWARD_SCHEMA = "flockctl.RewardTerms"
METRICS_SCHEMA = "flockctl.StepMetrics"

# Units of the raw fields, for the schema descriptions.
_UNITS = {
    "step": "steps taken (0 = after reset)",
    "time": "simulation time [s]",
    "positions": "per drone (x, y) [m]",
    "velocities": "per drone (vx, vy) [m/s]",
    "destinations": "per drone (x, y) [m]",
    "landed": "per drone: landed at its destination",
    "gains": "per drone, as applied: K_a, K_s, K_al, K_c, K_d",
    "u": "per drone applied acceleration (ax, ay) [m/s²]",
    "guidance": "per drone V_E, V_S, V_Al, V_C, V_d (x, y) of the pre-step state",
    "flockmates": "per drone |F_i| of the pre-step state",
    "flock": "per drone flocking term r_f",
    "endpoint": "per drone endpoint term r_e",
    "arrival": "per drone arrival (episodic or landing) term",
    "total": "per drone reward",
    "penalty": "time penalty r_p(t)",
    "obstacle_vector": "per drone V_O (x, y) of the pre-step state [1/m]",
    "inside": "per drone: airborne and inside an obstacle after the step",
    "incursion": "per drone incursion penalty paid",
    "collision": "per drone collision penalty paid",
    "wind": "wind acceleration w(t) of the step (x, y) [m/s²]",
    "reward": "team reward of the step",
}


@dataclass(frozen=True)
class ChannelSpec:
    """One channel: its topic, schema name and schema, and the frame fields it carries."""

    topic: str
    schema_name: str
    schema: JsonSchema
    fields: tuple[str, ...]


# --------------------------------------------------------------------------------------------
# raw channels


def _number() -> JsonSchema:
    """A float; ``null`` stands for a value that was not finite."""
    return {"type": ["number", "null"]}


def _per_drone(name: str) -> JsonSchema:
    """Schema of array field ``name``: a list over drones of nested lists of its shape."""
    if name in ("landed", "inside"):
        leaf: JsonSchema = {"type": "boolean"}
    elif name == "flockmates":
        leaf = {"type": "integer", "minimum": 0}
    else:
        leaf = _number()
    for n in reversed(ARRAY_FIELDS[name]):
        leaf = {"type": "array", "items": leaf, "minItems": n, "maxItems": n}
    return {"type": "array", "items": leaf, "description": _UNITS[name]}


def _raw_schema(title: str, description: str, fields: tuple[str, ...]) -> JsonSchema:
    """An object with one property per frame field, all required."""
    props: dict[str, JsonSchema] = {}
    for name in fields:
        if name == "step":
            props[name] = {"type": "integer", "minimum": 0, "description": _UNITS[name]}
        elif name in ARRAY_FIELDS:
            props[name] = _per_drone(name)
        elif name in STEP_VECTORS:
            (k,) = STEP_VECTORS[name]
            props[name] = {
                "type": "array",
                "items": _number(),
                "minItems": k,
                "maxItems": k,
                "description": _UNITS[name],
            }
        else:
            props[name] = {**_number(), "description": _UNITS[name]}
    return {
        "$schema": DRAFT,
        "title": title,
        "description": description,
        "type": "object",
        "properties": props,
        "required": [f for f in fields if f not in OPTIONAL_FIELDS],
        "additionalProperties": False,
    }


_METRICS = {
    "$schema": DRAFT,
    "title": METRICS_SCHEMA,
    "description": "Step metrics of one flock (flockctl.measure.metrics); one property per metric.",
    "type": "object",
    "properties": {"step": {"type": "integer", "minimum": 0, "description": _UNITS["step"]}},
    "required": ["step"],
    "additionalProperties": _number(),
}

# --------------------------------------------------------------------------------------------
# the channel list, in the order each step's messages are written

_STATE_FIELDS = (
    "step",
    "time",
    "positions",
    "velocities",
    "destinations",
    "landed",
    "inside",
    "wind",
)
_CONTROL_FIELDS = ("step", "gains", "u", "guidance", "flockmates", "obstacle_vector")
_REWARD_FIELDS = (
    "step",
    "flock",
    "endpoint",
    "arrival",
    "total",
    "incursion",
    "collision",
    "penalty",
    "reward",
)

DATA_CHANNELS: tuple[ChannelSpec, ...] = (
    ChannelSpec(
        STATE_TOPIC,
        STATE_SCHEMA,
        _raw_schema(STATE_SCHEMA, "State of one flock after a step.", _STATE_FIELDS),
        _STATE_FIELDS,
    ),
    ChannelSpec(
        CONTROL_TOPIC,
        CONTROL_SCHEMA,
        _raw_schema(CONTROL_SCHEMA, "Control that produced the step.", _CONTROL_FIELDS),
        _CONTROL_FIELDS,
    ),
    ChannelSpec(
        REWARD_TOPIC,
        REWARD_SCHEMA,
        _raw_schema(REWARD_SCHEMA, "Reward terms of the step (docs/model.md §3).", _REWARD_FIELDS),
        _REWARD_FIELDS,
    ),
    ChannelSpec(METRICS_TOPIC, METRICS_SCHEMA, _METRICS, ("step", "metrics")),
)
DATA_TOPICS: tuple[str, ...] = tuple(c.topic for c in DATA_CHANNELS)
