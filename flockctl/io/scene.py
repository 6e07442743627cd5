"""The ``/scene`` channel: one ``foxglove.SceneUpdate`` per step, drawing the flock in 2-D.

Drone i has one colour, ``flockctl.palette.drone_colors(N)[i]`` (the plots' colour for it),
shared by its sphere, its destination cube and its trail (fainter), so a destination can be
matched to its drone at a glance; a text label with the index sits by each drone and each
destination. Landed drones keep their colour, flattened and dimmed. Velocities are neutral
grey arrows along the velocity (length ∝ speed), trails a line strip per drone.

Every update carries the same entity ids (``drones``, ``velocities``, ``destinations``,
``labels``, ``trails``, then the static ones), so each replaces the previous step's in
Foxglove's 3D panel and the flock moves. Static entities (obstacles, say) are given once to
``SceneBuilder`` and repeated in every update: after a seek Foxglove rebuilds the scene from
the latest update of the topic alone, so an entity sent only once would vanish.

Messages are protobuf, built and encoded by foxglove-sdk's own ``foxglove.messages`` classes:
the schema in the file is the sdk's ``SceneUpdate`` descriptor, Foxglove's definition rather
than a hand-written copy. (The ``/flock/*`` channels stay JSON: their layouts are flockctl's.)
The builder keeps the trail history, so it must see an episode's frames in order.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from foxglove import Schema
from foxglove.messages import (
    ArrowPrimitive,
    Color,
    CubePrimitive,
    CylinderPrimitive,
    LinePrimitive,
    LinePrimitiveLineType,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    TextPrimitive,
    Timestamp,
    Vector3,
)

from flockctl.io.schemas import FRAME_ID, SCENE_ENCODING, SCENE_SCHEMA
from flockctl.palette import drone_colors
from flockctl.trace import StepFrame

ARROW = (0.55, 0.55, 0.55, 1.0)  # RGBA of every velocity arrow: grey, no drone's colour
LABEL = (1.0, 1.0, 1.0, 1.0)  # RGBA of label text: the index, not its colour, pairs them
DESTINATION_ALPHA = 0.9

# An unset protobuf orientation decodes as the zero quaternion, not the identity: set it.
_IDENTITY = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
_ORIGIN = Pose(position=Vector3(x=0.0, y=0.0, z=0.0), orientation=_IDENTITY)


def scene_schema() -> Schema:
    """Schema record of ``/scene``: foxglove-sdk's own ``foxglove.SceneUpdate`` descriptor.

    Its data is a serialized protobuf ``FileDescriptorSet``, as MCAP's ``protobuf`` schema
    encoding wants; the sdk's keeps the file's schema in step with the messages it encodes.
    """
    schema = SceneUpdate.get_schema()
    if (schema.name, schema.encoding) != (SCENE_SCHEMA, SCENE_ENCODING):
        raise RuntimeError(f"foxglove-sdk's SceneUpdate schema is {schema.name}/{schema.encoding}")
    return schema


@dataclass(frozen=True)
class SceneStyle:
    """How ``/scene`` draws a flock."""

    drone_diameter: float = 1.0  # sphere diameter [m]
    landed_height: float = 0.2  # height of a landed drone's flattened sphere, × diameter
    landed_alpha: float = 0.5  # opacity of a landed drone (its colour is kept)
    arrow_scale: float = 1.0  # arrow shaft length per unit speed [s] (m per m/s)
    destination_size: float = 0.6  # cube edge [m]
    trail_length: int = 100  # positions kept per drone trail (including the current one)
    trail_thickness: float = 0.15  # [m]
    trail_alpha: float = 0.45  # opacity of a trail (in its drone's colour)
    labels: bool = True  # a text label with the index by each drone and its destination
    # Positions snapped to this grid [m]: the scene is for the eye, and on a power-of-two grid
    # a double's low mantissa bytes are zero, which zstd halves the file with.
    resolution: float = 2.0**-12

    def __post_init__(self) -> None:
        if self.trail_length < 1:
            raise ValueError(f"trail_length must be >= 1, got {self.trail_length}")
        if not self.resolution > 0.0:
            raise ValueError(f"resolution must be > 0 m, got {self.resolution}")


def _color(rgba: Sequence[float], alpha: float | None = None) -> Color:
    r, g, b, a = (float(c) for c in rgba)
    return Color(r=r, g=g, b=b, a=a if alpha is None else alpha)


def _at(x: float, y: float, orientation: Quaternion = _IDENTITY) -> Pose:
    return Pose(position=Vector3(x=x, y=y, z=0.0), orientation=orientation)


class _Looks:
    """Everything about n drones' primitives that stays the same from step to step."""

    def __init__(self, n: int, style: SceneStyle) -> None:
        self.n = n
        palette = drone_colors(n)
        self.airborne = [_color(c) for c in palette]
        self.landed = [_color(c, style.landed_alpha) for c in palette]
        self.destination = [_color(c, DESTINATION_ALPHA) for c in palette]
        self.trail = [_color(c, style.trail_alpha) for c in palette]
        d, c = style.drone_diameter, style.destination_size
        self.full = Vector3(x=d, y=d, z=d)
        self.flat = Vector3(x=d, y=d, z=d * style.landed_height)
        self.cube = Vector3(x=c, y=c, z=c)
        self.arrow = _color(ARROW)
        self.label = _color(LABEL)
        self.texts = [str(i) for i in range(n)]


