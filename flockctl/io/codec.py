"""``StepFrame`` ↔ JSON payloads of the ``/flock/*`` channels, and payloads → ``EpisodeTrace``.

One module owns the mapping both ways, so the writer and the reader cannot drift apart. JSON
has no NaN or infinity: a value that is not finite is written as ``null`` and reads back as
NaN (the simulator raises on a non-finite state, so this only concerns metrics in practice).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from flockctl.io.schemas import DATA_CHANNELS, METRICS_TOPIC
from flockctl.trace import ARRAY_FIELDS, OPTIONAL_FIELDS, STEP_VECTORS, EpisodeTrace, StepFrame

Payload = dict[str, Any]

_DTYPES: dict[str, type] = {"landed": np.bool_, "inside": np.bool_, "flockmates": np.int64}


def dumps(payload: Mapping[str, Any]) -> bytes:
    """Deterministic compact JSON (no NaN: a non-finite value must already be ``None``)."""
    return json.dumps(payload, separators=(",", ":"), allow_nan=False).encode()


def _scalar(x: float) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def _nested(a: np.ndarray) -> list[Any]:
    """``a`` as nested lists of Python scalars, non-finite floats as ``None``."""
    if a.dtype.kind == "f" and not np.isfinite(a).all():
        out = a.astype(object)
        out[~np.isfinite(a)] = None
        return out.tolist()
    return a.tolist()


def _value(frame: StepFrame, name: str) -> Any:
    if name == "step":
        return int(frame.step)
    if name in ARRAY_FIELDS or name in STEP_VECTORS:
        return _nested(np.asarray(getattr(frame, name)))
    return _scalar(getattr(frame, name))


def frame_payloads(frame: StepFrame) -> dict[str, Payload]:
    """The payload of every data channel for ``frame``, keyed by topic."""
    out: dict[str, Payload] = {}
    for spec in DATA_CHANNELS:
        if spec.topic == METRICS_TOPIC:
            if "step" in frame.metrics:
                raise ValueError("a step metric may not be called 'step'")
            out[spec.topic] = {"step": int(frame.step)} | {
                str(k): _scalar(v) for k, v in frame.metrics.items()
            }
        else:
            out[spec.topic] = {name: _value(frame, name) for name in spec.fields}
    return out


def _stack(name: str, values: Sequence[Any]) -> np.ndarray:
    dtype = _DTYPES.get(name, np.float64)
    if not values:
        shape = STEP_VECTORS.get(name) or (0, *ARRAY_FIELDS[name])
        return np.zeros((0, *shape), dtype=dtype)
    # float(None) is NaN in numpy's float conversion: the inverse of ``_nested``.
    return np.array(values, dtype=dtype)


def _floats(values: Sequence[Any]) -> np.ndarray:
    return np.array([np.nan if v is None else v for v in values], dtype=np.float64)


def build_trace(
    steps: Sequence[Mapping[str, Payload]],
    metadata: dict[str, str],
    *,
    complete: bool,
    messages: int,
) -> EpisodeTrace:
    """Stack complete steps (each a payload per data topic) into an ``EpisodeTrace``.

    Raises ``KeyError``/``ValueError``/``TypeError`` when a payload does not fit its schema.
    """
    fields: dict[str, list[Any]] = {}
    for spec in DATA_CHANNELS:
        if spec.topic == METRICS_TOPIC:
            continue
        for name in spec.fields:
            if name not in fields:  # ``step`` is in every payload: take the first
                fields[name] = [step[spec.topic].get(name) for step in steps]
    n = len(fields["positions"][0]) if steps else 0
    for name in OPTIONAL_FIELDS:  # a file written before §11: zeros of the right shape
        if steps and all(v is None for v in fields[name]):
            shape = STEP_VECTORS.get(name) or (n, *ARRAY_FIELDS[name])
            fields[name] = [np.zeros(shape).tolist()] * len(steps)
    names = sorted({k for step in steps for k in step[METRICS_TOPIC] if k != "step"})
    metrics = {k: _floats([step[METRICS_TOPIC].get(k) for step in steps]) for k in names}
    return EpisodeTrace(
        step=np.array(fields["step"], dtype=np.int64),
        time=_floats(fields["time"]),
        arrays={name: _stack(name, fields[name]) for name in (*ARRAY_FIELDS, *STEP_VECTORS)},
        penalty=_floats(fields["penalty"]),
        reward=_floats(fields["reward"]),
        metrics=metrics,
        metadata=dict(metadata),
        complete=complete,
        messages=messages,
    )
