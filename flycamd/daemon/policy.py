"""The tracker loop's policy, in small pieces that a test can drive alone (see docs/daemon.md).

- `TrackCheck`: is one tracker update a failure (its flag, its score, its box)?
- `LossPolicy`: when do failed updates turn into a lost target (the tracker keeps updating meanwhile)?
- `Acquisition`: when to ask the detector for the target, and on which part of the frame.
- `Verification`: when to ask the detector to check a track, and what its answer means: a detector
  miss never ends a confident track; only a confident detection that disagrees re-initialises; a
  sustained, detector-confirmed absence (several misses while the tracker is not confident) loses it.
- `CatchUp`: initialise on the (old) frame a detection answers for and fast-forward to the newest.

Each piece is plain data + a decision; the loop (`flycamd.daemon.trackrun.TrackRun`) wires them.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from flycamd.core import Box, TrackResult
from flycamd.daemon.settings import ReinitSettings

logger = logging.getLogger(__name__)

KEEP, REINIT, LOSE = "keep", "reinit", "lose"


@dataclass(frozen=True)
class TrackCheck:
    """One update is a failure when the tracker says so, its score is low, or its box is degenerate."""

    score_threshold: float | None
    min_box_px: float

    def cause(self, result: TrackResult, width: int, height: int) -> str | None:
        """Why `result` is a failure ('tracker', 'score', 'size', 'outside'), or None if it is good."""
        if not result.ok or result.box is None:
            return "tracker"
        thr = self.score_threshold
        if thr is not None and result.confidence is not None and result.confidence < thr:
            return "score"
        if result.box.w < self.min_box_px or result.box.h < self.min_box_px:
            return "size"
        if result.box.clipped(width, height) is None:
            return "outside"
        return None


class LossPolicy:
    """Consecutive failed updates: the first makes the state `lost`, `failure_frames` drop the tracker."""

    def __init__(self, failure_frames: int) -> None:
        self.failure_frames = failure_frames
        self.failed = 0

    def reset(self) -> None:
        """A fresh or recovered track."""
        self.failed = 0

    def on_failure(self) -> bool:
        """Count one failed update; True when the tracker should be dropped."""
        self.failed += 1
        return self.failed >= self.failure_frames


class Acquisition:
    """Detection requests while no target is tracked: paced, around the last box, whole frame sometimes.

    Every `full_frame_every`-th request (and every request without a last box) asks for the whole
    frame; the others ask for a crop around the last box, which the detector sees at native resolution
    (small people in drone footage vanish in a downscaled whole frame).
    """

    def __init__(self, search_interval_s: float, full_frame_every: int) -> None:
        self.search_interval_s = search_interval_s
        self.full_frame_every = max(1, full_frame_every)
        self.next_ts = 0.0
        self.count = 0
        self.lost_since: float | None = None

    def reset(self, now: float | None = None) -> None:
        """A new search starts (the target was lost at `now`, or never tracked)."""
        self.next_ts, self.count, self.lost_since = 0.0, 0, now

    def due(self, now: float) -> bool:
        """True when the next acquisition request may go out."""
        return now >= self.next_ts

    def nothing_found(self, now: float) -> None:
        """The last answer had no target: wait a little before the next request."""
        self.next_ts = now + self.search_interval_s

    def full_frame(self, have_box: bool) -> bool:
        """Whether the next request covers the whole frame (counts the request)."""
        self.count += 1
        return not have_box or self.count % self.full_frame_every == 0

    def lost_for(self, now: float) -> float:
        """Seconds since the target was lost (0 when never tracked)."""
        return 0.0 if self.lost_since is None else max(0.0, now - self.lost_since)


@dataclass
class Verdict:
    """What a verification answer means for the track."""

    action: str  # KEEP, REINIT, LOSE
    event: str = ""  # e.g. 'verify:agree', 'verify:miss', 'verify:disagree', 'verify:lookalike'


class Verification:
    """Periodic detector checks of a track and their meaning (module doc).

    `confident`: the tracker's own confidence in its box (its score >= `reinit.confident_score`; a
    tracker without a score, or whose score carries no information (confident_score 1), is never
    confident by itself). A confident track survives any number of detector misses. Misses count
    towards absence only once the detector has confirmed this target (`seen`): a target too small for
    the detector is missed all the time, and that says nothing about whether it is there. A detection
    that does not overlap the track is a look-alike and never re-initialises it: a track that has left
    its target is caught by the misses around it instead.
    """

    def __init__(self, settings: ReinitSettings) -> None:
        self.s = settings
        self.due_ts = 0.0
        self.disagreements = 0
        self.misses = 0
        self.seen = False  # the detector has confirmed this target at least once: its misses mean something

    def new_target(self) -> None:
        """A new target was selected: what the detector saw of the old one no longer counts."""
        self.seen = False

    def reset(self, now: float) -> None:
        """A fresh track: counts cleared, first check after one interval."""
        self.disagreements = self.misses = 0
        self.schedule(now)

    def schedule(self, now: float, soon: bool = False) -> None:
        """The next check is one interval from now (`soon`: at once, to confirm a suspected absence)."""
        self.due_ts = now if soon else now + self.s.verify_interval_s

    def due(self, now: float) -> bool:
        """True when a check should be requested."""
        return self.s.verify_interval_s > 0 and now >= self.due_ts

    def confident(self, score: float | None) -> bool:
        """The tracker's own confidence in its current box."""
        return score is not None and score >= self.s.confident_score

    def judge(self, target: Box | None, target_conf: float, tracked: Box | None,
              score: float | None, track_distance: float = -1.0, target_distance: float = -1.0) -> Verdict:
        """The meaning of a check that found `target` (or nothing) for a track at `tracked`.

        `track_distance`: the tracked box's appearance distance to the target's template (-1: unknown);
        a miss on a box that still looks like the target is the detector's failure, not an absence.
        """
        if tracked is None:
            return Verdict(KEEP, "verify:stale")
        if target is None:
            self.disagreements = 0
            # Unknown appearance (-1: nothing learnt, e.g. a restarted detector) is no evidence either.
            looks_like = track_distance <= self.s.appearance_max_distance
            if not self.seen or self.confident(score) or looks_like:
                return Verdict(KEEP, "verify:miss")  # a detector miss never ends a confident track
            self.misses += 1
            if self.misses < self.s.absence_checks:
                return Verdict(KEEP, "verify:miss")
            self.misses = 0
            return Verdict(LOSE, "verify:absent")
        self.misses = 0
        iou = target.iou(tracked)
        if iou >= self.s.verify_iou:
            self.disagreements = 0
            self.seen = True
            return Verdict(KEEP, "verify:agree")
        # A detection that does not even touch the track (and none that does: the answer is the best
        # continuation) is a look-alike unless the tracker is unsure and the detection looks more like
        # the target than the track does: never jump to a look-alike while the target is tracked.
        moved = (not self.confident(score) and track_distance >= 0.0
                 and 0.0 <= target_distance < track_distance)
        lookalike = iou <= 0.0 and not moved
        if target_conf < self.s.disagree_conf or lookalike:
            self.disagreements = 0
            return Verdict(KEEP, "verify:lookalike")
        self.disagreements += 1
        if self.disagreements < self.s.verify_failures:
            return Verdict(KEEP, "verify:disagree")
        self.disagreements = 0
        return Verdict(REINIT, "verify:disagree")


Frames = Callable[[int], np.ndarray | None]  # frame by 1-based index, or None if gone


def catch_up(make_tracker: Callable[[], object], k: int, box: Box, index: int, frame: np.ndarray,
             read: Frames) -> tuple[object, TrackResult] | None:
    """A tracker initialised on frame k with `box` and updated on k+1..index (`frame` is frame index).

    None if a frame is gone or the tracker loses the box on the way; the caller then initialises on
    the newest frame instead.
    """
    old = read(k)
    if old is None:
        return None
    clipped = box.clipped(old.shape[1], old.shape[0])
    if clipped is None or clipped.w < 2 or clipped.h < 2:
        return None
    tracker = make_tracker()
    tracker.init(old, clipped)
    result = TrackResult(clipped, True)
    for j in range(k + 1, index + 1):
        view = frame if j == index else read(j)
        if view is None:
            return None
        result = tracker.update(view)
        if not result.has_hypothesis:
            return None
    return tracker, result
