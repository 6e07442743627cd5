"""Run folders: ``runs/<stamp>_<experiment>_<kind>_s<seed>/``, self-describing.

Written before any work starts: ``run.json`` (kind, experiment, seed, command, overrides,
versions, git commit, status, and the process working on it: pid, host, its start time) and
``config.yaml`` (the resolved config). The work then adds ``metrics.json``,
``episodes/*.mcap`` and ``plots/``. ``eval``, ``plot`` and ``replay`` need nothing but the
folder. The root is ``runs/`` in the working directory, or ``$FLOCKCTL_RUNS``; no folder made
here ever lies outside it.

Status: ``running`` while a process works on the run (``running()`` sets it, and the end
state), then ``done``, ``failed`` or ``interrupted``. A run whose process died without saying
so (SIGKILL, power loss) still reads ``running`` in ``run.json``; ``Run.status`` reports it as
``stale`` when that process is gone from this host.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
import platform
import socket
import stat
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field
from datetime import datetime
from importlib import metadata
from pathlib import Path
from typing import Any

from flockctl.config import Config, ConfigSource, compose_saved, display_path, to_yaml
from flockctl.errors import UserError
from flockctl.measure.evaluation import EvalResult
from flockctl.measure.stats import CI_METHOD
from flockctl.status import Status

RUNS_ENV = "FLOCKCTL_RUNS"
PACKAGES = (
    "flockctl",
    "numpy",
    "numba",
    "gymnasium",
    "stable-baselines3",
    "torch",
    "mcap",
    "hydra-core",
    "pydantic",
    "foxglove-sdk",
    "cmaes",
)
__all__ = ["Status"]  # re-exported: runs are where a status is read and written


class RunError(UserError):
    """A run folder is missing or malformed, or cannot be made."""


class Interrupted(Exception):
    """The work stopped on request (Ctrl-C, SIGTERM) after saving what it had."""

    def __init__(self, message: str, exit_code: int = 130) -> None:
        super().__init__(message)
        self.exit_code = exit_code


def runs_root() -> Path:
    """Where run folders go: ``$FLOCKCTL_RUNS`` or ``./runs``; an empty variable is refused
    (it would put run folders in the working directory)."""
    value = os.environ.get(RUNS_ENV)
    if value is None:
        return Path("runs")
    if not value.strip():
        raise RunError(f"${RUNS_ENV} is set but empty: unset it (runs/) or name a folder")
    return Path(value)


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
            cwd=here,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("+dirty" if dirty else "")


def write_json(path: Path, obj: Any) -> None:
    """Write JSON atomically (temporary file, then rename): a crash leaves the old file. The
    temporary file is made afresh, never through a link, and the rename replaces whatever
    ``path`` is (a link included) without writing where it points."""
    tmp = path.with_name(path.name + ".tmp")
    text = json.dumps(obj, indent=2, allow_nan=False) + "\n"
    with contextlib.suppress(FileNotFoundError):
        os.unlink(tmp)  # a leftover, or a link someone left there: the link goes, not its target
    fd = open_regular(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    try:
        tmp.replace(path)
    except OSError as exc:
        raise RunError(f"cannot write {path}: {exc.strerror or exc}") from None


def open_regular(path: Path, flags: int, mode: int = 0o644) -> int:
    """``os.open`` of a file to write in a folder the tool may not have made: never through
    a symbolic link, never a FIFO or device (a one-line ``RunError`` instead)."""
    try:
        fd = os.open(path, flags | os.O_NOFOLLOW | os.O_NONBLOCK, mode)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise RunError(f"{path} is a symbolic link: refusing to write through it") from None
        raise RunError(f"cannot open {path}: {exc.strerror or exc}") from None
    if not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        raise RunError(f"{path} is not a regular file: refusing to write to it")
    return fd


def check_received(folder: Path) -> None:
    """Refuse to write into ``folder`` (a run or study made earlier, perhaps elsewhere) while
    anything inside it is a symbolic link or neither a file nor a folder: a write would
    follow it out of the folder, or block on a FIFO."""
    stack = [folder]
    while stack:
        with os.scandir(stack.pop()) as entries:
            for e in entries:
                if e.is_symlink():
                    raise RunError(f"{e.path} is a symbolic link: refusing to write into {folder}")
                if e.is_dir(follow_symlinks=False):
                    stack.append(Path(e.path))
                elif not e.is_file(follow_symlinks=False):
                    raise RunError(
                        f"{e.path} is not a regular file: refusing to write into {folder}"
                    )


def read_json(path: Path) -> Any:
    """Read a run's JSON file, or raise ``RunError`` naming it."""
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise RunError(f"{path} not found") from None
    except json.JSONDecodeError as exc:
        raise RunError(f"{path} is not valid JSON ({exc.msg}, line {exc.lineno})") from None


