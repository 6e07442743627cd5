"""Channels of an episode file (SPEC §8): topics, schema names and their JSON schemas.

Every channel is JSON-encoded and described by a JSON Schema (draft 2020-12). ``/scene`` uses
Foxglove's ``foxglove.SceneUpdate`` layout, so the file opens in Foxglove's 3D panel as a
moving flock; the ``/flock/*`` channels carry the raw arrays of ``flockctl.trace.StepFrame``
as nested lists (a number that is not finite is written as ``null``). The schemas below are
built from small helpers rather than spelt out, so the Foxglove types are defined once each.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from flockctl.trace import ARRAY_FIELDS

JsonSchema = dict[str, Any]

DRAFT = "https://json-schema.org/draft/2020-12/schema"
SCHEMA_ENCODING = "jsonschema"  # MCAP well-known schema encoding
MESSAGE_ENCODING = "json"  # MCAP well-known message encoding
PROFILE = ""  # no well-known MCAP profile applies
METADATA_NAME = "flockctl"  # the metadata record holding config, seed, versions
FRAME_ID = "world"  # coordinate frame of every scene entity

SCENE_TOPIC = "/scene"
STATE_TOPIC = "/flock/state"
CONTROL_TOPIC = "/flock/control"
REWARD_TOPIC = "/flock/reward"
METRICS_TOPIC = "/flock/metrics"

SCENE_SCHEMA = "foxglove.SceneUpdate"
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
    if name == "landed":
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
        else:
            props[name] = {**_number(), "description": _UNITS[name]}
    return {
        "$schema": DRAFT,
        "title": title,
        "description": description,
        "type": "object",
        "properties": props,
        "required": list(fields),
        "additionalProperties": False,
    }


_METRICS = {
    "$schema": DRAFT,
    "title": METRICS_SCHEMA,
    "description": "Step metrics of one flock (flockctl.metrics); one property per metric.",
    "type": "object",
    "properties": {"step": {"type": "integer", "minimum": 0, "description": _UNITS["step"]}},
    "required": ["step"],
    "additionalProperties": _number(),
}

# --------------------------------------------------------------------------------------------
# foxglove.SceneUpdate, field for field as Foxglove defines it


def _obj(title: str, props: dict[str, JsonSchema], description: str = "") -> JsonSchema:
    out: JsonSchema = {"title": title, "type": "object", "properties": props}
    if description:
        out["description"] = description
    return out


def _array(items: JsonSchema) -> JsonSchema:
    return {"type": "array", "items": items}


def _numbers(*names: str) -> dict[str, JsonSchema]:
    return {n: {"type": "number"} for n in names}


def _time(title: str) -> JsonSchema:
    # Foxglove's time (sec >= 0) and duration (signed sec) types.
    sec: JsonSchema = {"type": "integer"} | ({"minimum": 0} if title == "time" else {})
    nsec: JsonSchema = {"type": "integer", "minimum": 0, "maximum": 999_999_999}
    return _obj(title, {"sec": sec, "nsec": nsec})


def _vector3() -> JsonSchema:
    return _obj("foxglove.Vector3", _numbers("x", "y", "z"))


def _point3() -> JsonSchema:
    return _obj("foxglove.Point3", _numbers("x", "y", "z"))


def _color() -> JsonSchema:
    return _obj("foxglove.Color", _numbers("r", "g", "b", "a"), "RGBA, each in [0, 1]")


def _pose() -> JsonSchema:
    orientation = _obj("foxglove.Quaternion", _numbers("x", "y", "z", "w"))
    return _obj("foxglove.Pose", {"position": _vector3(), "orientation": orientation})


def _enum(title: str, *names: str) -> JsonSchema:
    return {"title": title, "oneOf": [{"title": n, "const": i} for i, n in enumerate(names)]}


def _primitives() -> dict[str, JsonSchema]:
    """The primitive lists of a SceneEntity, keyed by field name."""
    shaded = {"pose": _pose(), "size": _vector3(), "color": _color()}
    mesh = {
        "pose": _pose(),
        "points": _array(_point3()),
        "color": _color(),
        "colors": _array(_color()),
        "indices": _array({"type": "integer", "minimum": 0}),
    }
    line_type = _enum("foxglove.LineType", "LINE_STRIP", "LINE_LOOP", "LINE_LIST")
    return {
        "arrows": _obj(
            "foxglove.ArrowPrimitive",
            {
                "pose": _pose(),
                **_numbers("shaft_length", "shaft_diameter", "head_length", "head_diameter"),
                "color": _color(),
            },
        ),
        "cubes": _obj("foxglove.CubePrimitive", dict(shaded)),
        "spheres": _obj("foxglove.SpherePrimitive", dict(shaded)),
        "cylinders": _obj(
            "foxglove.CylinderPrimitive",
            {
                "pose": _pose(),
                "size": _vector3(),
                **_numbers("bottom_scale", "top_scale"),
                "color": _color(),
            },
        ),
        "lines": _obj(
            "foxglove.LinePrimitive",
            {
                "type": line_type,
                "pose": _pose(),
                "thickness": {"type": "number"},
                "scale_invariant": {"type": "boolean"},
                **mesh,
            },
        ),
        "triangles": _obj("foxglove.TriangleListPrimitive", mesh),
        "texts": _obj(
            "foxglove.TextPrimitive",
            {
                "pose": _pose(),
                "billboard": {"type": "boolean"},
                "font_size": {"type": "number"},
                "scale_invariant": {"type": "boolean"},
                "color": _color(),
                "text": {"type": "string"},
            },
        ),
        "models": _obj(
            "foxglove.ModelPrimitive",
            {
                "pose": _pose(),
                "scale": _vector3(),
                "color": _color(),
                "override_color": {"type": "boolean"},
                "url": {"type": "string"},
                "media_type": {"type": "string"},
                "data": {"type": "string", "contentEncoding": "base64"},
            },
        ),
    }


PRIMITIVE_FIELDS = tuple(_primitives())  # arrows, cubes, spheres, ... in Foxglove's order


def scene_update_schema() -> JsonSchema:
    """JSON schema of ``foxglove.SceneUpdate`` {deletions, entities}."""
    entity = _obj(
        "foxglove.SceneEntity",
        {
            "timestamp": _time("time"),
            "frame_id": {"type": "string"},
            "id": {"type": "string"},
            "lifetime": _time("duration"),
            "frame_locked": {"type": "boolean"},
            "metadata": _array(
                _obj(
                    "foxglove.KeyValuePair",
                    {"key": {"type": "string"}, "value": {"type": "string"}},
                )
            ),
            **{name: _array(item) for name, item in _primitives().items()},
        },
        "A visual element; replaces any earlier entity with the same id on the topic.",
    )
    deletion = _obj(
        "foxglove.SceneEntityDeletion",
        {
            "timestamp": _time("time"),
            "type": _enum("foxglove.SceneEntityDeletionType", "MATCHING_ID", "ALL"),
            "id": {"type": "string"},
        },
    )
    return {
        "$schema": DRAFT,
        **_obj(
            SCENE_SCHEMA,
            {"deletions": _array(deletion), "entities": _array(entity)},
            "An update to the entities displayed in a 3D scene",
        ),
    }


# --------------------------------------------------------------------------------------------
# the channel list, in the order each step's messages are written

_STATE_FIELDS = ("step", "time", "positions", "velocities", "destinations", "landed")
_CONTROL_FIELDS = ("step", "gains", "u", "guidance", "flockmates")
_REWARD_FIELDS = ("step", "flock", "endpoint", "arrival", "total", "penalty", "reward")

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
        _raw_schema(REWARD_SCHEMA, "Reward terms of the step (SPEC §3).", _REWARD_FIELDS),
        _REWARD_FIELDS,
    ),
    ChannelSpec(METRICS_TOPIC, METRICS_SCHEMA, _METRICS, ("step", "metrics")),
)
SCENE_CHANNEL = ChannelSpec(SCENE_TOPIC, SCENE_SCHEMA, scene_update_schema(), ())
CHANNELS: tuple[ChannelSpec, ...] = (*DATA_CHANNELS, SCENE_CHANNEL)
DATA_TOPICS: tuple[str, ...] = tuple(c.topic for c in DATA_CHANNELS)
