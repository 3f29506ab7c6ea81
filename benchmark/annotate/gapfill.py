"""Fill gaps of a box sequence with a tracker run forward and backward, blended and agreement-checked.

For a gap of frames a..b between good frames p = a-1 (box P) and q = b+1 (box Q):
- forward: a fresh tracker is initialised on frame p with P and updated through a..b -> F_t;
- backward: a fresh tracker is initialised on frame q with Q and updated through b..a -> B_t;
- both present and IoU(F_t, B_t) >= `agree_iou`: box = linear blend with weight (t - p) / (q - p) on B
  (each run trusted most near its own start), no flag;
- both present but disagreeing: the run whose anchor is nearer is kept, flag `disagree`;
- only one present (the tracker failed, or the gap touches the clip's start or end): that one, flag
  `one_sided`; neither: no box, flag `gap`. Gaps longer than `max_gap_frames` are left as gaps.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from flycamd.core import Box
from flycamd.trackers import Tracker

from .flags import DISAGREE, GAP, ONE_SIDED
from .formats import interpolate_box

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class FilledFrame:
    """The gap filler's result for one frame: box (None = still a gap) and its flags."""

    box: Box | None
    flags: tuple[str, ...]


def gap_runs(boxes: Sequence[Box | None]) -> list[tuple[int, int]]:
    """Maximal runs (a, b), 0-based inclusive, of frames without a box."""
    runs, start = [], None
    for t, box in enumerate(boxes):
        if box is None and start is None:
            start = t
        elif box is not None and start is not None:
            runs.append((start, t - 1))
            start = None
    if start is not None:
        runs.append((start, len(boxes) - 1))
    return runs


def frames_needed(boxes: Sequence[Box | None], max_gap_frames: int) -> set[int]:
    """0-based indices of the frames the gap filler will read (each fillable gap and its two anchors)."""
    need: set[int] = set()
    for a, b in gap_runs(boxes):
        if b - a + 1 <= max_gap_frames:
            need.update(range(max(0, a - 1), min(len(boxes), b + 2)))
    return need


def _run(make_tracker: Callable[[], Tracker], frames: Mapping[int, np.ndarray], anchor: int, box: Box,
         order: range) -> dict[int, Box]:
    """The daemon's tracker-run loop (without a detector) from the anchor through `order`."""
    from flycamd.daemon.settings import DaemonConfig
    from flycamd.daemon.trackrun import NoDetector, TrackRun, tracker_only

    run = TrackRun(tracker_only(DaemonConfig()), lambda k: frames.get(k - 1), NoDetector(),
                   make_tracker=make_tracker)
    run.finish(anchor + 1, run.start(anchor + 1, frames[anchor], box).result)
    out = {}
    for t in order:
        result = run.process(t + 1, frames[t]).result
        box_t = run.finish(t + 1, result)
        if box_t is not None:
            out[t] = box_t
    return out


def combine(t: int, p: int | None, q: int | None, fwd: Box | None, bwd: Box | None,
            agree_iou: float) -> FilledFrame:
    """The blended / checked result for frame t of a gap between anchors p and q (None = no anchor)."""
    if fwd is not None and bwd is not None and p is not None and q is not None:
        if fwd.iou(bwd) >= agree_iou:
            return FilledFrame(interpolate_box(fwd, bwd, (t - p) / (q - p)), ())
        return FilledFrame(fwd if t - p <= q - t else bwd, (DISAGREE,))
    if fwd is not None or bwd is not None:
        return FilledFrame(fwd if fwd is not None else bwd, (ONE_SIDED,))
    return FilledFrame(None, (GAP,))


def fill_gaps(boxes: Sequence[Box | None], frames: Mapping[int, np.ndarray],
              make_tracker: Callable[[], Tracker], max_gap_frames: int = 60,
              agree_iou: float = 0.5) -> dict[int, FilledFrame]:
    """{0-based frame: FilledFrame} for every frame without a box.

    `frames` maps 0-based frame index to the image (at least `frames_needed(boxes, max_gap_frames)`);
    the boxes must be in the pixels of those images.
    """
    n = len(boxes)
    out: dict[int, FilledFrame] = {}
    for a, b in gap_runs(boxes):
        p = a - 1 if a > 0 else None
        q = b + 1 if b + 1 < n else None
        if b - a + 1 > max_gap_frames or (p is None and q is None):
            out.update({t: FilledFrame(None, (GAP,)) for t in range(a, b + 1)})
            continue
        fwd = _run(make_tracker, frames, p, boxes[p], range(a, b + 1)) if p is not None else {}
        bwd = _run(make_tracker, frames, q, boxes[q], range(b, a - 1, -1)) if q is not None else {}
        for t in range(a, b + 1):
            out[t] = combine(t, p, q, fwd.get(t), bwd.get(t), agree_iou)
        logger.debug("gap %d..%d: %d forward, %d backward hypotheses", a + 1, b + 1, len(fwd), len(bwd))
    return out


def verify_track(boxes: Sequence[Box | None], frames: Iterable[np.ndarray],
                 make_tracker: Callable[[], Tracker], check: Sequence[bool], agree_iou: float = 0.3,
                 max_disagree_frames: int = 30) -> set[int]:
    """0-based frames where an independent tracker disagrees with the box sequence (flag `verify`).

    The tracker starts on the first frame with a box and follows the clip on its own; wherever it agrees
    with the sequence (IoU >= agree_iou) it is re-initialised on the sequence's box, so it only runs free
    where the two disagree: after an identity switch it keeps to the old target and every frame of the
    switched stretch is flagged. After `max_disagree_frames` disagreeing frames it is re-initialised on
    the sequence (it may itself have drifted). Only frames with a box and `check[t]` are compared.
    """
    tracker: Tracker | None = None
    disagree: set[int] = set()
    run = 0
    for t, frame in enumerate(frames):
        if t >= len(boxes):
            break
        box = boxes[t]
        if tracker is None:
            if box is not None:
                tracker = make_tracker()
                tracker.init(frame, box)
            continue
        result = tracker.update(frame)
        if box is None or not check[t]:
            continue  # nothing to compare: the tracker runs on by itself
        if result.has_hypothesis and result.box.iou(box) >= agree_iou:
            run = 0
        else:
            disagree.add(t)
            run += 1
            if run <= max_disagree_frames:
                continue
            run = 0
        tracker = make_tracker()
        tracker.init(frame, box)
    return disagree
