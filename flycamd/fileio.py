"""Atomic file writes: results are never left half-written."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


def make_folder(path: Path, option: str) -> None:
    """Create the folder `path` that the command-line `option` names (and its parents); a FlycamError
    naming both where it cannot be created."""
    from flycamd.errors import FlycamError

    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise FlycamError(f"{option} {path}: {exc.strerror or exc}") from exc


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def write_atomic(path: str | Path, data: str | bytes) -> None:
    """Write `data` to `path` through a temporary file in the same folder, fsync, then os.replace.

    The file gets the mode a plain open() would give it (0666 less the umask), not mkstemp's 0600.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as fh:
            fh.write(data.encode("utf-8") if isinstance(data, str) else data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_atomic_if_changed(path: str | Path, data: str | bytes) -> bool:
    """`write_atomic` unless the file already holds exactly `data` (no write, no fsync); True if written."""
    raw = data.encode("utf-8") if isinstance(data, str) else data
    try:
        with open(path, "rb") as fh:
            if fh.read(len(raw) + 1) == raw:
                return False
    except OSError:
        pass
    write_atomic(path, raw)
    return True
