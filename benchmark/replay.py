"""Replaying a clip through a tracker: one loop, protocols as wrappers around it.

The loop (`track_span`) initialises a fresh tracker with the ground-truth box on one frame and updates
it on every later frame until the end of the clip or until the protocol's stop rule fires. A protocol
decides where spans start and when they stop (VOT's `SupervisedExperiment` pattern); a tracker runtime
wraps the tracker (VOT's `RealtimeTrackerRuntime` pattern): `SafeRuntime` turns an exception in
`update` into a failure for that frame, and a real-time runtime can wrap it the same way later.

Protocols:
- `onepass` (the study's): initialise once on the first frame whose ground truth is visible, update on
  every later frame, never re-initialise. Frames before the initialisation frame and the
  initialisation frame itself are not scored; every later frame is.
- `reinit` (VOT-style supervised): like `onepass`, but when the object is visible and the tracker has
  no hypothesis or one with IoU 0, that frame is a failure (scored); the next `skip_frames` frames are
  not scored, and a fresh tracker is initialised on the next frame with a visible object (not scored).
"""

from __future__ import annotations

import logging
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from flycamd.core import Box, GroundTruthFrame, TrackResult
from flycamd.errors import FlycamError
from flycamd.trackers import Tracker, seed_random_state

logger = logging.getLogger(__name__)

MAX_LOGGED_ERRORS = 3


@dataclass
class Trajectory:
    """The outcome of one replay: per frame a tracker result, or None where the frame was not scored."""

    results: list[TrackResult | None]
    init_boxes: dict[int, Box] = field(default_factory=dict)  # 0-based frame index -> box given at init
    errors: list[str] = field(default_factory=list)  # "frame N: what went wrong"
    failures: int = 0  # re-initialisations triggered (reinit protocol), losses (pipeline)
    states: list[str] | None = None  # per frame, the daemon's state (pipeline protocol)
    events: list[str] | None = None  # per frame, what the policy did, e.g. 'init:lost' (pipeline)

    @property
    def n_frames(self) -> int:
        """Frames of the clip."""
        return len(self.results)

    def scored_indices(self) -> list[int]:
        """0-based indices of the scored frames (those with a tracker result)."""
        return [i for i, r in enumerate(self.results) if r is not None]

    def scored(self, ground_truth: Sequence[GroundTruthFrame]
               ) -> tuple[list[GroundTruthFrame], list[TrackResult]]:
        """(ground truth, results) of the scored frames, ready for `benchmark.metrics.evaluate`."""
        if len(ground_truth) != len(self.results):
            raise FlycamError(f"replay: {len(ground_truth)} ground-truth frames for a "
                              f"{len(self.results)}-frame trajectory")
        idx = self.scored_indices()
        return [ground_truth[i] for i in idx], [self.results[i] for i in idx]  # type: ignore[misc]


# --- tracker runtimes -------------------------------------------------------------------------------


class SafeRuntime:
    """Wraps a tracker: an exception in `init` or `update` becomes a logged failure, not a crash.

    `seconds` of a result is the tracker's own measurement (time inside its update call); a tracker
    that reports 0 gets the wall time of the update call measured here.
    """

    def __init__(self, tracker: Tracker, label: str, trajectory: Trajectory) -> None:
        self.tracker = tracker
        self.label = label
        self._trajectory = trajectory

    def _error(self, index: int, what: str, exc: BaseException) -> None:
        message = f"frame {index + 1}: {what} raised {type(exc).__name__}: {exc}"
        self._trajectory.errors.append(message)
        n = len(self._trajectory.errors)
        if n <= MAX_LOGGED_ERRORS:
            logger.warning("%s: %s", self.label, message)
        elif n == MAX_LOGGED_ERRORS + 1:
            logger.warning("%s: further tracker errors are counted but not logged", self.label)

    def init(self, index: int, frame: np.ndarray, box: Box) -> bool:
        """Initialise on frame `index`; False (and an error recorded) if the tracker raised."""
        try:
            self.tracker.init(frame, box)
        except Exception as exc:  # a broken tracker must not stop the benchmark
            self._error(index, "init", exc)
            return False
        return True

    def update(self, index: int, frame: np.ndarray) -> TrackResult:
        """One update; a failure result if the tracker raised or returned something else."""
        start = time.perf_counter()
        try:
            result = self.tracker.update(frame)
        except Exception as exc:  # a broken tracker must not stop the benchmark
            self._error(index, "update", exc)
            return TrackResult.failure(seconds=time.perf_counter() - start)
        elapsed = time.perf_counter() - start
        if not isinstance(result, TrackResult):
            self._error(index, "update", TypeError(f"returned {type(result).__name__}, not TrackResult"))
            return TrackResult.failure(seconds=elapsed)
        if result.seconds <= 0:
            result = TrackResult(result.box, result.ok, result.confidence, elapsed)
        return result


StopRule = Callable[[int, TrackResult, GroundTruthFrame], bool]


def first_visible(ground_truth: Sequence[GroundTruthFrame], start: int = 0) -> int | None:
    """Index of the first frame at or after `start` whose object is visible, or None."""
    for i in range(start, len(ground_truth)):
        if ground_truth[i].has_object:
            return i
    return None


