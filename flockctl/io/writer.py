"""Write an episode to MCAP (docs/model.md §8): one message per channel per step, simulation time.

Layout of a file: header, the ``flockctl`` metadata record (config, seed, versions — written
at open, before the first chunk, so a file cut short still has it), then zstd chunks of
``chunk_size`` bytes (uncompressed) holding the schemas, channels and messages, then the
summary. Every finished chunk is pushed to the OS at once, so a writer killed mid-episode
loses only the chunk it was filling; ``flush()`` ends that chunk early.

The ``/flock/*`` channels are JSON under flockctl's JSON schemas, ``/scene`` protobuf under
foxglove-sdk's schema; one ``mcap`` writer writes them all, so a plain MCAP reader (``mcap``'s
own, with ``mcap-protobuf-support`` to decode the scene) reads the file.

Two layouts (``flockctl.io.schemas.LAYOUTS``). ``full``: a frame (every ``/flock/*`` channel
and ``/scene``) at each ``write``. ``swarm``, for flocks of thousands: ``/flock/points`` (one
``foxglove.PointCloud`` of the flock, ``flockctl.io.points``) at every step, ``write_motion``
for a step without a frame, and no ``/scene``. The caller chooses the framed steps
(``wants_frame``: every ``every``-th step; the episode's last step should be one too).

Log and publish time are simulation time in ns and the sequence number is the step, and
nothing reads the wall clock, so two runs with the same seed write byte-identical files.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any, BinaryIO

from foxglove.messages import SceneEntity
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

from flockctl import __version__
from flockctl.io.codec import dumps, frame_payloads
from flockctl.io.points import encode_points, points_schema
from flockctl.io.scene import SceneBuilder, SceneStyle, scene_schema
from flockctl.io.schemas import (
    DATA_CHANNELS,
    LAYOUTS,
    MESSAGE_ENCODING,
    METADATA_NAME,
    POINTS_TOPIC,
    PROFILE,
    SCENE_ENCODING,
    SCENE_TOPIC,
    SCHEMA_ENCODING,
)
from flockctl.trace import StepFrame

LIBRARY = f"flockctl {__version__}; {LIBRARY_IDENTIFIER}"


def _check_metadata(metadata: Mapping[str, str]) -> dict[str, str]:
    bad = [repr(k) for k, v in metadata.items() if not (isinstance(k, str) and isinstance(v, str))]
    if bad:
        raise TypeError(f"MCAP metadata must map str to str; not so for key(s) {', '.join(bad)}")
    return dict(metadata)


class EpisodeWriter:
    """Records one flock's episode, frame by frame, to an MCAP file.

    Use it as a context manager so the file is finished (summary and footer written) even
    when the episode raises::

        with EpisodeWriter(run / "episode.mcap", {"config": yaml_text, "seed": "3"}) as w:
            for frame in frames:
                w.write(frame)

    ``metadata`` becomes the MCAP metadata record ``flockctl``. ``scene`` styles the
    ``/scene`` channel (trail length, labels, sizes); ``scene_static`` are entities drawn
    unchanged at every step (obstacles, say), see ``flockctl.io.scene.SceneBuilder``.
    ``layout`` and ``every``: see the module's text.
    """

    def __init__(
        self,
        path: str | Path,
        metadata: Mapping[str, str],
        *,
        chunk_size: int = 32 * 1024,
        scene: SceneStyle | None = None,
        scene_static: Sequence[SceneEntity] = (),
        layout: str = "full",
        every: int = 1,
    ) -> None:
        if chunk_size <= 0:
            raise ValueError(f"chunk_size must be > 0 bytes, got {chunk_size}")
        if layout not in LAYOUTS or every < 1:
            raise ValueError(
                f"layout must be one of {LAYOUTS} and every >= 1, got {layout}, {every}"
            )
        meta = _check_metadata(metadata)
        self.path = Path(path)
        self.layout, self.every = layout, every
        self._scene = SceneBuilder(scene, scene_static)
        self._last_step = -1
        self._n: int | None = None
        self._closed = False
        self._file: BinaryIO = self.path.open("wb")
        try:
            self._writer = Writer(
                self._file,
                chunk_size=chunk_size,
                compression=CompressionType.ZSTD,
                enable_data_crcs=True,  # the reader checks the whole data section
            )
            self._writer.start(profile=PROFILE, library=LIBRARY)
            # Metadata goes straight to the file (schemas and channels go into the first
            # chunk), so it precedes every chunk and survives a crash.
            self._writer.add_metadata(METADATA_NAME, meta)
            self._channels: dict[str, int] = {}
            for spec in DATA_CHANNELS:
                schema_id = self._writer.register_schema(
                    spec.schema_name, SCHEMA_ENCODING, dumps(spec.schema)
                )
                self._channels[spec.topic] = self._writer.register_channel(
                    spec.topic, MESSAGE_ENCODING, schema_id
                )
            topic, fox = (
                (SCENE_TOPIC, scene_schema())
                if layout == "full"
                else (POINTS_TOPIC, points_schema())
            )
            schema_id = self._writer.register_schema(fox.name, fox.encoding, fox.data)
            self._channels[topic] = self._writer.register_channel(topic, SCENE_ENCODING, schema_id)
            self._file.flush()
        except BaseException:
            self._closed = True
            self._file.close()
            raise

    def wants_frame(self, step: int) -> bool:
        """Whether ``step`` is one of the framed steps (every ``every``-th)."""
        return step % self.every == 0

    def _check_step(self, step: int, time: float, n: int) -> int:
        """The step's time in ns, after checking that the step may follow the last one."""
        if self._closed:
            raise ValueError(f"{self.path}: write to a closed EpisodeWriter")
        if step <= self._last_step:
            raise ValueError(
                f"{self.path}: steps must increase, got step {step} after {self._last_step}"
            )
        if self._n is not None and n != self._n:
            raise ValueError(f"{self.path}: step {step} has {n} drones, earlier {self._n}")
        ns = round(time * 1e9)
        if ns < 0:
            raise ValueError(f"{self.path}: step {step} has negative time {time}")
        return ns

    def _add(self, data: dict[str, bytes], step: int, ns: int, n: int) -> None:
        for topic, payload in data.items():
            self._writer.add_message(
                self._channels[topic], log_time=ns, data=payload, publish_time=ns, sequence=step
            )
        self._n, self._last_step = n, step
        # A chunk the mcap writer just finished sits in Python's buffer: hand it to the OS.
        self._file.flush()

    def write(self, frame: StepFrame) -> None:
        """Append one framed step: a message on every channel, stamped with simulation time."""
        n, step = int(frame.positions.shape[0]), int(frame.step)
        ns = self._check_step(step, frame.time, n)
        # Encode everything before adding anything, so a bad frame leaves no partial step.
        data = {topic: dumps(p) for topic, p in frame_payloads(frame).items()}
        if self.layout == "full":
            data[SCENE_TOPIC] = self._scene.encode(frame, ns)
        else:
            data[POINTS_TOPIC] = encode_points(frame.positions, frame.landed, ns)
        self._add(data, step, ns, n)

    def write_motion(self, step: int, time: float, positions: Any, landed: Any) -> None:
        """Append a step without a frame: its ``/flock/points`` in the swarm layout, nothing
        in the full one (whose frames are the record)."""
        if self.layout == "full":
            return
        n = int(positions.shape[0])
        ns = self._check_step(step, time, n)
        self._add({POINTS_TOPIC: encode_points(positions, landed, ns)}, step, ns, n)

    def flush(self) -> None:
        """End the chunk being filled and push it to the OS (costs compression if frequent)."""
        if self._closed:
            return
        self._writer.flush()
        self._file.flush()

    def close(self) -> None:
        """Finish the file (summary, footer). Idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()
        finally:
            self._file.close()

    def __enter__(self) -> EpisodeWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def record_episode(
    path: str | Path,
    frames: Iterable[StepFrame],
    metadata: Mapping[str, str],
    *,
    chunk_size: int = 32 * 1024,
    scene: SceneStyle | None = None,
    scene_static: Sequence[SceneEntity] = (),
) -> int:
    """Write ``frames`` (one episode, in order) to ``path``; returns the number written."""
    count = 0
    with EpisodeWriter(
        path, metadata, chunk_size=chunk_size, scene=scene, scene_static=scene_static
    ) as writer:
        for frame in frames:
            writer.write(frame)
            count += 1
    return count
