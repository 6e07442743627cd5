"""Run a study's tasks on worker processes of this machine, or as Ray tasks on a cluster.

``run(study, engine)`` submits every tune whose run is not done, then each cell's trials as
soon as its tune is done; it records each outcome in ``study.json`` as it arrives (and the
``running`` state workers write in their run folders), and calls ``on_update(study)`` for a
live display. Engines:

- ``LocalEngine(jobs)``: ``jobs`` spawned worker processes (default: the number of cores),
  each task with one torch and one numba thread.
- ``RayEngine(jobs, address)``: Ray core tasks of one CPU each, on the cluster at
  ``address`` (``auto``, ``ray://host:port``) or on a Ray started for the study (``jobs``
  CPUs) when no address is given. Every node must see the study folder at the same path
  (a shared filesystem), since tasks read and write their run folders. A task whose node
  (or worker process) dies is retried by Ray on another node, up to ``RAY_RETRIES`` times:
  the new attempt finds the run ``stale`` (its lock died with its holder) and resumes it
  from its newest checkpoint, and the study records that in the item's ``notes``.

Costliest first (``cost``: the drone-steps of a trial's budget, the longest-processing-time
rule): the tunes in the order of their cells' total cost, and among the trials whose tune
is done the costliest, so on k workers the long trials do not start last and leave the
others idle; an engine runs them in the order given as workers free up.

Ctrl-C (SIGINT or SIGTERM to the sweep) starts no new task and is passed on to every
running one — each trial saves a checkpoint and ends ``interrupted`` within seconds — and
then raises ``runs.Interrupted``; a second Ctrl-C while they checkpoint kills them at once
(each loses what it did since its last checkpoint; its run shows ``stale``). A sweep
killed outright loses what its running trials did since their last checkpoint: a local
worker is stopped by the kernel when its parent dies (and checkpoints on the way), a Ray
task dies with the driver that started it.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import re
import shlex
import signal
import socket
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import Any, Protocol

from flockctl.errors import UserError
from flockctl.runs import Interrupted, Status
from flockctl.study.plan import Cell, Study, Trial
from flockctl.study.worker import Outcome, Task, execute, execute_retried, init_local_worker

INTERRUPT_GRACE = 300.0
"""Seconds to wait for running tasks to checkpoint after Ctrl-C [s]."""
KILL_GRACE = 10.0
"""Seconds to wait for the outcomes of killed tasks after a second Ctrl-C [s]."""
RAY_RETRIES = 3
"""Times Ray runs a task again after its node or worker died (a task's own errors are
outcomes, never retried)."""
CONNECT_TIMEOUT = 10.0
"""Seconds a Ray cluster's address has to answer before the sweep gives up [s]."""
_ADDRESS = re.compile(r"^(ray://)?(?P<host>[A-Za-z0-9_.\-]+|\[[0-9A-Fa-f:]+\]):(?P<port>\d{1,5})$")


class EngineError(UserError):
    """An engine cannot start (Ray missing, a cluster not reachable)."""


class Engine(Protocol):
    """Somewhere to run tasks."""

    name: str

    def submit(self, task: Task) -> Future[Outcome]:
        """Start ``task``; its outcome arrives in the future."""

    def interrupt(self) -> None:
        """Start no queued task; ask every running one to stop cleanly (checkpoint,
        ``interrupted``)."""

    def kill(self) -> None:
        """Stop every running task at once."""

    def shutdown(self) -> None:
        """Release the workers."""


class LocalEngine:
    """Worker processes of this machine (spawned: no state copied from the sweep)."""

    name = "local"

    def __init__(self, jobs: int | None = None) -> None:
        self.jobs = jobs or os.cpu_count() or 1
        ctx = multiprocessing.get_context("spawn")
        # Set on Ctrl-C: a task that a worker takes from the queue after it ends at once, not
        # started. (Cancelling the queued futures instead crashes the executor's manager
        # thread when a worker is then killed: CPython sets an exception on a cancelled one.)
        self._stop = ctx.Event()
        self._killed = self._closed = False
        self._pool = ProcessPoolExecutor(
            self.jobs, mp_context=ctx, initializer=init_local_worker, initargs=(self._stop,)
        )

    def submit(self, task: Task) -> Future[Outcome]:
        """Queue ``task`` for the next free worker."""
        return self._pool.submit(execute, task)

    def interrupt(self) -> None:
        """Start no queued task, and SIGINT every worker: a terminal's Ctrl-C reaches them
        already, a signal sent to the sweep's pid alone does not."""
        self._stop.set()
        self._signal(signal.SIGINT)

    def kill(self) -> None:
        """SIGKILL every worker, and reap it (until then its run would still read
        ``running``: a zombie's pid exists)."""
        self._killed = True
        procs = list(getattr(self._pool, "_processes", {}).values())
        self._signal(signal.SIGKILL)
        for proc in procs:
            proc.join(timeout=5.0)

    def _signal(self, signum: int) -> None:
        for proc in list(getattr(self._pool, "_processes", {}).values()):
            with contextlib.suppress(ProcessLookupError):
                os.kill(proc.pid, signum)

    def shutdown(self) -> None:
        """Stop the workers, dropping tasks that have not started (without waiting for a
        pool whose workers were killed: its queues may be left locked). Once."""
        if not self._closed:
            self._closed = True
            self._pool.shutdown(wait=not self._killed, cancel_futures=True)


