"""The live view (flockctl.io.live, ``--live``) through a real WebSocket client speaking the
Foxglove WebSocket protocol: what is advertised, that a step's messages are the bytes its
episode file holds, the rate cap, a client that leaves, and the cost when nobody watches.

The runs are real ``flockctl`` child processes; the client is ``websockets``' own, so the
server is tested as the Foxglove app meets it.
"""

from __future__ import annotations

import base64
import json
import re
import shutil
import socket
import struct
import subprocess
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.reader import make_reader
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection, connect

from flockctl.io import iter_messages, read_episode
from flockctl.io.schemas import DATA_TOPICS, POINTS_TOPIC, SCENE_TOPIC
from tests.conftest import SMOKE, not_one_line_errors, only_run, run_json, spawn

SUBPROTOCOL = "foxglove.sdk.v1"
"""What foxglove-sdk's server accepts (the older ``foxglove.websocket.v1`` is refused)."""
MESSAGE_DATA = 0x01
"""Opcode of a binary messageData frame: u8 opcode, u32 subscription id, u64 log time [ns]."""
DT_NS = 100_000_000  # env.dt = 0.1 s
GRID = 2.0**-12  # SceneStyle.resolution: /scene snaps positions to it [m]


@dataclass
class Message:
    """One messageData frame, and when the client read it (monotonic clock [s])."""

    topic: str
    log_time: int
    data: bytes
    received: float


@dataclass
class Client:
    """A Foxglove WebSocket client: the server's info, its channels by topic, subscriptions."""

    ws: ClientConnection
    info: dict[str, Any]
    channels: dict[str, dict[str, Any]] = field(default_factory=dict)
    subscribed: dict[int, str] = field(default_factory=dict)

    def advertised(self, topics: set[str], timeout: float = 60) -> dict[str, dict[str, Any]]:
        """Read ``advertise`` messages until every one of ``topics`` is a channel."""
        end = time.monotonic() + timeout
        while not topics <= set(self.channels):
            raw = self.ws.recv(timeout=max(end - time.monotonic(), 0.01))
            op = json.loads(raw)
            if op["op"] == "advertise":
                self.channels |= {c["topic"]: c for c in op["channels"]}
        return self.channels

    def subscribe(self, topics: list[str]) -> None:
        """One ``subscribe`` message for ``topics``, in order (the server takes them so)."""
        subs = [{"id": k, "channelId": self.channels[t]["id"]} for k, t in enumerate(topics)]
        self.subscribed |= dict(enumerate(topics))
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def messages(self, count: int | None = None) -> list[Message]:
        """messageData frames until the server closes the connection (or ``count`` came)."""
        out: list[Message] = []
        while count is None or len(out) < count:
            try:
                raw = self.ws.recv(timeout=120)
            except ConnectionClosed:
                break
            if isinstance(raw, str):
                continue  # unadvertise, status: not data
            opcode, sub, log_time = struct.unpack_from("<BIQ", raw)
            assert opcode == MESSAGE_DATA
            out.append(Message(self.subscribed[sub], log_time, raw[13:], time.monotonic()))
        return out


@contextmanager
def viewer(url: str) -> Iterator[Client]:
    """A client connected to ``url`` with the SDK's subprotocol, past the ``serverInfo``."""
    with connect(url, subprotocols=[SUBPROTOCOL], open_timeout=10, max_size=None) as ws:
        assert ws.subprotocol == SUBPROTOCOL
        info = json.loads(ws.recv(timeout=10))
        assert info["op"] == "serverInfo", info
        yield Client(ws, info)


@dataclass
class Child:
    """A ``flockctl`` child process serving a live view, its output read as it comes."""

    proc: subprocess.Popen[str]
    url: str
    lines: list[str]

    def wait(self) -> str:
        assert self.proc.wait(timeout=180) == 0, "".join(self.lines)
        time.sleep(0.1)  # the reader thread's last lines
        return "".join(self.lines)


def serve(args: list[str], root: Path) -> Child:
    """Start ``flockctl args…`` (which takes ``--live``) and read the address it prints."""
    proc = spawn(args, root)
    assert proc.stdout is not None
    lines: list[str] = []
    for line in proc.stdout:
        lines.append(line)
        found = re.search(r"live view: (ws://\S+)", line)
        if found:
            break
    else:
        raise AssertionError(f"no live view announced: {''.join(lines)}")

    def drain() -> None:  # the rest of the output, so the child never blocks on its pipe
        lines.extend(proc.stdout or ())

    threading.Thread(target=drain, daemon=True).start()
    return Child(proc, found[1], lines)


