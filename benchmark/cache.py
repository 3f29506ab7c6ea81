"""The run cache: a finished run is written atomically to `OUT/cache/<key>.json`.

A cached run is never recomputed, so an interrupted benchmark resumes where it stopped.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

from benchmark.plan import BenchmarkConfig, Job
from flycamd import fileio

logger = logging.getLogger(__name__)


def write_json_atomic(path: Path, data: Any) -> None:
    """Write JSON to `path` through a temporary file in the same folder and os.replace."""
    fileio.write_atomic(path, json.dumps(data, indent=None, separators=(",", ":")))


def cache_path(config: BenchmarkConfig, key: str) -> Path:
    """The cache file of a run."""
    return config.cache_dir / f"{key}.json"


def load_cached(config: BenchmarkConfig, job: Job) -> dict[str, Any] | None:
    """The cached record of a job, or None (a corrupt entry is ignored and recomputed)."""
    if config.force:
        return None
    path = cache_path(config, job.key)
    try:
        record = json.loads(path.read_text())
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as exc:
        logger.warning("ignoring unreadable cache entry %s: %s", path, exc)
        return None
    return record if record.get("key") == job.key else None
