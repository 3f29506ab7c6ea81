"""Coverage and absence honesty: the two figures the daemon's policy is judged by (pure functions).

- coverage = visible frames with a box of IoU >= T_iou / visible frames;
- absence honesty = absent frames (object not visible) without a box / absent frames.

A frame "has a box" iff the result has a hypothesis (ok and positive area). Zero denominators give NaN.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence

from flycamd.core import GroundTruthFrame, TrackResult

logger = logging.getLogger(__name__)


def coverage(gt: Sequence[GroundTruthFrame], hyp: Sequence[TrackResult], t_iou: float = 0.4) -> float:
    """Fraction of the visible frames whose result has a box with IoU >= t_iou (NaN if none visible)."""
    visible = [(g, h) for g, h in zip(gt, hyp, strict=True) if g.has_object]
    if not visible:
        return math.nan
    hits = sum(1 for g, h in visible if h.has_hypothesis and g.box.iou(h.box) >= t_iou)
    return hits / len(visible)


def absence_honesty(gt: Sequence[GroundTruthFrame], hyp: Sequence[TrackResult]) -> float:
    """Fraction of the frames without a visible object whose result has no box (NaN if there are none)."""
    absent = [h for g, h in zip(gt, hyp, strict=True) if not g.has_object]
    if not absent:
        return math.nan
    return sum(1 for h in absent if not h.has_hypothesis) / len(absent)


def n_visible(gt: Sequence[GroundTruthFrame]) -> int:
    """Frames whose object is visible."""
    return sum(1 for g in gt if g.has_object)
