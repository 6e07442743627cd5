"""Helper of tests/test_io.py: record an episode until killed.

``python mcap_writer_child.py PATH``: writes step frames of a 3-drone flock to ``PATH``,
flushing every 5 steps; after the third flush prints ``ready`` and goes on writing (with
sleeps, so an unfinished chunk is pending) until the test kills it with SIGKILL.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from flockctl.config import Config
from flockctl.io import EpisodeWriter
from flockctl.sim import FlockSim, SimParams
from flockctl.trace import StepFrame


def main(path: str) -> None:
    cfg = Config.model_validate({"env": {"n_drones": 3, "t_max": 100_000}})
    sim = FlockSim(SimParams.from_config(cfg))
    sim.reset([np.random.default_rng(7)])
    gains = np.tile(np.array([5.0, 20.0, 1.0, 0.1, 0.25]), (1, 3, 1))
    with EpisodeWriter(path, {"seed": "7"}) as writer:
        writer.write(StepFrame.from_sim(sim, 0, {"polarisation": 1.0}))
        flushes = 0
        while True:
            sim.step(gains)
            writer.write(StepFrame.from_sim(sim, 0, {"polarisation": 1.0}))
            if int(sim.t[0]) % 5 == 0:
                writer.flush()
                flushes += 1
                if flushes == 3:
                    print("ready", flush=True)
            time.sleep(0.002)


if __name__ == "__main__":
    main(sys.argv[1])
