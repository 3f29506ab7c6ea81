"""Tracker protocol and registry.

Every tracker has the same two calls: `init(frame, box)` and `update(frame) -> TrackResult`.
`create(name, **params)` always returns a fresh instance, and the OpenCV wrappers build a new OpenCV
object on every `init`, so no state can leak between clips or re-initialisations.

Determinism: some trackers draw random numbers from process-wide generators that a fresh object does
not reset (MIL's Haar features and TLD's sampling use C `rand()` and OpenCV's `theRNG()`).
`seed_random_state()` puts every generator a tracker may use into a fixed state; the OpenCV wrappers
call it on every `init`, before the OpenCV object is built, so a run's trajectory does not depend on
what ran before it in the same process. docs/benchmark.md lists which trackers are deterministic.

Third-party trackers register through the `flycamd.trackers` entry point group: the entry point's
name is the tracker name and its value a `TrackerSpec` or a zero-argument factory returning a tracker.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import random
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from typing import Any, Protocol, runtime_checkable

import numpy as np

from flycamd.core import Box, TrackResult
from flycamd.errors import FlycamError

logger = logging.getLogger(__name__)

ENTRY_POINT_GROUP = "flycamd.trackers"
TRACKER_SEED = 0  # glibc treats srand(0) as srand(1), the state of a fresh process

_libc: ctypes.CDLL | None = None


def _c_library() -> ctypes.CDLL | None:
    """The C library whose `rand()` OpenCV's legacy trackers call, or None where it cannot be found."""
    global _libc
    if _libc is None:
        for name in (None, ctypes.util.find_library("c")):
            try:
                lib = ctypes.CDLL(name)
                lib.srand  # noqa: B018  (checks the symbol exists)
            except (OSError, AttributeError, TypeError):
                continue
            _libc = lib
            break
        else:
            logger.warning("C library not found: C rand() cannot be seeded, MIL and TLD may not repeat")
    return _libc


def seed_random_state(seed: int = TRACKER_SEED, *, python: bool = False) -> None:
    """Put the random generators a tracker may use into a fixed state.

    OpenCV's `theRNG()` of the calling thread (trackers run single-threaded in the benchmark) and the C
    library's `rand()`; with `python`, also Python's `random` and NumPy's legacy global generator (what
    a plug-in tracker would use; the benchmark's replay seeds those, the daemon leaves them alone).
    """
    import cv2

    cv2.setRNGSeed(seed)
    lib = _c_library()
    if lib is not None:
        lib.srand(ctypes.c_uint(seed))
    if python:
        random.seed(seed)
        np.random.seed(seed)  # noqa: NPY002  (the legacy global generator is what a plug-in would use)


@runtime_checkable
class Tracker(Protocol):
    """A single-object tracker."""

    def init(self, frame: np.ndarray, box: Box) -> None:
        """Start tracking the object inside `box` on `frame` (BGR uint8)."""

    def update(self, frame: np.ndarray) -> TrackResult:
        """Track the object into `frame`."""


@dataclass(frozen=True)
class TrackerSpec:
    """A registered tracker: how to make one and what it needs."""

    name: str
    factory: Callable[..., Tracker]
    description: str
    reports_score: bool = False
    model_files: tuple[str, ...] = ()
    origin: str = "builtin"
    defaults: dict[str, Any] = field(default_factory=dict)

    def missing_models(self) -> list[str]:
        """Model files of this tracker that are not on the search path."""
        from flycamd.models import missing_files

        return missing_files(self.model_files)


_REGISTRY: dict[str, TrackerSpec] = {}
_plugins_loaded = False


def register(spec: TrackerSpec) -> TrackerSpec:
    """Add a tracker to the registry (a later registration of the same name replaces it)."""
    _REGISTRY[spec.name] = spec
    return spec


def _load_plugins() -> None:
    global _plugins_loaded
    if _plugins_loaded:
        return
    _plugins_loaded = True
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        try:
            obj = ep.load()
        except Exception as exc:  # a broken plugin must not take the registry down
            logger.warning("tracker plugin %s (%s) failed to load: %s", ep.name, ep.value, exc)
            continue
        spec = obj if isinstance(obj, TrackerSpec) else TrackerSpec(ep.name, obj, f"plugin {ep.value}")
        register(TrackerSpec(ep.name, spec.factory, spec.description, spec.reports_score,
                             spec.model_files, origin=ep.value, defaults=spec.defaults))


def specs() -> dict[str, TrackerSpec]:
    """All registered trackers by name (built-in first, then plugins)."""
    from flycamd.trackers import opencv  # noqa: F401  (registers the built-in trackers)

    _load_plugins()
    return dict(_REGISTRY)


def get_spec(name: str) -> TrackerSpec:
    """The spec of a tracker by name; FlycamError listing the known names if unknown."""
    all_specs = specs()
    if name not in all_specs:
        raise FlycamError(f"unknown tracker {name!r}; known trackers: {', '.join(sorted(all_specs))}")
    return all_specs[name]


def create(name: str, **params: Any) -> Tracker:
    """A fresh tracker instance; `params` override the tracker's parameters."""
    spec = get_spec(name)
    missing = spec.missing_models()
    if missing:
        from flycamd.models import find_model_file

        find_model_file(missing[0])  # raises the one-line error naming the file and how to get it
    return spec.factory(**{**spec.defaults, **params})


def exercise(tracker: Tracker, width: int = 320, height: int = 240) -> None:
    """Initialise `tracker` and update it once on a synthetic noise frame of `width` x `height`, on a
    central box: loads its model and runs its code (a missing or corrupt model raises here, not on the
    first real frame)."""
    frame = np.random.default_rng(0).integers(0, 256, (height, width, 3), dtype=np.uint8)
    w, h = max(8.0, min(64.0, width / 4)), max(8.0, min(128.0, height / 4))
    tracker.init(frame, Box((width - w) / 2, (height - h) / 2, w, h))
    tracker.update(frame)


def usable(name: str) -> bool:
    """True iff the tracker's model files (if any) are present."""
    return not get_spec(name).missing_models()