class RayEngine:
    """Ray core tasks, one CPU each."""

    name = "ray"

    def __init__(self, jobs: int | None = None, address: str | None = None) -> None:
        try:
            import ray
        except ImportError:
            raise EngineError(
                "--engine ray needs Ray: pip install -e '.[ray]' (the dev extra has it)"
            ) from None
        if address:
            reachable(address)
        self._ray = ray
        self._started = not ray.is_initialized()
        try:
            if address:
                ray.init(address=address, log_to_driver=False)
            elif self._started:
                ray.init(
                    num_cpus=jobs or os.cpu_count() or 1,
                    include_dashboard=False,
                    log_to_driver=False,
                )
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise EngineError(f"cannot reach the Ray cluster at {address}: {exc}") from None
        self._remote = ray.remote(num_cpus=1, max_retries=RAY_RETRIES)(execute_retried)
        self._refs: list[Any] = []

    def submit(self, task: Task) -> Future[Outcome]:
        """Submit ``task`` to the cluster."""
        ref = self._remote.remote(task)
        self._refs.append(ref)
        future: Future[Outcome] = ref.future()
        return future

    def interrupt(self) -> None:
        """``ray.cancel`` every task: Ray raises KeyboardInterrupt in a running one (our
        handler then checkpoints), and drops one not started yet."""
        for ref in self._refs:
            self._ray.cancel(ref, force=False)

    def kill(self) -> None:
        """``ray.cancel(force=True)``: the workers of running tasks are killed."""
        for ref in self._refs:
            with contextlib.suppress(Exception):  # a task that already ended
                self._ray.cancel(ref, force=True)

    def shutdown(self) -> None:
        """Disconnect; stop the Ray this engine started."""
        if self._started:
            self._ray.shutdown()


def reachable(address: str, timeout: float = CONNECT_TIMEOUT) -> None:
    """Check that a Ray ``address`` is well formed and that its port answers within
    ``timeout`` (Ray itself retries an unreachable address for minutes); ``auto`` is left to
    Ray, which fails at once when no cluster runs here."""
    if address == "auto":
        return
    m = _ADDRESS.match(address)
    if m is None or not 0 < int(m["port"]) < 65536:
        raise EngineError(
            f"--address {address!r} is not a Ray address: auto, host:port or ray://host:port"
        )
    try:
        with socket.create_connection((m["host"].strip("[]"), int(m["port"])), timeout=timeout):
            pass
    except OSError as exc:
        raise EngineError(
            f"cannot reach the Ray cluster at {address}: {exc.strerror or exc} "
            f"(waited up to {timeout:g} s)"
        ) from None


def make_engine(name: str, jobs: int | None = None, address: str | None = None) -> Engine:
    """The engine called ``name`` (``local`` or ``ray``)."""
    if name == "ray":
        return RayEngine(jobs, address)
    if address:
        raise EngineError("--address needs --engine ray")
    return LocalEngine(jobs)


Update = Callable[[Study], None]


