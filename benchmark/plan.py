"""Planning a benchmark: resolutions, the configuration, clips and jobs with their cache keys.

- Jobs: one run per (clip, resolution, tracker, run number) under one protocol.
- Cache key: hashes the clip's content hash, tracker name, parameters and model files, protocol and its
  parameters, evaluated size, run number, and the flycamd/OpenCV/cache-format versions (not the
  thresholds: scoring is not cached). The timed protocols (pipeline, realtime) add the frame rate
  played, the cost table's values and a hash of the policy code's source (`Protocol.key_params`).
"""

from __future__ import annotations

import functools
import hashlib
import json
import logging
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import flycamd
from benchmark.replay import OnePass, Protocol
from flycamd import trackers
from flycamd.core import GroundTruthFrame
from flycamd.errors import FlycamError

logger = logging.getLogger(__name__)

CACHE_VERSION = 3  # bump when the replay or the record format change trajectories (not for metrics);
# 3: seeded trackers and TLD inclusive corners change trajectories
NATIVE = 0  # the resolution value meaning "the clip's own width"


# --- resolutions ------------------------------------------------------------------------------------


def parse_resolutions(text: str) -> list[int]:
    """'native,1280,640' -> [NATIVE, 1280, 640]; FlycamError naming the bad item."""
    out: list[int] = []
    for item in (part.strip().lower() for part in text.split(",")):
        if item == "native":
            value = NATIVE
        elif item.isdigit() and int(item) >= 16:
            value = int(item)
        else:
            raise FlycamError(f"--res: bad resolution {item!r}; expected 'native' or a width in pixels "
                              ">= 16, e.g. native,1280,640")
        if value not in out:
            out.append(value)
    if not out:
        raise FlycamError("--res: no resolution given; e.g. native,1280,640")
    return out


def evaluated_size(native_width: int, native_height: int, width: int) -> tuple[int, int]:
    """(width, height) of a frame of the given width with the native aspect ratio (NATIVE = as is)."""
    if width in (NATIVE, native_width):
        return native_width, native_height
    return width, max(1, int(round(native_height * width / native_width)))


def scale_ground_truth(ground_truth: Sequence[GroundTruthFrame], native: tuple[int, int],
                       size: tuple[int, int]) -> list[GroundTruthFrame]:
    """Ground truth mapped from the native frame size to `size` (visibility unchanged)."""
    if native == size:
        return list(ground_truth)
    return [g if g.box is None else GroundTruthFrame(g.box.rescaled(native, size), g.visibility)
            for g in ground_truth]


# --- configuration and jobs -------------------------------------------------------------------------


@dataclass
class BenchmarkConfig:
    """What to run and where to put it."""

    trackers: list[str]
    out_dir: Path
    resolutions: list[int] = field(default_factory=lambda: [NATIVE])
    protocol: Protocol = field(default_factory=OnePass)
    tracker_params: dict[str, dict[str, Any]] = field(default_factory=dict)
    runs: int = 1
    t_iou: float = 0.4
    t_dist: float = 0.1
    jobs: int = 1
    videos: bool = False
    upscale: bool = False  # evaluate widths larger than the clip's own (otherwise skipped)
    keep_frames: bool = False
    force: bool = False  # recompute cached runs
    scheduler: str | None = None  # None: `jobs` local processes; 'local:N' or 'tcp://HOST:PORT': Dask

    @property
    def cache_dir(self) -> Path:
        """Where finished runs are stored."""
        return self.out_dir / "cache"

    @property
    def frames_dir(self) -> Path:
        """Where decoded and resized frames are kept while their jobs run."""
        return self.out_dir / ".frames"


@dataclass(frozen=True)
class ClipInfo:
    """What a job needs to know about a clip (picklable, without the clip's reader state)."""

    index: int
    name: str
    fmt: str
    path: str
    width: int
    height: int
    fps: float
    content_hash: str
    ground_truth: tuple[GroundTruthFrame, ...]
    tags: tuple[tuple[str, str], ...] = ()
    object_id: int | None = None  # the MOT object followed (None: not a MOT clip)


@dataclass(frozen=True)
class Job:
    """One run: a tracker on a clip at one evaluated size under one protocol."""

    clip: ClipInfo
    width: int
    height: int
    tracker: str
    params: tuple[tuple[str, Any], ...]
    protocol: str
    run: int
    key: str
    res_group: str = ""  # the --res entry that produced this size ('native' or a width), for summaries

    @property
    def stem(self) -> str:
        """File-name stem of the run's outputs: <clip>__<res>__<tracker>__<protocol>__<run>."""
        return "__".join((safe_name(self.clip.name), str(self.width), safe_name(self.tracker), self.protocol,
                          str(self.run)))

    @property
    def label(self) -> str:
        """Short description for logs and the progress bar."""
        return f"{self.clip.name}@{self.width} {self.tracker}#{self.run}"


def safe_name(name: str) -> str:
    """A name usable in file names: anything but letters, digits, '.', '-' and '_' becomes '_'."""
    return re.sub(r"[^A-Za-z0-9._-]", "_", name) or "_"


