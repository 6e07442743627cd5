"""What a worker process does with one task of a study: a tune, or a training trial.

A ``Task`` holds only paths (and a resume's overrides), so the same function runs in a
local worker process and as a Ray task; everything else a task needs is in its run folder,
written when the study was created. A worker runs with one thread for
torch and numba, so a machine's cores are shared out by the number of workers.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import sys
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Any, Literal

from flockctl.status import Status


@dataclass(frozen=True)
class Task:
    """One task of a study."""

    kind: Literal["tune", "train"]
    run: Path
    """Its run folder."""
    against: Path | None = None
    """A trial's cell's tune run folder (its final evaluation is paired with those gains)."""
    overrides: tuple[str, ...] = ()
    """Applied to a trial that runs again (``sweep --resume … KEY=VALUE``)."""


@dataclass(frozen=True)
class Outcome:
    """How a task ended: done, failed, interrupted; pending for a task never started."""

    status: Status
    seconds: float | None = None
    error: str | None = None
    note: str | None = None
    """What this attempt found and did, for the study's record (a lost worker's run taken
    over)."""


_PR_SET_PDEATHSIG = 1
_parent: int | None = None
"""The sweep's pid, in a local worker (None in a Ray task)."""
_stop: Any = None
"""The sweep's stop event, in a local worker: set, a task ends before it starts."""


def init_local_worker(stop: Any = None) -> None:
    """Initialiser of a local worker process: one thread, die with the sweep, and ignore
    Ctrl-C while idle (a task installs its own handlers; an idle worker killed by the
    terminal's Ctrl-C would break the pool the sweep is still waiting on)."""
    global _parent, _stop
    _parent = os.getppid()
    _stop = stop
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


TAKE_OVER_WAIT = 120.0
"""How long a Ray task waits for the lock of a run it takes over [s]: on a shared filesystem
a lost node's lock may outlive it by a lease (NFSv4: about 90 s)."""
_POLL = 5.0


def execute_retried(task: Task) -> Outcome:
    """``execute`` as a Ray task runs it, possibly again after its node died: a run another
    host still seems to hold is waited for, up to ``TAKE_OVER_WAIT``."""
    return execute(task, wait=TAKE_OVER_WAIT)


def execute(task: Task, wait: float = 0.0) -> Outcome:
    """Run ``task`` here; never raises: the outcome says how it ended. A run that is already
    done (an earlier attempt finished it, and its outcome was lost with its node) is done;
    one whose lock another process holds is tried again for ``wait`` seconds."""
    if _stop is not None and _stop.is_set():  # taken from the queue after a Ctrl-C
        return Outcome(Status.PENDING)
    import numba

    from flockctl.errors import UserError
    from flockctl.runs import Interrupted, Run, RunError, RunInUse

    with contextlib.suppress(RunError):
        if Run.open(task.run).status == Status.DONE:
            return Outcome(Status.DONE, 0.0, note="finished by an earlier attempt")

    numba.set_num_threads(1)
    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    for s in old:  # SIGINT/SIGTERM end a tune too (training installs its own for a checkpoint)
        signal.signal(s, _raise_interrupt)
    t0 = time.monotonic()
    lost = None
    try:
        while True:
            lost = _lost_worker(task)  # again after a wait: the lock may have been a lost host's
            try:
                resumed = _run(task)
                break
            except RunInUse:
                if time.monotonic() - t0 + _POLL > wait:
                    raise
                time.sleep(_POLL)
        return Outcome(Status.DONE, time.monotonic() - t0, note=_note(task, lost, resumed))
    except (Interrupted, KeyboardInterrupt):
        if _stop is not None:  # a terminal's Ctrl-C may reach this worker before the sweep
            _stop.set()
        return Outcome(Status.INTERRUPTED, time.monotonic() - t0, note=lost)
    except RunInUse as exc:  # another process works on it: running there, not failed here
        return Outcome(Status.RUNNING, time.monotonic() - t0, str(exc))
    except UserError as exc:
        return Outcome(Status.FAILED, time.monotonic() - t0, str(exc), note=lost)
    except Exception as exc:  # a bug in a trial must not take the sweep down
        last = traceback.extract_tb(exc.__traceback__)[-1]
        where = f" ({Path(last.filename).name}:{last.lineno})"
        return Outcome(Status.FAILED, time.monotonic() - t0, f"{type(exc).__name__}: {exc}{where}")
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)
        if _parent is not None and os.getppid() != _parent:
            _record_orphan(task.run)
            os._exit(0)  # the sweep died: nobody takes the outcome, and the pool would hang


def _record_orphan(run: Path) -> None:
    """The sweep died while this task ran: bring ``study.json`` up to date with the run
    folders (under the study's lock, so orphans of one sweep take turns), so that it does
    not say ``running`` until the next command reads the study."""
    from flockctl.runs import locked
    from flockctl.study.plan import Study

    # A study being resumed holds the lock: it records this run itself.
    with contextlib.suppress(Exception), locked(run.parent.parent, "study", wait=10.0):
        study = Study.load(run.parent.parent)
        study.refresh()
        study.save()


def _lost_worker(task: Task) -> str | None:
    """ "its worker (…) was lost" when ``task``'s run was left ``running`` by a worker that is
    gone (a lost Ray node, a killed process: ``stale``), before this attempt takes it over;
    None for a run that was not."""
    from flockctl.runs import Run, RunError

    try:
        run = Run.open(task.run)
    except RunError:
        return None
    if run.status != Status.STALE:
        return None
    return f"its worker (process {run.info.pid} on {run.info.host}) was lost"


def _note(task: Task, lost: str | None, resumed: int | None) -> str | None:
    """The study's record of a taken-over run: what was lost and where this attempt began
    (``resumed``: the checkpoint's timesteps, None from step 0)."""
    if lost is None:
        return None
    if task.kind == "tune":
        return f"{lost}; searched again from the start"
    if resumed is None:
        return f"{lost} before its first checkpoint; trained again from step 0"
    return f"{lost}; resumed from its checkpoint at {resumed:,} timesteps"


def _run(task: Task) -> int | None:
    """Run ``task``; the timesteps a training run resumed from (None: a tune, or from 0)."""
    from flockctl.baselines.tuner import tune_run
    from flockctl.learn import training
    from flockctl.learn.checkpoint import checkpoints
    from flockctl.runs import Run

    if task.kind == "tune":
        tune_run(Run.open(task.run).config(), task.run)
        return None
    if checkpoints(task.run / "checkpoints"):
        return training.resume(task.run, task.overrides, against=task.against).resumed_from
    training.restart(task.run, task.overrides, against=task.against)  # never checkpointed
    return None