def inside(root: Path, name: str) -> Path:
    """``root / name``, refused unless it is a direct child of ``root`` (no separator, no
    ``..``, not absolute): a name read from a config can never place a folder elsewhere."""
    child = root / name
    if not name or Path(name).name != name or name in (".", "..") or child.parent != root:
        raise RunError(f"folder name {name!r} would leave {root}")
    return child


def make_folder(root: Path, base: str) -> Path:
    """A new folder ``root/base`` (``base-2``, ``base-3``… if taken); never reuses one."""
    path, k = inside(root, base), 1
    while True:
        try:
            path.mkdir(parents=True)
            return path
        except FileExistsError:  # never reuse a folder: nothing already written is lost
            k += 1
            path = inside(root, f"{base}-{k}")
        except OSError as exc:
            raise RunError(f"cannot create a folder under {root}: {exc.strerror or exc}") from None


def stamp() -> str:
    """The time stamp that starts every run folder's name."""
    return datetime.now().strftime("%Y%m%d-%H%M%S")


def create_run(
    kind: str,
    cfg: Config,
    source: ConfigSource | None = None,
    argv: Sequence[str] | None = None,
    root: Path | None = None,
    name: str | None = None,
    pending: bool = False,
) -> Path:
    """Make a new run folder and describe the run in it, before any work starts.

    ``name`` replaces the default ``<stamp>_<experiment>_<kind>_s<seed>``; a ``pending`` run
    (a trial of a study, made before a worker takes it) records no process yet.
    """
    root = runs_root() if root is None else root
    path = make_folder(root, name or f"{stamp()}_{cfg.experiment}_{kind}_s{cfg.seed}")
    write_config(path, cfg)
    info = {
        "kind": kind,
        "label": f"{cfg.experiment}/{kind}",
        "experiment": cfg.experiment,
        "seed": cfg.seed,
        "command": list(sys.argv if argv is None else argv),
        "overrides": list(source.overrides) if source else [],
        "config_file": display_path(source.config_file) if source else None,
        "created": datetime.now().isoformat(timespec="seconds"),
        **({"status": Status.PENDING} if pending else {"status": Status.RUNNING, **process()}),
        "versions": versions(),
        "git_commit": git_commit(),
    }
    write_json(path / "run.json", info)
    return path


def _proc_stat(pid: int) -> list[str] | None:
    """The fields of ``/proc/<pid>/stat`` after the command name (field 3 on), or None where
    there is no such file (another OS, or the process is gone)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return stat.rsplit(")", 1)[1].split()


def _start_ticks(pid: int) -> int | None:
    """The process's start time in clock ticks since boot (Linux), or None if unknown.

    Together with the pid it names a process: a pid reused by a later process has another
    start time.
    """
    fields = _proc_stat(pid)
    return None if fields is None else int(fields[19])  # field 22


def process() -> dict[str, Any]:
    """This process as ``run.json`` records it: pid, host and start time."""
    return {
        "pid": os.getpid(),
        "host": socket.gethostname(),
        "pid_start": _start_ticks(os.getpid()),
    }


def _zombie(pid: int) -> bool:
    """Whether the process has exited and waits to be reaped (Linux; False if unknown)."""
    fields = _proc_stat(pid)
    return fields is not None and fields[0] == "Z"  # field 3, the state


def set_status(run: Path, status: Status, **extra: Any) -> None:
    """Update ``run.json``'s status (``running``, ``done``, ``failed``, ``interrupted``)."""
    if status == Status.STALE:
        raise ValueError("stale is never written, only read off a dead process")
    now = datetime.now().isoformat(timespec="seconds")
    ended = {} if status == Status.RUNNING else {"ended": now}
    update_info(run, status=status, **extra, **ended)


