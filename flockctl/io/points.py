"""The ``/flock/points`` channel of the swarm layout: the whole flock as one ``foxglove.PointCloud``
per step, 9 bytes a drone (x, y as float32, landed as uint8), so an episode of 10⁴ drones
replays at every step in Foxglove's 3D panel (colour by the ``landed`` field) and in
``flockctl replay`` while the full ``/flock/*`` frames are kept every few steps
(docs/model.md §8).

Messages are encoded by foxglove-sdk's ``PointCloud`` and decoded with protobuf from the
schema the file carries, Foxglove's definition rather than a copy here.
"""

from __future__ import annotations

from functools import cache
from typing import Any

import numpy as np
from foxglove import Schema
from foxglove.messages import (
    PackedElementField,
    PackedElementFieldNumericType,
    PointCloud,
    Pose,
    Quaternion,
    Timestamp,
    Vector3,
)

from flockctl.io.schemas import FRAME_ID, POINTS_SCHEMA, SCENE_ENCODING

POINT = np.dtype([("x", "<f4"), ("y", "<f4"), ("landed", "u1")])
"""One drone in the cloud's data: 9 bytes, no padding."""

_FIELDS = [
    PackedElementField(name="x", offset=0, type=PackedElementFieldNumericType.Float32),
    PackedElementField(name="y", offset=4, type=PackedElementFieldNumericType.Float32),
    PackedElementField(name="landed", offset=8, type=PackedElementFieldNumericType.Uint8),
]
_ORIGIN = Pose(
    position=Vector3(x=0.0, y=0.0, z=0.0), orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
)


def points_schema() -> Schema:
    """Schema record of ``/flock/points``: foxglove-sdk's ``foxglove.PointCloud`` descriptor."""
    schema = PointCloud.get_schema()
    if (schema.name, schema.encoding) != (POINTS_SCHEMA, SCENE_ENCODING):
        raise RuntimeError(f"foxglove-sdk's PointCloud schema is {schema.name}/{schema.encoding}")
    return schema


def encode_points(positions: np.ndarray, landed: np.ndarray, ns: int) -> bytes:
    """The cloud of one step: ``positions`` (N, 2) [m] and ``landed`` (N,), stamped ``ns``."""
    if not np.isfinite(positions).all():
        raise ValueError("positions are not finite")
    data = np.empty(positions.shape[0], dtype=POINT)
    data["x"], data["y"] = positions[:, 0], positions[:, 1]
    data["landed"] = landed
    return PointCloud(
        timestamp=Timestamp(ns // 1_000_000_000, ns % 1_000_000_000),
        frame_id=FRAME_ID,
        pose=_ORIGIN,
        point_stride=POINT.itemsize,
        fields=_FIELDS,
        data=data.tobytes(),
    ).encode()


@cache
def _message_class(schema_data: bytes) -> Any:
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    pool = descriptor_pool.DescriptorPool()
    for proto in descriptor_pb2.FileDescriptorSet.FromString(schema_data).file:
        pool.Add(proto)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(POINTS_SCHEMA))


def decode_points(data: bytes) -> tuple[np.ndarray, np.ndarray]:
    """(N, 2) float32 positions and (N,) landed of one ``/flock/points`` message written by
    ``encode_points``; ``ValueError`` when it is not such a cloud."""
    msg = _message_class(points_schema().data).FromString(data)
    names = [(f.name, f.offset) for f in msg.fields]
    if msg.point_stride != POINT.itemsize or names != [("x", 0), ("y", 4), ("landed", 8)]:
        raise ValueError(f"a point cloud of stride {msg.point_stride} and fields {names}")
    if len(msg.data) % POINT.itemsize:
        raise ValueError(f"point data of {len(msg.data)} bytes is not whole points")
    cloud = np.frombuffer(msg.data, dtype=POINT)
    return np.stack([cloud["x"], cloud["y"]], axis=1), cloud["landed"].astype(bool)
