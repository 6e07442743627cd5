"""A live Foxglove view of a run (``--live [HOST:]PORT``): the episode files' channels, served.

``LiveView`` starts foxglove-sdk's WebSocket server, which the Foxglove app opens as a live
connection (Open connection → Foxglove WebSocket → ``ws://HOST:PORT``), in a
``foxglove.Context`` of its own, so nothing else the process might log to Foxglove reaches it.
It carries the channels and schemas of an episode file (``flockctl.io.writer``): ``/scene``
(``foxglove.SceneUpdate``) or, in the swarm layout, ``/flock/points``
(``foxglove.PointCloud``), and the ``/flock/*`` JSON frames, made by the same encoders
(``SceneBuilder``, ``encode_points``, ``frame_payloads``), so the live view and a file
recorded beside it hold the same bytes for a step.

One flock of a batch is shown (``flock``, default 0), so one episode of an evaluation (its
seed ``eval.seed_offset + flock``): ``watch`` gives an evaluation the ``observer`` that
``flockctl.measure.evaluation.evaluate`` calls after its reset and every step, and training
calls the same for a flock of its rollouts, whose episodes follow one another.

Cost. At most ``rate`` frames a second of wall time are sent; the steps in between are
skipped, not queued, so a fast simulator never floods the viewer. Between two frames a step
costs one clock read; at a frame's time, the channels are asked whether a client subscribed
(foxglove-sdk's ``has_sinks``), and nothing is built or encoded for a channel nobody
subscribed to. The drawing is held to about ``BUDGET`` of the wall time (after a frame that
took c seconds the next waits at least c·(1/BUDGET − 1)), and so, on their own, are the
``/flock/*`` frames (JSON, the dearest: 18 ms at 1,000 drones), so they never starve the
drawing. Trails on ``/scene`` join the frames shown. In the swarm layout the ``/flock/*``
frames go at most once every ``eval.record_every`` steps (100), as in the file.

Time. A message's log time is simulation time in ns: inside an episode, two frames lie
``(step − step') · env.dt`` apart. Episodes follow one another on one timeline: an
episode's first frame shown comes one ``env.dt`` after the last frame shown before it (the
first frame ever at 0), across the episodes of an evaluation, successive evaluations and, in
training, the rollouts between them; where a source's own time would go back (rollouts
resumed after an evaluation), it is anchored again after the last frame. So log times only
grow, as Foxglove's live view wants.

A client that disconnects only stops its messages (foxglove-sdk's own log line about it is
shown as a ``warning: live view: …`` line); a failure to publish at all becomes one warning,
and the run goes on without the view.
"""

from __future__ import annotations

import ipaddress
import logging
import math
import re
import sys
import time
import warnings
from collections.abc import Callable, Mapping
from types import TracebackType

import foxglove
from foxglove import Channel, Context, Schema

from flockctl.config import Config
from flockctl.config.derived import recording_layout
from flockctl.errors import UserError
from flockctl.io.codec import dumps, frame_payloads
from flockctl.io.points import encode_points, points_schema
from flockctl.io.scene import SceneBuilder, obstacle_entities, scene_schema
from flockctl.io.schemas import (
    DATA_CHANNELS,
    MESSAGE_ENCODING,
    POINTS_TOPIC,
    SCENE_ENCODING,
    SCENE_TOPIC,
    SCHEMA_ENCODING,
)
from flockctl.sim import FlockSim
from flockctl.trace import StepFrame
from flockctl.types import BoolArray

DEFAULT_HOST = "127.0.0.1"
"""Where ``--live PORT`` listens: this machine only (``0.0.0.0`` opens it to the network)."""
DEFAULT_RATE = 30.0
"""Frames a second of wall time at most [Hz], by default."""
WAIT_POLL = 0.05
"""How often ``wait_for_viewer`` looks for a viewer [s]."""
BUDGET = 0.1
"""The share of wall time the view may spend encoding and sending, about."""

_ADDRESS = re.compile(r"(?:(?P<host>\[[^\]]*\]|[^:\[\]]*):)?(?P<port>[^:\[\]]*)")
_LABEL = r"[A-Za-z0-9](?:[A-Za-z0-9-]*[A-Za-z0-9])?"
_HOST_NAME = re.compile(rf"{_LABEL}(?:\.{_LABEL})*\.?")


