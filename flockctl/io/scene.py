"""The ``/scene`` channel: one ``foxglove.SceneUpdate`` per step, drawing the flock in 2-D.

Each update carries the same entity ids (``drones``, ``velocities``, ``destinations``,
``trails``, ``labels``), so each replaces the previous step's in Foxglove's 3D panel and the
flock moves. Drones are spheres (grey and flattened once landed), velocities arrows along the
velocity (length ∝ speed), destinations small cubes, trails one line strip per drone. The
builder keeps the trail history, so it must see an episode's frames in order.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from flockctl.io.codec import Payload, dumps
from flockctl.io.schemas import FRAME_ID, PRIMITIVE_FIELDS
from flockctl.trace import StepFrame

# RGBA colours in [0, 1].
AIRBORNE = {"r": 0.12, "g": 0.47, "b": 0.71, "a": 1.0}
LANDED = {"r": 0.6, "g": 0.6, "b": 0.6, "a": 1.0}
ARROW = {"r": 0.17, "g": 0.63, "b": 0.17, "a": 1.0}
DESTINATION = {"r": 1.0, "g": 0.5, "b": 0.05, "a": 0.9}
TRAIL = {"r": 0.12, "g": 0.47, "b": 0.71, "a": 0.45}
LABEL = {"r": 1.0, "g": 1.0, "b": 1.0, "a": 1.0}

_IDENTITY = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
_LINE_STRIP = 0  # foxglove.LineType


@dataclass(frozen=True)
class SceneStyle:
    """How ``/scene`` draws a flock."""

    drone_diameter: float = 1.0  # sphere diameter [m]
    landed_height: float = 0.2  # height of a landed drone's flattened sphere, × diameter
    arrow_scale: float = 1.0  # arrow shaft length per unit speed [s] (m per m/s)
    destination_size: float = 0.6  # cube edge [m]
    trail_length: int = 100  # positions kept per drone trail (including the current one)
    trail_thickness: float = 0.15  # [m]
    labels: bool = False  # a text label with each drone's index
    decimals: int = 4  # scene coordinates rounded to 0.1 mm: the scene is for the eye

    def __post_init__(self) -> None:
        if self.trail_length < 1:
            raise ValueError(f"trail_length must be >= 1, got {self.trail_length}")


def _stamp(ns: int) -> dict[str, int]:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _xyz(p: list[float], z: float = 0.0) -> dict[str, float]:
    return {"x": p[0], "y": p[1], "z": z}


def _pose(p: list[float], orientation: dict[str, float] = _IDENTITY) -> dict[str, Any]:
    return {"position": _xyz(p), "orientation": orientation}


def _entity(entity_id: str, ns: int, **primitives: list[Payload]) -> Payload:
    """A ``foxglove.SceneEntity`` with every field present (empty lists where unused)."""
    entity: Payload = {
        "timestamp": _stamp(ns),
        "frame_id": FRAME_ID,
        "id": entity_id,
        "lifetime": {"sec": 0, "nsec": 0},  # until replaced
        "frame_locked": False,
        "metadata": [],
    }
    entity.update({name: primitives.get(name, []) for name in PRIMITIVE_FIELDS})
    return entity


class SceneBuilder:
    """Encodes one episode's frames, in order, as ``foxglove.SceneUpdate`` JSON messages."""

    def __init__(self, style: SceneStyle | None = None) -> None:
        self.style = style or SceneStyle()
        # Each step's positions as JSON points, one string per drone: a trail point is
        # encoded once, not once per step it stays in the trail (the trails are most of
        # the scene's bytes and of its encoding time).
        self._trail: deque[list[str]] = deque(maxlen=self.style.trail_length)
        line = {
            "type": _LINE_STRIP,
            "pose": _pose([0.0, 0.0]),
            "thickness": self.style.trail_thickness,
            "scale_invariant": False,
            "points": [],
            "color": TRAIL,
            "colors": [],
            "indices": [],
        }
        self._line = dumps(line).decode().split('"points":[]')

    def encode(self, frame: StepFrame, ns: int) -> bytes:
        """The scene of ``frame`` stamped ``ns`` [ns] as JSON; extends the trails by a step.

        Entities in order: ``drones``, ``velocities``, ``destinations``, [``labels``],
        ``trails``.
        """
        s = self.style
        rounded = np.round(frame.positions, s.decimals)
        if not np.isfinite(rounded).all():
            raise ValueError(f"step {frame.step}: positions are not finite")
        pos = rounded.tolist()
        self._trail.append([f'{{"x":{x!r},"y":{y!r},"z":0.0}}' for x, y in pos])
        landed = np.asarray(frame.landed, dtype=bool).tolist()
        entities = [
            _entity("drones", ns, spheres=self._drones(pos, landed)),
            _entity("velocities", ns, arrows=self._arrows(frame, landed)),
            _entity("destinations", ns, cubes=self._destinations(frame)),
        ]
        if s.labels:
            entities.append(_entity("labels", ns, texts=self._labels(pos)))
        head = dumps({"deletions": [], "entities": entities})
        assert head.endswith(b"]}")
        return head[:-2] + b"," + self._trails(ns) + b"]}"

    def _trails(self, ns: int) -> bytes:
        """The ``trails`` entity: a line strip per drone through its last positions."""
        before, after = dumps(_entity("trails", ns)).split(b'"lines":[]')
        if len(self._trail) < 2:  # a strip needs two points
            return before + b'"lines":[]' + after
        left, right = self._line
        lines = ",".join(
            left + '"points":[' + ",".join(step[i] for step in self._trail) + "]" + right
            for i in range(len(self._trail[-1]))
        )
        return before + b'"lines":[' + lines.encode() + b"]" + after

    def _drones(self, pos: list[list[float]], landed: list[bool]) -> list[Payload]:
        d = self.style.drone_diameter
        flat = {"x": d, "y": d, "z": d * self.style.landed_height}
        full = {"x": d, "y": d, "z": d}
        return [
            {
                "pose": _pose(p),
                "size": flat if down else full,
                "color": LANDED if down else AIRBORNE,
            }
            for p, down in zip(pos, landed, strict=True)
        ]

    def _arrows(self, frame: StepFrame, landed: list[bool]) -> list[Payload]:
        """One arrow per airborne, moving drone, from its centre along its velocity."""
        s = self.style
        v = np.asarray(frame.velocities, dtype=np.float64)
        speed = np.hypot(v[:, 0], v[:, 1])
        half_yaw = 0.5 * np.arctan2(v[:, 1], v[:, 0])  # rotation about z
        qz = np.round(np.sin(half_yaw), 6).tolist()
        qw = np.round(np.cos(half_yaw), 6).tolist()
        shaft = np.round(s.arrow_scale * speed, s.decimals).tolist()
        pos = np.round(frame.positions, s.decimals).tolist()
        d = s.drone_diameter
        return [
            {
                "pose": _pose(pos[i], {"x": 0.0, "y": 0.0, "z": qz[i], "w": qw[i]}),
                "shaft_length": shaft[i],
                "shaft_diameter": 0.2 * d,
                "head_length": 0.5 * d,
                "head_diameter": 0.5 * d,
                "color": ARROW,
            }
            for i in range(len(pos))
            if not landed[i] and speed[i] > 0.0
        ]

    def _destinations(self, frame: StepFrame) -> list[Payload]:
        c = self.style.destination_size
        size = {"x": c, "y": c, "z": c}
        dest = np.round(frame.destinations, self.style.decimals).tolist()
        return [{"pose": _pose(g), "size": size, "color": DESTINATION} for g in dest]

    def _labels(self, pos: list[list[float]]) -> list[Payload]:
        d = self.style.drone_diameter
        return [
            {
                "pose": _pose([p[0], p[1] + d]),
                "billboard": True,
                "font_size": d,
                "scale_invariant": False,
                "color": LABEL,
                "text": str(i),
            }
            for i, p in enumerate(pos)
        ]
