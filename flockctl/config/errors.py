"""One-line config errors: unknown keys with a suggestion, pydantic errors named by dotted key."""

from __future__ import annotations

import difflib
import math
from collections.abc import Callable, Iterator
from functools import cache
from typing import Any, Literal, get_args, get_origin

import annotated_types as at
from pydantic import BaseModel, Tag, ValidationError
from pydantic.fields import FieldInfo
from pydantic_core import ErrorDetails

from flockctl.config.schema import UNION_TAGS, Config
from flockctl.errors import UserError


class ConfigError(UserError):
    """A bad config: the message is one line naming the key; the CLI exits with code 2."""


def sub_models(annotation: Any) -> dict[str | None, type[BaseModel]]:
    """The models a field holds: ``{None: M}`` for a model field, ``{tag: M, …}`` for a
    tagged union of models (e.g. the reward presets), ``{}`` for anything else."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return {None: annotation}
    out: dict[str | None, type[BaseModel]] = {}
    for arg in get_args(annotation):
        inner, *meta = get_args(arg) or (arg,)
        tag = next((m.tag for m in meta if isinstance(m, Tag)), None)
        if tag is not None and isinstance(inner, type) and issubclass(inner, BaseModel):
            out[tag] = inner
    return out


def _walk_schema(model: type[BaseModel], prefix: str) -> Iterator[tuple[str, FieldInfo]]:
    seen: set[str] = set()
    for name, field in model.model_fields.items():
        key = f"{prefix}{name}"
        yield key, field
        for sub in sub_models(field.annotation).values():
            for sub_key, sub_field in _walk_schema(sub, f"{key}."):
                if sub_key not in seen:  # union members share their base's keys
                    seen.add(sub_key)
                    yield sub_key, sub_field


def variants_of(key: str) -> tuple[str, ...]:
    """The union tags (reward presets, scenarios) whose model has ``key``; () if ``key`` is
    not in one."""
    parent, _, leaf = key.rpartition(".")
    model: type[BaseModel] | None = Config
    fields = parent.split(".") if parent else []
    for part in fields[:-1]:
        if model is None or part not in model.model_fields:
            return ()
        subs = sub_models(model.model_fields[part].annotation)
        model = subs.get(None)
    if model is None or not fields or fields[-1] not in model.model_fields:
        return ()
    subs = sub_models(model.model_fields[fields[-1]].annotation)
    if None in subs:
        return ()
    return tuple(str(tag) for tag, sub in subs.items() if leaf in sub.model_fields)


@cache
def schema_keys() -> tuple[str, ...]:
    """Every valid dotted key of `Config`, sub-model keys such as `env.action` included."""
    return tuple(key for key, _ in _walk_schema(Config, ""))


@cache
def free_keys() -> tuple[str, ...]:
    """Dotted keys of dict fields, whose own keys are free (e.g. `agent.params`)."""
    return tuple(key for key, f in _walk_schema(Config, "") if get_origin(f.annotation) is dict)


def is_known_key(key: str) -> bool:
    """True if `key` is a schema key or lies under a free dict field."""
    return key in schema_keys() or any(key.startswith(f"{k}.") for k in free_keys())


def unknown_key_message(key: str, where: str | None = None) -> str:
    """`unknown key 'x' [in FILE] — did you mean 'y'?`, the hint only when a key is close."""
    msg = f"unknown key '{key}'" + (f" in {where}" if where else "")
    parent, _, leaf = key.rpartition(".")
    siblings = [k for k in schema_keys() if k.rpartition(".")[0] == parent]
    if siblings:  # the parent is valid: only a sibling can be meant
        names = {k.rpartition(".")[2]: k for k in siblings}
        close = [names[n] for n in difflib.get_close_matches(leaf, names, n=1, cutoff=0.6)]
    else:
        close = difflib.get_close_matches(key, schema_keys(), n=1, cutoff=0.6)
    return msg + (f" — did you mean '{close[0]}'?" if close else "")


def show(value: Any) -> str:
    """A value as the user would type it: strings quoted, None as null, bools lower case."""
    if isinstance(value, str):
        return f"'{value}'"
    if value is None:
        return "null"
    if isinstance(value, bool):
        return str(value).lower()
    return str(value)


def _num(x: Any) -> str:
    return (
        str(int(x)) if isinstance(x, int | float) and math.isfinite(x) and x == int(x) else str(x)
    )


def _constraints(annotation: Any) -> Iterator[Any]:
    """annotated-types constraints and Literal types nested anywhere in an annotation."""
    if get_origin(annotation) is Literal:
        yield annotation
        return
    for arg in get_args(annotation):
        if isinstance(arg, FieldInfo):
            yield from arg.metadata
        elif isinstance(arg, at.BaseMetadata):
            yield arg
        else:
            yield from _constraints(arg)


def allowed(field: FieldInfo | None) -> str:
    """The allowed values of a field, e.g. `> 0 and <= 10` or `one of: a, b`; '' if free."""
    if field is None:
        return ""
    parts: list[str] = []
    for c in [*field.metadata, *_constraints(field.annotation)]:
        if get_origin(c) is Literal:
            return "one of: " + ", ".join(str(v) for v in get_args(c))
        for attr, op in (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<=")):
            if isinstance(c, getattr(at, attr.capitalize())):
                parts.append(f"{op} {_num(getattr(c, attr))}")
    if type(None) in get_args(field.annotation) and parts:
        return " and ".join(parts) + ", or null"
    return " and ".join(parts)


def _resolve(loc: tuple[int | str, ...]) -> tuple[str, FieldInfo | None, bool]:
    """Dotted key and field of a pydantic error location; True if a union branch was dropped."""
    model: type[BaseModel] | None = Config
    parts: list[str] = []
    field: FieldInfo | None = None
    free_next = tagged = False
    union: dict[str | None, type[BaseModel]] = {}
    for part in loc:
        if isinstance(part, int):
            continue  # tuple/list index: report the field itself
        if part in union:  # the tag pydantic names inside a tagged union: not part of the key
            model, union = union[part], {}
            continue
        if model is not None and part in model.model_fields:
            field = model.model_fields[part]
            parts.append(part)
            ann = field.annotation
            subs = sub_models(ann)
            model = subs.get(None)
            union = subs if model is None else {}
            free_next = get_origin(ann) is dict
        elif free_next or model is not None:
            parts.append(part)  # a free dict key, or an unknown key (extra_forbidden)
            free_next = False
            model = None
        else:
            tagged = True  # pydantic names the union member it tried, e.g. 'int'
    return ".".join(parts), field, tagged


_TYPE_WORDS = {
    "int": "an integer",
    "float": "a number",
    "bool": "true or false",
    "string": "a string",
    "list": "a list",
    "tuple": "a list",
    "dict": "a mapping",
    "model": "a mapping",
}


def _describe(err: ErrorDetails, field: FieldInfo | None, tagged: bool) -> str:
    kind, value = err["type"], err["input"]
    if tagged:
        words = allowed(field).removeprefix("one of: ")
        if words and field is not None and bool in get_args(field.annotation):
            return f"expected {words}, true or false; got {show(value)}"
        return f"expected a number, string, true/false or null, got {show(value)}"
    if kind == "literal_error":
        return f"expected {allowed(field)}; got {show(value)}"
    if kind in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
        return f"must be {allowed(field)}, got {show(value)}"
    if kind == "finite_number":
        rng = allowed(field)
        return "must be a finite number" + (f" {rng}" if rng else "") + f", got {show(value)}"
    if kind in ("missing", "too_short", "too_long") and isinstance(value, list | tuple):
        want = len(get_args(field.annotation)) if field else "?"
        return f"expected a list of {want} values, got {len(value)}: {show(list(value))}"
    if kind == "string_pattern_mismatch":
        return (
            "must be a name of letters, digits, '.', '_' and '-' that does not start "
            f"with '.' (it names a folder), got {show(value)}"
        )
    if kind == "value_error":
        return err["msg"].removeprefix("Value error, ")
    word = _TYPE_WORDS.get(kind.split("_")[0])
    if word and kind.endswith(("_type", "_parsing", "_from_float")):
        return f"expected {word}, got {show(value)}"
    return f"{err['msg'].lower()}, got {show(value)}"


def validation_message(exc: ValidationError, origin: Callable[[str], str | None]) -> str:
    """One line for the first error of `exc`; `origin(key)` names the file that set the key."""
    err = exc.errors(include_url=False)[0]
    key, field, tagged = _resolve(err["loc"])
    if err["type"] == "union_tag_invalid":
        key = f"{key}.{UNION_TAGS.get(key.rpartition('.')[2], 'preset')}"
    where = origin(key) if key else None
    if err["type"] == "union_tag_invalid":
        got, tags = err.get("ctx", {}).get("tag"), err.get("ctx", {}).get("expected_tags", "")
        suffix = f" (in {where})" if where else ""
        return f"{key}: expected one of: {tags.replace(chr(39), '')}; got {show(got)}{suffix}"
    if err["type"] == "extra_forbidden":
        owners = variants_of(key)
        if owners:
            group, _, _ = key.rpartition(".")
            tag = err["loc"][len(group.split("."))] if group else ""
            suffix = f" (in {where})" if where else ""
            tag_field = UNION_TAGS.get(group.rpartition(".")[2], "preset")
            return (
                f"{key}: not a setting of {group} {tag_field} '{tag}' "
                f"(it belongs to {', '.join(owners)}){suffix}"
            )
        return unknown_key_message(key, where)
    text = _describe(err, field, tagged)
    suffix = f" (in {where})" if where else ""
    return f"{key}: {text}{suffix}" if key else f"{text}{suffix}"