def run(
    study: Study,
    engine: Engine,
    on_update: Update | None = None,
    overrides: Sequence[str] = (),
) -> Study:
    """Run every task of ``study`` that is not done; returns the study as it ended.

    ``overrides`` change the config of every trial that runs (again), as ``train --resume``
    does (a larger ``train.total_timesteps``, say). A study with a ``focus`` runs only those
    cells' tunes and trials. Raises ``runs.Interrupted`` after Ctrl-C once
    the running tasks have stopped.
    """
    study.refresh()
    pending: dict[Future[Outcome], Cell | Trial] = {}
    submitted: set[str] = set()
    costs = {t.run: cost(study, t) for t in study.trials}
    by_cost = sorted(study.trials, key=lambda t: -costs[t.run])  # stable: grid order else
    cell_cost = {
        c.name: sum(costs[t.run] for t in study.trials if t.cell == c.name) for c in study.cells
    }
    cells = sorted(study.cells, key=lambda c: -cell_cost[c.name])

    def submit_ready() -> None:
        for cell in cells:
            due = cell.status != Status.DONE and cell.tune not in submitted
            if study.in_focus(cell.name) and due:
                submitted.add(cell.tune)
                cell.status = Status.PENDING
                pending[engine.submit(Task("tune", study.path / cell.tune))] = cell
        for trial in by_cost:
            cell = study.cell(trial.cell)
            if not study.in_focus(cell.name):
                continue
            if trial.status == Status.DONE or trial.run in submitted or cell.status != Status.DONE:
                if cell.status == Status.FAILED and trial.status != Status.DONE:
                    trial.status = Status.FAILED
                    trial.error = f"its cell's tune failed: {cell.error}"
                continue
            submitted.add(trial.run)
            task = Task("train", study.path / trial.run, study.path / cell.tune, tuple(overrides))
            trial.status, trial.error = Status.PENDING, None
            pending[engine.submit(task)] = trial

    def record(futures: set[Future[Outcome]]) -> None:
        for fut in futures:
            item = pending.pop(fut)
            try:
                out = fut.result()
            except Exception as exc:  # the worker itself died (not the task), retries spent
                out = Outcome(Status.FAILED, None, f"worker lost: {exc}")
            item.status, item.seconds, item.error = out.status, out.seconds, out.error
            if out.note:
                item.notes.append(out.note)

    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    stopping = False
    presses = 0

    def on_signal(signum: int, frame: object) -> None:
        # The first Ctrl-C stops the loop below; a second kills the running tasks from here,
        # wherever the stopping has got to (an exception raised mid-way could cut it short).
        nonlocal presses
        presses += 1
        if presses == 1:
            raise KeyboardInterrupt
        engine.kill()

    for s in old:
        signal.signal(s, on_signal)
    try:
        submit_ready()
        study.save()
        while pending:
            done, _ = wait(list(pending), timeout=1.0, return_when=FIRST_COMPLETED)
            record(done)
            _mark_running(study, pending.values())
            submit_ready()
            study.save()
            if on_update is not None:
                on_update(study)
    except KeyboardInterrupt:
        stopping = True
        engine.interrupt()
        # The running tasks checkpoint; a second Ctrl-C kills them (``on_signal``).
        end = time.monotonic() + INTERRUPT_GRACE
        finished: set[Future[Outcome]] = set()
        while len(finished) < len(pending) and time.monotonic() < end:
            finished, _ = wait(list(pending), timeout=1.0)
            if presses > 1:
                finished, _ = wait(list(pending), timeout=KILL_GRACE)
                break
        record(finished)
        study.refresh()  # what each run folder says: a task that never started is pending
        study.save()
    finally:
        try:
            engine.shutdown()  # still under on_signal: a Ctrl-C while stopping kills
        finally:
            for s, handler in old.items():
                signal.signal(s, handler)
    if stopping:
        again = "".join(f" --cell {shlex.quote(c)}" for c in sorted(study.focus or ()))
        raise Interrupted(
            f"sweep interrupted; running trials saved a checkpoint. Continue with: "
            f"flockctl sweep --resume {study.path}{again}"
        )
    return study


def cost(study: Study, trial: Trial) -> float:
    """What a trial costs, for the order of submission: the drone-steps of its budget (a
    timestep is one drone's step under shared control, a step of all N drones under central
    control, which costs about N times as much; 0 if its config is unreadable)."""
    import yaml

    try:
        cfg = yaml.safe_load((study.path / trial.run / "config.yaml").read_text())
        steps = float(cfg["train"]["total_timesteps"])
        env = cfg["env"]
        return steps if env["control"] == "shared" else steps * float(env["n_drones"])
    except (OSError, yaml.YAMLError, KeyError, TypeError, ValueError):
        return 0.0


def _mark_running(study: Study, items: Any) -> None:
    """Show as ``running`` the submitted items whose run folders a worker has claimed."""
    from flockctl.runs import Run

    for item in items:
        folder = item.tune if isinstance(item, Cell) else item.run
        now = Run.open(study.path / folder).status
        if now == Status.RUNNING:
            item.status = Status.RUNNING


def eta(study: Study, jobs: int) -> float | None:
    """Seconds until the trials still to run are done, from the mean of those done."""
    trials = study.focused()
    took = [t.seconds for t in trials if t.status == Status.DONE and t.seconds]
    left = sum(t.status != Status.DONE for t in trials)
    if not took:
        return None
    return left * (sum(took) / len(took)) / max(jobs, 1)