class LiveError(UserError):
    """A live view that cannot be served: a bad address, a port in use, a bad setting."""


def parse_address(text: str) -> tuple[str, int]:
    """``[HOST:]PORT`` (an IPv6 host in brackets, ``[::1]:8765``) as (host, port); port 0
    means any free port. ``LiveError`` names what is wrong."""
    what = f"--live {text}"
    found = _ADDRESS.fullmatch(text.strip())
    if found is None:
        v6 = "; an IPv6 host goes in brackets, [::1]:8765" if text.count(":") > 1 else ""
        raise LiveError(f"{what}: not [HOST:]PORT (e.g. 8765, 0.0.0.0:8765){v6}")
    host, port = found["host"], found["port"]
    if not re.fullmatch(r"[0-9]+", port):
        raise LiveError(f"{what}: the port must be a number 0–65535 (0: any free port)")
    number = int(port)
    if number > 65535:
        raise LiveError(f"{what}: port {number} is out of range 0–65535 (0: any free port)")
    if host is None:
        return DEFAULT_HOST, number
    if not host:
        raise LiveError(f"{what}: no host before ':' (PORT alone listens on {DEFAULT_HOST})")
    if host.startswith("["):
        try:
            return str(ipaddress.IPv6Address(host[1:-1])), number
        except ValueError:
            raise LiveError(f"{what}: {host} is not an IPv6 address") from None
    if re.fullmatch(r"[0-9.]+", host):
        try:
            return str(ipaddress.IPv4Address(host)), number
        except ValueError:
            raise LiveError(f"{what}: {host} is not an IPv4 address") from None
    if not _HOST_NAME.fullmatch(host) or len(host) > 253:
        raise LiveError(f"{what}: {host!r} is not a host name or an IPv4 address")
    return host, number


def _bind_problem(text: str, host: str, port: int, exc: Exception) -> str:
    """foxglove-sdk's bind error as one line saying what to do."""
    message = str(exc).removeprefix("FoxgloveError: ").removeprefix("Failed to bind port: ")
    what = f"--live {text}"
    if "in use" in message:
        return f"{what}: port {port} is in use on {host}: choose another, or 0 for any free port"
    if "lookup address" in message:
        return f"{what}: unknown host {host!r}"
    if "assign requested address" in message:
        return f"{what}: {host} is not an address of this machine"
    if "ermission denied" in message:
        return f"{what}: no permission to listen on port {port}: choose one above 1023, or 0"
    return f"{what}: cannot listen there ({message})"


class _SdkWarnings(logging.Handler):
    """foxglove-sdk logs through Python's ``logging`` (loggers ``foxglove.*``): a client
    that drops its connection is an ERROR record there, which logging's last resort prints
    bare. Each is shown as one ``warning: live view: …`` line instead, on the stderr of the
    moment: the run is not at fault, and goes on."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.setFormatter(logging.Formatter("warning: live view: %(message)s"))

    def emit(self, record: logging.LogRecord) -> None:
        try:
            sys.stderr.write(self.format(record) + "\n")
        except Exception:
            self.handleError(record)


_SDK_LOGGER = logging.getLogger("foxglove")


class _Ticks:
    """When the next frame may go: ``1/rate`` s after the last one started, and late enough
    that the last one's cost stays within ``BUDGET`` of the time between them."""

    __slots__ = ("next", "period")

    def __init__(self, rate: float) -> None:
        self.period = 1.0 / rate
        self.next = -math.inf  # monotonic clock [s]

    def spent(self, start: float, end: float) -> None:
        """A frame took ``start`` to ``end``: hold the next one back accordingly."""
        self.next = max(start + self.period, end + (end - start) * (1.0 / BUDGET - 1.0))