def update_info(run: Path, **keys: Any) -> None:
    """Add or change keys of ``run.json`` (atomically)."""
    info = read_json(run / "run.json")
    info.update(keys)
    write_json(run / "run.json", info)


def write_config(run: Path, cfg: Config) -> None:
    """(Re)write the run's resolved ``config.yaml`` atomically."""
    tmp = run / "config.yaml.tmp"
    tmp.write_text(to_yaml(cfg))
    tmp.replace(run / "config.yaml")


KIND_NAMES = {"train": "training"}
"""How an error names a run of a kind, where not by the kind itself."""


_TYPE_NAMES = {int: "an integer", str: "a string", list: "a list"}


def _field(data: dict[str, Any], key: str, kind: type, source: Path) -> Any:
    """``data[key]`` (None if absent), refused naming the key unless it is a ``kind``."""
    value = data.get(key)
    if value is not None and (not isinstance(value, kind) or isinstance(value, bool)):
        raise RunError(f"{source}: {key} is {value!r}, not {_TYPE_NAMES[kind]}")
    return value


@dataclass(frozen=True)
class RunInfo:
    """A run's ``run.json``, read and checked once: the keys the tool relies on, typed, and
    the whole record (``raw``) for what is only shown."""

    kind: str
    experiment: str
    seed: int
    status: Status | None
    """As recorded (None in a hand-made run.json without one); ``Run.status`` tells a dead
    process's ``running`` run as ``stale``."""
    label: str
    overrides: tuple[str, ...]
    pid: int | None
    host: str | None
    pid_start: int | None
    timesteps: int
    resumes: tuple[dict[str, Any], ...]
    against: Path | None
    """The tune a training run was compared with, if any."""
    raw: dict[str, Any] = field(repr=False)

    @classmethod
    def parse(cls, data: Any, source: Path) -> RunInfo:
        """``data`` read from ``source``; ``RunError`` naming the key that is wrong."""
        if not isinstance(data, dict) or not isinstance(data.get("kind"), str):
            raise RunError(f"{source} does not describe a run")
        try:
            recorded = None if data.get("status") is None else Status(str(data["status"]))
        except ValueError:
            raise RunError(f"{source}: unknown status {data['status']!r}") from None
        overrides = _field(data, "overrides", list, source) or []
        resumes = _field(data, "resumes", list, source) or []
        if not all(isinstance(o, str) for o in overrides):
            raise RunError(f"{source}: overrides must be strings, got {overrides!r}")
        if not all(isinstance(r, dict) for r in resumes):
            raise RunError(f"{source}: resumes must be records, got {resumes!r}")
        return cls(
            kind=data["kind"],
            experiment=str(_field(data, "experiment", str, source) or ""),
            seed=int(_field(data, "seed", int, source) or 0),
            status=recorded,
            label=str(_field(data, "label", str, source) or ""),
            overrides=tuple(overrides),
            pid=_field(data, "pid", int, source),
            host=_field(data, "host", str, source),
            pid_start=_field(data, "pid_start", int, source),
            timesteps=int(_field(data, "timesteps", int, source) or 0),
            resumes=tuple(resumes),
            against=None if (tune := _field(data, "against", str, source)) is None else Path(tune),
            raw=data,
        )