class SceneBuilder:
    """Encodes one episode's frames, in order, as protobuf ``foxglove.SceneUpdate`` messages.

    ``static`` entities (drawn every step, unchanged: obstacles, say) follow the flock's in
    every update; give them ids of their own and ``frame_id`` ``FRAME_ID``.
    """

    def __init__(self, style: SceneStyle | None = None, static: Sequence[SceneEntity] = ()) -> None:
        self.style = style or SceneStyle()
        # Encoded once: protobuf appends the entities of concatenated SceneUpdate encodings.
        self._static = SceneUpdate(entities=list(static)).encode() if static else b""
        self._looks: _Looks | None = None
        # Each drone's last positions; a Point3 is made once and reused by every later step's
        # line strip while it stays in the trail.
        self._trails: list[deque[Point3]] = []
        self._goals: tuple[bytes, list[CubePrimitive], list[TextPrimitive]] | None = None

    def encode(self, frame: StepFrame, ns: int) -> bytes:
        """The scene of ``frame`` stamped ``ns`` [ns] as protobuf; extends the trails by a step.

        Entities in order: ``drones``, ``velocities``, ``destinations``, [``labels``],
        ``trails``, then the static ones.
        """
        pos = self._snap(frame.positions)
        if not np.isfinite(pos).all():
            raise ValueError(f"step {frame.step}: positions are not finite")
        looks = self._looks_for(pos.shape[0])
        xs, ys = pos[:, 0].tolist(), pos[:, 1].tolist()
        landed = np.asarray(frame.landed, dtype=bool).tolist()
        for trail, x, y in zip(self._trails, xs, ys, strict=True):
            trail.append(Point3(x=x, y=y, z=0.0))
        stamp = Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)
        cubes, goal_texts = self._destinations(frame, looks)
        entities = [
            self._entity("drones", stamp, spheres=self._drones(xs, ys, landed, looks)),
            self._entity("velocities", stamp, arrows=self._arrows(frame, xs, ys, landed, looks)),
            self._entity("destinations", stamp, cubes=cubes, texts=goal_texts),
        ]
        if self.style.labels:
            entities.append(self._entity("labels", stamp, texts=self._labels(xs, ys, looks)))
        entities.append(self._entity("trails", stamp, lines=self._lines(looks)))
        return SceneUpdate(entities=entities).encode() + self._static

    @staticmethod
    def _entity(
        entity_id: str,
        stamp: Timestamp,
        *,
        spheres: list[SpherePrimitive] | None = None,
        arrows: list[ArrowPrimitive] | None = None,
        cubes: list[CubePrimitive] | None = None,
        texts: list[TextPrimitive] | None = None,
        lines: list[LinePrimitive] | None = None,
    ) -> SceneEntity:
        """An entity in ``FRAME_ID`` that lasts until the next update replaces it."""
        return SceneEntity(
            timestamp=stamp,
            frame_id=FRAME_ID,
            id=entity_id,
            spheres=spheres,
            arrows=arrows,
            cubes=cubes,
            texts=texts,
            lines=lines,
        )

    def _snap(self, xy: np.ndarray) -> np.ndarray:
        """``xy`` [m] on the style's grid, as float64."""
        r = self.style.resolution
        return np.round(np.asarray(xy, dtype=np.float64) / r) * r

    def _looks_for(self, n: int) -> _Looks:
        """The per-drone constants, made at the first frame; a flock keeps its size."""
        if self._looks is None:
            self._looks = _Looks(n, self.style)
            self._trails = [deque(maxlen=self.style.trail_length) for _ in range(n)]
        elif n != self._looks.n:
            raise ValueError(f"a frame has {n} drones, earlier frames {self._looks.n}")
        return self._looks

    def _drones(
        self, xs: list[float], ys: list[float], landed: list[bool], looks: _Looks
    ) -> list[SpherePrimitive]:
        """A sphere per drone in its colour; a landed one flattened and dimmed."""
        return [
            SpherePrimitive(
                pose=_at(xs[i], ys[i]),
                size=looks.flat if landed[i] else looks.full,
                color=looks.landed[i] if landed[i] else looks.airborne[i],
            )
            for i in range(looks.n)
        ]

    def _arrows(
        self, frame: StepFrame, xs: list[float], ys: list[float], landed: list[bool], looks: _Looks
    ) -> list[ArrowPrimitive]:
        """One arrow per airborne, moving drone, from its centre along its velocity."""
        v = np.asarray(frame.velocities, dtype=np.float64)
        speed = np.hypot(v[:, 0], v[:, 1])
        half_yaw = 0.5 * np.arctan2(v[:, 1], v[:, 0])  # rotation about z
        qz, qw = np.sin(half_yaw).tolist(), np.cos(half_yaw).tolist()
        shaft = (self.style.arrow_scale * speed).tolist()
        moving = (speed > 0.0).tolist()
        d = self.style.drone_diameter
        return [
            ArrowPrimitive(
                pose=_at(xs[i], ys[i], Quaternion(x=0.0, y=0.0, z=qz[i], w=qw[i])),
                shaft_length=shaft[i],
                shaft_diameter=0.2 * d,
                head_length=0.5 * d,
                head_diameter=0.5 * d,
                color=looks.arrow,
            )
            for i in range(looks.n)
            if moving[i] and not landed[i]
        ]

    def _destinations(
        self, frame: StepFrame, looks: _Looks
    ) -> tuple[list[CubePrimitive], list[TextPrimitive]]:
        """A cube per destination in its drone's colour, and its label; rebuilt on a change."""
        goals = self._snap(frame.destinations)
        key = goals.tobytes()
        if self._goals is None or self._goals[0] != key:  # destinations rarely move
            gx, gy = goals[:, 0].tolist(), goals[:, 1].tolist()
            cubes = [
                CubePrimitive(pose=_at(gx[i], gy[i]), size=looks.cube, color=looks.destination[i])
                for i in range(looks.n)
            ]
            lift = self.style.destination_size
            texts = self._texts(gx, gy, lift, looks) if self.style.labels else []
            self._goals = (key, cubes, texts)
        return self._goals[1], self._goals[2]

    def _labels(self, xs: list[float], ys: list[float], looks: _Looks) -> list[TextPrimitive]:
        """Each drone's index, just beside it."""
        return self._texts(xs, ys, self.style.drone_diameter, looks)

    def _texts(
        self, xs: list[float], ys: list[float], lift: float, looks: _Looks
    ) -> list[TextPrimitive]:
        """Drone indices at (x, y + ``lift``), facing the camera, sized with the drones."""
        size = self.style.drone_diameter
        return [
            TextPrimitive(
                pose=_at(xs[i], ys[i] + lift),
                billboard=True,
                font_size=size,
                scale_invariant=False,
                color=looks.label,
                text=looks.texts[i],
            )
            for i in range(looks.n)
        ]

    def _lines(self, looks: _Looks) -> list[LinePrimitive]:
        """A line strip per drone through its last positions, in its colour, fainter."""
        if not self._trails or len(self._trails[0]) < 2:  # a strip needs two points
            return []
        return [
            LinePrimitive(
                type=LinePrimitiveLineType.LineStrip,
                pose=_ORIGIN,
                thickness=self.style.trail_thickness,
                scale_invariant=False,
                points=list(trail),
                color=looks.trail[i],
            )
            for i, trail in enumerate(self._trails)
        ]


