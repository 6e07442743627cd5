"""Episode files (docs/model.md §8): round trip, determinism, Foxglove scene, crash recovery,
errors."""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import select
import signal
import struct
import subprocess
import sys
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from foxglove.messages import CylinderPrimitive, SceneEntity, SceneUpdate
from mcap.reader import make_reader
from mcap.records import Chunk, Message, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap_protobuf.decoder import DecoderFactory

from flockctl.config import Config
from flockctl.io import (
    CorruptEpisodeError,
    EpisodeFileError,
    EpisodeWriter,
    NotMcapError,
    SceneStyle,
    iter_messages,
    read_episode,
    record_episode,
)
from flockctl.io.scene import SceneBuilder, scene_schema
from flockctl.io.schemas import DATA_CHANNELS
from flockctl.palette import drone_colors
from flockctl.sim import FlockSim, SimParams
from flockctl.trace import ARRAY_FIELDS, EpisodeTrace, StepFrame

GAINS = [5.0, 20.0, 1.0, 0.1, 0.25]
META = {"config": "env:\n  n_drones: 3\n  t_max: 40\n", "seed": "1", "versions": "test"}
SCHEMA_NAMES = {
    "/scene": "foxglove.SceneUpdate",
    "/flock/state": "flockctl.FlockState",
    "/flock/control": "flockctl.FlockControl",
    "/flock/reward": "flockctl.RewardTerms",
    "/flock/metrics": "flockctl.StepMetrics",
}
SCENE_IDS = ["drones", "velocities", "destinations", "labels", "trails"]
CHILD = Path(__file__).with_name("mcap_writer_child.py")


def make_frames(seed: int) -> list[StepFrame]:
    """A real 3-drone episode of 40 steps under constant gains (41 frames with step 0)."""
    cfg = Config.model_validate({"env": {"n_drones": 3, "t_max": 40}})
    sim = FlockSim(SimParams.from_config(cfg))
    sim.reset([np.random.default_rng(seed)])
    frames = [StepFrame.from_sim(sim, 0, {"polarisation": 1.0})]
    gains = np.tile(np.array(GAINS), (1, 3, 1))
    while not (sim.terminated[0] or sim.truncated[0]):
        sim.step(gains)
        frames.append(StepFrame.from_sim(sim, 0, {"polarisation": 1.0}))
    return frames


@pytest.fixture(scope="module")
def frames() -> list[StepFrame]:
    return make_frames(1)


@pytest.fixture(scope="module")
def episode(tmp_path_factory: pytest.TempPathFactory, frames: list[StepFrame]) -> Path:
    path = tmp_path_factory.mktemp("io") / "episode.mcap"
    record_episode(path, frames, META)
    return path


def read_quietly(path: Path) -> EpisodeTrace:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        return read_episode(path)


def assert_prefix(trace: EpisodeTrace, frames: list[StepFrame]) -> None:
    """``trace`` holds exactly the first ``trace.n_steps`` of ``frames``."""
    head = frames[: trace.n_steps]
    np.testing.assert_array_equal(trace.step, [f.step for f in head])
    np.testing.assert_array_equal(trace.time, [f.time for f in head])
    np.testing.assert_array_equal(trace.penalty, [f.penalty for f in head])
    np.testing.assert_array_equal(trace.reward, [f.reward for f in head])
    for name in ARRAY_FIELDS:
        want = np.array([getattr(f, name) for f in head]).reshape(trace.arrays[name].shape)
        np.testing.assert_array_equal(trace.arrays[name], want, err_msg=name)
    if head:
        np.testing.assert_array_equal(trace.metrics["polarisation"], [1.0] * len(head))


def chunks(path: Path) -> list[tuple[int, int, list[Message]]]:
    """(start offset, end offset, messages) of every chunk, read independently of flockctl."""
    with path.open("rb") as f:
        index = make_reader(f).get_summary()
    assert index is not None
    with path.open("rb") as f:
        found = [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]
    out = []
    for ci, chunk in zip(index.chunk_indexes, found, strict=True):
        msgs = [r for r in breakup_chunk(chunk) if isinstance(r, Message)]
        out.append((ci.chunk_start_offset, ci.chunk_start_offset + ci.chunk_length, msgs))
    return out


