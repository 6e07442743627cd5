"""The state of a run, a tune or a study's trial: one enum, written to and read from JSON."""

from __future__ import annotations

from enum import StrEnum


class Status(StrEnum):
    """A run's state, as ``run.json`` (and a study's ``study.json``) records it."""

    PENDING = "pending"
    """Made, not started (a trial or tune of a study before a worker takes it)."""
    RUNNING = "running"
    DONE = "done"
    FAILED = "failed"
    INTERRUPTED = "interrupted"
    """Stopped on request (Ctrl-C, SIGTERM) after saving what it had."""
    STALE = "stale"
    """Never written: read off a ``running`` run whose process is gone."""

    @property
    def unfinished(self) -> bool:
        """Started but not done: running, stopped or dead."""
        return self not in (Status.PENDING, Status.DONE)