@dataclass(frozen=True)
class Run:
    """A run folder and its ``run.json``, read once (``Run.open``)."""

    path: Path
    info: RunInfo

    @classmethod
    def open(cls, path: Path, kind: str | None = None) -> Run:
        """The run at ``path``; ``RunError`` if it is not a run folder (or not of ``kind``)."""
        if not path.is_dir():
            raise RunError(f"run folder not found: {path}")
        source = path / "run.json"
        run = cls(path, RunInfo.parse(read_json(source), source))
        if kind is not None and run.info.kind != kind:
            have, want = (KIND_NAMES.get(k, k) for k in (run.info.kind, kind))
            raise RunError(f"{path} is a {have} run, not a {want} run")
        return run

    @property
    def status(self) -> Status:
        """The recorded status, or ``stale`` when it says running and its process is gone."""
        recorded = self.info.status
        if recorded is None:
            raise RunError(f"{self.path / 'run.json'} records no status")
        return Status.STALE if recorded == Status.RUNNING and not self._alive() else recorded

    def _alive(self) -> bool:
        """Whether the run's process still works on it: its lock is held (on any host: the
        kernel drops a dead holder's lock), or — before a new run takes its lock — the
        process ``run.json`` names is this host's and provably the same (pid and start
        time). Anything else is stale: another host's run whose lock is free, a pid without
        its start time, a pid reused."""
        pid, host, start = self.info.pid, self.info.host, self.info.pid_start
        if self.path.resolve() in _held:  # this process holds it: alive if it is the one named
            return pid == os.getpid() and host == socket.gethostname()
        if lock_held(self.path):
            return True
        if pid is None or start is None or host != socket.gethostname():
            return False
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        except PermissionError:
            pass  # exists, owned by someone else
        return not _zombie(pid) and _start_ticks(pid) == start

    def config(self, overrides: Sequence[str] = ()) -> Config:
        """The resolved config the run was made with, with ``overrides`` (group swaps too)."""
        return compose_saved(self.path / "config.yaml", overrides)[0]


def latest_run(root: Path | None = None, kinds: Sequence[str] | None = None) -> Path:
    """The newest run folder (by name, which starts with its time stamp) of the given kinds."""
    root = runs_root() if root is None else root
    runs = sorted(p for p in root.glob("*/run.json")) if root.is_dir() else []
    for info_file in reversed(runs):
        try:
            data = read_json(info_file)
        except RunError:
            continue
        kind = data.get("kind") if isinstance(data, dict) else None
        if kinds is None or kind in kinds:
            return info_file.parent
    wanted = f" of kind {', '.join(kinds)}" if kinds else ""
    raise RunError(f"no run{wanted} under {root}/")


def mcap_metadata(run: Run, cfg: Config) -> dict[str, str]:
    """MCAP metadata of the run's episodes: resolved config, run description, versions."""
    raw = run.info.raw
    return {
        "config": to_yaml(cfg),
        "experiment": cfg.experiment,
        "kind": run.info.kind,
        "run": run.path.name,
        "versions": json.dumps(raw.get("versions", {}), sort_keys=True),
        "git_commit": str(raw.get("git_commit", "")),
    }


LOCK_FILE = ".lock"
_held: set[Path] = set()
"""Folders whose lock this process holds (``locked`` nests)."""


@contextmanager
def locked(folder: Path, what: str = "run", wait: float = 0.0) -> Iterator[Path]:
    """Hold ``folder``'s lock for the block, or raise ``RunError`` naming its holder (after
    trying for ``wait`` seconds).

    An advisory ``flock`` on ``folder/.lock``: taking it is the check (no check-then-act
    window between two processes), and the kernel releases it when its process dies, so a
    killed holder never leaves it taken. The file names its holder and is removed when the
    lock is released (a waiter that took the lock of a removed file takes it again). Nested
    blocks of one process on one folder share the outer block's lock. The folder is checked
    first (``check_received``): nothing in it may be a link or a special file.
    """
    key = folder.resolve()
    if key in _held:
        yield folder
        return
    if folder.is_dir():
        check_received(folder)
    path = folder / LOCK_FILE
    end = time.monotonic() + max(wait, LOCK_GRACE)
    fd = _take(folder, path, what, end)
    try:
        me = process()
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"process {me['pid']} on {me['host']}\n".encode(), 0)
        _held.add(key)
        try:
            yield folder
        finally:
            _held.discard(key)
            with contextlib.suppress(OSError):
                os.unlink(path)  # still ours: a waiter re-checks the file it locked
    finally:
        os.close(fd)  # releases the lock


