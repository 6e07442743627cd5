"""The task a tune belongs to, and its tune made once and cached (docs/model.md §6).

A *task* is what a tuned law depends on: the world (``env`` but what the law does not see),
the ``scenario``, the ``reward``, and the search's own settings (budget, seeds, tuner). A
constant law sees neither ``env.control`` nor ``env.obs``; a feedback law reads the
observation, so its task includes ``env.obs`` too. ``task_key`` is the one definition: the
tune cache of ``train``/``eval`` without ``--against`` and of the report's other N use it.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from pathlib import Path
from typing import Literal

from flockctl.config import Config, to_yaml
from flockctl.runs import Run, RunError, Status, locked, runs_root, stamp

CACHE = "tunes"
"""Where the cached tunes live under the runs root."""
UNSEEN_BY_CONSTANT_GAINS = ("control", "obs")
"""``env`` keys a constant law neither reads nor changes: its tune holds under any of them."""

Law = Literal["constant", "feedback"]


def task_key(cfg: Config, law: Law = "constant") -> str:
    """A short hash of ``cfg``'s task for a ``law`` tune (see the module docstring)."""
    env = cfg.env.model_dump(mode="json")
    unseen = UNSEEN_BY_CONSTANT_GAINS if law == "constant" else ("control",)
    for key in unseen:
        env.pop(key, None)
    search = cfg.baseline.model_dump(mode="json")
    search.pop("law", None)
    if law == "constant":
        for key in [k for k in search if k.startswith("feedback_")]:
            search.pop(key)
    text = to_yaml(
        {
            "law": law,
            "env": env,
            "scenario": cfg.scenario.model_dump(mode="json"),
            "reward": cfg.reward.model_dump(mode="json"),
            "baseline": search,
        }
    )
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def cache_folder(cfg: Config, law: Law = "constant", root: Path | None = None) -> Path:
    """The folder of ``cfg``'s cached ``law`` tune: ``runs/tunes/<scenario>_n<N>_<law>_<key>``."""
    root = runs_root() / CACHE if root is None else root
    return root / f"{cfg.scenario.name}_n{cfg.env.n_drones}_{law}_{task_key(cfg, law)}"


def cached_tune(
    cfg: Config,
    law: Law = "constant",
    root: Path | None = None,
    on_start: Callable[[Path], None] | None = None,
) -> Path:
    """The finished ``law`` tune of ``cfg``'s task, tuned now if the cache has none (under a
    lock, so two commands of one task tune it once); ``on_start(folder)`` is told before a
    tune starts. An unfinished one is set aside and tuned again."""
    from flockctl.baselines.tuner import tune_run
    from flockctl.preflight import new_run

    folder = cache_folder(cfg, law, root)
    if _finished(folder):
        return folder
    try:
        folder.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        where = folder.parent.parent if root is None else folder.parent
        raise RunError(f"cannot create a folder under {where}: {exc.strerror or exc}") from None
    with locked(folder.parent, "tune cache", wait=3600.0):
        if _finished(folder):  # another command tuned it while this one waited
            return folder
        if folder.exists():
            folder.rename(folder.with_name(f"{folder.name}.unfinished-{stamp()}"))
        tuned = cfg.model_copy(update={"baseline": cfg.baseline.model_copy(update={"law": law})})
        run, _ = new_run("tune", tuned, root=folder.parent, name=folder.name)
        if on_start is not None:
            on_start(run)
        tune_run(tuned, run)
    if not _finished(folder):
        raise RunError(f"the tune in {folder} did not finish")
    return folder


def _finished(folder: Path) -> bool:
    return (folder / "best_gains.json").is_file() and Run.open(folder).status == Status.DONE