JSON_TYPES: dict[str, Callable[[Any], bool]] = {
    "number": lambda v: isinstance(v, int | float) and not isinstance(v, bool),
    "integer": lambda v: isinstance(v, int) and not isinstance(v, bool),
    "boolean": lambda v: isinstance(v, bool),
    "null": lambda v: v is None,
    "string": lambda v: isinstance(v, str),
    "array": lambda v: isinstance(v, list),
    "object": lambda v: isinstance(v, dict),
}


def validate(value: Any, schema: dict[str, Any], where: str = "$") -> None:
    """A small JSON Schema check (type, const/oneOf, properties, required, items, sizes)."""
    if "oneOf" in schema:
        assert any(value == s["const"] for s in schema["oneOf"]), where
    types = schema.get("type")
    if types is not None:
        names = [types] if isinstance(types, str) else types
        assert any(JSON_TYPES[t](value) for t in names), f"{where}: {value!r} is not {types}"
    if isinstance(value, dict):
        props = schema.get("properties", {})
        assert set(schema.get("required", [])) <= set(value), f"{where}: missing keys"
        for key, item in value.items():
            sub = props.get(key, schema.get("additionalProperties", True))
            assert sub is not False, f"{where}: unexpected key {key!r}"
            if isinstance(sub, dict):
                validate(item, sub, f"{where}.{key}")
    if isinstance(value, list):
        assert schema.get("minItems", 0) <= len(value) <= schema.get("maxItems", math.inf), where
        for i, item in enumerate(value):
            validate(item, schema.get("items", {}), f"{where}[{i}]")


@functools.cache
def scene_decoder() -> Callable[[bytes], Any]:
    """mcap-protobuf-support's decoder for the schema the writer stores for ``/scene``."""
    fox = scene_schema()
    schema = Schema(id=1, name=fox.name, encoding=fox.encoding, data=fox.data)
    decoder = DecoderFactory().decoder_for("protobuf", schema)
    assert decoder is not None
    return decoder


def decoded_scenes(path: Path) -> list[Any]:
    """Every ``/scene`` update of ``path``, decoded by the plain mcap reader."""
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        return [m for _, _, _, m in reader.iter_decoded_messages(topics=["/scene"])]


def rgb(color: Any) -> tuple[float, float, float]:
    return (color.r, color.g, color.b)


# --------------------------------------------------------------------------------------------
# round trip and determinism


def test_channels_cover_every_frame_field() -> None:
    fields = {f for spec in DATA_CHANNELS for f in spec.fields}
    frame_fields = {f.name for f in dataclasses.fields(StepFrame)}
    assert fields == frame_fields
    names = {c.topic: c.schema_name for c in DATA_CHANNELS} | {"/scene": scene_schema().name}
    assert names == SCHEMA_NAMES


def test_round_trip(episode: Path, frames: list[StepFrame]) -> None:
    trace = read_quietly(episode)
    assert trace.complete
    assert trace.n_steps == len(frames) == 41
    assert trace.messages == 5 * len(frames)
    assert trace.metadata == META
    assert trace.landed.dtype == np.bool_ and trace.flockmates.dtype == np.int64
    assert trace.guidance.shape == (41, 3, 5, 2)
    assert_prefix(trace, frames)


def test_non_finite_metric_reads_back_as_nan(tmp_path: Path, frames: list[StepFrame]) -> None:
    odd = [dataclasses.replace(f, metrics={"spread": math.nan}) for f in frames[:3]]
    record_episode(tmp_path / "nan.mcap", odd, {})
    trace = read_quietly(tmp_path / "nan.mcap")
    assert np.isnan(trace.metrics["spread"]).all()


def test_same_seed_writes_identical_files(tmp_path: Path) -> None:
    paths = [tmp_path / f"{name}.mcap" for name in ("a", "b", "c")]
    for path, seed in zip(paths, (3, 3, 4), strict=True):
        record_episode(path, make_frames(seed), {"seed": str(seed)})
    a, b, c = (p.read_bytes() for p in paths)
    assert a == b
    assert a != c
    seqs = [[(m.log_time, m.topic, m.data) for m in iter_messages(p)] for p in paths]
    assert seqs[0] == seqs[1]
    assert seqs[0] != seqs[2]


def test_log_time_is_simulation_time(episode: Path, frames: list[StepFrame]) -> None:
    stamps = {f.step: round(f.time * 1e9) for f in frames}
    for msg in iter_messages(episode):
        assert msg.log_time == msg.publish_time == stamps[msg.sequence]