class RunInUse(RunError):
    """Another process holds the folder's lock: it is working on it."""


def lock_held(folder: Path) -> bool:
    """Whether another process holds ``folder``'s lock (``locked``), as a shared lock attempt
    finds it. A lock file left by a killed holder is free."""
    try:
        fd = os.open(folder / LOCK_FILE, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
    except OSError:  # none (released locks are removed), or not a file we may read
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    except OSError:
        return False
    finally:
        os.close(fd)  # drops the shared lock, if taken
    return False


LOCK_GRACE = 0.25
"""Seconds ``locked`` keeps trying a lock another process holds before it refuses: a
``lock_held`` probe holds it (shared) for an instant."""


def _take(folder: Path, path: Path, what: str, end: float) -> int:
    """The descriptor of ``path``, locked, once it is the file at ``path`` (not one a holder
    removed on release while this process waited on it)."""
    while True:
        try:
            fd = open_regular(path, os.O_RDWR | os.O_CREAT)
        except RunError as exc:
            if "cannot open" in str(exc):
                raise RunError(f"cannot lock {folder}: {str(exc).split(': ', 1)[-1]}") from None
            raise
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 200, 0).decode(errors="replace").strip() or "another process"
            os.close(fd)
            if time.monotonic() < end:
                time.sleep(0.05)
                continue
            raise RunInUse(
                f"{what} {folder} is in use by {holder}; wait for it or stop it"
            ) from None
        try:
            now = os.stat(path, follow_symlinks=False)
        except FileNotFoundError:
            now = None
        mine = os.fstat(fd)
        if now is not None and (now.st_ino, now.st_dev) == (mine.st_ino, mine.st_dev):
            return fd
        os.close(fd)  # the holder removed it as it released: take the new one


@contextmanager
def running(run: Path, **start: Any) -> Iterator[Run]:
    """The one place a run's status changes: ``running`` (with this process) when the block
    starts, then ``done``, ``interrupted`` (Ctrl-C, SIGTERM: ``Interrupted`` or
    ``KeyboardInterrupt``) or ``failed`` with the error. ``start`` adds keys to ``run.json``.
    The block gets the run as it is then (``Run``, its ``run.json`` read once).

    The run's lock (``locked``) is held throughout: a second process refused it writes
    nothing."""
    with locked(run), _status_block(run, **start):
        yield Run.open(run)


@contextmanager
def _status_block(run: Path, **start: Any) -> Iterator[Path]:
    set_status(run, Status.RUNNING, **process(), **start)
    try:
        yield run
    except (Interrupted, KeyboardInterrupt):
        set_status(run, Status.INTERRUPTED)
        raise
    except BaseException as exc:
        # On a full disk this write may fail too: the original error is the one to report,
        # and the run then reads ``stale`` (its process gone), never ``running``.
        with suppress(OSError):
            set_status(run, Status.FAILED, error=f"{type(exc).__name__}: {exc}")
        raise
    set_status(run, Status.DONE)


def save_metrics(
    run: Run, label: str, result: EvalResult, folder: Path | None = None, **extra: Any
) -> Path:
    """Write ``metrics.json`` (in ``folder``, default the run folder): per-episode rows,
    aggregates (mean, IQM, 95 % CI), the episode files."""
    folder = run.path if folder is None else folder
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "metrics.json"
    write_json(
        path,
        {
            "kind": run.info.kind,
            "label": label,
            "ci": CI_METHOD,
            "episodes": result.rows,
            "aggregates": {k: v.as_dict() for k, v in result.aggregates.items()},
            "files": [str(f.relative_to(folder)) for f in result.files],
            **extra,
        },
    )
    return path