class LiveView:
    """A Foxglove WebSocket server showing flock ``flock`` of every batch ``watch`` is given.

    ``address`` is ``[HOST:]PORT`` (``parse_address``); the server is bound here, so a port in
    use is a ``LiveError`` before any work. ``rate`` caps the frames a second [Hz]; with
    ``wait``, the run's first step waits (``wait_for_viewer``) until a client subscribes to
    the flock's drawing (``/scene`` or ``/flock/points``). ``announce(view)`` is called once,
    when the channels are first advertised (``ready``): the moment to say where to connect,
    after every check. Use it as a context manager: the server stops at the end of the block.
    """

    def __init__(
        self,
        address: str,
        *,
        rate: float = DEFAULT_RATE,
        flock: int = 0,
        wait: bool = False,
        name: str = "flockctl",
        announce: Callable[[LiveView], None] | None = None,
    ) -> None:
        if not (math.isfinite(rate) and rate > 0):
            raise LiveError(f"--live-rate {rate:g}: must be a number of frames a second > 0")
        if flock < 0:
            raise LiveError(f"--live-flock {flock}: must be a flock's index, 0 or more")
        host, port = parse_address(address)
        self.flock, self.wait, self.announce = flock, wait, announce
        self.ticks = _Ticks(rate)
        self.frame_ticks = _Ticks(math.inf)  # the /flock/* frames: their budget alone
        self.last_ns: int | None = None
        """Log time of the latest message sent [ns] (None before the first)."""
        self.failed = False
        self._log, self._propagate = _SdkWarnings(), _SDK_LOGGER.propagate
        _SDK_LOGGER.addHandler(self._log)
        _SDK_LOGGER.propagate = False
        self._context = Context()
        try:
            self._server = foxglove.start_server(
                name=name, host=host, port=port, context=self._context
            )
        except RuntimeError as exc:
            self._quiet()
            raise LiveError(_bind_problem(address, host, port, exc)) from None
        except BaseException:
            self._quiet()
            raise
        self.host, self.port = host, self._server.port
        self.channels: dict[str, Channel] = {}
        self._drawing: Channel | None = None
        self._waited = False

    @property
    def url(self) -> str:
        """The address the Foxglove app connects to."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}"

    def check(self, batches: Mapping[str, int]) -> None:
        """Refuse a flock index outside a batch it will be taken from; ``batches`` maps the
        setting that sizes each batch (``eval.episodes``) to its size."""
        for setting, size in batches.items():
            if self.flock >= size:
                raise LiveError(
                    f"--live-flock {self.flock}: {setting}={size} has flocks 0–{size - 1}"
                )

    def ready(self, cfg: Config) -> None:
        """Advertise the channels of ``cfg``'s episode layout (once; ``announce`` the first
        time)."""
        layout, _ = recording_layout(cfg.eval, cfg.env.n_drones)
        first = not self.channels
        for spec in DATA_CHANNELS:
            if spec.topic not in self.channels:
                schema = Schema(
                    name=spec.schema_name, encoding=SCHEMA_ENCODING, data=dumps(spec.schema)
                )
                self._add(spec.topic, schema, MESSAGE_ENCODING)
        if layout == "full" and SCENE_TOPIC not in self.channels:
            self._add(SCENE_TOPIC, scene_schema(), SCENE_ENCODING)
        if layout == "swarm" and POINTS_TOPIC not in self.channels:
            self._add(POINTS_TOPIC, points_schema(), SCENE_ENCODING)
        self._drawing = self.channels[SCENE_TOPIC if layout == "full" else POINTS_TOPIC]
        if first and self.announce is not None:
            self.announce(self)

    def wait_for_viewer(self) -> None:
        """With ``wait``, the first time: return once a client subscribed to the flock's
        drawing (Ctrl-C ends the wait); else at once. Call it outside ``StopRequest.soft``."""
        if not self.wait or self._waited or self._drawing is None:
            return
        while not self._drawing.has_sinks():
            time.sleep(WAIT_POLL)
        self._waited = True

    def _add(self, topic: str, schema: Schema, encoding: str) -> None:
        self.channels[topic] = Channel(
            topic, schema=schema, message_encoding=encoding, context=self._context
        )

    def watch(self, cfg: Config) -> LiveFlock:
        """An observer of one evaluation (or of training's rollouts) of ``cfg``, publishing
        flock ``flock``; ``ready`` first."""
        self.ready(cfg)
        return LiveFlock(self, cfg)

    def fail(self, exc: Exception) -> None:
        """Stop publishing for the rest of the run, with one warning: the run goes on."""
        self.failed = True
        warnings.warn(
            f"live view stopped ({type(exc).__name__}: {exc}); the run goes on", stacklevel=3
        )

    def close(self) -> None:
        """Unadvertise the channels and stop the server (clients are disconnected), the
        server stopped and the SDK's log given back whatever a channel's close raises."""
        try:
            for channel in self.channels.values():
                channel.close()
        finally:
            try:
                self._server.stop()
            finally:
                self._quiet()

    def _quiet(self) -> None:
        """Give foxglove-sdk's log back to ``logging`` as it was."""
        _SDK_LOGGER.removeHandler(self._log)
        if not any(isinstance(h, _SdkWarnings) for h in _SDK_LOGGER.handlers):
            _SDK_LOGGER.propagate = self._propagate

    def __enter__(self) -> LiveView:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


Metrics = Callable[[int], dict[str, float]]
"""Flock b's latest step metrics."""


class LiveFlock:
    """Publishes one flock of a simulator to a ``LiveView``, called after its reset and every
    step (``flockctl.measure.evaluation.Observer``).

    ``live[b]`` says whether flock b took part in the step as a running episode (an evaluation
    goes on stepping flocks that ended); a step count that does not grow starts a new episode
    (training's flocks restart in place), with new trails and the new episode's obstacles.
    """

    def __init__(self, view: LiveView, cfg: Config) -> None:
        self.view = view
        self.b = view.flock
        self.dt = cfg.env.dt
        self.layout, self.every = recording_layout(cfg.eval, cfg.env.n_drones)
        self._t = -1  # the step last seen
        self._start: int | None = None  # log time of the episode's step 0 [ns]
        self._framed = -1  # the step of the episode's last /flock/* frame shown
        self._scene: SceneBuilder | None = None

    def __call__(self, sim: FlockSim, live: BoolArray, metrics: Metrics) -> None:
        b = self.b
        if self._t < 0:  # the first call: after the reset, before any step
            self.view.wait_for_viewer()
        if not live[b]:
            return
        t = int(sim.t[b])
        if t <= self._t:  # a new episode
            self._start, self._framed, self._scene = None, -1, None
        self._t = t
        view = self.view
        now = time.monotonic()
        if view.failed or now < view.ticks.next:
            return
        framing = 0.0
        try:
            framing = self._publish(sim, t, metrics)
        except Exception as exc:  # the view is an extra: a failure here must not end a run
            view.fail(exc)
        view.ticks.spent(now, time.monotonic() - framing)  # the frames keep their own budget

    def _stamp(self, t: int) -> int:
        """Step ``t``'s log time [ns]: simulation time from the episode's start, which lies
        one step after the latest message sent when the episode's own time would not."""
        view, step_ns = self.view, round(t * self.dt * 1e9)
        if self._start is None or (
            view.last_ns is not None and self._start + step_ns <= view.last_ns
        ):
            base = 0 if view.last_ns is None else view.last_ns + round(self.dt * 1e9)
            self._start = base - step_ns
        ns = self._start + step_ns
        view.last_ns = ns
        return ns

    def _publish(self, sim: FlockSim, t: int, metrics: Metrics) -> float:
        """Encode and send step ``t`` on every channel a client subscribed to, if any; the
        seconds spent on its ``/flock/*`` frames."""
        b, channels = self.b, self.view.channels
        wanted = {topic for topic, channel in channels.items() if channel.has_sinks()}
        if not wanted:
            return 0.0
        ns = self._stamp(t)
        spent = 0.0
        frame_due = self._framed < 0 or t - self._framed >= self.every
        frame_due &= time.monotonic() >= self.view.frame_ticks.next
        data = [s.topic for s in DATA_CHANNELS if s.topic in wanted] if frame_due else []
        scene = self.layout == "full" and SCENE_TOPIC in wanted
        if scene or data:
            frame = StepFrame.from_sim(sim, b, metrics(b) if data else {})
            if scene:
                if self._scene is None:
                    rows = sim.obstacles[b, : sim.n_obstacles[b]]
                    self._scene = SceneBuilder(None, obstacle_entities(rows))
                channels[SCENE_TOPIC].log(self._scene.encode(frame, ns), log_time=ns)
            if data:
                self._framed, start = t, time.monotonic()
                payloads = frame_payloads(frame)
                for topic in data:
                    channels[topic].log(dumps(payloads[topic]), log_time=ns)
                end = time.monotonic()
                self.view.frame_ticks.spent(start, end)
                spent = end - start
        if self.layout == "swarm" and POINTS_TOPIC in wanted:
            points = encode_points(sim.positions[b], sim.landed[b], ns)
            channels[POINTS_TOPIC].log(points, log_time=ns)
        return spent
