"""What a worker process does with one task of a study: a tune, or a training trial.

Tasks are plain dicts of paths (``{"kind": "train", "run": …, "against": …}``), so the same
function runs in a local worker process and as a Ray task; everything else a task needs is
in its run folder, written when the study was created. A worker runs with one thread for
torch and numba, so a machine's cores are shared out by the number of workers.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import time
import traceback
from pathlib import Path
from types import FrameType
from typing import Any

Task = dict[str, Any]
"""``kind`` (``tune`` or ``train``), ``run`` (folder), for a trial ``against`` (its cell's
tune run folder) and ``overrides`` (applied to a trial that runs again)."""
Outcome = dict[str, Any]
"""``status`` (done, failed, interrupted), ``seconds``, ``error``."""

_PR_SET_PDEATHSIG = 1
_parent: int | None = None
"""The sweep's pid, in a local worker (None in a Ray task)."""


def init_local_worker() -> None:
    """Initialiser of a local worker process: one thread, die with the sweep, and ignore
    Ctrl-C while idle (a task installs its own handlers; an idle worker killed by the
    terminal's Ctrl-C would break the pool the sweep is still waiting on)."""
    global _parent
    _parent = os.getppid()
    # One numba thread is set per task (``set_num_threads``), never by NUMBA_NUM_THREADS: numba
    # is imported by now, and a changed variable makes its next compile raise.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if sys.platform.startswith("linux"):
        # A sweep killed with SIGKILL cannot stop its workers; the kernel sends them SIGTERM,
        # which a training trial turns into a checkpoint and an `interrupted` run.
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)


def _raise_interrupt(signum: int, frame: FrameType | None) -> None:
    raise KeyboardInterrupt


def execute(task: Task) -> Outcome:
    """Run ``task`` here; never raises: the outcome says how it ended."""
    import numba

    from flockctl.errors import UserError
    from flockctl.runs import Interrupted

    numba.set_num_threads(1)
    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    for s in old:  # SIGINT/SIGTERM end a tune too (training installs its own for a checkpoint)
        signal.signal(s, _raise_interrupt)
    t0 = time.monotonic()
    try:
        _run(task)
        return {"status": "done", "seconds": time.monotonic() - t0, "error": None}
    except (Interrupted, KeyboardInterrupt):
        return {"status": "interrupted", "seconds": time.monotonic() - t0, "error": None}
    except UserError as exc:
        return {"status": "failed", "seconds": time.monotonic() - t0, "error": str(exc)}
    except Exception as exc:  # a bug in a trial must not take the sweep down
        last = traceback.extract_tb(exc.__traceback__)[-1]
        where = f" ({Path(last.filename).name}:{last.lineno})"
        return {"status": "failed", "seconds": time.monotonic() - t0,
                "error": f"{type(exc).__name__}: {exc}{where}"}  # fmt: skip
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)
        if _parent is not None and os.getppid() != _parent:
            os._exit(0)  # the sweep died: nobody takes the outcome, and the pool would hang


def _run(task: Task) -> None:
    from flockctl.baseline import tune_run
    from flockctl.learn import training
    from flockctl.learn.agents import checkpoints
    from flockctl.runs import run_config, write_config

    run = Path(task["run"])
    if task["kind"] == "tune":
        tune_run(run_config(run), run)
        return
    against = Path(task["against"]) if task.get("against") else None
    overrides = list(task.get("overrides", ()))
    if checkpoints(run / "checkpoints"):
        training.resume(run, overrides, against=against)
    else:  # never got to a checkpoint: start again from 0, any rows written set aside
        cfg = run_config(run, overrides)
        write_config(run, cfg)
        training.trim_curves(run, 0)
        training.start(cfg, run, against=against)