def message_class(channel: dict[str, Any]) -> Any:
    """The protobuf class of an advertised channel, from the descriptor it advertises."""
    pool = descriptor_pool.DescriptorPool()
    data = base64.b64decode(channel["schema"])
    for proto in descriptor_pb2.FileDescriptorSet.FromString(data).file:
        pool.Add(proto)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(channel["schemaName"]))


def file_channels(path: Path) -> dict[str, tuple[str, str, bytes]]:
    """Topic → (schema name, schema encoding, schema data) of an MCAP file's channels."""
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    out = {}
    for channel in summary.channels.values():
        schema = summary.schemas[channel.schema_id]
        out[channel.topic] = (schema.name, schema.encoding, schema.data)
    return out


def same_channels(advertised: dict[str, dict[str, Any]], episode: Path) -> None:
    """The advertised channels are the file's: topics, schema names, encodings and bytes."""
    in_file = file_channels(episode)
    assert set(advertised) == set(in_file)
    for topic, (name, encoding, data) in in_file.items():
        channel = advertised[topic]
        assert (channel["schemaName"], channel["schemaEncoding"]) == (name, encoding)
        sent = channel["schema"]
        schema = base64.b64decode(sent) if encoding == "protobuf" else sent.encode()
        assert schema == data, topic


def by_time(episode: Path) -> dict[tuple[str, int], bytes]:
    """(topic, log time) → message data of an episode file."""
    return {(m.topic, m.log_time): m.data for m in iter_messages(episode)}


@pytest.fixture
def watched(runs: Path) -> Iterator[Any]:
    """``watched(args, topics)``: a child run with ``--live-wait`` and a client subscribed to
    ``topics`` (default every channel of the full layout, the drawing last: ``--live-wait``
    waits for it, by when the frames are subscribed too): its messages, the client, output."""
    children: list[Child] = []

    def run(args: list[str], topics: list[str] | None = None) -> tuple[list[Message], Client, str]:
        child = serve([*args, "--live", "127.0.0.1:0", "--live-wait"], runs)
        children.append(child)
        topics = topics or [*DATA_TOPICS, SCENE_TOPIC]
        with viewer(child.url) as client:
            client.advertised(set(topics))
            client.subscribe(topics)
            got = client.messages()
        return got, client, child.wait()

    yield run
    for child in children:
        if child.proc.poll() is None:
            child.proc.kill()


@pytest.mark.e2e
def test_scene_and_frames_are_the_episode_files(watched: Any, runs: Path) -> None:
    """Flock 1 of a constant-gains run: the advertised channels are its episode file's, the
    log times its simulation times, every /flock/* message the file's bytes for that step,
    and the drones of /scene where the simulator had them."""
    args = ["baseline", "constant-gains", SMOKE, "--episodes", "2", "env.n_drones=4"]
    got, client, _ = watched([*args, "--live-flock", "1", "--live-rate", "1000"])
    episode = only_run(runs) / "episodes" / "seed_010001.mcap"
    same_channels(client.channels, episode)
    assert got and got[0].log_time == 0  # --live-wait: the episode from its step 0
    times = sorted({m.log_time for m in got})
    assert [m.log_time for m in got if m.topic == SCENE_TOPIC] == times  # once a step, in order
    recorded = by_time(episode)
    data = [m for m in got if m.topic in DATA_TOPICS]
    assert data and all(m.data == recorded[m.topic, m.log_time] for m in data)
    trace = read_episode(episode)
    scene = message_class(client.channels[SCENE_TOPIC])
    for m in got:
        if m.topic != SCENE_TOPIC:
            continue
        step = m.log_time // DT_NS
        (drones,) = [e for e in scene.FromString(m.data).entities if e.id == "drones"]
        xy = [c for s in drones.spheres for c in (s.pose.position.x, s.pose.position.y)]
        assert xy == pytest.approx(trace.positions[step].ravel().tolist(), abs=GRID)
        (in_file,) = [
            e
            for e in scene.FromString(recorded[SCENE_TOPIC, m.log_time]).entities
            if e.id == "drones"
        ]
        assert drones == in_file


