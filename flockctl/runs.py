"""Run folders: ``runs/<stamp>_<experiment>_<kind>_s<seed>/``, self-describing.

Written before any work starts: ``run.json`` (kind, experiment, seed, command, overrides,
versions, git commit, status) and ``config.yaml`` (the resolved config). The work then adds
``metrics.json``, ``episodes/*.mcap`` and ``plots/``. ``eval``, ``plot`` and ``replay`` need
nothing but the folder. The root is ``runs/`` in the working directory, or ``$FLOCKCTL_RUNS``.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from datetime import datetime
from importlib import metadata
from pathlib import Path
from typing import Any

from flockctl.config import Config, ConfigSource, display_path, load_config, to_yaml
from flockctl.evaluation import EvalResult
from flockctl.metrics import CI_METHOD

RUNS_ENV = "FLOCKCTL_RUNS"
PACKAGES = ("flockctl", "numpy", "numba", "gymnasium", "stable-baselines3", "torch", "mcap",
            "hydra-core", "pydantic")  # fmt: skip


class RunError(ValueError):
    """A run folder is missing or malformed."""


def runs_root() -> Path:
    """Where run folders go: ``$FLOCKCTL_RUNS`` or ``./runs``."""
    return Path(os.environ.get(RUNS_ENV, "runs"))


def versions() -> dict[str, str]:
    """Python and package versions, recorded with every run."""
    out = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def git_commit() -> str:
    """The source tree's commit (with ``+dirty`` when it has changes), or ``unknown``."""
    here = Path(__file__).resolve().parent
    try:
        head = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=here, capture_output=True, text=True, check=True,
        ).stdout.strip()  # fmt: skip
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("+dirty" if dirty else "")


def write_json(path: Path, obj: Any) -> None:
    """Write JSON atomically (temporary file, then rename): a crash leaves the old file."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2, allow_nan=False) + "\n")
    tmp.replace(path)


def read_json(path: Path) -> Any:
    """Read a run's JSON file, or raise ``RunError`` naming it."""
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise RunError(f"{path} not found") from None
    except json.JSONDecodeError as exc:
        raise RunError(f"{path} is not valid JSON ({exc.msg}, line {exc.lineno})") from None


def create_run(
    kind: str,
    cfg: Config,
    source: ConfigSource | None = None,
    argv: Sequence[str] | None = None,
    root: Path | None = None,
) -> Path:
    """Make a new run folder and describe the run in it, before any work starts."""
    root = runs_root() if root is None else root
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    base = f"{stamp}_{cfg.experiment}_{kind}_s{cfg.seed}"
    path = root / base
    k = 1
    while True:
        try:
            path.mkdir(parents=True)
            break
        except FileExistsError:  # never reuse a folder: nothing already written is lost
            k += 1
            path = root / f"{base}-{k}"
    (path / "config.yaml").write_text(to_yaml(cfg))
    info = {
        "kind": kind,
        "label": f"{cfg.experiment}/{kind}",
        "experiment": cfg.experiment,
        "seed": cfg.seed,
        "command": list(sys.argv if argv is None else argv),
        "overrides": list(source.overrides) if source else [],
        "config_file": display_path(source.config_file) if source else None,
        "created": datetime.now().isoformat(timespec="seconds"),
        "status": "running",
        "versions": versions(),
        "git_commit": git_commit(),
    }
    write_json(path / "run.json", info)
    return path


def set_status(run: Path, status: str, **extra: Any) -> None:
    """Update ``run.json``'s status (``running``, ``done``, ``failed``, ``interrupted``)."""
    info = read_json(run / "run.json")
    info.update(status=status, **extra)
    write_json(run / "run.json", info)


def run_info(run: Path) -> dict[str, Any]:
    """The run's ``run.json``, checked to be a run folder."""
    if not run.is_dir():
        raise RunError(f"run folder not found: {run}")
    info = read_json(run / "run.json")
    if not isinstance(info, dict) or "kind" not in info:
        raise RunError(f"{run / 'run.json'} does not describe a run")
    return info


def run_config(run: Path) -> Config:
    """The resolved config the run was made with."""
    return load_config(run / "config.yaml")


def latest_run(root: Path | None = None, kinds: Sequence[str] | None = None) -> Path:
    """The newest run folder (by name, which starts with its time stamp) of the given kinds."""
    root = runs_root() if root is None else root
    runs = sorted(p for p in root.glob("*/run.json")) if root.is_dir() else []
    for info_file in reversed(runs):
        try:
            kind = read_json(info_file).get("kind")
        except RunError:
            continue
        if kinds is None or kind in kinds:
            return info_file.parent
    wanted = f" of kind {', '.join(kinds)}" if kinds else ""
    raise RunError(f"no run{wanted} under {root}/")


def mcap_metadata(run: Path, cfg: Config) -> dict[str, str]:
    """MCAP metadata of the run's episodes: resolved config, run description, versions."""
    info = run_info(run)
    return {
        "config": to_yaml(cfg),
        "experiment": cfg.experiment,
        "kind": str(info["kind"]),
        "run": run.name,
        "versions": json.dumps(info["versions"], sort_keys=True),
        "git_commit": str(info["git_commit"]),
    }


@contextmanager
def running(run: Path) -> Iterator[Path]:
    """Mark the run ``done`` when the block ends, ``interrupted`` on Ctrl-C, else ``failed``."""
    try:
        yield run
    except KeyboardInterrupt:
        set_status(run, "interrupted")
        raise
    except BaseException as exc:
        set_status(run, "failed", error=f"{type(exc).__name__}: {exc}")
        raise
    set_status(run, "done")


def save_metrics(
    run: Path, label: str, result: EvalResult, folder: Path | None = None, **extra: Any
) -> Path:
    """Write ``metrics.json`` (in ``folder``, default the run folder): per-episode rows,
    aggregates (mean, IQM, 95 % CI), the episode files."""
    folder = run if folder is None else folder
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "metrics.json"
    write_json(path, {
        "kind": run_info(run)["kind"],
        "label": label,
        "ci": CI_METHOD,
        "episodes": result.rows,
        "aggregates": result.aggregates,
        "files": [str(f.relative_to(folder)) for f in result.files],
        **extra,
    })  # fmt: skip
    return path
