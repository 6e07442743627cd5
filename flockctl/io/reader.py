"""Read an episode file back into arrays (docs/model.md §8), also when its writer died mid-episode.

The file is read front to back with mcap's ``StreamReader``, validating every CRC (each
chunk's, the data section's, the summary's). A file that stops early — no footer: the writer
was killed, or the file was cut — is read up to its last complete chunk; the incomplete tail
is dropped with a one-line warning, and so is a last step that lacks one of its messages.
A finished file (trailing magic present) that runs short, or any CRC mismatch, is corrupt.
"""

from __future__ import annotations

import io
import json
import struct
import warnings
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import zstandard
from mcap.exceptions import McapError, RecordLengthLimitExceeded
from mcap.records import Channel, DataEnd, Footer, Message, Metadata, Schema
from mcap.stream_reader import CRCValidationError, StreamReader

from flockctl.errors import UserError
from flockctl.io.codec import Payload, build_trace
from flockctl.io.schemas import DATA_TOPICS, METADATA_NAME, POINTS_TOPIC
from flockctl.trace import EpisodeTrace, Track

MAGIC = b"\x89MCAP0\r\n"
_FOOTER_SIZE = 1 + 8 + 8 + 8 + 4  # opcode, length, summary_start, summary_offset_start, crc
_PARSE_ERRORS = (McapError, ValueError, struct.error, UnicodeDecodeError, zstandard.ZstdError)


class EpisodeFileError(UserError):
    """An episode file cannot be read; the message names the file."""


class EpisodeNotFoundError(EpisodeFileError, FileNotFoundError):
    """The episode file does not exist."""


class NotMcapError(EpisodeFileError):
    """The file is not MCAP (empty, or no MCAP magic)."""


class CorruptEpisodeError(EpisodeFileError):
    """A CRC does not match, or a record or message does not parse."""


class RawMessage(NamedTuple):
    """One message as stored: channel topic and schema name, times [ns], sequence, JSON."""

    topic: str
    schema_name: str
    log_time: int
    publish_time: int
    sequence: int
    data: bytes


@dataclass
class _Scan:
    metadata: dict[str, str] = field(default_factory=dict)
    messages: list[RawMessage] = field(default_factory=list)
    data_end: bool = False  # the data section was read to its end
    footer: bool = False  # ... and the file to its footer


class _Truncated(Exception):
    """A read ran past the end of the file."""


class _ExactReader(io.BufferedReader):
    """A file that raises ``_Truncated`` instead of returning a short read.

    mcap's readers take a short read at face value; this tells a record cut by the end of the
    file from a complete one, and refuses a length field larger than what is left.
    """

    def __init__(self, path: Path) -> None:
        super().__init__(io.FileIO(path, "rb"))
        self._size = path.stat().st_size

    def read(self, size: int | None = -1, /) -> bytes:
        if size is not None and size > self._size - self.tell():
            raise _Truncated
        return super().read(size)


def _check_file(path: Path) -> tuple[int, bool]:
    """File size and whether the file ends in MCAP magic (finished); raise if not MCAP."""
    try:
        size = path.stat().st_size
        with path.open("rb") as f:
            head = f.read(len(MAGIC))
            f.seek(max(size - len(MAGIC), 0))
            tail = f.read(len(MAGIC))
    except FileNotFoundError:
        raise EpisodeNotFoundError(f"{path}: no such episode file") from None
    except IsADirectoryError:
        raise EpisodeFileError(f"{path}: is a directory, not an episode file") from None
    if size == 0:
        raise NotMcapError(f"{path}: empty file, not MCAP")
    if head != MAGIC:
        raise NotMcapError(f"{path}: not an MCAP file (bad magic {head[:8]!r})")
    return size, size >= 2 * len(MAGIC) + _FOOTER_SIZE and tail == MAGIC


def _check_summary_crc(path: Path, size: int, footer: Footer) -> None:
    """Validate the footer's CRC over the summary section and the footer's first fields."""
    if footer.summary_crc == 0:
        return
    footer_start = size - len(MAGIC) - _FOOTER_SIZE
    start = footer.summary_start or footer_start
    with path.open("rb") as f:
        f.seek(start)
        crc = zlib.crc32(f.read(size - len(MAGIC) - 4 - start))
    if crc != footer.summary_crc:
        raise CorruptEpisodeError(
            f"{path}: summary CRC mismatch (expected {footer.summary_crc}, computed {crc})"
        )


def _scan(path: Path) -> _Scan:
    """Every record of ``path`` up to its end or its incomplete tail, CRCs validated."""
    size, finished = _check_file(path)
    scan = _Scan()
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}
    with _ExactReader(path) as f:
        reader = StreamReader(f, validate_crcs=True, record_size_limit=size)
        try:
            for record in reader.records:
                if isinstance(record, Message):
                    topic, schema = channels.get(record.channel_id, ("", ""))
                    if not topic:
                        raise CorruptEpisodeError(
                            f"{path}: message on unknown channel {record.channel_id}"
                        )
                    scan.messages.append(
                        RawMessage(
                            topic,
                            schema,
                            record.log_time,
                            record.publish_time,
                            record.sequence,
                            record.data,
                        )
                    )
                elif isinstance(record, Schema):
                    schemas[record.id] = record.name
                elif isinstance(record, Channel):
                    channels[record.id] = (record.topic, schemas.get(record.schema_id, ""))
                elif isinstance(record, Metadata) and record.name == METADATA_NAME:
                    scan.metadata = dict(record.metadata)
                elif isinstance(record, DataEnd):
                    scan.data_end = True
                elif isinstance(record, Footer):
                    scan.footer = True
                    _check_summary_crc(path, size, record)
        except (_Truncated, RecordLengthLimitExceeded):
            # Without the trailing magic this is the incomplete tail of a file cut short.
            if finished:
                raise CorruptEpisodeError(
                    f"{path}: a record runs past the end of a finished file"
                ) from None
        except CRCValidationError as exc:
            raise CorruptEpisodeError(f"{path}: {exc}") from None
        except _PARSE_ERRORS as exc:
            raise CorruptEpisodeError(f"{path}: unreadable record ({exc})") from None
    return scan