def track_span(make_tracker: Callable[[], Tracker], frames: Sequence[np.ndarray],
               ground_truth: Sequence[GroundTruthFrame], start: int, trajectory: Trajectory,
               label: str = "tracker", stop: StopRule | None = None) -> int | None:
    """The replay loop: init a fresh tracker on frame `start`, update on the frames after it.

    Results are stored in `trajectory.results` (the init frame stays None: not scored). Returns the index
    of the frame at which `stop` returned True (that frame's result is kept), or None at the clip's end.
    A tracker whose init raised reports failure on every later frame.
    """
    box = ground_truth[start].box
    if box is None:
        raise FlycamError(f"{label}: frame {start + 1} has no ground-truth box to initialise on")
    # A fixed random state before the tracker is made (plug-ins included), so that a span's result does
    # not depend on what ran before it in this process.
    seed_random_state(python=True)
    runtime = SafeRuntime(make_tracker(), label, trajectory)
    trajectory.init_boxes[start] = box
    initialised = runtime.init(start, frames[start], box)
    for i in range(start + 1, len(frames)):
        result = runtime.update(i, frames[i]) if initialised else TrackResult.failure()
        trajectory.results[i] = result
        if stop is not None and stop(i, result, ground_truth[i]):
            return i
    return None


# --- protocols --------------------------------------------------------------------------------------


class Protocol(ABC):
    """How a clip is replayed; the same tracker code runs unchanged under every protocol."""

    name: ClassVar[str]

    def params(self) -> dict[str, Any]:
        """Parameters that change the outcome (part of the cache key, and shown in results.json)."""
        return {}

    def key_params(self, clip_fps: float) -> dict[str, Any]:
        """What the key of a run on a clip of `clip_fps` covers: `params()` unless a protocol adds more."""
        return self.params()

    @abstractmethod
    def run(self, make_tracker: Callable[[], Tracker], frames: Sequence[np.ndarray],
            ground_truth: Sequence[GroundTruthFrame], label: str = "tracker", fps: float = 30.0,
            tracker_name: str = "") -> Trajectory:
        """Replay `frames` (one per ground-truth frame) through trackers made by `make_tracker`.

        `fps` is the clip's frame rate and `tracker_name` the registry name (for the timed protocols).
        """

    @staticmethod
    def _check(frames: Sequence[np.ndarray], ground_truth: Sequence[GroundTruthFrame], label: str) -> None:
        if len(frames) != len(ground_truth):
            raise FlycamError(f"{label}: {len(frames)} frames but {len(ground_truth)} ground-truth frames")


class OnePass(Protocol):
    """Initialise once on the first visible frame, then update on every later frame; never re-init."""

    name = "onepass"

    def run(self, make_tracker: Callable[[], Tracker], frames: Sequence[np.ndarray],
            ground_truth: Sequence[GroundTruthFrame], label: str = "tracker", fps: float = 30.0,
            tracker_name: str = "") -> Trajectory:
        """Replay once; a clip whose object is never visible gives no scored frame."""
        self._check(frames, ground_truth, label)
        trajectory = Trajectory([None] * len(frames))
        start = first_visible(ground_truth)
        if start is None:
            logger.warning("%s: the object is never visible; nothing to score", label)
            return trajectory
        track_span(make_tracker, frames, ground_truth, start, trajectory, label)
        return trajectory


@dataclass
class Reinit(Protocol):
    """Supervised: re-initialise a fresh tracker after a failure (object visible, IoU 0 or no box)."""

    skip_frames: int = 5
    name: ClassVar[str] = "reinit"

    def params(self) -> dict[str, Any]:
        """The number of unscored frames after a failure."""
        return {"skip_frames": self.skip_frames}

    @staticmethod
    def is_failure(index: int, result: TrackResult, gt: GroundTruthFrame) -> bool:
        """A failure: the object is visible and the tracker has no box overlapping it."""
        return gt.has_object and (not result.has_hypothesis or gt.box.iou(result.box) <= 0.0)

    def run(self, make_tracker: Callable[[], Tracker], frames: Sequence[np.ndarray],
            ground_truth: Sequence[GroundTruthFrame], label: str = "tracker", fps: float = 30.0,
            tracker_name: str = "") -> Trajectory:
        """Replay with re-initialisation after each failure."""
        self._check(frames, ground_truth, label)
        trajectory = Trajectory([None] * len(frames))
        start = first_visible(ground_truth)
        while start is not None:
            failed_at = track_span(make_tracker, frames, ground_truth, start, trajectory, label,
                                   stop=self.is_failure)
            if failed_at is None:
                break
            trajectory.failures += 1
            start = first_visible(ground_truth, failed_at + 1 + self.skip_frames)
        return trajectory


def _pipeline() -> Protocol:
    from benchmark.pipeline import Pipeline

    return Pipeline()


def _realtime() -> Protocol:
    from benchmark.pipeline import Realtime

    return Realtime()


PROTOCOLS: dict[str, Callable[[], Protocol]] = {"onepass": OnePass, "reinit": Reinit, "pipeline": _pipeline,
                                                "realtime": _realtime}


def get_protocol(name: str) -> Protocol:
    """A protocol by name; FlycamError listing the known ones if unknown."""
    if name not in PROTOCOLS:
        raise FlycamError(f"unknown protocol {name!r}; known protocols: {', '.join(PROTOCOLS)}")
    return PROTOCOLS[name]()
