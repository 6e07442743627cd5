"""SIGINT and SIGTERM in long commands: recorded, and acted on between compiled steps.

A signal that lands inside a numba kernel cannot unwind it: Python's ``KeyboardInterrupt``
then surfaces as a ``SystemError`` from the dispatcher, a traceback. So the long loops
record a signal and act on it at their next boundary: training at its next step (``soft``),
a tune after its round, an evaluation after its step (``between_steps``), where a Python
``KeyboardInterrupt`` (exit 130, the run ``interrupted``) is clean.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from types import FrameType
from typing import Any

_active: list[StopRequest] = []
"""The StopRequests installed now, innermost last."""


class StopRequest:
    """SIGINT and SIGTERM while training, as a request to stop cleanly.

    Inside ``soft()`` (the learning loop, which checks ``requested`` every step through
    ``StopOnSignal``) a signal only records itself; anywhere else it raises
    ``KeyboardInterrupt`` at once. Installed for the whole training call, so a Ctrl-C sent to
    a pipeline (``flockctl train … | tail``) ends the run ``interrupted`` wherever it lands.
    Outside the main thread (where Python allows no handlers) it does nothing.
    """

    def __init__(self) -> None:
        self.signum: int | None = None
        self._soft = False
        self._old: dict[int, Any] = {}

    @property
    def requested(self) -> bool:
        """Whether a stop signal arrived."""
        return self.signum is not None

    def __enter__(self) -> StopRequest:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handle)
        _active.append(self)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)
        self._old.clear()
        if self in _active:
            _active.remove(self)

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        self.signum = signum
        if not self._soft:
            raise KeyboardInterrupt

    @contextmanager
    def soft(self) -> Iterator[None]:
        """A block in which a signal is only recorded."""
        self._soft = True
        try:
            yield
        finally:
            self._soft = False


@contextmanager
def between_steps() -> Iterator[Callable[[], None]]:
    """For a loop of compiled steps: a signal is recorded, and the ``check()`` this yields
    raises ``Interrupted`` at the next boundary (exit 130; typer would turn a bare
    ``KeyboardInterrupt`` into a silent exit). Inside another ``StopRequest`` nothing
    is installed and ``check`` does nothing: its owner acts on the signal (training stops at
    its next step, a tune after its round)."""
    if _active or threading.current_thread() is not threading.main_thread():
        yield lambda: None
        return
    with StopRequest() as stop, stop.soft():

        def check() -> None:
            if stop.requested:
                from flockctl.runs import Interrupted  # runs imports the simulator, this module

                raise Interrupted("interrupted")

        yield check
