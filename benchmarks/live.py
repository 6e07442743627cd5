"""What the live view (``--live``, flockctl.io.live) costs an evaluation: wall time without it,
with it and no client, and with one client subscribed to every channel.

For each case the constant ``baseline.gains`` are flown through ``evaluate`` (no MCAP
recording, so the view's cost is not hidden in the writer's) under three conditions, taken in
turn ``--repeats`` times (so a change in the machine's load falls on all three alike), and
the median wall time is printed with its change over the plain run:

- ``off``: no observer (what a run without ``--live`` does);
- ``no client``: a ``LiveView`` on a free port, its observer on flock 0, nobody connected;
- ``one client``: the same, with a Foxglove WebSocket client in a child process subscribed
  to every channel (``/scene`` or ``/flock/points``, and the ``/flock/*`` frames), reading
  every message and decoding none, as a viewer on this machine would.

    python benchmarks/live.py                       # N = 9 × 64 and × 1,024, a swarm of 1,000
    python benchmarks/live.py --repeats 5 --rate 60

The client's column also gives the frames it got a second and the MB a second. Say whether
the machine was busy: the simulator's kernels use every core.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from typing import Any

CASES = {
    "N = 9, 64 episodes": ["eval.episodes=64"],
    "N = 9, 1,024 episodes": ["eval.episodes=1024"],
    "swarm N = 1,000, 2 episodes": ["env=swarm", "env.n_drones=1000", "eval.episodes=2"],
}


def client(url: str) -> None:
    """Subscribe to every channel advertised at ``url``, read until the server closes, print
    the messages per topic and the bytes received as JSON (run in a child process:
    ``--client URL``)."""
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    topics: dict[int, str] = {}  # subscription id (= channel id) → topic
    counts: dict[str, int] = {}
    size = 0
    with connect(url, subprotocols=["foxglove.sdk.v1"], max_size=None) as ws:
        while True:
            try:
                raw = ws.recv()
            except ConnectionClosed:
                break
            if isinstance(raw, bytes):  # messageData: u8 opcode, u32 subscription, u64 time
                topic = topics[int.from_bytes(raw[1:5], "little")]
                counts[topic] = counts.get(topic, 0) + 1
                size += len(raw)
                continue
            op = json.loads(raw)
            if op["op"] == "advertise":
                new = {c["id"]: c["topic"] for c in op["channels"] if c["id"] not in topics}
                subs = [{"id": c, "channelId": c} for c in new]
                ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                topics |= new
    print(json.dumps({"counts": counts, "bytes": size}))


def timed(cfg: Any, view: Any) -> float:
    """Wall time [s] of one evaluation of ``baseline.gains`` on the eval seeds, flock 0 shown
    in ``view`` (None: no observer)."""
    from flockctl.measure.evaluation import constant, eval_seeds, evaluate

    watch = view.watch(cfg) if view is not None else None
    start = time.perf_counter()
    evaluate(cfg, constant(cfg.baseline.gains), eval_seeds(cfg), observer=watch)
    return time.perf_counter() - start


def case(overrides: list[str], repeats: int, rate: float) -> dict[str, Any]:
    """The three conditions of one config: medians [s], and the client's traffic."""
    from flockctl.config import load_config
    from flockctl.io.live import LiveView
    from flockctl.io.schemas import POINTS_TOPIC, SCENE_TOPIC

    cfg = load_config(None, overrides)
    timed(cfg, None)  # compiled, caches warm
    times: dict[str, list[float]] = {"off": [], "no client": [], "one client": []}
    with LiveView("127.0.0.1:0", rate=rate) as alone, LiveView("127.0.0.1:0", rate=rate) as seen:
        alone.ready(cfg)
        seen.ready(cfg)
        child = subprocess.Popen(
            [sys.executable, __file__, "--client", seen.url], stdout=subprocess.PIPE, text=True
        )
        while not all(c.has_sinks() for c in seen.channels.values()):
            time.sleep(0.05)
        for _ in range(repeats):
            for name, view in (("off", None), ("no client", alone), ("one client", seen)):
                times[name].append(timed(cfg, view))
    out, _ = child.communicate(timeout=60)
    traffic = json.loads(out)
    row: dict[str, Any] = {name: statistics.median(t) for name, t in times.items()}
    frames = traffic["counts"].get(SCENE_TOPIC, 0) + traffic["counts"].get(POINTS_TOPIC, 0)
    watched = sum(times["one client"])
    row["frames/s"] = frames / watched
    row["MB/s"] = traffic["bytes"] / 1e6 / watched
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--rate", type=float, default=30.0, help="--live-rate [Hz]")
    parser.add_argument("--client", metavar="URL", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.client:
        client(args.client)
        return
    from flockctl.runs import git_commit

    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    print(
        f"{time.strftime('%Y-%m-%d')}, commit {git_commit()}, {os.cpu_count()} cores, "
        f"load average {load}; medians of {args.repeats}, --live-rate {args.rate:g}"
    )
    print()
    print("| case | no --live | --live, no client | --live, one client | client gets |")
    print("|---|---|---|---|---|")
    for name, overrides in CASES.items():
        row = case(overrides, args.repeats, args.rate)
        base = row["off"]

        def cell(key: str, row: dict[str, Any] = row, base: float = base) -> str:
            return f"{row[key]:.2f} s ({100 * (row[key] / base - 1):+.1f} %)"

        print(
            f"| {name} | {base:.2f} s | {cell('no client')} | {cell('one client')} "
            f"| {row['frames/s']:.0f} frames/s, {row['MB/s']:.2f} MB/s |"
        )


if __name__ == "__main__":
    main()
