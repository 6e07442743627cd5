"""Keep numba's cache of the compiled kernels in step with all of the source they are built from.

numba keys a cached kernel on the content of the one file that defines it. The fused kernels
inline stages from other modules (``stages``, ``pairs``, ``cells``, ``world``) and freeze the
slot constants of ``params``: an edit there leaves the cache of ``kernels.py`` looking fresh,
and the old machine code is loaded without a word. So, before any kernel is decorated
(``flockctl.sim`` runs this first), the files numba compiles from are hashed together; when the
hash differs from the one stored beside their cache, the cached kernels of those files are
deleted (numba compiles them again on first use, ``flockctl.warm``) and the new hash is stored.

A process that cannot write the cache directory changes nothing: numba then keeps its cache
elsewhere or not at all.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

STAMP = "flockctl-sources.sha256"
_PACKAGE = Path(__file__).resolve().parent.parent


def sources() -> list[Path]:
    """Every file whose functions numba compiles (those that call ``njit``), and ``params``,
    whose slot constants the kernels freeze."""
    candidates = [
        *sorted(_PACKAGE.joinpath("sim").glob("*.py")),
        _PACKAGE / "measure" / "kernels.py",
    ]
    here = Path(__file__).resolve()
    return [
        path
        for path in candidates
        if path != here and (path.name == "params.py" or "njit(" in path.read_text())
    ]


def digest(files: list[Path]) -> str:
    """One hash over the files' names and contents, and the numba version that compiled them."""
    import numba

    h = hashlib.sha256(numba.__version__.encode())
    for path in files:
        h.update(path.name.encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def cache_dir(source_dir: Path) -> Path:
    """Where numba keeps the cache of the kernels defined in ``source_dir``: under
    ``NUMBA_CACHE_DIR`` when it is set (numba's naming: the folder's name and the SHA-1 of its
    absolute path), else in ``__pycache__`` beside the source."""
    import numba

    root = numba.config.CACHE_DIR  # type: ignore[attr-defined]
    if not root:
        return source_dir / "__pycache__"
    absolute = os.path.abspath(source_dir)
    return Path(root) / f"{source_dir.name}_{hashlib.sha1(absolute.encode()).hexdigest()}"


def invalidate_stale() -> bool:
    """Delete the cached kernels if their sources changed since they were cached; whether any
    were deleted."""
    files = sources()
    want = digest(files)
    dirs = sorted({cache_dir(path.parent) for path in files})
    stamp = cache_dir(_PACKAGE / "sim") / STAMP
    try:
        if stamp.read_text().strip() == want:
            return False
    except OSError:
        pass
    stems = {path.stem for path in files}
    removed = False
    try:
        for folder in dirs:
            for entry in folder.glob("*.nb[ic]"):
                if entry.name.split(".", 1)[0] in stems:
                    entry.unlink(missing_ok=True)
                    removed = True
        stamp.parent.mkdir(parents=True, exist_ok=True)
        tmp = stamp.with_suffix(f".{os.getpid()}")
        tmp.write_text(want + "\n")
        tmp.replace(stamp)
    except OSError:
        return removed
    return removed