def unique_names(names: Sequence[str]) -> list[str]:
    """Names made unique by suffixing '-2', '-3', ... to repeats."""
    seen: dict[str, int] = {}
    out = []
    for name in names:
        seen[name] = seen.get(name, 0) + 1
        out.append(name if seen[name] == 1 else f"{name}-{seen[name]}")
    return out


def check_trackers(names: Sequence[str], params: dict[str, dict[str, Any]] | None = None) -> None:
    """FlycamError (one line) for an unknown tracker, missing model files or bad parameters.

    Building each tracker once checks its parameters (the OpenCV objects are only made at `init`).
    """
    for name in names:
        trackers.create(name, **(params or {}).get(name, {}))


@functools.lru_cache(maxsize=64)
def _file_sha256(path: str, size: int, mtime_ns: int) -> str:
    from flycamd.models import sha256_of

    return sha256_of(Path(path))


def _model_hashes(spec: trackers.TrackerSpec) -> dict[str, str]:
    from flycamd.models import find_model_file

    out = {}
    for relpath in spec.model_files:
        path = find_model_file(relpath)
        st = path.stat()
        out[relpath] = _file_sha256(str(path.resolve()), st.st_size, st.st_mtime_ns)
    return out


@functools.lru_cache(maxsize=1)
def opencv_version() -> str:
    """cv2.__version__, without importing OpenCV (a fifth of a second) when this installation's version
    is remembered in the file facts (keyed on OpenCV's extension module: its size and mtime)."""
    import importlib.util
    import sys

    module = sys.modules.get("cv2")
    if module is not None and getattr(module, "__file__", None):
        folders = [str(Path(module.__file__).parent)]
    else:
        spec = importlib.util.find_spec("cv2")
        folders = list(spec.submodule_search_locations or []) if spec is not None else []
    binaries = sorted(p for folder in folders for p in Path(folder).rglob("cv2*.so"))
    if binaries:  # remembered even when OpenCV is imported, for the next (cached) run
        from benchmark.datasets import facts

        return str(facts.fact("opencv_version", binaries[0], _import_opencv_version))
    return _import_opencv_version()


def _import_opencv_version() -> str:
    import cv2

    return str(cv2.__version__)


def run_key(clip: ClipInfo, size: tuple[int, int], tracker: str, params: dict[str, Any], run: int,
            config: BenchmarkConfig) -> str:
    """Cache key of one run (sha256 hex): what the tracker saw and how it was configured.

Thresholds are not part of it: runs are scored afresh every time from their cached trajectories.
"""
    spec = trackers.get_spec(tracker)
    data = {
        "cache_version": CACHE_VERSION,
        "flycamd": flycamd.__version__,
        "opencv": opencv_version(),
        "clip": clip.content_hash,
        "tracker": tracker,
        "origin": spec.origin,
        "params": {**spec.defaults, **params},
        "models": _model_hashes(spec),
        "protocol": config.protocol.name,
        "protocol_params": config.protocol.key_params(clip.fps),
        "size": list(size),
        "run": run,
    }
    return hashlib.sha256(json.dumps(data, sort_keys=True, default=repr).encode()).hexdigest()


def clip_infos(clips: Sequence[Any]) -> list[ClipInfo]:
    """Picklable descriptions of the clips, with unique names."""
    names = unique_names([c.name for c in clips])
    return [ClipInfo(i, name, c.fmt, str(c.path), c.width, c.height, float(c.fps), c.content_hash(),
                     tuple(c.ground_truth), tuple(sorted((str(k), str(v)) for k, v in c.tags.items())),
                     c.object_id)
            for i, (c, name) in enumerate(zip(clips, names, strict=True))]


def plan(infos: Sequence[ClipInfo], config: BenchmarkConfig, check: bool = True) -> list[Job]:
    """Every run of the benchmark, in output order; widths above a clip's own are skipped unless upscale.

    `check=False` leaves building each tracker once (`check_trackers`) to the caller, which does it only
    for trackers with runs to compute (building the first imports OpenCV); an unknown tracker or missing
    model files still fail here, in the run keys.
    """
    if check:
        check_trackers(config.trackers, config.tracker_params)
    jobs: list[Job] = []
    for clip in infos:
        sizes: list[tuple[int, int]] = []
        groups: list[str] = []
        for width in config.resolutions:
            if width > clip.width and not config.upscale:
                logger.info("%s: skipping width %d (> native %d; use --upscale)", clip.name, width,
                            clip.width)
                continue
            size = evaluated_size(clip.width, clip.height, width)
            if size not in sizes:  # e.g. 'native' and 1280 on a 1280-wide clip: one run, first entry's group
                sizes.append(size)
                groups.append("native" if width == NATIVE else str(width))
        for size, group in zip(sizes, groups, strict=True):
            for tracker in config.trackers:
                params = config.tracker_params.get(tracker, {})
                for run in range(1, config.runs + 1):
                    key = run_key(clip, size, tracker, params, run, config)
                    jobs.append(Job(clip, size[0], size[1], tracker, tuple(sorted(params.items())),
                                    config.protocol.name, run, key, group))
    return jobs