def iter_messages(path: str | Path) -> Iterator[RawMessage]:
    """Every message of an episode file in file order (complete chunks only, no warning)."""
    yield from _scan(Path(path)).messages


def _group_steps(path: Path, messages: list[RawMessage]) -> tuple[list[dict[str, Payload]], str]:
    """Payloads of the data channels grouped by step; the partial last step, if any, dropped.

    Returns the complete steps in file order and a note on what was dropped ("" if nothing).
    """
    steps: dict[int, dict[str, Payload]] = {}
    for msg in messages:
        if msg.topic not in DATA_TOPICS:
            continue
        try:
            payload: Any = json.loads(msg.data)
            step = int(payload["step"])
        except (ValueError, KeyError, TypeError) as exc:
            raise CorruptEpisodeError(
                f"{path}: bad JSON on {msg.topic} at log time {msg.log_time} ns ({exc})"
            ) from None
        group = steps.setdefault(step, {})
        if msg.topic in group:
            raise CorruptEpisodeError(f"{path}: step {step} has two messages on {msg.topic}")
        group[msg.topic] = payload
    partial = [s for s, g in steps.items() if len(g) < len(DATA_TOPICS)]
    if not partial:
        return list(steps.values()), ""
    last = next(reversed(steps))
    if partial != [last]:
        raise CorruptEpisodeError(f"{path}: step {partial[0]} lacks some of its messages")
    have = steps.pop(last)
    missing = ", ".join(t for t in DATA_TOPICS if t not in have)
    return list(steps.values()), f"step {last} dropped (no {missing})"


def read_episode(path: str | Path) -> EpisodeTrace:
    """Load an episode file written by ``EpisodeWriter`` into an ``EpisodeTrace``.

    A file cut short loads every complete chunk, warns once naming the file and what was
    recovered, and returns ``complete=False``. Raises ``NotMcapError``,
    ``CorruptEpisodeError``, ``EpisodeNotFoundError`` (all ``EpisodeFileError``).
    """
    path = Path(path)
    scan = _scan(path)
    if scan.messages and not any(m.topic in DATA_TOPICS for m in scan.messages):
        raise EpisodeFileError(f"{path}: MCAP file without flockctl channels ({DATA_TOPICS[0]})")
    steps, dropped = _group_steps(path, scan.messages)
    k, n = len(scan.messages), len(steps)
    if not steps:
        cut = "" if scan.data_end else ", and it ends mid-chunk"
        raise EpisodeFileError(f"{path}: no complete step in it ({k} messages{cut})")
    if not scan.data_end:
        note = f"; {dropped}" if dropped else ""
        warnings.warn(
            f"{path}: file ends mid-chunk (writer stopped early?); recovered {k} messages "
            f"({n} steps){note}",
            stacklevel=2,
        )
    elif dropped:
        warnings.warn(f"{path}: {dropped}; read {k} messages ({n} steps)", stacklevel=2)
    elif not scan.footer:
        warnings.warn(
            f"{path}: file ends in its summary (writer stopped while closing?); all {k} "
            f"messages ({n} steps) read",
            stacklevel=2,
        )
    try:
        complete = scan.data_end and not dropped
        trace = build_trace(steps, scan.metadata, complete=complete, messages=k)
    except (KeyError, ValueError, TypeError) as exc:
        raise CorruptEpisodeError(f"{path}: a message does not fit its schema ({exc})") from None
    if trace.positions.shape[1] == 0:
        raise CorruptEpisodeError(f"{path}: its steps hold no drone")
    trace.track = _track(path, scan.messages, trace.positions.shape[1])
    return trace


def _track(path: Path, messages: list[RawMessage], n: int) -> Track | None:
    """The ``/flock/points`` clouds of a swarm-layout file stacked into a ``Track`` (None
    when the file has none); each must hold the ``n`` drones of the file's frames."""
    from flockctl.io.points import decode_points

    clouds = [m for m in messages if m.topic == POINTS_TOPIC]
    if not clouds:
        return None
    steps: list[int] = []
    positions: list[np.ndarray] = []
    landed: list[np.ndarray] = []
    for msg in clouds:
        try:
            pos, down = decode_points(msg.data)
        except Exception as exc:  # protobuf's DecodeError is not a ValueError
            raise CorruptEpisodeError(
                f"{path}: bad point cloud on {POINTS_TOPIC} at step {msg.sequence} ({exc})"
            ) from None
        if len(pos) != n:
            raise CorruptEpisodeError(
                f"{path}: the point cloud of step {msg.sequence} holds {len(pos)} points, "
                f"the flock {n} drones"
            )
        steps.append(msg.sequence)
        positions.append(pos)
        landed.append(down)
    return Track(np.array(steps, dtype=np.int64), np.stack(positions), np.stack(landed))