# --------------------------------------------------------------------------------------------
# what other MCAP tools see


def test_plain_mcap_reader_sees_every_channel(episode: Path) -> None:
    with episode.open("rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == ""
        [meta] = [m for m in reader.iter_metadata() if m.name == "flockctl"]
        assert meta.metadata == META
        seen: dict[str, int] = {}
        for schema, channel, message in reader.iter_messages():
            assert schema is not None
            assert schema.name == SCHEMA_NAMES[channel.topic]
            seen[channel.topic] = seen.get(channel.topic, 0) + 1
            if channel.topic == "/scene":
                # foxglove-sdk's own descriptor, not a copy
                assert schema.encoding == channel.message_encoding == "protobuf"
                assert schema.data == SceneUpdate.get_schema().data
                continue
            assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
            body = json.loads(schema.data)
            assert body["title"] == schema.name
            payload = json.loads(message.data)
            validate(payload, body)
            assert payload["step"] == message.sequence
    assert seen == dict.fromkeys(SCHEMA_NAMES, 41)
    scenes = decoded_scenes(episode)
    assert len(scenes) == 41
    assert all(s.DESCRIPTOR.full_name == "foxglove.SceneUpdate" for s in scenes)


def test_metadata_precedes_the_first_chunk(episode: Path) -> None:
    with episode.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    [meta] = summary.metadata_indexes
    assert meta.offset < summary.chunk_indexes[0].chunk_start_offset


def test_scene_replaces_the_same_entities(episode: Path, frames: list[StepFrame]) -> None:
    scenes = decoded_scenes(episode)
    assert all([e.id for e in s.entities] == SCENE_IDS for s in scenes)
    assert all(not s.deletions for s in scenes)
    assert not scenes[0].entities[-1].lines  # a trail needs two points
    last, frame = {e.id: e for e in scenes[-1].entities}, frames[-1]
    assert all(e.frame_id == "world" for e in last.values())
    assert all(e.lifetime.seconds == e.lifetime.nanos == 0 for e in last.values())  # forever
    assert all((e.timestamp.seconds, e.timestamp.nanos) == (4, 0) for e in last.values())
    trails, arrows = last["trails"].lines, last["velocities"].arrows
    assert len(trails) == 3
    grid = SceneStyle().resolution
    for i, line in enumerate(trails):
        assert line.type == 0 and len(line.points) == len(frames)  # LINE_STRIP
        xs = [f.positions[i, 0] for f in frames]
        assert [p.x for p in line.points] == pytest.approx(xs, abs=grid / 2)
        assert line.points[-1].y == pytest.approx(frame.positions[i, 1], abs=grid / 2)
        assert all((p.x / grid).is_integer() for p in line.points)  # snapped to the grid
    for arrow, v in zip(arrows, frame.velocities, strict=True):
        q = arrow.pose.orientation
        yaw = 2 * math.atan2(q.z, q.w)
        assert [math.cos(yaw), math.sin(yaw)] == pytest.approx(v / np.hypot(*v), abs=1e-9)
        assert arrow.shaft_length == pytest.approx(np.hypot(*v), abs=1e-12)


def test_scene_colours_match_drones_destinations_and_trails(
    tmp_path: Path, frames: list[StepFrame]
) -> None:
    landed = dataclasses.replace(frames[6], landed=np.array([True, False, False]))
    path = tmp_path / "colours.mcap"
    record_episode(path, [*frames[:6], landed], META)
    scenes = decoded_scenes(path)
    assert len(scenes) == 7
    assert all([e.id for e in s.entities] == SCENE_IDS for s in scenes)  # stable ids
    last = {e.id: e for e in scenes[-1].entities}
    spheres, labels = last["drones"].spheres, last["labels"].texts
    cubes, goal_labels = last["destinations"].cubes, last["destinations"].texts
    trails = last["trails"].lines
    assert len(spheres) == len(labels) == len(cubes) == len(goal_labels) == len(trails) == 3
    assert [t.text for t in labels] == [t.text for t in goal_labels] == ["0", "1", "2"]
    palette = [tuple(c[:3]) for c in drone_colors(3).tolist()]  # the plots' colours
    for i in range(3):
        assert rgb(spheres[i].color) == rgb(cubes[i].color) == rgb(trails[i].color) == palette[i]
        assert trails[i].color.a < cubes[i].color.a <= 1.0
    assert len(set(palette)) == 3
    # landed drone 0: its colour kept, flattened and dimmed; no velocity arrow
    flat, full = spheres[0], spheres[1]
    assert flat.size.z < flat.size.x == flat.size.y and full.size.z == full.size.x
    assert flat.color.a < full.color.a == 1.0
    assert spheres[2].size.z == spheres[2].size.x
    assert len(last["velocities"].arrows) == 2
    # labels sit by their drone and destination
    for sphere, text in zip(spheres, labels, strict=True):
        assert text.pose.position.x == sphere.pose.position.x
    for cube, text in zip(cubes, goal_labels, strict=True):
        assert text.pose.position.x == cube.pose.position.x


def test_scene_builder_style_and_static_entities(frames: list[StepFrame]) -> None:
    obstacle = SceneEntity(id="obstacles", frame_id="world", cylinders=[CylinderPrimitive()])
    scene = SceneBuilder(SceneStyle(labels=False, trail_length=3), static=[obstacle])
    for f in frames[:5]:
        update = scene_decoder()(scene.encode(f, round(f.time * 1e9)))
        ids = [e.id for e in update.entities]
        assert ids == ["drones", "velocities", "destinations", "trails", "obstacles"]
    entities = {e.id: e for e in update.entities}
    assert [len(line.points) for line in entities["trails"].lines] == [3, 3, 3]
    assert not entities["destinations"].texts  # labels off
    assert len(entities["obstacles"].cylinders) == 1
    with pytest.raises(ValueError, match="4 drones"):
        big = dataclasses.replace(frames[5], positions=np.zeros((4, 2)))
        scene.encode(big, 0)


def test_palette_is_the_plots_and_needs_no_matplotlib() -> None:
    import matplotlib as mpl
    from matplotlib.colors import to_rgba_array

    from flockctl.plots import _common

    assert _common.drone_colors is drone_colors
    # what the plots drew before the palette moved: matplotlib's tables less their greys
    tab10 = [i for i in range(10) if i != 7]
    tab20 = [i for i in range(20) if i not in (14, 15)]
    for n in range(19):
        name, pick = ("tab10", tab10) if n <= 9 else ("tab20", tab20)
        want = to_rgba_array(mpl.colormaps[name](pick[:n]))
        np.testing.assert_array_equal(drone_colors(n), want)
    for n in (19, 100):
        colors = drone_colors(n)
        assert colors.shape == (n, 4) and (colors[:, 3] == 1.0).all()
        assert len({tuple(c) for c in colors.tolist()}) == n
        assert (np.ptp(colors[:, :3], axis=1) > 0.1).all()  # never grey
    code = "import sys, flockctl.io; sys.exit(any(m.startswith('matplotlib') for m in sys.modules))"
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0


# --------------------------------------------------------------------------------------------
# crashes, truncation, corruption


def test_killed_writer_leaves_a_readable_file(tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen(
        [sys.executable, str(CHILD), str(path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    try:
        assert proc.stdout is not None
        ready, _, _ = select.select([proc.stdout], [], [], 60.0)
        line = proc.stdout.readline() if ready else b""
        if line.strip() != b"ready":
            proc.kill()
            pytest.fail(f"writer child did not start: {proc.communicate()[1].decode()[-2000:]}")
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGKILL
    with pytest.warns(UserWarning, match=r"killed\.mcap: file ends mid-chunk"):
        trace = read_episode(path)
    assert not trace.complete
    assert trace.n_steps >= 16  # three flushes, every 5 steps, reached the disk
    np.testing.assert_array_equal(trace.step, np.arange(trace.n_steps))
    assert trace.metadata == {"seed": "7"}


def cut_points(path: Path) -> list[tuple[int, int]]:
    """(offset, messages in the chunks before it) for cuts inside and between chunks."""
    table = chunks(path)
    assert len(table) >= 4
    before = np.cumsum([0] + [len(m) for _, _, m in table])
    picks = [0, 1, len(table) // 2, len(table) - 1]
    inside = [((table[i][0] + table[i][1]) // 2, int(before[i])) for i in picks]
    after = [(table[i][1] + 3, int(before[i + 1])) for i in (1, len(table) - 1)]
    return [*inside, (table[2][0] + 5, int(before[2])), *after]


def test_truncated_file_loads_its_complete_chunks(
    tmp_path: Path, episode: Path, frames: list[StepFrame]
) -> None:
    data = episode.read_bytes()
    for offset, n_messages in cut_points(episode):
        path = tmp_path / f"cut{offset}.mcap"
        path.write_bytes(data[:offset])
        whole, rest = divmod(n_messages, 5)  # a step's 4 data messages precede its scene
        if whole + (rest >= 4) == 0:  # not one step to read: refused, not an empty trace
            with pytest.raises(EpisodeFileError, match="no complete step"):
                read_episode(path)
            continue
        with pytest.warns(UserWarning, match=rf"cut{offset}\.mcap: file ends mid-chunk") as rec:
            trace = read_episode(path)
        assert len(rec) == 1 and "\n" not in str(rec[0].message)
        assert f"recovered {n_messages} messages ({trace.n_steps} steps)" in str(rec[0].message)
        assert not trace.complete and trace.messages == n_messages
        assert trace.metadata == META
        # every step whose four data messages were in complete chunks, and no more
        assert trace.n_steps == whole + (rest >= 4)
        assert_prefix(trace, frames)


def test_file_cut_in_its_summary_has_all_steps(tmp_path: Path, episode: Path) -> None:
    data = episode.read_bytes()
    footer = len(data) - 8 - 29  # footer record: opcode, length, summary_start, ...
    (summary_start,) = struct.unpack_from("<Q", data, footer + 9)
    path = tmp_path / "summary.mcap"
    path.write_bytes(data[: summary_start + 10])
    with pytest.warns(UserWarning, match="ends in its summary"):
        trace = read_episode(path)
    assert trace.complete and trace.n_steps == 41


def flipped(src: Path, dst: Path, offset: int) -> Path:
    data = bytearray(src.read_bytes())
    data[offset] ^= 0x5A
    dst.write_bytes(bytes(data))
    return dst


@pytest.mark.parametrize("which", [0, 2, -1])
def test_flipped_byte_in_a_chunk_is_corruption(tmp_path: Path, episode: Path, which: int) -> None:
    start, end, _ = chunks(episode)[which]
    path = flipped(episode, tmp_path / "flip.mcap", (start + end) // 2)
    with pytest.raises(CorruptEpisodeError, match=r"flip\.mcap: "):
        read_episode(path)


def test_flipped_byte_in_a_truncated_file_is_corruption(tmp_path: Path, episode: Path) -> None:
    table = chunks(episode)
    start, end, _ = table[1]
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(episode.read_bytes()[: table[3][0] + 7])
    with pytest.raises(CorruptEpisodeError):
        read_episode(flipped(cut, tmp_path / "both.mcap", (start + end) // 2))


def test_flipped_byte_outside_chunks_fails_the_data_crc(tmp_path: Path, episode: Path) -> None:
    with episode.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    meta = summary.metadata_indexes[0]
    path = flipped(episode, tmp_path / "meta.mcap", meta.offset + meta.length - 3)
    with pytest.raises(CorruptEpisodeError, match=r"DataEnd|unreadable"):
        read_episode(path)


# --------------------------------------------------------------------------------------------
# bad files and misuse


@pytest.mark.parametrize("content", [b"", b"hello, this is plain text\n", b"\x89MCA"])
def test_not_mcap(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "notes.mcap"
    path.write_bytes(content)
    with pytest.raises(NotMcapError, match=r"notes\.mcap: ") as info:
        read_episode(path)
    assert "\n" not in str(info.value)


def test_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "nowhere.mcap"
    with pytest.raises(EpisodeFileError, match=r"nowhere\.mcap: no such episode file"):
        read_episode(path)
    with pytest.raises(FileNotFoundError):
        read_episode(path)


def test_writer_finishes_the_file_when_the_episode_raises(
    tmp_path: Path, frames: list[StepFrame]
) -> None:
    path = tmp_path / "raised.mcap"
    with pytest.raises(RuntimeError), EpisodeWriter(path, META) as writer:
        for frame in frames[:10]:
            writer.write(frame)
        raise RuntimeError("episode failed")
    trace = read_quietly(path)
    assert trace.complete and trace.n_steps == 10
    writer.close()  # idempotent


def test_writer_rejects_misuse(tmp_path: Path, frames: list[StepFrame]) -> None:
    with pytest.raises(TypeError, match="seed"):
        EpisodeWriter(tmp_path / "bad.mcap", {"seed": 3})  # type: ignore[dict-item]
    with EpisodeWriter(tmp_path / "w.mcap", {}) as writer:
        writer.write(frames[0])
        with pytest.raises(ValueError, match="steps must increase"):
            writer.write(frames[0])
        with pytest.raises(ValueError, match="'step'"):
            writer.write(dataclasses.replace(frames[1], metrics={"step": 1.0}))
    with pytest.raises(ValueError, match="closed"):
        writer.write(frames[2])
    assert read_quietly(tmp_path / "w.mcap").n_steps == 1


def test_an_evaluation_records_its_first_seeds_only(tmp_path: Path) -> None:
    """``record``: the first seeds' episodes are written (and read back whole); the others
    are flown and measured, not recorded."""
    from flockctl.measure.evaluation import constant, evaluate

    cfg = Config.model_validate({"env": {"n_drones": 3, "t_max": 30}})
    result = evaluate(
        cfg, constant(cfg.baseline.gains), [5, 6, 7, 8], record_dir=tmp_path, record=2
    )
    assert len(result.rows) == 4
    assert [p.name for p in result.files] == ["seed_000005.mcap", "seed_000006.mcap"]
    assert sorted(p.name for p in tmp_path.iterdir()) == [p.name for p in result.files]
    for path, row in zip(result.files, result.rows, strict=False):
        trace = read_episode(path)
        assert trace.complete and len(trace.step) == row["steps"] + 1  # reset, then each step


# --------------------------------------------------------------------------------------------
# the swarm layout: the flock as a point cloud at every step, frames every few steps


def write_swarm(path: Path, frames: list[StepFrame], every: int, chunk: int = 32 * 1024) -> None:
    with EpisodeWriter(path, META, layout="swarm", every=every, chunk_size=chunk) as writer:
        for frame in frames:
            if writer.wants_frame(frame.step) or frame is frames[-1]:
                writer.write(frame)
            else:
                writer.write_motion(frame.step, frame.time, frame.positions, frame.landed)


def test_swarm_layout_round_trip(tmp_path: Path, frames: list[StepFrame]) -> None:
    path = tmp_path / "swarm.mcap"
    write_swarm(path, frames, every=7)
    trace = read_episode(path)
    framed = [f for f in frames if f.step % 7 == 0 or f is frames[-1]]
    assert trace.complete and trace.step.tolist() == [f.step for f in framed]
    np.testing.assert_array_equal(trace.positions, [f.positions for f in framed])
    assert trace.metadata == META
    track = trace.track
    assert track is not None and track.step.tolist() == [f.step for f in frames]
    np.testing.assert_array_equal(track.positions, np.float32([f.positions for f in frames]))
    np.testing.assert_array_equal(track.landed, [f.landed for f in frames])
    assert trace.motion() is track
    full = read_episode(record_and_path(tmp_path, frames))
    assert full.track is None and full.motion().positions is full.positions


def record_and_path(tmp_path: Path, frames: list[StepFrame]) -> Path:
    path = tmp_path / "full.mcap"
    record_episode(path, frames, META)
    return path


def test_swarm_points_are_a_foxglove_point_cloud(tmp_path: Path, frames: list[StepFrame]) -> None:
    """The plain mcap reader with mcap-protobuf-support decodes ``/flock/points`` under the
    schema name Foxglove's 3D panel draws (foxglove.PointCloud), fields x, y and landed."""
    path = tmp_path / "swarm.mcap"
    write_swarm(path, frames, every=10)
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        topics = {c.topic: reader.get_summary().schemas[c.schema_id].name  # type: ignore[union-attr]
                  for c in reader.get_summary().channels.values()}  # type: ignore[union-attr]  # fmt: skip
        clouds = [m for _, _, _, m in reader.iter_decoded_messages(topics=["/flock/points"])]
    assert topics["/flock/points"] == "foxglove.PointCloud" and "/scene" not in topics
    assert len(clouds) == len(frames)
    last = clouds[-1]
    assert last.frame_id == "world" and last.point_stride == 9
    assert [(f.name, f.offset) for f in last.fields] == [("x", 0), ("y", 4), ("landed", 8)]
    xy = np.frombuffer(last.data, dtype=[("x", "<f4"), ("y", "<f4"), ("l", "u1")])
    np.testing.assert_array_equal(xy["x"], np.float32(frames[-1].positions[:, 0]))


def test_cut_swarm_file_keeps_its_track(tmp_path: Path, frames: list[StepFrame]) -> None:
    path = tmp_path / "swarm.mcap"
    write_swarm(path, frames, every=5, chunk=1024)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.warns(UserWarning, match="file ends mid-chunk"):
        trace = read_episode(cut)
    assert trace.track is not None and 0 < len(trace.track.step) < len(frames)
    assert trace.track.step.tolist() == list(range(len(trace.track.step)))


def test_swarm_writer_rejects_a_bad_layout(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="layout must be one of"):
        EpisodeWriter(tmp_path / "x.mcap", META, layout="tiny")
    with pytest.raises(ValueError, match="every >= 1"):
        EpisodeWriter(tmp_path / "y.mcap", META, every=0)


def test_an_evaluation_records_a_swarm_layout(tmp_path: Path) -> None:
    """``eval.record_layout=swarm``: points at every step, frames every record_every steps
    and at the last one, the metrics measured as in the full layout."""
    from flockctl.measure.evaluation import constant, evaluate

    base = {"env": {"n_drones": 3, "t_max": 30}}
    cfg = Config.model_validate({**base, "eval": {"record_layout": "swarm", "record_every": 4}})
    swarm = evaluate(cfg, constant(cfg.baseline.gains), [5], record_dir=tmp_path / "s")
    full = evaluate(Config.model_validate(base), constant(cfg.baseline.gains), [5],
                    record_dir=tmp_path / "f")  # fmt: skip
    assert swarm.rows == full.rows
    trace, whole = read_episode(swarm.files[0]), read_episode(full.files[0])
    last = int(whole.step[-1])
    assert trace.step.tolist() == sorted({*range(0, last + 1, 4), last})
    assert trace.track is not None and trace.track.step.tolist() == whole.step.tolist()
    np.testing.assert_array_equal(trace.track.positions, np.float32(whole.positions))


def _rewrite(src: Path, dst: Path, edit: Callable[[str, bytes], bytes]) -> None:
    """``src`` copied to ``dst`` message by message, each message's data through ``edit``."""
    from mcap.writer import Writer

    with src.open("rb") as f, dst.open("wb") as g:
        reader, writer = make_reader(f), Writer(g)
        writer.start(profile="flockctl", library="test")
        for m in reader.iter_metadata():
            writer.add_metadata(m.name, m.metadata)
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        for schema, channel, msg in reader.iter_messages():
            assert schema is not None
            if schema.id not in schemas:
                schemas[schema.id] = writer.register_schema(
                    schema.name, schema.encoding, schema.data
                )
            if channel.id not in channels:
                channels[channel.id] = writer.register_channel(
                    channel.topic, channel.message_encoding, schemas[schema.id]
                )
            data = edit(channel.topic, msg.data)
            writer.add_message(
                channels[channel.id], msg.log_time, data, msg.publish_time, msg.sequence
            )
        writer.finish()


def test_a_file_with_nothing_to_replay_is_refused(tmp_path: Path, frames: list[StepFrame]) -> None:
    """No messages, the magic alone, a swarm file cut before its first chunk, a point cloud
    without the flock's drones: one line naming the file, before anything is drawn."""
    from flockctl.io.points import encode_points

    with EpisodeWriter(tmp_path / "none.mcap", META):
        pass
    (tmp_path / "magic.mcap").write_bytes(b"\x89MCAP0\r\n")
    swarm = tmp_path / "swarm.mcap"
    write_swarm(swarm, frames, every=5, chunk=1024)
    (tmp_path / "cut.mcap").write_bytes(swarm.read_bytes()[:300])
    for name in ("none", "magic", "cut"):
        with warnings.catch_warnings(), pytest.raises(EpisodeFileError, match="no complete step"):
            warnings.simplefilter("error")  # refused, not warned about
            read_episode(tmp_path / f"{name}.mcap")
    hollow = tmp_path / "hollow.mcap"
    empty = encode_points(np.zeros((0, 2)), np.zeros(0, dtype=bool), 0)
    _rewrite(swarm, hollow, lambda topic, data: empty if topic == "/flock/points" else data)
    with pytest.raises(EpisodeFileError, match="holds 0 points, the flock 3 drones"):
        read_episode(hollow)