@pytest.mark.e2e
def test_a_swarm_is_its_point_cloud(watched: Any, runs: Path) -> None:
    """A swarm of 300: /flock/points instead of /scene, each cloud the file's bytes and the
    simulator's positions; the /flock/* frames no more often than the file's."""
    args = ["baseline", "constant-gains", SMOKE, "--episodes", "1", "env=swarm"]
    args += ["env.n_drones=300", "env.t_max=30", "--live-rate", "1000"]
    got, client, _ = watched(args, [*DATA_TOPICS, POINTS_TOPIC])
    episode = only_run(runs) / "episodes" / "seed_010000.mcap"
    assert SCENE_TOPIC not in client.channels
    same_channels(client.channels, episode)
    recorded = by_time(episode)
    points = [m for m in got if m.topic == POINTS_TOPIC]
    assert points and all(m.data == recorded[POINTS_TOPIC, m.log_time] for m in points)
    cloud = message_class(client.channels[POINTS_TOPIC]).FromString(points[-1].data)
    assert [f.name for f in cloud.fields] == ["x", "y", "landed"] and cloud.point_stride == 9
    track = read_episode(episode).track
    assert track is not None
    xy = struct.unpack(f"<{len(cloud.data) // 9 * 'ffx'}", cloud.data)  # x, y; landed skipped
    row = track.step.tolist().index(points[-1].log_time // DT_NS)
    assert list(xy) == track.positions[row].ravel().tolist()
    frames = sorted({m.log_time for m in got if m.topic in DATA_TOPICS})
    assert frames == [0]  # one every 100 steps (eval.record_every) in 30 steps: step 0


@pytest.mark.e2e
def test_frames_are_capped_by_the_rate(runs: Path) -> None:
    """At --live-rate 20 a client gets at most 20 frames a second of the run, far fewer than
    the steps flown: the rest are skipped."""
    args = ["baseline", "constant-gains", SMOKE, "--episodes", "32", "env.t_max=800"]
    child = serve([*args, "--live", "127.0.0.1:0", "--live-wait", "--live-rate", "20"], runs)
    with viewer(child.url) as client:
        client.advertised({SCENE_TOPIC})
        start = time.monotonic()
        client.subscribe([SCENE_TOPIC])
        got = client.messages()
        seconds = time.monotonic() - start
    child.wait()
    steps = len(read_episode(only_run(runs) / "episodes" / "seed_010000.mcap").step)
    assert 1 <= len(got) <= 20 * seconds + 1, (len(got), seconds)
    assert len(got) < steps / 2


@pytest.mark.e2e
def test_a_client_that_leaves_mid_episode_loses_no_run(runs: Path) -> None:
    """A viewer that drops its connection at the first frame: the run ends done, no trace."""
    args = ["baseline", "constant-gains", SMOKE, "--episodes", "16", "env.t_max=800"]
    child = serve([*args, "--live", "127.0.0.1:0", "--live-wait", "--live-rate", "1000"], runs)
    with viewer(child.url) as client:
        client.advertised({SCENE_TOPIC})
        client.subscribe([SCENE_TOPIC])
        (first,) = client.messages(count=1)
        client.ws.socket.shutdown(socket.SHUT_RDWR)  # gone, without a closing handshake
    out = child.wait()
    run = only_run(runs)
    assert run_json(run)["status"] == "done" and (run / "metrics.json").is_file()
    assert first.log_time == 0  # it left at step 0 of an episode of hundreds of steps
    assert len(read_episode(run / "episodes" / "seed_010000.mcap").step) > 100
    assert "Traceback" not in out
    about_it = [line for line in out.splitlines() if "from client" in line]
    assert all(line.startswith("warning: live view: ") for line in about_it), about_it


def test_nobody_watching_changes_no_number(cli: Any, runs: Path) -> None:
    """``--live`` with no client: the same results, episode by episode, as without it."""
    args = ["baseline", "constant-gains", SMOKE, "--json", "--episodes", "3"]
    plain = cli(*args)
    live = cli(*args, "--live", "127.0.0.1:0", "--live-rate", "1000")
    assert plain.code == live.code == 0, live.err
    assert "live view: ws://127.0.0.1:" in live.err
    assert json.loads(plain.out)["metrics"] == json.loads(live.out)["metrics"]
    rows = [json.loads(Path(p, "metrics.json").read_text())["episodes"] for p in runs.iterdir()]
    assert len(rows) == 2 and rows[0] == rows[1]


def test_bad_live_options_are_one_line_before_any_work(cli: Any, runs: Path) -> None:
    """A malformed address, a port out of range, a bad host, a port in use, a flock outside
    the batch and a companion option without --live: each one line, exit 2, no run folder,
    for every command that takes --live."""
    taken = socket.socket()
    taken.bind(("127.0.0.1", 0))
    taken.listen()
    port = taken.getsockname()[1]
    try:
        commands = [["baseline", "constant-gains", SMOKE], ["train", SMOKE], ["eval"]]
        cases: list[tuple[list[str], str]] = []
        for command in commands:
            cases += [
                ([*command, "--live", "80a"], "the port must be a number"),
                ([*command, "--live", "::1:80"], "IPv6 host goes in brackets"),
                ([*command, "--live", "70000"], "port 70000 is out of range 0–65535"),
                ([*command, "--live", "256.0.0.1:0"], "256.0.0.1 is not an IPv4 address"),
                ([*command, "--live", "no_such:0"], "'no_such' is not a host name"),
                ([*command, "--live", "nowhere.invalid:0"], "unknown host 'nowhere.invalid'"),
                ([*command, "--live", f"127.0.0.1:{port}"], f"port {port} is in use"),
                ([*command, "--live", "0", "--live-rate", "0"], "--live-rate 0: must be"),
                ([*command, "--live-flock", "1"], "--live-flock serves the live view"),
            ]
        cases += [
            (
                ["baseline", "constant-gains", SMOKE, "--live", "0", "--live-flock", "2"],
                "--live-flock 2: eval.episodes=2 has flocks 0–1",
            ),
            (
                ["train", SMOKE, "--untuned", "--live", "0", "--live-flock", "1"],
                "--live-flock 1: train.eval_episodes=1 has flocks 0–0",
            ),
            (["train", SMOKE, "--live-rollouts"], "--live-rollouts serves the live view"),
        ]
        assert not_one_line_errors(cli, cases) == []
    finally:
        taken.close()
    assert list(runs.iterdir()) == []


@pytest.fixture(scope="module")
def live_training(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Message]]:
    """A smoke training run watched live with its rollouts, and what the client received."""
    root = tmp_path_factory.mktemp("live-train")
    args = ["train", SMOKE, "--untuned", "--live", "127.0.0.1:0", "--live-wait"]
    child = serve([*args, "--live-rollouts", "--live-rate", "1000"], root)
    with viewer(child.url) as client:
        client.advertised({SCENE_TOPIC, *DATA_TOPICS})
        client.subscribe([*DATA_TOPICS, SCENE_TOPIC])
        got = client.messages()
    child.wait()
    return only_run(root, "train"), got


