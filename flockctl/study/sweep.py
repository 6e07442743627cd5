"""``flockctl sweep`` as a library call: check everything, connect, write the study, run it.

Nothing is written until every check has passed: the grid composes and every trial's config
is valid (``plan.create``), overrides given to a resume compose with every trial's saved
config, and the engine has started (a Ray cluster answered within ``engines.CONNECT_TIMEOUT``).
The study's lock (``runs.locked``) is held while it runs, so a second sweep of the same
study is refused with the holder named.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Sequence
from pathlib import Path

from flockctl.runs import Run, locked
from flockctl.study import engines, plan
from flockctl.study.plan import MAX_TRIALS, RunError, Study


def sweep(
    conf: str | None,
    overrides: Sequence[str] = (),
    *,
    engine: str = "local",
    jobs: int | None = None,
    address: str | None = None,
    resume: Path | None = None,
    cells: Sequence[str] = (),
    max_trials: int = MAX_TRIALS,
    on_start: Callable[[Study, int], None] | None = None,
    on_update: engines.Update | None = None,
) -> Study:
    """Create the study of ``conf`` + ``overrides`` (or continue ``resume``, ``overrides``
    applying to the trials that run again, only those of ``cells`` when named) and run it;
    returns the study as it ended.

    ``on_start(study, jobs)`` is called once the study is written and locked.
    """
    if resume is not None:
        if conf is not None:
            raise RunError(f"--resume continues the study it names; drop CONF ({conf})")
        study = Study.load(resume)
        names = [c.name for c in study.cells]
        for name in cells:
            if name not in names:
                raise RunError(
                    f"--cell {name!r}: {study.path.name} has no such cell; it has "
                    + ", ".join(names)
                )
        study.focus = frozenset(cells) if cells else None
        if overrides:  # a typo fails now, even when nothing will re-run
            for trial in study.focused():
                Run.open(study.path / trial.run).config(overrides)
    elif cells:
        raise RunError("--cell chooses what a resume re-runs; give it with --resume")
    runner = engines.make_engine(engine, jobs, address)
    with contextlib.ExitStack() as stack:
        stack.callback(runner.shutdown)  # also when the study cannot be made; twice is harmless
        if resume is None:
            study = plan.create(conf, overrides, engine=engine, max_trials=max_trials)
        stack.enter_context(locked(study.path, "study"))
        if on_start is not None:
            on_start(study, getattr(runner, "jobs", jobs or 1))
        later = list(overrides) if resume is not None else []
        return engines.run(study, runner, on_update=on_update, overrides=later)
    raise AssertionError("unreachable")  # pragma: no cover (mypy: ExitStack may swallow)
