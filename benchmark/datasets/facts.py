"""A persistent cache of facts about input files (frame counts, sha256), keyed on path, size and mtime.

Opening a clip decodes its video to count the frames and hashes its files; both take seconds on long
clips and give the same answer until the file changes, so a repeated benchmark reads them from
`$FLYCAMD_CACHE_DIR/file-facts.json` (default `~/.cache/flycamd/`). A missing or unreadable cache file
only means recomputing; writes are atomic and merge with what another process saved meanwhile (two
writers at the same instant can still lose one entry, which costs only a recount).
"""

from __future__ import annotations

import functools
import json
import logging
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from flycamd import fileio

logger = logging.getLogger(__name__)

_FACTS: dict[str, Any] | None = None
_DIRTY = False
MAX_ENTRIES = 20000


def cache_file() -> Path:
    """Where the facts are kept."""
    root = os.environ.get("FLYCAMD_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "flycamd")
    return Path(root) / "file-facts.json"


def _read() -> dict[str, Any]:
    try:
        facts = json.loads(cache_file().read_text())
    except (OSError, ValueError):
        return {}
    return facts if isinstance(facts, dict) else {}


def _load() -> dict[str, Any]:
    global _FACTS
    if _FACTS is None:
        _FACTS = _read()
    return _FACTS


@functools.lru_cache(maxsize=4096)
def _real_folder(folder: str) -> str:
    return os.path.realpath(folder)


def _resolved(path: Path) -> str:
    """str(path.resolve()), with each folder resolved once (a clip of 1000 images is one folder)."""
    full = os.path.join(_real_folder(str(path.parent)), path.name)
    return os.path.realpath(full) if os.path.islink(full) else full


def _key(kind: str, path: Path) -> str:
    stat = path.stat()
    return f"{kind}\0{_resolved(path)}\0{stat.st_size}\0{stat.st_mtime_ns}"


def known(kind: str, path: Path) -> Any:
    """The stored value for this file while its size and mtime are unchanged, else None."""
    return _load().get(_key(kind, path))


def fact(kind: str, path: Path, compute: Callable[[], Any]) -> Any:
    """`compute()` for this file, or its stored value while the file's size and mtime are unchanged."""
    global _DIRTY
    key = _key(kind, path)
    facts = _load()
    if key in facts:
        return facts[key]
    value = compute()
    if len(facts) >= MAX_ENTRIES:
        facts.clear()
    facts[key] = value
    _DIRTY = True
    return value


def save() -> None:
    """Write new facts to the cache file (best effort: a read-only home only costs the next run time)."""
    global _DIRTY
    if not _DIRTY or _FACTS is None:
        return
    merged = {**_read(), **_FACTS}  # keep what other processes saved since this one loaded
    if len(merged) > MAX_ENTRIES:
        merged = dict(_FACTS)
    _FACTS.clear()
    _FACTS.update(merged)
    try:
        fileio.write_atomic(cache_file(), json.dumps(_FACTS, separators=(",", ":")))
    except OSError as exc:
        logger.info("cannot write %s: %s", cache_file(), exc)
    _DIRTY = False