OBSTACLE = (0.35, 0.35, 0.4, 0.55)
"""RGBA of obstacles: translucent slate, so drones inside one stay visible."""
OBSTACLE_HEIGHT = 2.0
"""Height of the obstacles' cylinders and cubes in the 3D panel [m] (the world is 2-D)."""


def obstacle_entities(rows: np.ndarray) -> list[SceneEntity]:
    """The episode's obstacles (rows of ``flockctl.sim.world``: circles ``[0, x, y, r, 0]``,
    boxes ``[1, x0, y0, x1, y1]``) as one static entity: cylinders and cubes."""
    if len(rows) == 0:
        return []
    color = _color(OBSTACLE)
    cylinders, cubes = [], []
    for kind, a, b, c, d in np.asarray(rows, dtype=np.float64).tolist():
        if kind == 0.0:
            size = Vector3(x=2 * c, y=2 * c, z=OBSTACLE_HEIGHT)
            cylinders.append(
                CylinderPrimitive(
                    pose=_at(a, b), size=size, color=color, bottom_scale=1.0, top_scale=1.0
                )
            )
        else:
            size = Vector3(x=c - a, y=d - b, z=OBSTACLE_HEIGHT)
            cubes.append(CubePrimitive(pose=_at((a + c) / 2, (b + d) / 2), size=size, color=color))
    return [
        SceneEntity(
            timestamp=Timestamp(sec=0, nsec=0),
            frame_id=FRAME_ID,
            id="obstacles",
            cylinders=cylinders,
            cubes=cubes,
        )
    ]