@pytest.mark.e2e
def test_training_shows_its_evaluations_and_rollouts(
    live_training: tuple[Path, list[Message]],
) -> None:
    """Rollouts (no step metrics) and evaluations (measured) on one timeline that only grows."""
    run, got = live_training
    assert run_json(run)["status"] == "done"
    scene = [m.log_time for m in got if m.topic == SCENE_TOPIC]
    assert scene == sorted(set(scene)) and len(scene) > 10
    metrics = [json.loads(m.data) for m in got if m.topic == "/flock/metrics"]
    assert any(set(m) == {"step"} for m in metrics)  # a rollout's frame
    assert any(len(m) > 1 for m in metrics)  # an evaluation's


def test_nobody_watching_a_policy_changes_no_number(
    live_training: tuple[Path, list[Message]], cli: Any, tmp_path: Path
) -> None:
    """``flockctl eval RUN --live`` with no client: the numbers of ``flockctl eval RUN``."""
    run = Path(shutil.copytree(live_training[0], tmp_path / "run"))
    plain = cli("eval", str(run), "--untuned", "--json")
    live = cli("eval", str(run), "--untuned", "--json", "--live", "127.0.0.1:0")
    assert plain.code == live.code == 0, live.err
    assert "live view: ws://127.0.0.1:" in live.err
    for key in ("metrics", "reference", "other"):
        assert json.loads(plain.out)[key] == json.loads(live.out)[key]


@pytest.mark.e2e
def test_eval_shows_the_policy_as_its_episode_file(
    live_training: tuple[Path, list[Message]], watched: Any
) -> None:
    """``flockctl eval RUN --live``: the policy's episode, step by step, as its file has it."""
    run, _ = live_training
    got, client, _ = watched(["eval", str(run), "--untuned", "--live-rate", "1000"])
    (folder,) = (f for f in (run / "evals").iterdir() if (f / "metrics.json").is_file())
    episode = folder / "episodes" / "seed_010000.mcap"
    same_channels(client.channels, episode)
    recorded = by_time(episode)
    data = [m for m in got if m.topic in DATA_TOPICS]
    assert data and all(m.data == recorded[m.topic, m.log_time] for m in data)
